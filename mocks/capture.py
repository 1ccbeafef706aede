"""A capture device that behaves like ``cv2.VideoCapture``, with fault knobs, for camera tests.

:class:`EmulatedCapture` delivers BGR ``uint8`` frames at ``fps`` on a clock
(``read`` waits on ``clock.sleep`` until the next frame is due, as a real
camera blocks), and can misbehave on request:

* ``stall`` (bool): ``read`` waits ``stall_read_s`` and returns ``(False, None)``;
* ``drop_next`` (int): that many frames are lost in the driver (time passes,
  the frame is never delivered);
* ``repeat_next`` (int): that many reads return the previous frame again
  (a frozen driver);
* ``openable`` (bool): ``isOpened()`` is False, as for a missing device;
* ``refuse`` (set of ``CAP_PROP_*``): ``set`` answers False and keeps the old value;
* ``adjust`` (dict ``CAP_PROP_*`` -> value): ``set`` answers True but the
  device takes that value instead (a camera rounding to its own steps).

``CameraSource(..., capture_factory=lambda dev: capture, clock=clock)`` then
runs on simulated time.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np

from palpate.clock import Clock

__all__ = ["EmulatedCapture", "moving_pattern"]


def moving_pattern(index: int, rows: int = 96, cols: int = 128, seed: int = 0) -> np.ndarray:
    """A textured BGR ``uint8`` frame ``(rows, cols, 3)`` that shifts one px right per frame, with noise."""
    rng = np.random.default_rng(seed + index)
    x = np.arange(cols)[None, :] - index
    y = np.arange(rows)[:, None]
    grey = 128 + 60 * np.sin(2 * np.pi * x / 17.0) * np.cos(2 * np.pi * y / 23.0) + rng.normal(0, 2, (rows, cols))
    grey = np.clip(grey, 0, 255).astype(np.uint8)
    return np.repeat(grey[:, :, None], 3, axis=2)


class EmulatedCapture:
    """Like ``cv2.VideoCapture``: ``isOpened``, ``read``, ``get``, ``set``, ``release``.

    Parameters
    ----------
    clock : object with ``now()`` and ``sleep(s)``
        Time base (e.g. ``palpate.mocks.clock.SimulatedClock``).
    fps : float
        Rate at which frames become available, Hz.
    frame_fn : callable, optional
        ``frame_fn(index) -> ndarray (rows, cols, 3) uint8``; default :func:`moving_pattern`.
    claimed_fps : float, optional
        What ``get(CAP_PROP_FPS)`` answers (default ``fps``; a driver may lie).
    stall_read_s : float
        How long a stalled ``read`` blocks before failing, s.
    """

    def __init__(
        self,
        clock: Clock,
        fps: float = 30.0,
        *,
        frame_fn: Callable[[int], np.ndarray] | None = None,
        claimed_fps: float | None = None,
        stall_read_s: float = 0.1,
    ) -> None:
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps: must be > 0, got {fps}")
        self.clock = clock
        self.fps = float(fps)
        self.frame_fn = frame_fn or moving_pattern
        self.claimed_fps = self.fps if claimed_fps is None else float(claimed_fps)
        self.stall_read_s = float(stall_read_s)
        self.openable = True
        self.stall = False
        self.drop_next = 0
        self.repeat_next = 0
        self.released = False
        self.sent = 0  # frames produced by the "sensor" (delivered or dropped)
        self._next_due = clock.now()
        self._last: np.ndarray | None = None
        self._props: dict[int, float] = {}
        self.refuse: set[int] = set()
        self.adjust: dict[int, float] = {}
        self.set_calls: list[tuple[int, float]] = []  # every set() in order, for tests of the order

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return self.openable and not self.released

    def read(self) -> tuple[bool, np.ndarray | None]:
        """Wait for the next frame and return ``(ok, frame)`` like OpenCV."""
        if not self.isOpened():
            return False, None
        if self.stall:
            self.clock.sleep(self.stall_read_s)
            self._next_due = self.clock.now()
            return False, None
        interval = 1.0 / self.fps
        wait = self._next_due - self.clock.now()
        if wait > 0:
            self.clock.sleep(wait)
        if self.repeat_next > 0 and self._last is not None:
            self.repeat_next -= 1
            self._next_due += interval
            return True, self._last.copy()
        while self.drop_next > 0:  # lost in the driver: time passes, nothing delivered
            self.drop_next -= 1
            self.sent += 1
            self._next_due += interval
            self.clock.sleep(interval)
        frame = np.asarray(self.frame_fn(self.sent))
        self.sent += 1
        self._next_due += interval
        self._last = frame
        return True, frame.copy()

    def get(self, prop_id: int) -> float:
        if prop_id == cv2.CAP_PROP_FPS:
            return self.claimed_fps
        if self._last is not None and prop_id == cv2.CAP_PROP_FRAME_WIDTH:
            return float(self._last.shape[1])
        if self._last is not None and prop_id == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(self._last.shape[0])
        return self._props.get(prop_id, 0.0)

    def set(self, prop_id: int, value: float) -> bool:
        """Record a property; like many drivers, the rate request is not honoured (nor any in ``refuse``)."""
        self.set_calls.append((prop_id, float(value)))
        if prop_id in self.refuse:
            return False
        self._props[prop_id] = self.adjust.get(prop_id, float(value))
        return prop_id != cv2.CAP_PROP_FPS

    def getBackendName(self) -> str:  # noqa: N802 - OpenCV's name
        return "EMULATED"

    def release(self) -> None:
        self.released = True

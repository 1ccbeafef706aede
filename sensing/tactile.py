"""The contract of tactile sources: an array of forcels read as a force image.

A forcel ("force element") is one junction of a tactile pad.  A source
delivers :class:`TactileFrame` objects: one raw reading per forcel in the
device's own unit (larger = more force, monotone but not linear in force),
as an image ``(rows, cols)`` float32 with a timestamp in s on a monotonic
clock.  Forcel ``(row, col)`` has its centre at the point ``(x, y) = (col,
row)`` in forcel units, the same convention as pixels.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from palpate.sensing.errors import SourceError

__all__ = ["TactileFrame", "TactileSource", "RecordedTactileSource"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TactileFrame:
    """One force image.

    Attributes
    ----------
    index : int
        Frame counter of the source, from 0.
    t : float
        Read time in s on the source's monotonic clock.
    forces : ndarray, shape (rows, cols), float32
        Raw forcel readings in the device's unit (monotone in force).
    """

    index: int
    t: float
    forces: np.ndarray


@runtime_checkable
class TactileSource(Protocol):
    """Anything that delivers :class:`TactileFrame` objects one at a time."""

    #: nominal read rate in Hz
    rate_hz: float
    #: (rows, cols) of the forcel array
    shape: tuple[int, int]

    def open(self) -> None: ...

    def read(self) -> TactileFrame: ...

    def close(self) -> None: ...


class RecordedTactileSource:
    """A tactile source replaying recorded force images.

    Parameters
    ----------
    forces : array_like, shape (n, rows, cols)
        Recorded readings, one image per time step.
    times : array_like, shape (n,), optional
        Timestamps in s, strictly increasing; default ``k / rate_hz``.
    rate_hz : float
        Nominal rate in Hz (used for the default timestamps).

    Raises
    ------
    ValueError
        On a wrong shape, non-finite readings or non-increasing times.
    """

    def __init__(self, forces: np.ndarray, times: np.ndarray | None = None, *, rate_hz: float = 50.0) -> None:
        forces = np.asarray(forces, dtype=np.float32)
        if forces.ndim != 3 or forces.shape[0] == 0 or min(forces.shape[1:]) == 0:
            raise ValueError(f"tactile recording: forces must be (n, rows, cols) with n >= 1, got {forces.shape}")
        if not np.all(np.isfinite(forces)):
            bad = np.argwhere(~np.isfinite(forces))[0]
            raise ValueError(f"tactile recording: non-finite reading at (frame, row, col) = {tuple(bad)}")
        if not rate_hz > 0:
            raise ValueError(f"tactile recording: rate_hz must be > 0, got {rate_hz}")
        if times is None:
            times = np.arange(forces.shape[0], dtype=np.float64) / rate_hz
        times = np.asarray(times, dtype=np.float64)
        if times.shape != (forces.shape[0],):
            raise ValueError(f"tactile recording: times must have shape ({forces.shape[0]},), got {times.shape}")
        if times.size > 1 and not np.all(np.diff(times) > 0):
            k = int(np.argmin(np.diff(times) > 0)) + 1
            raise ValueError(f"tactile recording: times must increase strictly (frame {k})")
        self._forces = forces
        self._times = times
        self.rate_hz = float(rate_hz)
        self.shape = (int(forces.shape[1]), int(forces.shape[2]))
        self._next: int | None = None

    def __len__(self) -> int:
        return int(self._forces.shape[0])

    def open(self) -> None:
        """Rewind to the first recorded frame."""
        self._next = 0

    def read(self) -> TactileFrame:
        """The next recorded frame.

        Raises
        ------
        SourceError
            When the source is not open or the recording is exhausted.
        """
        if self._next is None:
            raise SourceError("tactile recording: read() before open() or after close()")
        if self._next >= len(self):
            raise SourceError(f"tactile recording: exhausted after {len(self)} frames")
        k = self._next
        self._next += 1
        return TactileFrame(index=k, t=float(self._times[k]), forces=self._forces[k].copy())

    def close(self) -> None:
        self._next = None

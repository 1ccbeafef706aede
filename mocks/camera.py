"""A synthetic camera filming the simulated world (a :class:`FrameSource`).

It renders the world's current state with the same renderer as
:func:`palpate.mocks.render.render_clip`.  Frames are due every
``1/fps`` s of the clock from :meth:`SyntheticCamera.open`; ``read``
waits on the clock for the next due frame (so on a
:class:`~palpate.mocks.clock.SimulatedClock` it advances the simulation),
or, when the caller is late, delivers the newest due frame and skips the
index of the frames it missed, as a real free-running camera drops frames.

It is also the "virtual camera" of ``palpate cameras`` (always listed,
previewed like a real one): :meth:`SyntheticCamera.camera_report` says
what it films and with which simulated lamp flicker
(``SceneConfig.flicker`` and ``flicker_hz``, the positive case of the
flicker check).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from palpate.actuators.base import Clock
from palpate.mocks.render import ScenePose, SceneRenderer
from palpate.mocks.scene_config import SceneConfig
from palpate.mocks.world import World
from palpate.sensing.base import CameraReport, Frame, SettingReadback
from palpate.sensing.errors import SourceError

__all__ = ["SyntheticCamera"]

_log = logging.getLogger(__name__)


class SyntheticCamera:
    """Renders ``world`` at ``clock.now()``.

    Parameters
    ----------
    world : World
    clock : Clock
    fps : float
        Frame rate, Hz.
    config : SceneConfig, optional
        Scene and sensor parameters (size, noise, tilt, seed, ...).

    Attributes
    ----------
    renderer : SceneRenderer
        Gives the truth: ``renderer.center``, ``renderer.axis``,
        ``renderer.flow(pose0, pose1)``.
    last_pose : ScenePose or None
        Pose of the last frame read.
    """

    def __init__(self, world: World, clock: Clock, *, fps: float = 60.0, config: SceneConfig | None = None) -> None:
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be > 0, got {fps}")
        self.world = world
        self.clock = clock
        self.fps = float(fps)
        self.config = config or SceneConfig()
        self.renderer = SceneRenderer(world.spec, self.config)
        self.last_pose: ScenePose | None = None
        self._noise = np.random.default_rng([self.config.seed, 1])
        self._start: float | None = None
        self._next_index = 0
        self._closed = False

    def open(self) -> None:
        """Start the frame timer at the clock's current time."""
        if self._closed:
            raise SourceError("synthetic camera: cannot reopen a closed camera")
        self._start = self.clock.now()
        self._next_index = 0

    def read(self) -> Frame:
        """The next frame (index, time on the clock, image (rows, cols) float32).

        Raises
        ------
        SourceError
            When the camera is not open.
        """
        if self._start is None or self._closed:
            raise SourceError("synthetic camera: read before open or after close")
        elapsed_frames = (self.clock.now() - self._start) * self.fps
        due = max(self._next_index, math.floor(elapsed_frames + 1e-9))
        t_due = self._start + due / self.fps
        self.clock.sleep(t_due - self.clock.now())
        if due > self._next_index:
            _log.debug("synthetic camera: dropped %d frame(s)", due - self._next_index)
        t = self.clock.now()
        pose = self.renderer.pose(self.world.snapshot(), t)
        image = self.renderer.render(pose, self._noise)
        self.last_pose = pose
        self._next_index = due + 1
        return Frame(index=due, t=t, image=image)

    def close(self) -> None:
        """Stop delivering frames."""
        self._closed = True

    def camera_report(self) -> CameraReport:
        """What the virtual camera films and how: its rate and size (always as asked), lamp and noise.

        ``extra`` holds the simulated object, the lamp's relative flicker
        amplitude and frequency (Hz), the illumination drift (relative per s)
        and the sensor noise (grey levels).
        """
        cols, rows = self.config.size
        settings = tuple(SettingReadback(name, value, value, "locked")
                         for name, value in (("width", float(cols)), ("height", float(rows)), ("fps", self.fps)))
        extra = {"object": self.world.spec.name, "flicker": self.config.flicker, "flicker_hz": self.config.flicker_hz,
                 "drift_per_s": self.config.drift_per_s, "noise_sigma": self.config.noise_sigma,
                 "seed": self.config.seed}
        return CameraReport(source="synthetic", device="virtual", backend="renderer", settings=settings, extra=extra)

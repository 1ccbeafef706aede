"""A camera frame source on ``cv2.VideoCapture`` that checks what the camera delivers.

:class:`CameraSource` opens a device index or a URL (or any object that
behaves like ``cv2.VideoCapture``, given through ``capture_factory``) and
delivers grey ``float32`` :class:`~palpate.sensing.base.Frame` objects with:

* monotonic time stamps taken when each frame arrives (``clock.now()``,
  default wall-clock ``time.monotonic``), never the driver's own;
* a measured frame rate (median interval over the last ``rate_window``
  frames) next to the rate the driver claims (``nominal_fps``), which is
  not trusted;
* dropped-frame detection: an interval longer than ``drop_factor`` times
  the median measured interval (once three were seen) counts the missing
  frames and leaves a gap in ``Frame.index``;
* stale-frame detection: a frame identical to the previous one is not
  delivered, and more than ``max_stale_frames`` in a row is a
  :class:`~palpate.sensing.errors.CameraError`;
* stall detection: no new frame for ``stall_timeout_s`` is a ``CameraError``
  (reads are retried only until then);
* locked settings: the pixel format, size, rate, manual exposure, gain,
  manual focus and white balance asked for are set when the camera opens
  (each automatic mode off before its manual value), then every property
  is read back: :meth:`CameraSource.camera_report` says what was asked,
  what the camera reports and which settings it refused.

Images are ``(rows, cols)`` ``float32`` grey levels 0..255.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import cv2
import numpy as np

from palpate.clock import Clock, MonotonicClock
from palpate.drivers import BuildContext
from palpate.sensing.base import CameraReport, Frame, SettingReadback, SettingStatus
from palpate.sensing.camera_config import OpenCVCameraConfig
from palpate.sensing.errors import CameraError, SourceError

__all__ = ["CameraSource", "OpenCVCamera", "CaptureLike", "CAMERA_PROPERTIES", "to_grey", "fourcc_text",
           "build_driver"]

_log = logging.getLogger(__name__)

#: intervals measured before drops are judged (the driver's claimed rate is not trusted for it)
_MIN_INTERVALS = 3

#: every setting read back, by name, in the order it is set: the pixel format before the size before the
#: rate (as V4L2 negotiates a mode), and each automatic mode before its manual value (a camera ignores a
#: manual exposure, focus or colour temperature while the automatic one is on)
CAMERA_PROPERTIES = (
    ("fourcc", cv2.CAP_PROP_FOURCC),
    ("width", cv2.CAP_PROP_FRAME_WIDTH),
    ("height", cv2.CAP_PROP_FRAME_HEIGHT),
    ("fps", cv2.CAP_PROP_FPS),
    ("auto_exposure", cv2.CAP_PROP_AUTO_EXPOSURE),
    ("exposure", cv2.CAP_PROP_EXPOSURE),
    ("gain", cv2.CAP_PROP_GAIN),
    ("autofocus", cv2.CAP_PROP_AUTOFOCUS),
    ("focus", cv2.CAP_PROP_FOCUS),
    ("auto_white_balance", cv2.CAP_PROP_AUTO_WB),
    ("white_balance_k", cv2.CAP_PROP_WB_TEMPERATURE),
)

#: CAP_PROP_AUTO_EXPOSURE value meaning "manual" per OpenCV backend: OpenCV's DirectShow and Media
#: Foundation backends take 0.25; V4L2 takes the V4L2 menu value, 1 (V4L2_EXPOSURE_MANUAL), used for the rest
_MANUAL_EXPOSURE = {"DSHOW": 0.25, "MSMF": 0.25}
_MANUAL_EXPOSURE_DEFAULT = 1.0

#: a reported value within this relative tolerance of the request counts as taken (a camera rounds an
#: exposure or a rate to its own steps: 30 fps may come back as 30.00003)
_MATCH_RTOL = 0.01
_MATCH_ATOL = 1e-3


def fourcc_text(code: float) -> str | None:
    """The four characters of an OpenCV FOURCC code (``CAP_PROP_FOURCC``), None when it is not one."""
    if not math.isfinite(code) or code <= 0 or code >= 2**32:
        return None
    raw = int(code).to_bytes(4, "little")
    return raw.decode("ascii") if all(32 <= b < 127 for b in raw) else None


def _matches(requested: float | str, reported: float | str | None) -> bool:
    if reported is None:
        return False
    if isinstance(requested, str) or isinstance(reported, str):
        return str(requested) == str(reported)
    return math.isclose(float(reported), float(requested), rel_tol=_MATCH_RTOL, abs_tol=_MATCH_ATOL)


class CaptureLike(Protocol):
    """The part of ``cv2.VideoCapture`` the source uses."""

    def isOpened(self) -> bool: ...  # noqa: N802 - OpenCV's name

    def read(self) -> tuple[bool, Any]: ...

    def get(self, prop_id: int) -> float: ...

    def set(self, prop_id: int, value: float) -> bool: ...

    def release(self) -> None: ...


def to_grey(image: np.ndarray) -> np.ndarray:
    """An OpenCV image (grey, BGR or BGRA) as ``(rows, cols)`` float32 grey levels.

    Raises
    ------
    SourceError
        For an image that is not 2-D or 3-D with 1, 3 or 4 channels.
    """
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        if image.dtype not in (np.uint8, np.uint16, np.float32):
            image = image.astype(np.float32)
        image = cv2.cvtColor(image, code)
    if image.ndim != 2:
        raise SourceError(f"camera delivered an image of shape {image.shape}; expected (rows, cols[, 1|3|4])")
    return np.ascontiguousarray(image, dtype=np.float32)


class CameraSource:
    """Frames from a camera (or anything like ``cv2.VideoCapture``), with their timing checked.

    Parameters
    ----------
    device : int or str
        Camera index or URL / path handed to ``capture_factory``.
    fps : float, optional
        Frame rate to request from the driver in Hz (the measured rate is
        reported separately; the request may be ignored).
    size : (width, height), optional
        Frame size to request in px.
    stall_timeout_s : float
        Longest wait for a new frame in s before :class:`CameraError`.
    max_stale_frames : int
        Identical frames in a row tolerated (not delivered) before a fault.
    drop_factor : float
        An interval above ``drop_factor`` median intervals means frames were dropped.
    rate_window : int
        Frames over which the rate is measured.
    clock : object with ``now()`` and ``sleep(s)``, optional
        Time base of the time stamps and of the pauses between failed reads
        (default: ``time.monotonic``; the rig passes its shared clock).
    capture_factory : callable, optional
        ``capture_factory(device) -> CaptureLike`` (default ``cv2.VideoCapture``).
    fourcc : str, optional
        Pixel format to request (four characters, ``MJPG``).
    exposure : float, optional
        Manual exposure in the backend's unit (V4L2: 100 us steps); auto-exposure is switched off first.
    gain : float, optional
        Gain to request, the camera's unit.
    focus : float, optional
        Manual focus, the camera's unit; autofocus is switched off first.
    white_balance_k : float, optional
        White balance temperature in K; automatic white balance is switched off first.

    Nothing given (the default) asks nothing beyond ``fps`` and ``size``.
    """

    def __init__(
        self,
        device: int | str,
        *,
        fps: float | None = None,
        size: tuple[int, int] | None = None,
        stall_timeout_s: float = 1.0,
        max_stale_frames: int = 5,
        drop_factor: float = 1.5,
        rate_window: int = 30,
        clock: Clock | None = None,
        capture_factory: Callable[[int | str], CaptureLike] = cv2.VideoCapture,
        fourcc: str | None = None,
        exposure: float | None = None,
        gain: float | None = None,
        focus: float | None = None,
        white_balance_k: float | None = None,
    ) -> None:
        if fps is not None and not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps: must be > 0, got {fps}")
        if fourcc is not None and len(fourcc) != 4:
            raise ValueError(f"fourcc: must be four characters, got {fourcc!r}")
        for name, value in (("exposure", exposure), ("gain", gain), ("focus", focus),
                            ("white_balance_k", white_balance_k)):
            if value is not None and not math.isfinite(value):
                raise ValueError(f"{name}: must be finite, got {value}")
        if not stall_timeout_s > 0:
            raise ValueError(f"stall_timeout_s: must be > 0, got {stall_timeout_s}")
        if max_stale_frames < 0 or rate_window <= _MIN_INTERVALS or not drop_factor > 1:
            raise ValueError(f"max_stale_frames >= 0, rate_window > {_MIN_INTERVALS} and drop_factor > 1 are required")
        self.device = device
        self.requested_fps = fps
        self.size = size
        self.stall_timeout_s = float(stall_timeout_s)
        self.max_stale_frames = int(max_stale_frames)
        self.drop_factor = float(drop_factor)
        self._clock = clock if clock is not None else MonotonicClock()
        self._factory = capture_factory
        self._cap: CaptureLike | None = None
        self._times: deque[float] = deque(maxlen=rate_window)
        self._last_raw: np.ndarray | None = None
        self._index = -1
        #: the driver's claimed rate in Hz (NaN when it does not say); not trusted
        self.nominal_fps = math.nan
        #: counts since open
        self.frames_delivered = 0
        self.frames_dropped = 0
        self.frames_stale = 0
        self.failed_reads = 0
        #: the lockable settings asked for, by name (see :data:`CAMERA_PROPERTIES`); the automatic modes
        #: that must be off are added when the backend is known (at open)
        self.locks: dict[str, float | str] = {}
        if fourcc is not None:
            self.locks["fourcc"] = fourcc
        if size is not None:
            self.locks["width"], self.locks["height"] = float(size[0]), float(size[1])
        if fps is not None:
            self.locks["fps"] = float(fps)
        for name, value, auto in (("exposure", exposure, "auto_exposure"), ("gain", gain, None),
                                  ("focus", focus, "autofocus"), ("white_balance_k", white_balance_k,
                                                                  "auto_white_balance")):
            if value is not None:
                if auto is not None:
                    self.locks[auto] = math.nan  # the backend's "off" value, chosen at open
                self.locks[name] = float(value)
        self.backend = "unknown"
        self._asked: dict[str, float | str] = {}  # what was sent, by name (after open)
        self._accepted: dict[str, bool] = {}  # what set() answered, by name
        self._readback: dict[str, float | str | None] = {}  # the last values read back
        self._last_shape: tuple[int, ...] | None = None

    # -- rates ---------------------------------------------------------------
    @property
    def fps(self) -> float:
        """Frame rate in Hz: measured once two frames arrived, else requested, else the driver's claim."""
        measured = self.measured_fps
        if math.isfinite(measured):
            return measured
        return self.requested_fps if self.requested_fps is not None else self.nominal_fps

    def _median_interval(self) -> float:
        if len(self._times) < 2:
            return math.nan
        return float(np.median(np.diff(np.asarray(self._times))))

    @property
    def measured_fps(self) -> float:
        """Frame rate in Hz from the median interval between the last frames' arrivals (NaN before two)."""
        interval = self._median_interval()
        return 1.0 / interval if interval > 0 else math.nan

    # -- FrameSource ---------------------------------------------------------
    def open(self) -> None:
        """Open the device and apply the requested rate and size.

        Raises
        ------
        SourceError
            When the device cannot be opened.
        """
        if self._cap is not None:
            return
        try:
            cap = self._factory(self.device)
        except (cv2.error, OSError) as exc:
            raise SourceError(f"camera {self.device!r}: cannot open ({exc})") from None
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"camera {self.device!r}: cannot open (no such device, busy, or no permission)")
        self.backend = _backend_name(cap)
        self._apply_locks(cap)
        claimed = float(cap.get(cv2.CAP_PROP_FPS))
        self.nominal_fps = claimed if math.isfinite(claimed) and claimed > 0 else math.nan
        self._cap = cap
        self._readback = self._read_properties(cap)
        refused = self.camera_report().refused
        if refused:
            _log.warning("camera %r (%s) did not take %s", self.device, self.backend, ", ".join(
                f"{name} (asked {self._asked[name]!r}, reports {self._readback.get(name)!r})" for name in refused))
        _log.info("camera %r open (%s), driver claims %.3g fps", self.device, self.backend, self.nominal_fps)

    def _apply_locks(self, cap: CaptureLike) -> None:
        """Send every setting asked for, in :data:`CAMERA_PROPERTIES` order, and keep what ``set`` answered."""
        manual = _MANUAL_EXPOSURE.get(self.backend.upper(), _MANUAL_EXPOSURE_DEFAULT)
        off = {"auto_exposure": manual, "autofocus": 0.0, "auto_white_balance": 0.0}
        self._asked, self._accepted = {}, {}
        for name, prop in CAMERA_PROPERTIES:
            if name not in self.locks:
                continue
            value = self.locks[name]
            if isinstance(value, float) and math.isnan(value):
                value = off[name]
            sent = float(cv2.VideoWriter_fourcc(*value)) if name == "fourcc" else float(value)
            try:
                ok = bool(cap.set(prop, sent))
            except cv2.error as exc:
                _log.debug("camera %r: set %s failed: %s", self.device, name, exc)
                ok = False
            self._asked[name] = value
            self._accepted[name] = ok

    def _read_properties(self, cap: CaptureLike) -> dict[str, float | str | None]:
        """Every property of :data:`CAMERA_PROPERTIES` as the camera reports it now (None: it does not say)."""
        values: dict[str, float | str | None] = {}
        for name, prop in CAMERA_PROPERTIES:
            try:
                raw = float(cap.get(prop))
            except (cv2.error, TypeError, ValueError):
                values[name] = None
                continue
            if name == "fourcc":
                values[name] = fourcc_text(raw)
            else:
                values[name] = raw if math.isfinite(raw) else None
        return values

    def camera_report(self) -> CameraReport:
        """What was asked of the camera and what it reports (read back now when open, else at the last open).

        Every property of :data:`CAMERA_PROPERTIES` is listed; OpenCV
        answers -1 (or 0) for a property a backend does not know, and that
        answer is reported as it is.  A setting asked for is ``locked``
        when the camera reports the value asked (within 1 %), else
        ``refused`` when ``set`` said no and ``differs`` when ``set`` said
        yes; one not asked for is ``free``.

        Raises
        ------
        SourceError
            Before the camera was ever opened.
        """
        if self._cap is not None:
            self._readback = self._read_properties(self._cap)
        elif not self._readback:
            raise SourceError(f"camera {self.device!r}: no settings to report before it is opened")
        settings = []
        for name, _ in CAMERA_PROPERTIES:
            reported = self._readback.get(name)
            requested = self._asked.get(name)
            status: SettingStatus
            if requested is None:
                status = "free"
            elif _matches(requested, reported):
                status = "locked"  # holds what was asked, whatever set() answered (a file already in that mode)
            elif not self._accepted.get(name, False):
                status = "refused"
            else:
                status = "differs"
            settings.append(SettingReadback(name, requested, reported, status))
        extra: dict[str, object] = {"claimed_fps": self.nominal_fps, "measured_fps": self.measured_fps,
                                    "frames_delivered": self.frames_delivered, "frames_dropped": self.frames_dropped}
        if self._last_shape is not None:
            extra["delivered_size"] = [self._last_shape[1], self._last_shape[0]]
            extra["delivered_channels"] = self._last_shape[2] if len(self._last_shape) == 3 else 1
        return CameraReport(source="opencv", device=str(self.device), backend=self.backend,
                            settings=tuple(settings), extra=extra)

    def read(self) -> Frame:
        """The next new frame.

        Raises
        ------
        CameraError
            No new frame within ``stall_timeout_s``, or more than
            ``max_stale_frames`` identical frames in a row.
        SourceError
            When the source is not open or delivers an unusable image.
        """
        if self._cap is None:
            raise SourceError(f"camera {self.device!r}: read before open")
        start = self._clock.now()
        stale_run = 0
        while True:
            ok, raw = self._cap.read()
            now = self._clock.now()
            if ok and raw is not None:
                raw = np.asarray(raw)
                last = self._last_raw
                if last is not None and raw.shape == last.shape and np.array_equal(raw, last):
                    self.frames_stale += 1
                    stale_run += 1
                    if stale_run > self.max_stale_frames:
                        raise CameraError(
                            f"camera {self.device!r}: the same frame {stale_run} times in a row (frozen driver?)"
                        )
                else:
                    return self._deliver(raw, now)
            else:
                self.failed_reads += 1
            if now - start > self.stall_timeout_s:
                raise CameraError(
                    f"camera {self.device!r}: no new frame for {now - start:.3f} s (limit {self.stall_timeout_s:g} s)"
                )
            if not ok:
                self._clock.sleep(min(0.005, self.stall_timeout_s / 10))

    def _deliver(self, raw: np.ndarray, now: float) -> Frame:
        missed = 0
        if len(self._times) > _MIN_INTERVALS:
            expected = self._median_interval()
            gap = now - self._times[-1]
            if expected > 0 and gap > self.drop_factor * expected:
                missed = max(1, int(round(gap / expected)) - 1)
                self.frames_dropped += missed
                _log.warning(
                    "camera %r: %d frame(s) dropped (%.1f ms gap, expected %.1f ms)",
                    self.device, missed, gap * 1e3, expected * 1e3,
                )
        self._index += 1 + missed
        self._times.append(now)
        self._last_raw = raw.copy()
        self._last_shape = tuple(raw.shape)
        self.frames_delivered += 1
        return Frame(index=self._index, t=now, image=to_grey(raw))

    def close(self) -> None:
        """Release the device (idempotent)."""
        if self._cap is not None:
            try:
                self._cap.release()
            finally:
                self._cap = None

    def __enter__(self) -> CameraSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _backend_name(cap: CaptureLike) -> str:
    """The OpenCV backend that opened ``cap`` (``V4L2``, ``FFMPEG``, ...), ``unknown`` when it does not say."""
    getter = getattr(cap, "getBackendName", None)
    if getter is None:
        return "unknown"
    try:
        return str(getter())
    except cv2.error:
        return "unknown"


#: another name of :class:`CameraSource`: the frame source of ``camera.source: opencv``
OpenCVCamera = CameraSource


def build_driver(settings: OpenCVCameraConfig, context: BuildContext) -> CameraSource:
    """The registry's builder of ``camera.source: opencv`` (see :data:`palpate.sensing.camera_config.DRIVER`).

    The camera is not opened; its time stamps use the rig's clock.  The
    section's locked settings (``fourcc``, ``exposure``, ``gain``, ``focus``,
    ``white_balance_k``) are asked for when it opens.
    """
    return CameraSource(settings.device, fps=settings.fps, size=settings.size,
                        stall_timeout_s=settings.stall_timeout_s, max_stale_frames=settings.max_stale_frames,
                        clock=context.clock, fourcc=settings.fourcc, exposure=settings.exposure,
                        gain=settings.gain, focus=settings.focus, white_balance_k=settings.white_balance_k)

"""Settings of a camera opened through OpenCV (the ``camera.opencv`` rig section).

:class:`OpenCVCameraConfig` is the schema of the section and :data:`DRIVER`
the registry entry of ``camera.source: opencv``; the camera itself
(:class:`palpate.sensing.camera.CameraSource`) is imported when it is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from palpate.config import FieldError, Validated
from palpate.drivers import DriverSpec

__all__ = ["OpenCVCameraConfig", "DRIVER"]


@dataclass(frozen=True)
class OpenCVCameraConfig(Validated):
    """A real camera opened through OpenCV.

    Attributes
    ----------
    device : int or str
        Camera index or a device path / URL OpenCV opens.
    fps : float
        Frame rate asked of the camera, Hz.
    size : tuple of int or None
        ``(width, height)`` in px; None keeps the camera's default.
    stall_timeout_s : float
        A read waiting longer than this (s) is a stall.
    max_stale_frames : int
        Repeated (unchanged) frames tolerated in a row.
    fourcc : str or None
        Pixel format asked of the camera, four characters (``MJPG``, ``YUYV``);
        None keeps the camera's default.  Set before the size and the rate
        (a USB camera's fastest modes are often MJPG only).
    exposure : float or None
        Manual exposure in the backend's own unit (V4L2: steps of 100 us,
        so 100 is 10 ms; DirectShow: log2 of seconds); auto-exposure is
        switched off first.  None leaves exposure as the camera has it.
    gain : float or None
        Sensor gain, the camera's unit; None leaves it.
    focus : float or None
        Manual focus, the camera's unit; autofocus is switched off first.
        None leaves focus (and autofocus) as the camera has it.
    white_balance_k : float or None
        White balance colour temperature in K; automatic white balance is
        switched off first.  None leaves it automatic (or as it is).

    Every setting asked for is read back after the camera opens; what the
    camera reports, and which settings it refused, go into the run's start
    record (:meth:`palpate.sensing.camera.CameraSource.camera_report`).
    """

    device: int | str = 0
    fps: float = field(default=60.0, metadata={"gt": 0, "le": 1000})
    size: tuple[int, int] | None = None
    stall_timeout_s: float = field(default=1.0, metadata={"gt": 0})
    max_stale_frames: int = field(default=5, metadata={"ge": 0})
    fourcc: str | None = None
    exposure: float | None = None
    gain: float | None = None
    focus: float | None = None
    white_balance_k: float | None = field(default=None, metadata={"ge": 1000, "le": 15000})

    def __post_init__(self) -> None:  # types and ranges are checked first, from the metadata (Validated)
        if self.fourcc is not None and not (len(self.fourcc) == 4 and all(" " <= c <= "~" for c in self.fourcc)):
            raise FieldError("fourcc", f"must be four characters such as MJPG or YUYV, got {self.fourcc!r}")


#: registry entry of ``camera.source: opencv`` (entry point ``palpate.drivers``); a real camera runs in real time
DRIVER = DriverSpec(
    "opencv", "camera", build="palpate.sensing.camera:build_driver", config=OpenCVCameraConfig, time_base="real",
    summary="a camera opened through OpenCV (USB, device path or stream URL)",
)

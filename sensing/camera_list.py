"""The video devices of this machine and the modes they accept, found through OpenCV.

On Linux every ``/dev/video*`` node is listed with its name from
``/sys/class/video4linux/<node>/name`` and opened through OpenCV's V4L2
backend; a node that does not open (a UVC camera's metadata node, a busy
camera, a missing permission) is listed with the reason.  Elsewhere the
first :data:`PROBED_INDICES` camera indices are tried with OpenCV's default
backend.  The modes of a camera that opens are found by asking for each of
:data:`CANDIDATE_MODES` and keeping what the camera reports back (it answers
a mode it cannot give with the nearest it can), so the list holds modes the
device said it took, not the candidates.
"""

from __future__ import annotations

import logging
import os
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2

from palpate.sensing.camera import CaptureLike, fourcc_text

__all__ = ["CANDIDATE_MODES", "PROBED_INDICES", "CameraMode", "VideoDevice", "probe_modes", "list_video_devices",
           "quiet_opencv"]

_log = logging.getLogger(__name__)

#: the modes asked of each camera: the pixel formats USB cameras give (compressed MJPG reaches the high
#: rates at large sizes; YUYV is uncompressed), the common sizes from QVGA to Full HD, and 30/60/120 fps
CANDIDATE_MODES = tuple(
    (fourcc, width, height, fps)
    for fourcc in ("MJPG", "YUYV")
    for width, height in ((320, 240), (640, 480), (1280, 720), (1920, 1080))
    for fps in (30.0, 60.0, 120.0)
)

#: camera indices tried where there is no /dev/video* to list (macOS, Windows)
PROBED_INDICES = 4

_VIDEO_NODE = re.compile(r"^video(\d+)$")


@dataclass(frozen=True)
class CameraMode:
    """One mode a camera reported after it was asked for one.

    Attributes
    ----------
    fourcc : str or None
        Pixel format (None when the camera does not say).
    width, height : int
        Frame size, px.
    fps : float
        Frame rate the driver reports, Hz (the rate it delivers is measured by a preview).
    """

    fourcc: str | None
    width: int
    height: int
    fps: float

    def __str__(self) -> str:
        return f"{self.fourcc + ' ' if self.fourcc else ''}{self.width}x{self.height} @ {self.fps:g} fps"


@dataclass(frozen=True)
class VideoDevice:
    """A video device of this machine.

    Attributes
    ----------
    device : str
        What to give ``camera.opencv.device`` or ``palpate cameras --preview``
        (``/dev/video0``, or an index where there are no device nodes).
    index : int or None
        The camera index OpenCV knows it by.
    name : str
        The device's name (``/sys/class/video4linux/*/name``), or ``"camera <index>"``.
    opens : bool
        Whether OpenCV opened it.
    backend : str
        OpenCV's backend that opened it (``V4L2``), empty when it did not open.
    modes : tuple of CameraMode
        The distinct modes it reported, sorted.
    note : str
        Why it did not open, or anything else worth saying.
    """

    device: str
    index: int | None
    name: str
    opens: bool
    backend: str = ""
    modes: tuple[CameraMode, ...] = ()
    note: str = ""


def probe_modes(capture: CaptureLike, candidates: Sequence[tuple[str, int, int, float]] = CANDIDATE_MODES) -> tuple[CameraMode, ...]:
    """Ask ``capture`` for each candidate mode and keep the distinct modes it reports back.

    Parameters
    ----------
    capture : cv2.VideoCapture or alike
        An opened capture.
    candidates : sequence of (fourcc, width, height, fps)
        Modes to ask for (fourcc four characters, size in px, rate in Hz).

    Returns
    -------
    tuple of CameraMode
        Sorted by pixel format, size and rate; a camera that takes no
        request (a file) reports its one mode.
    """
    found: set[CameraMode] = set()
    for fourcc, width, height, fps in candidates:
        for prop, value in ((cv2.CAP_PROP_FOURCC, float(cv2.VideoWriter_fourcc(*fourcc))),
                            (cv2.CAP_PROP_FRAME_WIDTH, float(width)), (cv2.CAP_PROP_FRAME_HEIGHT, float(height)),
                            (cv2.CAP_PROP_FPS, float(fps))):
            try:
                capture.set(prop, value)
            except cv2.error as exc:  # a backend that throws on an unknown property: the mode is what it reports
                _log.debug("set %d failed: %s", prop, exc)
        reported_w = int(round(capture.get(cv2.CAP_PROP_FRAME_WIDTH)))
        reported_h = int(round(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        reported_fps = float(capture.get(cv2.CAP_PROP_FPS))
        if reported_w > 0 and reported_h > 0:
            found.add(CameraMode(fourcc_text(capture.get(cv2.CAP_PROP_FOURCC)), reported_w, reported_h,
                                 round(reported_fps, 3)))
    return tuple(sorted(found, key=lambda m: (m.fourcc or "", m.width, m.height, m.fps)))


@contextmanager
def quiet_opencv() -> Iterator[None]:
    """OpenCV's own warnings off (it prints one per device that does not open), restored after."""
    logging_module: Any = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging_module is None:
        yield
        return
    level = logging_module.getLogLevel()
    logging_module.setLogLevel(logging_module.LOG_LEVEL_ERROR)
    try:
        yield
    finally:
        logging_module.setLogLevel(level)


def _v4l2_capture(device: str) -> CaptureLike:
    return cv2.VideoCapture(device, cv2.CAP_V4L2)


def _node_name(sys_dir: Path, node: str) -> str:
    try:
        return (sys_dir / node / "name").read_text(encoding="utf-8", errors="replace").strip() or node
    except OSError:
        return node


def _why_not(path: Path) -> str:
    if not os.access(path, os.R_OK | os.W_OK):
        return "no permission to open it (add your user to the 'video' group, then log in again)"
    return "OpenCV's V4L2 backend cannot open it (a metadata node of a camera listed beside it, or busy)"


def _describe(device: str, index: int | None, name: str, capture: CaptureLike, modes: bool,
              candidates: Sequence[tuple[str, int, int, float]]) -> VideoDevice:
    backend = "unknown"
    getter = getattr(capture, "getBackendName", None)
    if getter is not None:
        try:
            backend = str(getter())
        except cv2.error:
            pass
    found = probe_modes(capture, candidates) if modes else ()
    note = "" if found or not modes else "opened, but reported no frame size"
    return VideoDevice(device, index, name, True, backend, found, note)


def list_video_devices(
    *,
    dev_dir: str | Path = "/dev",
    sys_dir: str | Path = "/sys/class/video4linux",
    modes: bool = True,
    candidates: Sequence[tuple[str, int, int, float]] = CANDIDATE_MODES,
    capture_factory: Callable[[str], CaptureLike] = _v4l2_capture,
    platform: str = sys.platform,
) -> list[VideoDevice]:
    """The video devices of this machine, each with the modes it reported.

    Parameters
    ----------
    dev_dir : path
        Where the ``video*`` device nodes are (Linux).
    sys_dir : path
        Where their names are (``<sys_dir>/videoN/name``).
    modes : bool
        Probe each device's modes (takes a moment per device); False lists names only.
    candidates : sequence of (fourcc, width, height, fps)
        The modes asked for (:data:`CANDIDATE_MODES`).
    capture_factory : callable
        ``capture_factory(device) -> CaptureLike`` (default: OpenCV's V4L2 backend).
    platform : str
        ``sys.platform``; not ``linux``: indices ``0 .. PROBED_INDICES - 1``
        are tried with OpenCV's default backend instead of device nodes.

    Returns
    -------
    list of VideoDevice
        In device-number order; empty on a machine without cameras.
    """
    found: list[VideoDevice] = []
    with quiet_opencv():
        if platform.startswith("linux"):
            nodes = []
            dev = Path(dev_dir)
            if dev.is_dir():
                for path in dev.iterdir():
                    match = _VIDEO_NODE.match(path.name)
                    if match:
                        nodes.append((int(match.group(1)), path))
            for index, path in sorted(nodes):
                name = _node_name(Path(sys_dir), path.name)
                found.append(_open_and_describe(str(path), index, name, capture_factory, modes, candidates,
                                                lambda p=path: _why_not(p)))
        else:
            for index in range(PROBED_INDICES):
                entry = _open_and_describe(str(index), index, f"camera {index}", lambda d: cv2.VideoCapture(int(d)),
                                           modes, candidates, lambda: "")
                if entry.opens:
                    found.append(entry)
    return found


def _open_and_describe(device: str, index: int | None, name: str, factory: Callable[[str], CaptureLike], modes: bool,
                       candidates: Sequence[tuple[str, int, int, float]], why_not: Callable[[], str]) -> VideoDevice:
    try:
        capture = factory(device)
    except (cv2.error, OSError) as exc:
        return VideoDevice(device, index, name, False, note=f"cannot open: {exc}")
    try:
        if not capture.isOpened():
            return VideoDevice(device, index, name, False, note=why_not())
        return _describe(device, index, name, capture, modes, candidates)
    finally:
        capture.release()

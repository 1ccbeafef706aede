"""``palpate cameras``: list the cameras and their modes; ``--preview`` one: a frame, its real rate, its flicker.

Palpate measures sub-pixel periodic motion, and automatic exposure, white
balance and mains flicker are periodic too, so a camera is set up before a
probe:

* ``palpate cameras [--json] [--no-modes]`` lists the video devices (Linux:
  ``/dev/video*`` through OpenCV's V4L2 backend) with the modes each
  reported, and the virtual camera (``synthetic``), which is always there;
* ``palpate cameras --preview DEVICE [--config RIG] [--seconds S] [--out
  frame.png]`` films for ``S`` seconds, saves a frame, reports the frame
  rate measured from the frames' time stamps against the one asked for,
  the settings the camera took and refused (the rig's ``camera.opencv``
  section locks them), and whether lamps on 50 Hz or 60 Hz mains flicker
  in the picture, with what to do about it.  ``--preview`` without DEVICE
  previews the rig's own camera.

From Python: :func:`list_cameras` and :func:`preview` (returns a
:class:`PreviewResult`).  Exit code 0; 2 for bad input or config; 3 when
the camera fails (will not open, stalls).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from palpate import drivers
from palpate.clock import MonotonicClock
from palpate.errors import UserError
from palpate.jsonable import to_json, to_plain
from palpate.mocks.clock import SimulatedClock
from palpate.mocks.scene_config import SyntheticCameraConfig
from palpate.policy.cli.output import say
from palpate.policy.loop.rig import RigConfig, load_rig_config
from palpate.policy.loop.shipped_rigs import rig_path
from palpate.sensing.base import CameraReport, FrameSource, ReportsSettings
from palpate.sensing.camera import CameraSource
from palpate.sensing.camera_config import OpenCVCameraConfig
from palpate.sensing.camera_list import CameraMode, VideoDevice, list_video_devices, quiet_opencv
from palpate.sensing.errors import CameraError, SourceError
from palpate.sensing.flicker import MIN_FRAMES, FlickerReport, fill_dropped, flicker_advice, measure_flicker

__all__ = ["VIRTUAL_DEVICES", "PreviewResult", "virtual_camera_settings", "list_cameras", "preview",
           "add_arguments", "run"]

_log = logging.getLogger(__name__)

#: device names that mean the virtual camera (the ``synthetic`` camera driver)
VIRTUAL_DEVICES = ("synthetic", "virtual")

#: a measured rate further than this from the one asked for is reported as a problem (USB cameras give
#: 29.97 for 30 and similar; a real shortfall, e.g. auto-exposure halving the rate in dim light, is larger)
RATE_TOLERANCE = 0.02

#: how long a read may wait at the end of a video file before the preview takes the file as ended, s
_FILE_END_TIMEOUT_S = 0.25

#: most frames a preview keeps (a bound for a file or a camera claiming an absurd rate)
_MAX_FRAMES = 20_000

_PREVIEW_RIG_CAMERA = ""  # ``--preview`` given without DEVICE


# --------------------------------------------------------------------------- the virtual camera


def virtual_camera_settings(
    base: SyntheticCameraConfig | None = None,
    *,
    flicker: float | None = None,
    mains_hz: float = 50.0,
) -> SyntheticCameraConfig:
    """The settings of the virtual camera: the shipped mock rig's synthetic camera, under steady light.

    Parameters
    ----------
    base : SyntheticCameraConfig, optional
        A rig's ``camera.synthetic`` section to use as it is (its lamp
        flicker included); default: the mock rig's, with flicker off.
    flicker : float, optional
        Simulated lamp flicker, relative amplitude (0.02 = 2 % of the
        brightness); None keeps the base's.
    mains_hz : float
        Mains frequency of the simulated lamps, Hz (they flicker at twice it); used with ``flicker``.

    Raises
    ------
    ConfigError
        For a flicker amplitude outside [0, 1) or a frequency that is not positive.
    """
    if base is None:
        mock = load_rig_config().camera.sections["synthetic"]
        base = dataclasses.replace(mock, scene=dataclasses.replace(mock.scene, flicker=0.0))
    if flicker is None:
        return base
    if not (math.isfinite(mains_hz) and mains_hz > 0):
        raise UserError(f"--simulate-mains: must be > 0 Hz, got {mains_hz}")
    return dataclasses.replace(base, scene=dataclasses.replace(base.scene, flicker=float(flicker),
                                                                flicker_hz=2.0 * float(mains_hz)))


def _virtual_entry(settings: SyntheticCameraConfig) -> VideoDevice:
    cols, rows = settings.scene.size
    return VideoDevice(
        device="synthetic", index=None, name=f"virtual camera (renders the simulated object {settings.object})",
        opens=True, backend="renderer", modes=(CameraMode(None, cols, rows, settings.fps),),
        note="any size and rate: camera.synthetic.scene.size and camera.synthetic.fps",
    )


def list_cameras(*, modes: bool = True, **device_options: Any) -> list[VideoDevice]:
    """The video devices of this machine (:func:`~palpate.sensing.camera_list.list_video_devices`), then the virtual camera.

    Parameters
    ----------
    modes : bool
        Probe each device's modes (False: names only, quicker).
    **device_options
        Passed to ``list_video_devices`` (``dev_dir``, ``sys_dir``, ``capture_factory``, ...).

    Returns
    -------
    list of VideoDevice
        The virtual camera (``device == "synthetic"``) is always the last.
    """
    return [*list_video_devices(modes=modes, **device_options), _virtual_entry(virtual_camera_settings())]


# --------------------------------------------------------------------------- preview


@dataclass
class PreviewResult:
    """What a preview saw.

    Attributes
    ----------
    device : str
        The device previewed (``synthetic`` for the virtual camera).
    source : str
        Its camera driver (``opencv``, ``synthetic``).
    is_file : bool
        A video file: its frames arrive as fast as they decode, so the
        rate used is the file's own.
    frames : int
        Frames delivered.
    dropped : int
        Frames missing between them (gaps in the frame counter).
    duration_s : float
        Time from the first frame to the last, s.
    size : (int, int)
        ``(width, height)`` of the frames, px.
    requested_fps : float or None
        The rate asked for, Hz.
    claimed_fps : float
        The rate the driver claims, Hz (NaN when it does not say).
    measured_fps : float
        From the frames' time stamps (median interval), Hz; NaN for a file.
    rate_fps : float
        The rate the flicker check used: measured, or the file's claim, Hz.
    mean_brightness : float
        Mean grey level over the preview.
    image : Path or None
        The frame saved (PNG, 8-bit grey), None when not asked.
    report : CameraReport or None
        The settings asked for and reported back (None for a source that cannot say).
    flicker : FlickerReport or None
        None when too few frames were seen.
    advice : list of str
        Plain sentences: the rate, the settings left automatic or refused, the flicker and what to do.
    """

    device: str
    source: str
    is_file: bool
    frames: int
    dropped: int
    duration_s: float
    size: tuple[int, int]
    requested_fps: float | None
    claimed_fps: float
    measured_fps: float
    rate_fps: float
    mean_brightness: float
    image: Path | None
    report: CameraReport | None
    flicker: FlickerReport | None
    advice: list[str] = field(default_factory=list)

    @property
    def flicker_present(self) -> bool:
        """Whether mains flicker was found (False when it could not be checked)."""
        return self.flicker is not None and self.flicker.present

    def to_plain(self) -> dict[str, Any]:
        """The preview as plain values (``palpate cameras --preview ... --json``)."""
        return {
            "device": self.device, "source": self.source, "is_file": self.is_file, "frames": self.frames,
            "dropped": self.dropped, "duration_s": self.duration_s, "size": list(self.size),
            "requested_fps": self.requested_fps, "claimed_fps": self.claimed_fps, "measured_fps": self.measured_fps,
            "rate_fps": self.rate_fps, "mean_brightness": self.mean_brightness,
            "image": None if self.image is None else str(self.image),
            "camera": None if self.report is None else self.report.to_plain(),
            "flicker": None if self.flicker is None else to_plain(self.flicker),
            "flicker_present": self.flicker_present, "advice": list(self.advice),
        }


def _parse_device(device: str | int) -> int | str:
    if isinstance(device, int):
        return device
    text = str(device).strip()
    return int(text) if text.isdigit() else text


def _camera_choice(device: str | int | None, cfg: RigConfig | None, flicker: float | None,
                   mains_hz: float) -> tuple[str, Any, int | str]:
    """(driver name, its settings, the device as given) for a preview."""
    if device is None or device == _PREVIEW_RIG_CAMERA:
        if cfg is None or cfg.camera.source == "synthetic":
            base = None if cfg is None else cfg.camera.settings
            return "synthetic", virtual_camera_settings(base, flicker=flicker, mains_hz=mains_hz), "synthetic"
        if flicker is not None:
            raise UserError("--simulate-flicker: only the virtual camera (synthetic) simulates lamps")
        settings = cfg.camera.settings
        return cfg.camera.source, settings, getattr(settings, "device", cfg.camera.source)
    parsed = _parse_device(device)
    if isinstance(parsed, str) and parsed in VIRTUAL_DEVICES:
        base = None if cfg is None else cfg.camera.sections.get("synthetic")
        return "synthetic", virtual_camera_settings(base, flicker=flicker, mains_hz=mains_hz), "synthetic"
    if flicker is not None:
        raise UserError("--simulate-flicker: only the virtual camera (synthetic) simulates lamps")
    if isinstance(parsed, str) and "://" not in parsed and not Path(parsed).exists():
        raise UserError(f"--preview {parsed}: no such device or file (palpate cameras lists the devices)")
    base_opencv = None if cfg is None else cfg.camera.sections.get("opencv")
    settings = dataclasses.replace(base_opencv or OpenCVCameraConfig(), device=parsed)
    if isinstance(parsed, str) and Path(parsed).is_file():  # a video file ends: do not wait a stall out
        settings = dataclasses.replace(settings, stall_timeout_s=min(settings.stall_timeout_s, _FILE_END_TIMEOUT_S))
    return "opencv", settings, parsed


def _build_camera(source: str, settings: Any, cfg: RigConfig | None) -> FrameSource:
    """The camera through the driver registry; the virtual camera on simulated time, filming its own world."""
    if source == "synthetic":
        from palpate.mocks.catalogue import get_object
        from palpate.mocks.world import World

        spec = get_object(settings.object)
        try:
            spec.check_fill(settings.fill)
        except ValueError as exc:
            raise UserError(f"camera.synthetic: {exc}") from None
        context = drivers.BuildContext(rig=cfg, clock=SimulatedClock(),
                                       shared={drivers.SHARED_WORLD: World(spec, fill_index=settings.fill)})
    else:
        context = drivers.BuildContext(rig=cfg, clock=MonotonicClock())
    return drivers.build("camera", source, settings, context)


def _source_name(camera: FrameSource) -> str:
    """The driver name of a built frame source (its class name when it cannot say)."""
    if isinstance(camera, CameraSource):
        return "opencv"
    if isinstance(camera, ReportsSettings):
        try:
            return camera.camera_report().source
        except SourceError:
            pass
    return type(camera).__qualname__


def _rate_advice(result: PreviewResult) -> list[str]:
    if result.is_file:
        return [f"a video file: its frames decode as fast as they can, so its recorded rate "
                f"({result.rate_fps:.4g} fps) stands for the camera's"]
    asked = result.requested_fps
    if asked is None or not math.isfinite(result.measured_fps):
        return []
    if abs(result.measured_fps - asked) > RATE_TOLERANCE * asked:
        return [f"the camera delivers {result.measured_fps:.4g} fps, not the {asked:g} fps asked: pick a mode it "
                "lists (palpate cameras), or lock the exposure (in dim light an automatic exposure lengthens "
                "and the rate drops)"]
    return []


def _settings_advice(report: CameraReport | None) -> list[str]:
    if report is None or report.source != "opencv":
        return []
    out = []
    free = {s.name for s in report.settings if s.status == "free"}
    left = [what for name, what in (("exposure", "exposure"), ("focus", "focus"),
                                    ("white_balance_k", "white balance")) if name in free]
    if left:
        out.append(f"automatic (not locked): {', '.join(left)}; an automatic setting hunts periodically during "
                   "a probe: lock it in the rig's camera.opencv section (exposure, focus, white_balance_k)")
    for name in report.refused:
        s = report.setting(name)
        out.append(f"the camera did not take {name}: asked {s.requested!r}, it reports {s.reported!r} ({s.status})")
    return out


def preview(
    device: str | int | None = "synthetic",
    *,
    seconds: float = 2.0,
    out: str | Path | None = None,
    config: str | Path | None = None,
    overrides: Iterable[str] = (),
    simulate_flicker: float | None = None,
    simulate_mains_hz: float = 50.0,
    camera: FrameSource | None = None,
) -> PreviewResult:
    """Film ``seconds`` from a camera: save a frame, measure the rate and the mains flicker, read the settings back.

    Parameters
    ----------
    device : str or int or None
        A camera index, a ``/dev/video*`` path, a video file, a stream URL,
        or ``synthetic`` (the virtual camera); None: the rig's own camera
        (the virtual camera without ``config``).
    seconds : float
        How long to film, s (of the camera's time: simulated for the virtual camera).
    out : path, optional
        Where to save the last frame as an 8-bit grey PNG; None saves nothing.
    config : str or path, optional
        A rig (shipped name or file) whose camera section supplies the
        settings (the locks of ``camera.opencv``, or the scene of
        ``camera.synthetic``); DEVICE replaces its device.
    overrides : iterable of str
        ``dotted.key=value`` settings on top of the rig file.
    simulate_flicker : float, optional
        Virtual camera only: lamp flicker, relative amplitude (0.02 = 2 %).
    simulate_mains_hz : float
        Virtual camera only: mains frequency of the simulated lamps, Hz.
    camera : FrameSource, optional
        A built, unopened frame source to preview instead (e.g. a rig's
        ``rig.camera``); ``device``, ``config`` and the simulation options
        are then not used.  It is opened and closed here.

    Returns
    -------
    PreviewResult

    Raises
    ------
    UserError
        Bad input or config (a device that does not exist, a bad rig file).
    DeviceError
        The camera does not open or stalls (:class:`~palpate.sensing.errors.SourceError`).
    """
    if not (math.isfinite(seconds) and 0 < seconds <= 600):
        raise UserError(f"--seconds: must be in (0, 600], got {seconds}")
    if camera is None:
        overrides = list(overrides)
        cfg = load_rig_config(rig_path(config), overrides) if config is not None or overrides else None
        source, settings, given = _camera_choice(device, cfg, simulate_flicker, simulate_mains_hz)
        camera = _build_camera(source, settings, cfg)
        requested = getattr(settings, "fps", None)
    else:
        source = _source_name(camera)
        given = getattr(camera, "device", source)
        requested = camera.requested_fps if isinstance(camera, CameraSource) else getattr(camera, "fps", None)
    is_file = source == "opencv" and isinstance(given, str) and Path(given).is_file()
    indices: list[int] = []
    times: list[float] = []
    levels: list[float] = []
    last_image: np.ndarray | None = None
    with quiet_opencv():  # the camera's own error says it does not open; OpenCV's warnings add nothing
        camera.open()
    try:
        claimed = float(getattr(camera, "nominal_fps", getattr(camera, "fps", math.nan)))
        frame_limit = _MAX_FRAMES
        if is_file and math.isfinite(claimed) and claimed > 0:
            frame_limit = min(frame_limit, max(2, int(round(seconds * claimed)) + 1))
        while len(indices) < frame_limit:
            try:
                frame = camera.read()
            except CameraError:
                if is_file and indices:  # the end of the file
                    break
                raise
            indices.append(len(indices) if is_file else frame.index)  # a file drops nothing: decode jitter
            times.append(frame.t)
            levels.append(float(np.mean(frame.image)))
            last_image = frame.image
            if not is_file and frame.t - times[0] >= seconds:
                break
        report = camera.camera_report() if isinstance(camera, ReportsSettings) else None
    finally:
        camera.close()
    assert last_image is not None  # a read either returned a frame or raised
    rows, cols = last_image.shape
    intervals = np.diff(np.asarray(times))
    measured = 1.0 / float(np.median(intervals)) if intervals.size and np.median(intervals) > 0 else math.nan
    rate = claimed if is_file else measured
    image_path = None
    if out is not None:
        image_path = Path(out)
        if not cv2.imwrite(str(image_path), np.clip(np.rint(last_image), 0, 255).astype(np.uint8)):
            raise UserError(f"--out {image_path}: cannot write a PNG there")
    series = fill_dropped(np.asarray(indices), np.asarray(levels))
    flicker = None
    if series.size >= MIN_FRAMES and math.isfinite(rate) and rate > 0:
        flicker = measure_flicker(series, rate)
    result = PreviewResult(
        device=str(given), source=source, is_file=is_file, frames=len(indices),
        dropped=int(indices[-1] - indices[0] + 1 - len(indices)), duration_s=float(times[-1] - times[0]),
        size=(int(cols), int(rows)), requested_fps=None if requested is None else float(requested),
        claimed_fps=claimed, measured_fps=math.nan if is_file else measured, rate_fps=rate,
        mean_brightness=float(np.mean(levels)), image=image_path, report=report, flicker=flicker,
    )
    result.advice = _rate_advice(result)
    if is_file:
        result.advice.append("a video file takes no camera settings: the table shows what it reports")
    else:
        result.advice.extend(_settings_advice(report))
    if flicker is None:
        result.advice.append(f"too few frames ({series.size}) for the flicker check: preview for longer "
                             f"(at least {MIN_FRAMES} frames)")
    else:
        result.advice.extend(flicker_advice(flicker))
    return result


# --------------------------------------------------------------------------- command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``palpate cameras``."""
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--no-modes", action="store_true", help="list devices without probing their modes (quicker)")
    parser.add_argument("--preview", nargs="?", const=_PREVIEW_RIG_CAMERA, default=None, metavar="DEVICE",
                        help="film DEVICE (index, /dev/video*, video file, URL, or synthetic); "
                             "without DEVICE: the rig's camera")
    parser.add_argument("--config", default=None, metavar="RIG",
                        help="rig (shipped name or file) whose camera section gives the settings to lock")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a rig config value (dotted key), repeatable")
    parser.add_argument("--seconds", type=float, default=2.0, help="how long to film, s (default 2)")
    parser.add_argument("--out", type=Path, default=Path("camera-preview.png"),
                        help="where to save a frame (PNG; default camera-preview.png)")
    parser.add_argument("--simulate-flicker", type=float, default=None, metavar="AMP",
                        help="virtual camera: lamp flicker as a fraction of the brightness (e.g. 0.02)")
    parser.add_argument("--simulate-mains", type=float, default=50.0, choices=(50.0, 60.0), metavar="HZ",
                        help="virtual camera: mains frequency of the simulated lamps, 50 or 60 (default 50)")


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:g}"
    return str(value)


def _listing_lines(devices: list[VideoDevice]) -> list[str]:
    real = [d for d in devices if d.device != "synthetic"]
    lines = ["video devices:" if real else "video devices: none found"]
    for d in real:
        if not d.opens:
            lines.append(f"  {d.device}  {d.name}: {d.note}")
            continue
        lines.append(f"  {d.device}  {d.name}  ({d.backend})" + (f": {d.note}" if d.note else ""))
        lines.extend(f"      {mode}" for mode in d.modes)
    for d in devices:
        if d.device == "synthetic":
            lines.append("virtual camera:")
            lines.append(f"  synthetic  {d.name}: {', '.join(str(m) for m in d.modes)} ({d.note})")
    lines.append("preview one: palpate cameras --preview DEVICE [--config RIG]")
    return lines


def _preview_lines(result: PreviewResult) -> list[str]:
    lines = [f"camera {result.device} ({result.source}): {result.frames} frames, {result.size[0]}x{result.size[1]} px, "
             f"{result.duration_s:.3g} s, {result.dropped} dropped"]
    lines.append(f"rate: asked {_fmt(result.requested_fps)} fps, driver claims {_fmt(result.claimed_fps)}, "
                 f"measured {_fmt(round(result.measured_fps, 3) if math.isfinite(result.measured_fps) else math.nan)}")
    if result.report is not None:
        lines.append(f"settings ({result.report.backend}): name, asked, reported, status")
        for s in result.report.settings:
            lines.append(f"  {s.name:<20} {_fmt(s.requested):>10} {_fmt(s.reported):>10}  {s.status}")
        for key, value in result.report.extra.items():
            if result.report.source == "synthetic":
                lines.append(f"  {key:<20} {_fmt(value):>10}")
    lines.append(f"mean brightness {result.mean_brightness:.1f} grey levels")
    lines.extend(result.advice)
    if result.image is not None:
        lines.append(f"frame saved: {result.image}")
    return lines


def run(args: argparse.Namespace) -> int:
    """List the cameras, or preview one."""
    if args.preview is None:
        for option, given in (("--config", args.config is not None), ("--set", bool(args.overrides)),
                              ("--simulate-flicker", args.simulate_flicker is not None)):
            if given:
                raise UserError(f"{option} needs --preview")
        devices = list_cameras(modes=not args.no_modes)
        if args.json:
            say(json.dumps(to_json({"devices": devices}), allow_nan=False))
        else:
            for line in _listing_lines(devices):
                say(line)
        return 0
    result = preview(args.preview, seconds=args.seconds, out=args.out, config=args.config,
                     overrides=args.overrides, simulate_flicker=args.simulate_flicker,
                     simulate_mains_hz=args.simulate_mains)
    if args.json:
        say(json.dumps(to_json(result), allow_nan=False))
    else:
        for line in _preview_lines(result):
            say(line)
    return 0

"""``palpate view SOURCE``: a live or replayed magnified video with the running E, SNR and nu on it.

SOURCE is a camera index (``0``: opened through palpate's sensing layer,
:class:`palpate.sensing.camera.CameraSource`) or a video file
(:class:`palpate.sensing.video_file.VideoFileSource`).  Each frame goes
through the causal streaming lock-in
(:class:`palpate.perception.streaming.StreamingLockin`): the magnified
frame (the fitted mean plus G times the stimulus harmonics) is shown with
the ROI, p, a and the running E, SNR and nu drawn on it, updated every
``--stats-every`` seconds of video once three cycles were seen.

``--out FILE`` writes what is shown: ``.mkv`` / ``.avi`` lossless (FFV1),
``.mp4`` H.264 when OpenCV's FFmpeg has an encoder for it, else MPEG-4
part 2 (``mp4v``).  A window opens only when a display exists (``DISPLAY``
or ``WAYLAND_DISPLAY`` on Linux) and this OpenCV has a GUI; otherwise that
step is skipped without a word beyond an INFO log (``q`` or Esc in the
window stops).  A camera runs until Ctrl+C, ``q`` or ``--max-frames``.

Bad input is one line and exit code 2: a missing or undecodable file, a
period under 2 frames or beyond half a file's length, a file shorter than
three periods, a bad option value.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import math
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from palpate.errors import UserError
from palpate.perception.pipeline import DEFAULT_ANALYSIS
from palpate.perception.streaming import DEFAULT_MEMORY_CYCLES, StreamingLockin, StreamingStatistics
from palpate.policy.cli.output import say
from palpate.sensing.camera import CameraSource
from palpate.sensing.video_file import VideoFileSource

log = logging.getLogger(__name__)

#: statistics are drawn once the bank has seen this many cycles (the batch path's minimum clip, MIN_PERIODS)
MIN_CYCLES = 3

#: default motion gain of the view: the paper's Fig. 5(d) magnifies a stiff foam's motion ten times
DEFAULT_GAIN = 10.0

#: the lock-in solve of a readout runs on frames at most this wide (a readout at 640x480 costs ~4x one at
#: 320x240; E, SNR and nu are ROI means, smooth over the LK window, and change little)
STATS_MAX_WIDTH_PX = 320

#: lossless containers (FFV1) and the MPEG-4 container (H.264 if available, else mp4v)
LOSSLESS_SUFFIXES = (".mkv", ".avi")
MP4_SUFFIXES = (".mp4",)

_WINDOW = "palpate view"
_TEXT_COLOUR = (0, 255, 255)  # BGR yellow: readable on grey
_ROI_COLOUR = (0, 200, 0)
_AXIS_COLOUR = (255, 80, 0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", help="camera index (0, 1, ...) or a video file")
    period = parser.add_mutually_exclusive_group(required=True)
    period.add_argument("--period-frames", type=float, metavar="T", help="stimulus period, frames")
    period.add_argument("--frequency-hz", type=float, metavar="F", help="stimulus frequency, Hz (uses the fps)")
    parser.add_argument("--fps", type=float, help="frame rate, Hz (a file: overrides the container's; a camera: "
                        "asked of it)")
    parser.add_argument("--gain", type=float, default=DEFAULT_GAIN, metavar="G",
                        help=f"motion gain of the shown video (default {DEFAULT_GAIN:g})")
    parser.add_argument("--harmonics", type=int, metavar="K", help="stimulus harmonics tracked and amplified "
                        f"(default {DEFAULT_ANALYSIS.n_harmonics}, as the analysis preset)")
    parser.add_argument("--memory-cycles", type=float, default=DEFAULT_MEMORY_CYCLES, metavar="C",
                        help=f"forgetting time constant in cycles (default {DEFAULT_MEMORY_CYCLES:g}; 0: remember "
                        "every frame, the batch projection)")
    parser.add_argument("--stats-every", type=float, default=1.0, metavar="S",
                        help="update E, SNR and nu every S seconds of video (default 1)")
    parser.add_argument("--out", type=Path, metavar="FILE",
                        help="write the shown video: .mkv/.avi lossless (FFV1) or .mp4 (H.264, else mp4v)")
    parser.add_argument("--max-frames", type=int, metavar="N", help="stop after N frames")
    parser.add_argument("--no-window", action="store_true", help="never open a window")
    parser.add_argument("--json", action="store_true", help="print the last statistics as one JSON object")


def window_available() -> bool:
    """True when a window can be shown: a display exists and this OpenCV build has a GUI."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False
    try:
        cv2.namedWindow(_WINDOW, cv2.WINDOW_NORMAL)
    except cv2.error:  # opencv-python-headless: no GUI backend
        return False
    return True


def _open_source(text: str, fps: float | None) -> CameraSource | VideoFileSource:
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise UserError(f"--fps must be > 0, got {fps}")
    if text.isdigit():
        return CameraSource(int(text), fps=fps)
    return VideoFileSource(Path(text), fps=fps)


def _period(args: argparse.Namespace, fps: float, source: str) -> float:
    if args.frequency_hz is not None:
        if not (math.isfinite(args.frequency_hz) and args.frequency_hz > 0):
            raise UserError(f"--frequency-hz must be > 0, got {args.frequency_hz}")
        if not (math.isfinite(fps) and fps > 0):
            raise UserError(f"{source}: the frame rate is unknown; give --fps or --period-frames")
        period = fps / args.frequency_hz
    else:
        period = float(args.period_frames)
    if not math.isfinite(period) or period < 2.0:
        raise UserError(f"period {period:.4g} frames is under 2 frames (the Nyquist limit)")
    return period


def _check_options(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.gain) and args.gain >= 0):
        raise UserError(f"--gain must be a finite number >= 0, got {args.gain}")
    if args.harmonics is not None and args.harmonics < 1:
        raise UserError(f"--harmonics must be >= 1, got {args.harmonics}")
    if not (math.isfinite(args.memory_cycles) and (args.memory_cycles == 0 or args.memory_cycles >= 1)):
        raise UserError(f"--memory-cycles must be 0 (no forgetting) or >= 1, got {args.memory_cycles}")
    if not (math.isfinite(args.stats_every) and args.stats_every > 0):
        raise UserError(f"--stats-every must be > 0 s, got {args.stats_every}")
    if args.max_frames is not None and args.max_frames < 1:
        raise UserError(f"--max-frames must be >= 1, got {args.max_frames}")
    if args.out is not None:
        if args.out.suffix.lower() not in LOSSLESS_SUFFIXES + MP4_SUFFIXES:
            raise UserError(f"--out {args.out}: the file must end in {', '.join(LOSSLESS_SUFFIXES + MP4_SUFFIXES)}")
        if args.out.is_dir():
            raise UserError(f"--out {args.out}: is a folder, not a file")
        if not args.out.parent.is_dir():
            raise UserError(f"--out {args.out}: the folder {args.out.parent} does not exist")


@contextlib.contextmanager
def _quiet_stderr(quiet: bool) -> Iterator[None]:
    """Point file descriptor 2 at the null device meanwhile (what C libraries print goes there)."""
    if not quiet:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _open_writer(path: Path, fps: float, size: tuple[int, int]) -> cv2.VideoWriter:
    """A colour writer for ``size`` = (cols, rows): FFV1 for .mkv/.avi, H.264 or else mp4v for .mp4."""
    codes = ["FFV1"] if path.suffix.lower() in LOSSLESS_SUFFIXES else ["avc1", "mp4v"]
    for code in codes:
        with _quiet_stderr(code == "avc1"):  # FFmpeg reports a missing H.264 encoder on fd 2; not an error here
            writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*code), float(fps), size, True)
        if writer.isOpened():
            if code == "mp4v":
                log.info("%s: no H.264 encoder in this OpenCV, writing MPEG-4 part 2 (mp4v)", path)
            return writer
        writer.release()
    raise UserError(f"--out {path}: cannot open a {' or '.join(codes)} video writer")


def _draw(frame: np.ndarray, stats: StreamingStatistics | None, seen: int, period: float, gain: float) -> np.ndarray:
    """The magnified grey frame as BGR uint8 with the ROI, p, a and the numbers drawn on it."""
    image = cv2.cvtColor(np.clip(np.rint(frame), 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    rows, cols = frame.shape
    scale = max(0.35, min(cols, rows) / 640.0)
    lines = [f"G={gain:g}  T={period:.3g} frames  {seen / period:.1f} cycles"]
    if stats is None:
        lines.append(f"E, SNR, nu after {MIN_CYCLES} cycles")
    else:
        nu = "-" if stats.nu is None else f"{stats.nu:.3f}"
        lines.append(f"E={stats.energy:.3g} px2/f2  SNR={stats.snr:.3g}  nu={nu}")
        x, y, w, h = stats.roi
        cv2.rectangle(image, (x, y), (x + w - 1, y + h - 1), _ROI_COLOUR, 1)
        if stats.periodic:
            p = stats.center_xy
            a = stats.axis_xy * 0.25 * min(w, h)
            tip0 = (int(round(p[0] - a[0])), int(round(p[1] - a[1])))
            tip1 = (int(round(p[0] + a[0])), int(round(p[1] + a[1])))
            cv2.line(image, tip0, tip1, _AXIS_COLOUR, 1)
            cv2.circle(image, (int(round(p[0])), int(round(p[1]))), 3, _AXIS_COLOUR, -1)
    height = int(22 * scale) + 2
    for i, text in enumerate(lines):
        cv2.putText(image, text, (4, height * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, _TEXT_COLOUR, 1,
                    cv2.LINE_AA)
    return image


def _even(image: np.ndarray) -> np.ndarray:
    """Pad one replicated row / column where a side is odd (the FFmpeg writers need even sizes)."""
    rows, cols = image.shape[:2]
    if rows % 2 == 0 and cols % 2 == 0:
        return image
    return cv2.copyMakeBorder(image, 0, rows % 2, 0, cols % 2, cv2.BORDER_REPLICATE)


def _summary(stats: StreamingStatistics, source: str, period: float, fps: float) -> dict:
    return {
        "source": source,
        "frames": stats.frames_seen,
        "effective_frames": stats.effective_frames,
        "period_frames": period,
        "fps": fps,
        "periodic": stats.periodic,
        "energy_px2_per_frame2": stats.energy,
        "snr": stats.snr,
        "snr_noise_floor": stats.dof_ratio,
        "nu": stats.nu,
        "roi_xywh": list(stats.roi),
        "center_xy": [float(v) for v in stats.center_xy],
        "axis_xy": [float(v) for v in stats.axis_xy],
    }


def run(args: argparse.Namespace) -> int:
    _check_options(args)
    source = _open_source(args.source, args.fps)
    writer: cv2.VideoWriter | None = None
    window = False
    source.open()  # VideoFileError (exit 2) / SourceError (exit 3)
    try:
        fps = float(source.fps)
        period = _period(args, fps, args.source)
        listed = getattr(source, "frame_count", None)
        if listed is not None:
            available = listed if args.max_frames is None else min(listed, args.max_frames)
            _check_length(available, period, args.source)
        window = not args.no_window and window_available()
        if not window:
            log.info("no display (or no GUI in this OpenCV): no window")
        bank: StreamingLockin | None = None
        stats: StreamingStatistics | None = None
        every = max(1, int(round(args.stats_every * fps))) if math.isfinite(fps) and fps > 0 else int(round(period))
        settings = dataclasses.replace(DEFAULT_ANALYSIS.filter, gain=float(args.gain))
        harmonics = args.harmonics or DEFAULT_ANALYSIS.n_harmonics or 2
        seen = 0
        while args.max_frames is None or seen < args.max_frames:
            try:
                frame = source.read().image
            except EOFError:
                break
            if bank is None:
                bank = StreamingLockin(frame.shape, period, harmonics, memory_cycles=args.memory_cycles or None,
                                       filter_settings=settings)
            bank.update(frame)
            seen += 1
            if seen >= MIN_CYCLES * period and (stats is None or seen % every == 0):
                cols = frame.shape[1]
                stats = bank.statistics(scale=min(1.0, STATS_MAX_WIDTH_PX / cols))
            shown = _draw(bank.magnified(), stats, seen, period, args.gain)
            if args.out is not None:
                if writer is None:
                    rate = fps if math.isfinite(fps) and fps > 0 else 30.0
                    writer = _open_writer(args.out, rate, (shown.shape[1] + shown.shape[1] % 2,
                                                           shown.shape[0] + shown.shape[0] % 2))
                writer.write(_even(shown))
            if window:
                cv2.imshow(_WINDOW, shown)
                if cv2.waitKey(1) & 0xFF in (ord("q"), 27):
                    break
        _check_length(seen, period, args.source)
        assert bank is not None
        if stats is None or stats.frames_seen != seen:
            stats = bank.statistics(scale=min(1.0, STATS_MAX_WIDTH_PX / bank.shape[1]))
    finally:
        if writer is not None:
            writer.release()
        if window:
            cv2.destroyWindow(_WINDOW)
        source.close()
    summary = _summary(stats, args.source, period, fps)
    if args.out is not None:
        summary["out"] = str(args.out)
    if args.json:
        say(json.dumps(summary))
    else:
        nu = "-" if stats.nu is None else f"{stats.nu:.4g}"
        say(f"{args.source}: {seen} frames, T={period:.4g} frames: E={stats.energy:.4g} px^2/frame^2, "
            f"SNR={stats.snr:.4g} (noise floor {stats.dof_ratio:.3g}), nu={nu}"
            + ("" if stats.periodic else " (not periodic)")
            + (f"; wrote {args.out}" if args.out is not None else ""))
    return 0


def _check_length(frames: int, period: float, source: str) -> None:
    if frames < MIN_CYCLES * period:
        raise UserError(f"{source}: {frames} frames hold {frames / period:.2f} periods of {period:.4g} frames; "
                        f"at least {MIN_CYCLES} are needed")

"""``palpate analyze VIDEO|RUN|RUN/window_NNN.mkv|BAG``: the matched filter, flow and statistics of one squeeze.

What is analysed (:func:`load_clip`):

* a video file: its frames; the stimulus period, frame rate and gain come
  from the clip's metadata (``<clip>.yaml`` beside it, or an old
  ``meta.yaml``/``labels.yaml``, see :mod:`palpate.sensing.clip_meta`)
  when it has one;
* a ``palpate probe`` run folder: its last accepted window (else its last
  window with frames), at the period and gain the loop used, over its
  whole cycles; ``RUN/window_003.mkv`` (or any file of that window, or an
  old run's ``window_003.npz``) picks one window; a run with a spectroscopy
  phase also gets its frequency response printed as a table (``--json``:
  the ``frequency_response`` key) and, with ``--out``, drawn
  (``frequency_response.png``);
* a ROS bag (a ROS 2 bag folder or a ROS 1 ``.bag``) with ``--topic``: the
  camera topic is imported first (``palpate rosbag import``).

``--period-frames`` or ``--frequency-hz`` override the metadata; without
metadata one of them is required.  The analysis modules (numpy, OpenCV,
SciPy) are imported when the command runs, not when its options are listed
(``palpate analyze --help`` is quick).  With ``-v`` the time
spent reading the frames and each stage of the analysis are logged (INFO).
Everything the options say is checked before any work: the ROI (at least
:data:`MIN_ROI_SIDE_PX` on a side, inside the frame), ``--center`` and
``--axis`` (finite; the axis not zero), and ``--out`` (a folder that is or
can be made writable, not a file).  Values may be negative without ``=``
(``--axis -0.1,0.99``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import logging
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from palpate.errors import UserError

if TYPE_CHECKING:  # imported where used: they pull in numpy, OpenCV and SciPy
    import numpy as np

    from palpate.perception.pipeline import AnalysisSettings
    from palpate.sensing.clip_meta import ClipMeta

log = logging.getLogger(__name__)

#: smallest ROI side, px: flow statistics over fewer pixels are noise
MIN_ROI_SIDE_PX = 8


def _pair(text: str, name: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 2:
        raise argparse.ArgumentTypeError(f"{name} must be two numbers X,Y, got {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{name} must be two finite numbers, got {text!r}")
    return values


def _axis(text: str) -> tuple[float, float]:
    values = _pair(text, "--axis")
    if values == (0.0, 0.0):
        raise argparse.ArgumentTypeError("--axis must be a direction, not 0,0")
    return values


def _roi(text: str) -> tuple[int, int, int, int]:
    try:
        values = tuple(int(p) for p in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"--roi must be four integers x,y,w,h (px), got {text!r}")
    x, y, w, h = values
    if x < 0 or y < 0:
        raise argparse.ArgumentTypeError(f"--roi {text}: x and y must be >= 0 (px from the top left corner)")
    if w < MIN_ROI_SIDE_PX or h < MIN_ROI_SIDE_PX:
        raise argparse.ArgumentTypeError(f"--roi {text}: width and height must be at least {MIN_ROI_SIDE_PX} px, "
                                         f"got {w}x{h}")
    return values


def check_roi_in_frame(roi: tuple[int, int, int, int], shape: tuple[int, int], video: Path) -> None:
    """UserError unless the ROI ``(x, y, w, h)`` lies inside frames of ``shape`` = (rows, cols) px."""
    x, y, w, h = roi
    rows, cols = shape
    if x + w > cols or y + h > rows:
        raise UserError(f"--roi {x},{y},{w},{h} does not fit in the {cols}x{rows} px frames of {video} "
                        "(x,y,w,h in px)")


def check_out_folder(out: Path) -> None:
    """UserError unless ``out`` is a writable folder or can be made one (checked, not created)."""
    if out.exists():
        if not out.is_dir():
            raise UserError(f"--out {out}: exists and is not a folder")
        if not os.access(out, os.W_OK | os.X_OK):
            raise UserError(f"--out {out}: the folder is not writable")
        return
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"--out {out}: cannot be made: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"--out {out}: cannot be made: {parent} is not writable")


@dataclass(frozen=True)
class LoadedClip:
    """Frames to analyse and what is known of them.

    Attributes
    ----------
    video : ndarray, shape (n, rows, cols), float32
        Grey levels 0..255.
    fps : float
        Hz.
    meta : ClipMeta or None
        The clip's metadata (None: none found).
    source : str
        What was read, for messages (``RUN window 3``, a file name).
    meta_path : Path or None
        Where the metadata came from.
    """

    video: np.ndarray
    fps: float
    meta: ClipMeta | None
    source: str
    meta_path: Path | None = None


def _run_window_file(run_dir: Path) -> str:
    """The record's file of a run's last accepted window, else of its last window with frames."""
    from palpate.policy.loop.records import read_run

    run = read_run(run_dir)
    windows = [e for e in run.of("window") if e.get("file") and e.get("frames", 1)]
    if not windows:
        raise UserError(f"{run_dir}: the run recorded no window with frames")
    accepted = [w for w in windows if w.get("trials") and w["trials"][-1].get("action") == "enough"]
    return (accepted or windows)[-1]["file"]


def _legacy_window_meta(run_dir: Path, file_name: str, fps: float) -> ClipMeta | None:
    """Period and gain of an old run's ``.npz`` window, from its record."""
    from palpate.policy.loop.records import read_run
    from palpate.sensing.clip_meta import ClipMeta

    for event in read_run(run_dir).events:
        if event.get("file") == file_name and event.get("period_s"):
            last = (event.get("trials") or [{}])[-1]
            analysis = last.get("analysis") or {}
            period = analysis.get("period_frames") or float(event["period_s"]) * fps
            return ClipMeta(source="probe", fps=fps if math.isfinite(fps) else None, period_frames=period,
                            gain=last.get("gain"))
    return None


def load_clip(path: str | Path, *, fps: float | None = None, max_frames: int | None = None,
              strict: bool = False) -> LoadedClip:
    """Read what ``palpate analyze PATH`` analyses (a video, a run folder or one of its windows).

    Parameters
    ----------
    path : str or Path
        A video file, a ``palpate probe`` run folder, or a file of one of its windows.
    fps : float, optional
        Frame rate, Hz (overrides the container's and the metadata's).
    max_frames : int, optional
        Read at most this many frames (a run window: default its whole cycles).
    strict : bool
        A video with fewer frames than its container lists is an error.

    Raises
    ------
    UserError
        Missing or unreadable input (one line saying what and where).
    """
    from palpate.policy.loop.records import RECORDS_FILE
    from palpate.sensing.clip_meta import find_clip_meta
    from palpate.sensing.video_file import read_video

    path = Path(path)
    run_dir, file_name = None, None
    if path.is_dir() and (path / RECORDS_FILE).is_file():
        run_dir, file_name = path, _run_window_file(path)
    elif (path.parent / RECORDS_FILE).is_file() and path.suffix.lower() in (".mkv", ".yaml", ".npz", ".csv"):
        run_dir, file_name = path.parent, path.name
    if run_dir is not None:
        from palpate.policy.loop.recording import read_window

        rec = read_window(run_dir, file_name)
        if rec.frames.shape[0] == 0:
            raise UserError(f"{run_dir / file_name}: this phase has no frames (a trace only)")
        rate = fps if fps is not None else rec.fps
        meta = rec.clip if rec.clip is not None else _legacy_window_meta(run_dir, file_name, rate)
        limit = max_frames if max_frames is not None else (meta.analysis_frames if meta is not None else None)
        video = rec.grey_frames[:limit] if limit else rec.grey_frames
        return LoadedClip(video, float(rate), meta, f"{run_dir} {file_name}", run_dir / file_name)
    found = find_clip_meta(path) if path.is_file() else None
    meta, meta_path = found if found is not None else (None, None)
    if meta is not None and meta_path == path:  # the metadata file was given: analyse its video
        if not meta.video:
            raise UserError(f"{path}: the clip metadata names no video")
        path = path.with_name(meta.video)
    if fps is None and meta is not None and meta.fps is not None:
        fps = meta.fps
    video, rate = read_video(path, fps=fps, max_frames=max_frames, strict=strict)  # VideoFileError: exit 2
    if meta is not None and meta.size is not None:  # a writer padded odd sides to even for the codec
        cols, rows = meta.size
        if video.shape[1] >= rows and video.shape[2] >= cols:
            video = video[:, :rows, :cols]
    if max_frames is None and meta is not None and meta.analysis_frames:
        video = video[: meta.analysis_frames]
    return LoadedClip(video, rate, meta, str(path), meta_path)


def stimulus_period(clip: LoadedClip, *, period_frames: float | None = None,
                    frequency_hz: float | None = None) -> float:
    """The stimulus period in frames: the one given, else the clip's metadata.

    Raises
    ------
    UserError
        When neither gives one (saying what to give).
    """
    from palpate.sensing.clip_meta import meta_path_for

    if frequency_hz is not None:
        if not frequency_hz > 0:
            raise UserError(f"--frequency-hz must be > 0, got {frequency_hz}")
        return clip.fps / frequency_hz
    if period_frames is not None:
        return period_frames
    known = clip.meta.stimulus_period_frames if clip.meta is not None else None
    if known is None:
        if clip.meta_path is not None:
            where = f"{clip.meta_path} gives none"
        elif clip.meta is not None:
            where = "its metadata gives none"
        else:
            where = f"no {meta_path_for(Path(clip.source)).name} beside it"
        raise UserError(f"{clip.source}: stimulus period unknown ({where}): give --period-frames T or "
                        "--frequency-hz F")
    return float(known)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("video", type=Path,
                        help="video file (any format OpenCV reads), a `palpate probe` run folder or one of its "
                             "windows (RUN/window_003.mkv), or a ROS bag with --topic")
    period = parser.add_mutually_exclusive_group()
    period.add_argument("--period-frames", type=float, metavar="T",
                        help="stimulus period, frames (default: the clip's metadata)")
    period.add_argument("--frequency-hz", type=float, metavar="F", help="stimulus frequency, Hz (uses the fps)")
    parser.add_argument("--topic", metavar="TOPIC",
                        help="a ROS bag's image topic (e.g. /camera/image_raw): import it, then analyse it")
    parser.add_argument("--fps", type=float, help="frame rate, Hz (overrides the container's)")
    parser.add_argument("--config", type=Path, help="YAML of AnalysisSettings (filter, flow, clahe, thresholds); "
                        "default: the loop's preset perception.pipeline.DEFAULT_ANALYSIS")
    parser.add_argument("--filter-config", type=Path, help="filter preset YAML, e.g. configs/filters/cups.yaml")
    parser.add_argument("--gain", type=float, metavar="G", help="motion gain G (default: the config's)")
    parser.add_argument("--flow", choices=("lk", "dis", "farneback"), help="flow backend (default: the config's)")
    parser.add_argument("--estimator", choices=("lockin", "flow"),
                        help="nu, p, a, E, SNR from the lock-in displacement or the paper's per-frame flow "
                             "(default: the config's, flow)")
    parser.add_argument("--clahe", action="store_true", help="adaptive histogram equalisation before filtering")
    parser.add_argument("--center", type=lambda t: _pair(t, "--center"), metavar="X,Y", help="centre p, px")
    parser.add_argument("--axis", type=_axis, metavar="DX,DY", help="axis a")
    parser.add_argument("--roi", type=_roi, metavar="x,y,w,h",
                        help=f"region of interest, px (each side at least {MIN_ROI_SIDE_PX}, inside the frame)")
    parser.add_argument(
        "--stimulus-phase", type=float, metavar="RAD",
        help="stimulus phase at the first frame: opening = offset + r cos(2 pi k/T - RAD) at frame k "
        "(0 when frame 0 is the widest opening); tells which half-cycle closes the jaws, so the automatic "
        "axis is decided even when bulge and compression are equally strong",
    )
    parser.add_argument(
        "--analysis-scale", type=float, metavar="S",
        help="analyse frames resized by S in (0, 1] (AnalysisSettings.analysis_scale; default: the config's, 1); "
        "--center/--roi and every reported point, ROI, flow magnitude and energy stay in px of the file",
    )
    parser.add_argument("--max-frames", type=int, help="read at most this many frames")
    parser.add_argument("--out", type=Path, metavar="DIR", help="write Figs 5-9 as PNG into DIR")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--strict", action="store_true",
                        help="a video with fewer frames than its container lists is an error (default: a warning)")


class _ClipReading:
    """:func:`load_clip` of ``args.video`` in a thread, started at once (OpenCV's decoding releases the GIL).

    The analysis modules take about half a second to import, which the
    decode overlaps.  :meth:`clip` waits for it and raises what it raised.
    A daemon thread: an error or a Ctrl+C in the meantime ends the command
    without waiting for the rest of the decode.
    """

    def __init__(self, args: argparse.Namespace) -> None:
        self._args = args
        self._clip: LoadedClip | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._read, name="palpate-read-clip", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        args = self._args
        start = time.perf_counter()
        try:
            self._clip = load_clip(args.video, fps=args.fps, max_frames=args.max_frames, strict=args.strict)
        except BaseException as exc:  # handed to the main thread by clip()
            self._error = exc
            return
        video = self._clip.video
        log.info("read %s: %d frames of %dx%d px in %.2f s", self._clip.source, video.shape[0], video.shape[2],
                 video.shape[1], time.perf_counter() - start)

    def clip(self) -> LoadedClip:
        """The loaded clip (after the decode has finished)."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._clip is not None
        return self._clip


def run(args: argparse.Namespace) -> int:
    if args.out is not None:
        check_out_folder(args.out)
    if args.max_frames is not None and args.max_frames < 1:
        raise UserError(f"--max-frames must be >= 1, got {args.max_frames}")
    if args.stimulus_phase is not None and not math.isfinite(args.stimulus_phase):
        raise UserError(f"--stimulus-phase must be a finite number of rad, got {args.stimulus_phase}")
    reading = _ClipReading(args) if args.topic is None else None  # the frames decode while the analysis imports
    settings = _settings(args)
    from palpate.perception.pipeline import analyze_video

    clip = reading.clip() if reading is not None else _import_bag(args)

    video, fps = clip.video, clip.fps
    if args.roi is not None:
        check_roi_in_frame(args.roi, video.shape[1:], args.video)
    gain = args.gain if args.gain is not None else (clip.meta.gain if clip.meta is not None else None)
    if _is_coded(clip):
        return _print_summary(_coded_window_summary(args, clip, settings, gain), args.json)
    period = stimulus_period(clip, period_frames=args.period_frames, frequency_hz=args.frequency_hz)
    phase = args.stimulus_phase
    if phase is None and clip.meta is not None and args.period_frames is None and args.frequency_hz is None:
        phase = clip.meta.stimulus.phase_rad  # only valid at the metadata's own period
    result = analyze_video(
        video, period, settings, gain=gain, center_xy=args.center, axis_xy=args.axis, roi=args.roi,
        stimulus_phase_rad=phase,
    )
    log.info("analysis stages, s: %s", " ".join(f"{stage}={seconds:.2f}" for stage, seconds in result.timings.items()))
    summary = result.summary()  # in px of the file, whatever the analysis scale
    summary.update(video=str(args.video), fps=fps)
    if clip.meta_path is not None:
        summary["metadata"] = str(clip.meta_path)
    spectro = _spectroscopy(args.video) if args.topic is None else None
    if args.out:
        from palpate.policy.cli.figures_analysis import write_analysis_figures

        summary["figures"] = [str(p) for p in write_analysis_figures(result, args.out, settings.filter)]
        if spectro is not None:
            from palpate.policy.cli.report_figures import write_frequency_response_png

            written = write_frequency_response_png(args.video, args.out)
            if written is not None:
                summary["figures"].append(str(written))
    if spectro is not None:
        summary["frequency_response"] = spectro.get("points") or []
    if args.json:
        print(json.dumps(summary))
    else:
        _print_table({k: v for k, v in summary.items() if k != "frequency_response"})
        if spectro is not None:
            _print_frequency_table(Path(args.video), spectro)
    return 0


def _settings(args: argparse.Namespace) -> AnalysisSettings:
    """The analysis settings: ``--config`` (else the loop's preset) with the options that change them."""
    from palpate.config import load_config
    from palpate.perception.matched_filter import FilterPreset
    from palpate.perception.pipeline import DEFAULT_ANALYSIS, AnalysisSettings

    settings = load_config(args.config, AnalysisSettings) if args.config else DEFAULT_ANALYSIS
    if args.filter_config:
        settings = dataclasses.replace(settings, filter=load_config(args.filter_config, FilterPreset).filter)
    if args.flow:
        settings = dataclasses.replace(settings, flow=args.flow)
    if args.estimator:
        settings = dataclasses.replace(settings, estimator=args.estimator)
    if args.clahe:
        settings = dataclasses.replace(settings, clahe=True)
    if args.analysis_scale is not None:
        settings = dataclasses.replace(settings, analysis_scale=args.analysis_scale)  # ConfigError out of (0, 1]
    return settings


def _is_coded(clip: LoadedClip) -> bool:
    """Whether the clip's metadata names a coded stimulus (a multi-sine or m-sequence window of a probe)."""
    from palpate.sensing.clip_meta import CODED_WAVEFORMS

    return clip.meta is not None and clip.meta.stimulus.waveform in CODED_WAVEFORMS


def _coded_window_summary(args: argparse.Namespace, clip: LoadedClip, settings: AnalysisSettings,
                          gain: float | None) -> dict:
    """A coded window analysed as the loop did: the coded filter against the achieved depth of its trace."""
    given = [name for name in ("period_frames", "frequency_hz", "center", "axis", "roi", "stimulus_phase", "out")
             if getattr(args, name) is not None]
    if given:
        raise UserError(f"{args.video}: a coded window ({clip.meta.stimulus.waveform}) is analysed against its own "
                        f"recorded stimulus, which finds p, a and the object itself; drop --"
                        f"{given[0].replace('_', '-')}")
    if clip.meta_path is None or not clip.meta_path.with_suffix(".trace.csv").is_file():
        raise UserError(f"{args.video}: a coded window needs its trace (the achieved squeeze) beside it, "
                        f"{clip.meta_path.with_suffix('.trace.csv') if clip.meta_path else 'a probe window'}")
    from palpate.policy.loop.recording import read_window
    from palpate.policy.loop.window import analyze_window, recording_of_phase

    phase = read_window(clip.meta_path.parent, clip.meta_path.name)
    analysis = analyze_window(recording_of_phase(phase), 1.0 if gain is None else float(gain), settings)
    summary = dict(analysis.summary())
    summary.update(video=str(args.video), fps=clip.fps, metadata=str(clip.meta_path))
    return summary


def _print_summary(summary: dict, as_json: bool) -> int:
    if as_json:
        print(json.dumps(summary))
    else:
        _print_table(summary)
    return 0


def _spectroscopy(path: Path) -> dict | None:
    """The ``spectroscopy`` record of a run folder (None: not a run folder, or no spectroscopy phase)."""
    from palpate.policy.loop.records import RECORDS_FILE, read_run

    path = Path(path)
    if not (path.is_dir() and (path / RECORDS_FILE).is_file()):
        return None
    from palpate.policy.cli.report_run import spectroscopy_record

    return spectroscopy_record(read_run(path))


def _print_frequency_table(run_dir: Path, record: dict) -> None:
    """The run's frequency response, one line per frequency (with the simulated object's truth when known)."""
    from palpate.policy.cli.report_run import frequency_rows, frequency_truth
    from palpate.policy.loop.records import read_run

    truth = frequency_truth(read_run(run_dir), record)
    header, rows = frequency_rows(record, truth)
    print()
    print(f"frequency response (spectroscopy, median loss tangent "
          f"{'-' if record.get('loss_tangent') is None else format(record['loss_tangent'], '.3g')}"
          + ("" if truth is None else f"; truth: the mock world's {truth.object_name}"
             + ("" if truth.finger_stiffness_n_per_mm is None else
                f" through its {truth.finger_stiffness_n_per_mm:g} N/mm fingers")) + ")")
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    print("  ".join(h.rjust(w) for h, w in zip(header, widths)))
    for row in rows:
        print("  ".join(v.rjust(w) for v, w in zip(row, widths)))
    for step in record.get("steps") or []:
        if step.get("problem"):
            print(f"period {step.get('period_s'):g} s: {step['problem']}")


def _import_bag(args: argparse.Namespace) -> LoadedClip:
    """Import a bag's image topic into a temporary clip (``palpate rosbag import``), then load it."""
    import tempfile

    from palpate.policy.trials.rosbag import import_bag

    with tempfile.TemporaryDirectory(prefix="palpate-bag-") as tmp:
        out = Path(tmp) / "clip.mkv"
        import_bag(args.video, args.topic, out, period_frames=args.period_frames, frequency_hz=args.frequency_hz,
                   max_frames=args.max_frames)
        clip = load_clip(out, fps=args.fps, max_frames=args.max_frames, strict=args.strict)
    return LoadedClip(clip.video, clip.fps, clip.meta, f"{args.video} {args.topic}", None)


def _print_table(summary: dict) -> None:
    def fmt(v: object) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, dict):
            return ", ".join(f"{k}={fmt(x)}" for k, x in v.items())
        if isinstance(v, list):
            return ", ".join(fmt(x) for x in v)
        return str(v)

    for key, value in summary.items():
        print(f"{key:38s} {fmt(value)}")

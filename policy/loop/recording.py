"""Recorded phases of a run folder, written and read back: frames, time stamps, actuator trace.

This is the one reader (and writer) of the data a probe records for each
phase (``window_NNN``, ``reference``, ``approach``, ``grip_check``); the
report, ``replay`` and ``analyze RUN`` go through :func:`read_window`, so
the storage format can change in one place.

Files of a phase named ``NAME`` (all beside ``records.jsonl``)::

    NAME.mkv          frames: FFV1 lossless 8-bit video, grey, or BGR colour when the camera gave colour
    NAME.frames.csv   one row per frame: frame, frame_index (the camera's counter), frame_t_s (rig clock, s)
    NAME.trace.csv    the actuator trace, named columns with units (:meth:`palpate.actuators.trace.Trace.to_csv`)
    NAME.yaml         the clip's metadata (:mod:`palpate.sensing.clip_meta`): period, fps, gain, stimulus,
                      peak effort per cycle (``extra.peak_effort``), and the names of the files above

A phase without video (approach, grip check) has only the trace and the
metadata.  Each file is written under a temporary name and renamed when
complete, the video checked to decode bit-exactly first, and the metadata
last; the run record names the metadata file (``file``) and every file
(``files``) only after all are in place, so a record never names an
incomplete file and a killed run stays readable.

Frames are stored as 8-bit levels.  Cameras deliver 8-bit frames, which
are stored exactly; float frames (the simulated camera) are rounded to the
nearest level when captured (:func:`palpate.sensing.video_writer.to_uint8`,
at most 0.5 grey level, RMS 0.29, far below a camera's noise of ~2
levels), so the loop analyses exactly the frames that are stored.  A
frame side of odd length is padded by repeating its last row or column for
the codec and cropped back when read.

Runs written before this format hold one ``NAME.npz`` per phase
(``frames`` float32, ``frame_t``, ``frame_index``, ``trace.<column>``,
``peak_effort``); :func:`read_window` reads those too.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from palpate.actuators.trace import Trace
from palpate.atomic import atomic_write_text
from palpate.errors import UserError
from palpate.sensing.clip_meta import ClipMeta, read_clip_meta, write_clip_meta
from palpate.sensing.video_writer import pad_to_even, read_back_uint8, to_uint8, verify_lossless, write_video

__all__ = ["WindowRecording", "read_window", "write_recording", "grey_float", "phase_files", "VIDEO_SUFFIX",
           "FRAMES_SUFFIX", "TRACE_SUFFIX", "META_SUFFIX", "LEGACY_SUFFIX"]

_log = logging.getLogger(__name__)

#: the frames of a phase
VIDEO_SUFFIX = ".mkv"
#: per-frame numbers (counter and time stamp)
FRAMES_SUFFIX = ".frames.csv"
#: the actuator trace
TRACE_SUFFIX = ".trace.csv"
#: the clip metadata, written last
META_SUFFIX = ".yaml"
#: the one file per phase of runs written before this format
LEGACY_SUFFIX = ".npz"
_SUFFIXES = (FRAMES_SUFFIX, TRACE_SUFFIX, VIDEO_SUFFIX, META_SUFFIX, LEGACY_SUFFIX)
_FRAMES_HEADER = "frame,frame_index,frame_t_s"
#: BGR luma weights (ITU-R BT.601, as OpenCV's BGR2GRAY) for grey levels of colour frames
BGR_LUMA = (0.114, 0.587, 0.299)


def grey_float(frames: np.ndarray) -> np.ndarray:
    """Frames as grey float32 0..255: shape (n, rows, cols) from (n, rows, cols) or (n, rows, cols, 3) BGR."""
    frames = np.asarray(frames)
    if frames.ndim == 4:
        return (frames.astype(np.float32) @ np.array(BGR_LUMA, np.float32)).astype(np.float32)
    return frames.astype(np.float32, copy=False)


@dataclass
class WindowRecording:
    """One recorded phase of a probe.

    Attributes
    ----------
    frames : ndarray, shape (n, rows, cols) float32 or (n, rows, cols, 3) uint8
        Camera frames (grey float32 in 0..255, or colour BGR as recorded);
        ``(0, 0, 0)`` for a phase without video (approach, grip check).
    frame_t : ndarray, shape (n,)
        Frame time stamps on the rig clock, s.
    frame_index : ndarray, shape (n,) int64
        The camera's frame counter.
    trace : Trace
        What was commanded and measured, one row per setpoint.
    peak_effort : ndarray, shape (cycles,)
        Peak effort of each squeeze cycle, in the device's unit.
    meta : dict
        Anything else the writer stored about the phase (the clip metadata's ``extra``).
    clip : ClipMeta or None
        The phase's clip metadata (None for an old ``.npz`` recording).
    effort_unit : str or None
        Unit of the trace's effort column (None when not recorded).
    files : dict of str
        The phase's files by role (``video``, ``frames``, ``trace``, ``meta``), names in the run folder.
    """

    frames: np.ndarray
    frame_t: np.ndarray
    frame_index: np.ndarray
    trace: Trace
    peak_effort: np.ndarray = field(default_factory=lambda: np.zeros(0))
    meta: dict[str, Any] = field(default_factory=dict)
    clip: ClipMeta | None = None
    effort_unit: str | None = None
    files: dict[str, str] = field(default_factory=dict)

    @property
    def grey_frames(self) -> np.ndarray:
        """Frames as grey float32, shape (n, rows, cols)."""
        return grey_float(self.frames)

    @property
    def fps(self) -> float:
        """Frame rate: the metadata's, else from the time stamps (median interval), Hz; NaN when unknown."""
        if self.clip is not None and self.clip.fps is not None:
            return float(self.clip.fps)
        if self.frame_t.size < 2:
            return math.nan
        dt = float(np.median(np.diff(self.frame_t)))
        return 1.0 / dt if dt > 0 else math.nan


# ----------------------------------------------------------------------------------------------- writing


def phase_files(name: str, *, video: bool) -> dict[str, str]:
    """File names of phase ``name`` by role (``video`` and ``frames`` only when it has video)."""
    files = {"video": name + VIDEO_SUFFIX, "frames": name + FRAMES_SUFFIX} if video else {}
    return {**files, "trace": name + TRACE_SUFFIX, "meta": name + META_SUFFIX}


def _fsync(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


def _write_video_atomically(final: Path, video: np.ndarray, fps: float) -> None:
    """FFV1 to a temporary name (same suffix: it picks the container), checked bit-exact, then renamed."""
    partial = final.with_name(f".{final.stem}.partial{final.suffix}")
    try:
        write_video(partial, video, fps)
        verify_lossless(partial, video)
        _fsync(partial)
        os.replace(partial, final)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise


def _frames_table(frame_t: Sequence[float], frame_index: Sequence[int]) -> str:
    rows = [_FRAMES_HEADER] + [f"{k},{int(i)},{float(t)!r}" for k, (i, t) in enumerate(zip(frame_index, frame_t))]
    return "\n".join(rows) + "\n"


def write_recording(
    folder: str | Path,
    name: str,
    *,
    trace: Trace,
    effort_unit: str,
    meta: ClipMeta,
    frames: Sequence[np.ndarray] | np.ndarray = (),
    frame_t: Sequence[float] = (),
    frame_index: Sequence[int] = (),
    fps: float | None = None,
) -> dict[str, str]:
    """Write the files of one phase (video, frame table, trace, metadata last); returns them by role.

    Parameters
    ----------
    folder : str or Path
        The run folder.
    name : str
        Phase name (``window_003``); the files are ``name.mkv``, ``name.frames.csv``, ...
    trace : Trace
    effort_unit : str
        The device's effort unit, written in the trace table's units line.
    meta : ClipMeta
        The phase's metadata; ``video``, ``frames``, ``size``, ``colour``, ``fps`` and ``files`` are filled in here.
    frames : sequence of ndarray, each (rows, cols) or (rows, cols, 3)
        uint8 levels (float levels are rounded to uint8); empty for a phase without video.
    frame_t, frame_index : sequence
        Per frame: time stamp (s) and the camera's counter.
    fps : float, optional
        Frame rate written in the container and the metadata, Hz (default: from ``frame_t``).

    Returns
    -------
    dict of str
        ``{"video", "frames", "trace", "meta"}`` file names (``video``/``frames`` only with frames).

    Raises
    ------
    OSError
        When a file cannot be written or the video does not decode bit-exactly.
    """
    folder = Path(folder)
    n = len(frames)
    files = phase_files(name, video=n > 0)
    updates: dict[str, Any] = {"files": files, "video": files.get("video"), "frames": n}
    if n:
        if len(frame_t) != n or len(frame_index) != n:
            raise ValueError(f"{name}: {n} frames but {len(frame_t)} time stamps and {len(frame_index)} counters")
        video = to_uint8(np.stack(frames) if not isinstance(frames, np.ndarray) else frames)
        rows, cols = video.shape[1:3]
        if fps is None or not (math.isfinite(fps) and fps > 0):
            dt = float(np.median(np.diff(np.asarray(frame_t, float)))) if n > 1 else math.nan
            fps = 1.0 / dt if math.isfinite(dt) and dt > 0 else 1.0
        _write_video_atomically(folder / files["video"], pad_to_even(video), float(fps))
        atomic_write_text(folder / files["frames"], _frames_table(frame_t, frame_index))
        updates.update(size=(int(cols), int(rows)), colour=bool(video.ndim == 4), fps=float(fps))
    atomic_write_text(folder / files["trace"], trace.to_csv(effort_unit))
    write_clip_meta(folder / files["meta"], replace(meta, **updates))
    return files


# ----------------------------------------------------------------------------------------------- reading


def _phase_name(file_name: str) -> str:
    for suffix in _SUFFIXES:
        if file_name.endswith(suffix):
            return file_name[: -len(suffix)]
    return Path(file_name).stem


def _read_frames_table(path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UserError(f"{path}: cannot read the frame table ({exc.strerror or exc})") from None
    lines = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
    if not lines or lines[0].replace(" ", "") != _FRAMES_HEADER:
        raise UserError(f"{path}: not a frame table (expected the header {_FRAMES_HEADER})")
    try:
        rows = [line.split(",") for line in lines[1:]]
        index = np.array([int(r[1]) for r in rows], dtype=np.int64)
        t = np.array([float(r[2]) for r in rows], dtype=float)
    except (ValueError, IndexError):
        raise UserError(f"{path}: a row is not frame,frame_index,frame_t_s") from None
    return t, index


def _read_legacy(path: Path) -> WindowRecording:
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: cannot read the recording ({exc})") from None
    empty = np.zeros(0)
    try:
        trace = Trace.from_arrays(arrays, "trace")
    except KeyError as exc:
        raise UserError(f"{path}: not a recording (no trace column {exc})") from None
    return WindowRecording(
        frames=arrays.get("frames", np.zeros((0, 0, 0), np.float32)),
        frame_t=arrays.get("frame_t", empty),
        frame_index=arrays.get("frame_index", np.zeros(0, np.int64)),
        trace=trace,
        peak_effort=arrays.get("peak_effort", empty),
        files={"legacy": path.name},
    )


def read_window(run_dir: str | Path, file_name: str) -> WindowRecording:
    """The phase a run record names (``records.jsonl``'s ``file`` field).

    Parameters
    ----------
    run_dir : str or Path
        The run folder.
    file_name : str
        The file name recorded for the phase, e.g. ``window_000.yaml`` (any
        of the phase's files will do: ``window_000.mkv``, ...), or an old
        run's ``window_000.npz``.

    Raises
    ------
    UserError
        When the file is missing or not a recording.
    """
    run_dir = Path(run_dir)
    path = run_dir / file_name
    if file_name.endswith(LEGACY_SUFFIX):
        return _read_legacy(path)
    name = _phase_name(Path(file_name).name)
    folder = path.parent
    meta_path = folder / (name + META_SUFFIX)
    if not meta_path.is_file():
        if (folder / (name + LEGACY_SUFFIX)).is_file():
            return _read_legacy(folder / (name + LEGACY_SUFFIX))
        raise UserError(f"{path}: cannot read the recording (no metadata file {meta_path.name} beside it)")
    clip = read_clip_meta(meta_path)
    files = dict(clip.files)
    trace_name = files.get("trace")
    if trace_name is None:
        raise UserError(f"{meta_path}: names no trace file (files.trace)")
    try:
        trace, units = Trace.from_csv((folder / trace_name).read_text(encoding="utf-8"), source=str(folder / trace_name))
    except OSError as exc:
        raise UserError(f"{folder / trace_name}: cannot read the trace ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise UserError(str(exc)) from None
    frames = np.zeros((0, 0, 0), np.float32)
    frame_t, frame_index = np.zeros(0), np.zeros(0, np.int64)
    if files.get("video"):
        video_path = folder / files["video"]
        try:
            decoded = read_back_uint8(video_path, colour=clip.colour)
        except OSError as exc:
            raise UserError(f"{video_path}: cannot read the recording ({exc})") from None
        if clip.size is not None:
            cols, rows = clip.size
            decoded = decoded[:, :rows, :cols]
        frames = decoded if clip.colour else decoded.astype(np.float32)
        frame_t, frame_index = _read_frames_table(folder / files.get("frames", name + FRAMES_SUFFIX))
        if frame_t.size != frames.shape[0]:
            raise UserError(f"{video_path}: {frames.shape[0]} frames decoded but the frame table lists "
                            f"{frame_t.size}")
    extra = dict(clip.extra)
    return WindowRecording(
        frames=frames,
        frame_t=frame_t,
        frame_index=frame_index,
        trace=trace,
        peak_effort=np.asarray(extra.get("peak_effort") or [], dtype=float),
        meta=extra,
        clip=clip,
        effort_unit=units.get("effort"),
        files=files,
    )

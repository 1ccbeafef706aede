"""One metadata file per clip: ``<clip>.yaml`` beside the video it describes.

Every clip palpate writes (``palpate simulate``, ``palpate dataset
generate``, each window of ``palpate probe``, ``palpate rosbag import``)
has one YAML file with the clip's file name and the suffix ``.yaml``
(``video.mkv`` -> ``video.yaml``, ``window_003.mkv`` -> ``window_003.yaml``);
``palpate analyze``, ``classify`` and ``replay`` read it, so no
``--period-frames`` is needed for a clip that has one.  Schema
(:class:`ClipMeta`; every key but ``palpate_clip`` may be left out)::

    palpate_clip: 1            # schema version (required: it marks the file as clip metadata)
    source: simulated          # simulated | probe | rosbag | recorded
    video: video.mkv           # the clip, beside this file (null: a phase without video)
    frames: 243                # frames in the clip
    analysis_frames: 240       # frames the analysis uses (whole stimulus cycles), if fewer
    fps: 60.0                  # frame rate, Hz
    size: [640, 480]           # width, height, px
    colour: false              # BGR colour frames (else grey)
    period_frames: 16.0        # stimulus period, frames ...
    period_s: 0.2667           # ... and s (period_frames / fps)
    gain: 4.0                  # motion gain G the clip was last analysed with (probe windows)
    stimulus: {waveform: raised_cosine, amplitude_mm: 0.3, amplitude_is: compression,
               cycles: 15, phase_rad: 0.0}
    labels: {object: C2, trial: 1, take: null, fill_index: 2, fill_ml: 188.0}   # where known
    geometry: {center_xy: [320, 240], axis_xy: [0, 1], roi_xywh: [250, 160, 140, 160]}
    truth: {nu_median: 0.61, ...}   # the simulator's ground truth, where simulated
    files: {video: video.mkv, trace: window_003.trace.csv, ...}   # every file of the clip
    extra: {...}               # what the writer adds (render settings, the probe window's rest effort, ...)
    notes: ""

``period_frames`` and ``period_s`` must agree with ``fps`` when all three
are given.  Files written before this schema are read too
(:func:`find_clip_meta`): a simulation's ``meta.yaml`` and a dataset
trial's ``labels.yaml`` in the clip's folder.  The file is written
atomically (:func:`write_clip_meta`), after the clip itself, so a clip
with metadata is complete.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from palpate.atomic import atomic_write_text
from palpate.config import ConfigError, Validated, load_config
from palpate.jsonable import to_json, to_plain

__all__ = [
    "CODED_WAVEFORMS",
    "CLIP_META_VERSION",
    "CLIP_META_SUFFIX",
    "CLIP_SOURCES",
    "LEGACY_SIMULATE_META",
    "LEGACY_LABELS",
    "ClipStimulus",
    "ClipLabels",
    "ClipGeometry",
    "ClipMeta",
    "meta_path_for",
    "is_clip_meta",
    "read_clip_meta",
    "write_clip_meta",
    "find_clip_meta",
]

log = logging.getLogger(__name__)

#: schema version written in ``palpate_clip``
CLIP_META_VERSION = 1
#: the metadata file is the clip's name with this suffix
CLIP_META_SUFFIX = ".yaml"
#: where a clip came from
CLIP_SOURCES = ("simulated", "probe", "rosbag", "recorded")
#: ``palpate simulate``'s metadata before this schema (one per output folder)
LEGACY_SIMULATE_META = "meta.yaml"
#: a dataset trial's labels before this schema (one per trial folder)
LEGACY_LABELS = "labels.yaml"
#: period_frames, period_s and fps may disagree by this relative amount (rounding in files)
PERIOD_TOLERANCE = 1e-3
_MARKER = "palpate_clip:"


#: the coded stimuli a clip can carry (analysed against the achieved code, not at one period)
CODED_WAVEFORMS = ("multisine", "prbs")

@dataclass(frozen=True)
class ClipStimulus(Validated):
    """The squeeze that was applied.

    Attributes
    ----------
    waveform : str
        ``raised_cosine`` (``d(t) = A (1 - cos 2 pi t/T) / 2``), a code (``multisine``, ``prbs``: see
        :mod:`palpate.actuators.stimulus_codes`; ``period_frames``/``period_s`` are then one repetition of
        it, and the clip is analysed with the coded matched filter against the achieved depth of the
        trace beside it) or ``unknown``.
    amplitude_mm : float, optional
        Squeeze amplitude A, mm (commanded, or what ``amplitude_is`` says).
    amplitude_is : str, optional
        What A is: ``compression``, ``drive travel``, ``commanded``, ``achieved``.
    achieved_amplitude_mm : float, optional
        Amplitude measured from the actuator's openings, mm.
    cycles : int, optional
        Number of squeeze cycles in the clip.
    phase_rad : float, optional
        Stimulus phase at the first frame: opening = offset + r cos(2 pi k/T - phase) at frame k
        (raised cosine only).
    code : dict
        A code's own settings (empty for the raised cosine): ``harmonics`` (multisine) or ``order``
        (prbs), ``seed``, ``repetition_s`` (one repetition, s), ``sine_period_s`` (the raised cosine
        whose peak speed it matches, s), ``frequencies_hz`` (its lines).
    """

    waveform: str = field(default="raised_cosine",
                          metadata={"choices": ("raised_cosine", *CODED_WAVEFORMS, "unknown")})
    amplitude_mm: float | None = field(default=None, metadata={"ge": 0})
    amplitude_is: str | None = None
    achieved_amplitude_mm: float | None = field(default=None, metadata={"ge": 0})
    cycles: int | None = field(default=None, metadata={"ge": 0})
    phase_rad: float | None = None
    code: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ClipLabels(Validated):
    """What is in the clip, where known (object class, trial, take, fill level)."""

    object: str | None = None
    trial: int | None = None
    take: int | None = field(default=None, metadata={"ge": 1})
    fill_index: int | None = field(default=None, metadata={"ge": 0})
    fill_ml: float | None = field(default=None, metadata={"ge": 0})


@dataclass(frozen=True)
class ClipGeometry(Validated):
    """Where to measure: centre p ``(x, y)`` px, axis a ``(x, y)``, ROI ``(x, y, w, h)`` px."""

    center_xy: tuple[float, float] | None = None
    axis_xy: tuple[float, float] | None = None
    roi_xywh: tuple[int, int, int, int] | None = None


@dataclass(frozen=True)
class ClipMeta(Validated):
    """Schema of a clip's metadata file (see the module docstring)."""

    palpate_clip: int = field(default=CLIP_META_VERSION, metadata={"ge": 1, "le": CLIP_META_VERSION})
    source: str = field(default="recorded", metadata={"choices": CLIP_SOURCES})
    video: str | None = None
    frames: int | None = field(default=None, metadata={"ge": 0})
    analysis_frames: int | None = field(default=None, metadata={"ge": 1})
    fps: float | None = field(default=None, metadata={"gt": 0})
    size: tuple[int, int] | None = field(default=None, metadata={"ge": 1})
    colour: bool = False
    period_frames: float | None = field(default=None, metadata={"gt": 0})
    period_s: float | None = field(default=None, metadata={"gt": 0})
    gain: float | None = field(default=None, metadata={"ge": 0})
    stimulus: ClipStimulus = field(default_factory=ClipStimulus)
    labels: ClipLabels = field(default_factory=ClipLabels)
    geometry: ClipGeometry = field(default_factory=ClipGeometry)
    truth: dict[str, Any] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    notes: str = ""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.period_frames is not None and self.period_s is not None and self.fps is not None:
            implied = self.period_s * self.fps
            if abs(implied - self.period_frames) > PERIOD_TOLERANCE * self.period_frames:
                raise ValueError(f"period_frames {self.period_frames:g} disagrees with period_s x fps = "
                                 f"{self.period_s:g} s x {self.fps:g} Hz = {implied:g} frames")

    @property
    def stimulus_period_frames(self) -> float | None:
        """The stimulus period in frames (``period_frames``, else ``period_s * fps``); None when unknown."""
        if self.period_frames is not None:
            return self.period_frames
        if self.period_s is not None and self.fps is not None:
            return self.period_s * self.fps
        return None

    def completed(self) -> ClipMeta:
        """A copy with ``period_s`` or ``period_frames`` filled in from the other and ``fps``."""
        if self.fps is None:
            return self
        if self.period_frames is not None and self.period_s is None:
            return replace(self, period_s=self.period_frames / self.fps)
        if self.period_s is not None and self.period_frames is None:
            return replace(self, period_frames=self.period_s * self.fps)
        return self


def meta_path_for(clip: str | Path) -> Path:
    """The metadata file of a clip: ``<clip without suffix>.yaml`` beside it."""
    return Path(clip).with_suffix(CLIP_META_SUFFIX)


def is_clip_meta(path: str | Path) -> bool:
    """Whether ``path`` is a clip metadata file (a YAML file with a top-level ``palpate_clip`` key)."""
    path = Path(path)
    if path.suffix.lower() not in (".yaml", ".yml") or not path.is_file():
        return False
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            return any(line.startswith(_MARKER) for line in fh)
    except OSError:
        return False


def read_clip_meta(path: str | Path) -> ClipMeta:
    """Read and validate one clip metadata file, filling in ``period_s``/``period_frames`` from ``fps``.

    Raises
    ------
    ConfigError
        Naming the key, the file and the line of the first problem.
    """
    return load_config(path, ClipMeta).completed()


def write_clip_meta(path: str | Path, meta: ClipMeta) -> Path:
    """Write ``meta`` to ``path`` atomically (keys in schema order, NaN as null); returns the path."""
    plain = to_json(to_plain(meta.completed()))  # NaN (unknown) is written as null
    text = yaml.safe_dump(plain, sort_keys=False, default_flow_style=None, width=110)
    return atomic_write_text(path, text)


# ---------------------------------------------------------------------------- files written before this schema


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(
        value) else None


def _legacy_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read it as YAML ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys")
    return data


def _pair(value: Any) -> tuple[float, float] | None:
    if isinstance(value, (list, tuple)) and len(value) == 2 and all(_number(v) is not None for v in value):
        return float(value[0]), float(value[1])
    return None


def _from_simulate_meta(data: dict[str, Any], video: Path) -> ClipMeta:
    """The clip metadata of a ``palpate simulate`` folder's old ``meta.yaml``."""
    size = data.get("size") or {}
    known = {"object", "fill_index", "fill_ml", "amplitude_mm", "amplitude_is", "period_frames", "frames", "size",
             "fps", "center_xy", "axis_xy", "truth", "files"}
    fps = _number(data.get("fps"))
    return ClipMeta(
        source="simulated",
        video=video.name,
        frames=data.get("frames") if isinstance(data.get("frames"), int) else None,
        fps=fps,
        size=(int(size["width"]), int(size["height"])) if {"width", "height"} <= set(size) else None,
        period_frames=_number(data.get("period_frames")),
        stimulus=ClipStimulus(amplitude_mm=_number(data.get("amplitude_mm")), amplitude_is=data.get("amplitude_is")),
        labels=ClipLabels(object=data.get("object"), fill_index=data.get("fill_index"),
                          fill_ml=_number(data.get("fill_ml"))),
        geometry=ClipGeometry(center_xy=_pair(data.get("center_xy")), axis_xy=_pair(data.get("axis_xy"))),
        truth=dict(data.get("truth") or {}),
        files={k: str(v) for k, v in (data.get("files") or {}).items()},
        extra={k: v for k, v in data.items() if k not in known},
    ).completed()


def _from_labels(data: dict[str, Any]) -> ClipMeta:
    """The clip metadata of a dataset trial's old ``labels.yaml`` (not validated as a trial here)."""
    geometry = data.get("geometry") or {}
    roi = geometry.get("roi_xywh")
    source = data.get("source", "recorded")
    known = {"object", "trial", "take", "period_frames", "fps", "fill_index", "fill_ml", "video", "source",
             "amplitude_mm", "geometry", "notes"}
    return ClipMeta(
        source=source if source in CLIP_SOURCES else "recorded",
        video=data.get("video"),
        fps=_number(data.get("fps")),
        period_frames=_number(data.get("period_frames")),
        stimulus=ClipStimulus(amplitude_mm=_number(data.get("amplitude_mm"))),
        labels=ClipLabels(object=data.get("object"), trial=data.get("trial"), take=data.get("take"),
                          fill_index=data.get("fill_index"), fill_ml=_number(data.get("fill_ml"))),
        geometry=ClipGeometry(
            center_xy=_pair(geometry.get("center_xy")), axis_xy=_pair(geometry.get("axis_xy")),
            roi_xywh=tuple(int(v) for v in roi) if isinstance(roi, (list, tuple)) and len(roi) == 4 else None,
        ),
        extra={k: v for k, v in data.items() if k not in known},
        notes=str(data.get("notes") or ""),
    ).completed()


def _legacy_meta(clip: Path) -> tuple[ClipMeta, Path] | None:
    folder = clip.parent
    simulate = folder / LEGACY_SIMULATE_META
    if simulate.is_file():
        data = _legacy_yaml(simulate)
        named = (data.get("files") or {}).get("video")
        if named in (None, clip.name):
            return _from_simulate_meta(data, clip), simulate
    labels = folder / LEGACY_LABELS
    if labels.is_file():
        data = _legacy_yaml(labels)
        if data.get("video") in (None, clip.name):
            return _from_labels(data), labels
    return None


def find_clip_meta(clip: str | Path) -> tuple[ClipMeta, Path] | None:
    """The metadata of a clip and the file it came from; None when it has none.

    Looked for in this order: ``clip`` itself when it is a metadata file;
    ``<clip>.yaml`` beside it; the old ``meta.yaml`` of a simulation and
    the old ``labels.yaml`` of a dataset trial in its folder (when they do
    not name another video).  Values in the old files that do not fit the
    schema are left out (the dataset tools validate ``labels.yaml`` themselves).

    Raises
    ------
    ConfigError
        A metadata file that exists but is invalid (key, file and line named).
    """
    clip = Path(clip)
    if is_clip_meta(clip):
        return read_clip_meta(clip), clip
    beside = meta_path_for(clip)
    if beside != clip and is_clip_meta(beside):
        return read_clip_meta(beside), beside
    try:
        return _legacy_meta(clip)
    except (ValueError, TypeError) as exc:  # an old file with values of the wrong kind
        log.warning("%s: old metadata not used (%s)", clip, exc)
        return None

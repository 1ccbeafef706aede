"""Datasets of squeeze trials on disk: layout, labels, discovery, generation.

Layout
------
A dataset is a folder; each trial is a sub-folder (at any depth; hidden
folders such as batch results are ignored) holding one video and its
labels, either in the clip's metadata file (``<clip>.yaml`` with a
``labels`` section, :mod:`palpate.sensing.clip_meta`; what ``palpate
dataset generate`` writes) or in a ``labels.yaml`` (hand-written for real
recordings, and what datasets generated before hold; it wins when both
are there)::

    DATASET/
      C2_fill3_trial1/
        video.avi            # any video palpate can read (lossless AVI from the simulator)
        video.yaml           # the clip's metadata: period, fps, labels (object, trial, fill), annotation, truth
      my_cup/take_07/        # real recordings: any folder names, a video and its labels
        take_07.mp4
        labels.yaml

``labels.yaml`` (schema :class:`TrialLabels`)::

    object: C2              # class label (required)
    trial: 1                # repetition / session: the cross-validation group (required)
    take: 2                 # optional: video number when one object, fill level and trial has several
    period_frames: 15.19    # stimulus period in frames (required, except for probe runs)
    fps: 60.0               # frame rate in Hz (required, except for probe runs)
    fill_index: 3           # containers: fill level 0 (empty) .. ; omit for non-containers
    fill_ml: 282.0          # optional, liquid volume
    video: video.avi        # optional when the folder holds exactly one video
    source: recorded        # recorded | simulated | probe
    pose: {x_px: 0, y_px: 0, tilt_deg: 0, scale: 1}            # optional, as known
    lighting: {level: 1, gradient: 0, gradient_deg: 0, flicker: 0}  # optional
    geometry:               # optional manual annotation, as the paper did; else automatic
      center_xy: [320.0, 240.0]   # p, px
      axis_xy: [0.0, 1.0]         # a
      roi_xywh: [250, 160, 140, 160]

A run folder written by ``palpate probe`` (``records.jsonl`` and the
windows' files, see :mod:`palpate.policy.loop.records`) is a trial too when
a ``labels.yaml`` is added to it; ``period_frames``, ``fps`` and ``video``
may then be left out: the frames, period and gain are those of the run's
last accepted window (:func:`read_probe_window`; the period the loop
analysed it at, from the window's metadata).

:func:`generate_dataset` builds a design of :mod:`palpate.policy.trials.designs`
from the simulator (the paper's Sect. VI-B experiment, 59 videos, or a
balanced one with every object in the same number of trials); it writes
each video first and its metadata ``video.yaml`` last (atomically), so a
folder with labels is complete and an interrupted generation resumes where
it stopped.

In a clip's metadata the trial's labels map as: ``labels.object``,
``labels.trial``, ``labels.take``, ``labels.fill_index``,
``labels.fill_ml``; ``period_frames`` (or ``period_s``) and ``fps``;
``video``; ``source``; ``stimulus.amplitude_mm``; ``geometry`` (the
annotation); ``extra.pose``, ``extra.lighting``, ``extra.seed``,
``extra.drive_stiffness_n_per_mm``; ``notes``.
"""

from __future__ import annotations

import logging
import math
import os
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from palpate.errors import UserError
from palpate.atomic import atomic_write_text
from palpate.config import ConfigError, Validated, load_config
from palpate.jsonable import to_plain
from palpate.policy.loop.records import RECORDS_FILE, read_run
from palpate.policy.loop.recording import read_window
from palpate.sensing.clip_meta import (
    ClipGeometry,
    ClipLabels,
    ClipMeta,
    ClipStimulus,
    is_clip_meta,
    meta_path_for,
    read_clip_meta,
    write_clip_meta,
)
from palpate.policy.trials.designs import DEFAULT_BALANCED_TRIALS, DESIGNS, PAPER_DESIGN, paper_row

__all__ = [
    "LABELS_FILE",
    "VIDEO_SUFFIXES",
    "PAPER_OBJECTS",
    "Pose",
    "Lighting",
    "Geometry",
    "TrialLabels",
    "Trial",
    "GenerationSettings",
    "discover_trials",
    "load_trial",
    "read_probe_window",
    "load_labels",
    "write_labels",
    "labels_from_clip",
    "trial_clip_meta",
    "labels_file",
    "generate_dataset",
    "planned_trials",
]

log = logging.getLogger(__name__)

LABELS_FILE = "labels.yaml"
#: the video file name of a generated trial (its metadata is ``video.yaml``)
GENERATED_VIDEO = "video.avi"
#: file suffixes taken for videos when ``labels.video`` is not given
VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov", ".m4v")
#: the seven object types of the paper's Sect. VI-B
PAPER_OBJECTS = tuple(row.object for row in PAPER_DESIGN)


@dataclass(frozen=True)
class Pose(Validated):
    """Where the object sits in the image, relative to a centred, upright view.

    Attributes
    ----------
    x_px, y_px : float
        Offset of the object centre from the image centre, px (+x right, +y down).
    tilt_deg : float
        Rotation of the squeeze axis on screen, degrees counter-clockwise.
    scale : float
        Apparent size relative to the nominal (camera distance).
    """

    x_px: float = 0.0
    y_px: float = 0.0
    tilt_deg: float = field(default=0.0, metadata={"ge": -90, "le": 90})
    scale: float = field(default=1.0, metadata={"gt": 0.1, "le": 10})


@dataclass(frozen=True)
class Lighting(Validated):
    """Illumination of the scene (multiplicative on the grey levels).

    Attributes
    ----------
    level : float
        Overall brightness factor.
    gradient : float
        Relative brightness change across the image width (0: uniform;
        0.4: one side 20 % darker, the other 20 % brighter).
    gradient_deg : float
        Direction of the gradient, degrees counter-clockwise from +x.
    flicker : float
        Relative amplitude of a mains flicker (100 Hz, aliased by the frame
        rate; not periodic at the stimulus).
    """

    level: float = field(default=1.0, metadata={"gt": 0, "le": 10})
    gradient: float = field(default=0.0, metadata={"ge": 0, "le": 2})
    gradient_deg: float = 0.0
    flicker: float = field(default=0.0, metadata={"ge": 0, "le": 0.5})


@dataclass(frozen=True)
class Geometry(Validated):
    """A manual annotation of where to measure (the paper's protocol, Sect. VI).

    Any field left out is estimated automatically by the analysis.

    Attributes
    ----------
    center_xy : tuple of float, optional
        Centre of compression p, (x, y) px.
    axis_xy : tuple of float, optional
        Axis of compression a, (x, y), any length.
    roi_xywh : tuple of int, optional
        Region of the object, (x, y, width, height) px.
    """

    center_xy: tuple[float, float] | None = None
    axis_xy: tuple[float, float] | None = None
    roi_xywh: tuple[int, int, int, int] | None = None

    def __post_init__(self) -> None:
        if self.roi_xywh is not None and min(self.roi_xywh[2:]) < 4:
            raise UserError(f"roi_xywh: width and height must be >= 4 px, got {self.roi_xywh}")
        if self.axis_xy is not None and math.hypot(*self.axis_xy) == 0:
            raise UserError("axis_xy: must not be zero")


@dataclass(frozen=True)
class TrialLabels(Validated):
    """Schema of a trial's ``labels.yaml`` (see the module docstring)."""

    object: str
    trial: int
    take: int | None = field(default=None, metadata={"ge": 1})
    period_frames: float | None = field(default=None, metadata={"gt": 2})
    fps: float | None = field(default=None, metadata={"gt": 0})
    fill_index: int | None = field(default=None, metadata={"ge": 0})
    fill_ml: float | None = field(default=None, metadata={"ge": 0})
    video: str | None = None
    source: str = field(default="recorded", metadata={"choices": ("recorded", "simulated", "probe")})
    amplitude_mm: float | None = field(default=None, metadata={"gt": 0})
    drive_stiffness_n_per_mm: float | None = field(default=None, metadata={"gt": 0})
    seed: int | None = None
    pose: Pose = field(default_factory=Pose)
    lighting: Lighting = field(default_factory=Lighting)
    geometry: Geometry = field(default_factory=Geometry)
    notes: str = ""

    def __post_init__(self) -> None:
        if not self.object.strip():
            raise UserError("object: must not be empty")


@dataclass(frozen=True)
class Trial:
    """One trial found on disk.

    Attributes
    ----------
    trial_id : str
        Folder relative to the dataset root, with ``/`` separators.
    folder : Path
    video : Path
        The video file, or the run folder itself for a probe run.
    labels : TrialLabels
    """

    trial_id: str
    folder: Path
    video: Path
    labels: TrialLabels
    labels_path: Path | None = None  #: the file the labels came from (``labels.yaml`` or the clip's metadata)

    @property
    def is_probe_run(self) -> bool:
        """Whether the trial is a ``palpate probe`` run folder."""
        return self.video.is_dir()


def load_labels(path: Path) -> TrialLabels:
    """Read and validate one ``labels.yaml``; ConfigError names key, file and line."""
    return load_config(path, TrialLabels)


def _without_none(value: object) -> object:
    if isinstance(value, dict):
        kept = {k: _without_none(v) for k, v in value.items() if v is not None and v != ""}
        return {k: v for k, v in kept.items() if v != {}}
    if isinstance(value, (list, tuple)):
        return [_without_none(v) for v in value]
    return value


def write_labels(folder: Path, labels: TrialLabels) -> Path:
    """Write ``folder/labels.yaml`` atomically (None values omitted)."""
    plain = _without_none(to_plain(labels))
    path = folder / LABELS_FILE
    atomic_write_text(path, yaml.safe_dump(plain, sort_keys=False))
    return path


def labels_from_clip(meta: ClipMeta, path: Path) -> TrialLabels:
    """A trial's labels from a clip's metadata (read from ``path``; the mapping is in the module docstring).

    Raises
    ------
    ConfigError
        When the metadata lacks the object or trial, or a value is out of range (naming ``path``).
    """
    if not _labelled(meta):
        raise ConfigError(f"{path}: labels.object and labels.trial are required for a trial")
    extra = meta.extra
    g = meta.geometry
    source = {"simulated": "simulated", "probe": "probe"}.get(meta.source, "recorded")
    try:
        return TrialLabels(
            object=meta.labels.object,
            trial=meta.labels.trial,
            take=meta.labels.take,
            period_frames=meta.stimulus_period_frames,
            fps=meta.fps,
            fill_index=meta.labels.fill_index,
            fill_ml=meta.labels.fill_ml,
            video=meta.video,
            source=source,
            amplitude_mm=meta.stimulus.amplitude_mm or None,
            drive_stiffness_n_per_mm=extra.get("drive_stiffness_n_per_mm"),
            seed=extra.get("seed"),
            pose=Pose(**(extra.get("pose") or {})),
            lighting=Lighting(**(extra.get("lighting") or {})),
            geometry=Geometry(center_xy=g.center_xy, axis_xy=g.axis_xy, roi_xywh=g.roi_xywh),
            notes=meta.notes,
        )
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{path}: not the labels of a trial ({str(exc).splitlines()[0]})") from None


def _labelled(meta: ClipMeta) -> bool:
    return bool(meta.labels.object) and meta.labels.trial is not None


def labels_file(folder: str | os.PathLike) -> Path | None:
    """The file holding a trial folder's labels: ``labels.yaml``, else the one clip metadata file with labels.

    Raises
    ------
    ConfigError
        An invalid metadata file, or several clips with labels in one folder (one trial per folder).
    """
    folder = Path(folder)
    if (folder / LABELS_FILE).is_file():
        return folder / LABELS_FILE
    if (folder / RECORDS_FILE).is_file():
        return None  # a run's windows carry clip metadata but no labels: a run is labelled by labels.yaml
    labelled = [p for p in sorted(folder.glob("*.yaml")) if is_clip_meta(p) and _labelled(read_clip_meta(p))]
    if len(labelled) > 1:
        raise ConfigError(f"{folder}: several labelled clips ({', '.join(p.name for p in labelled)}); "
                          "a trial folder holds one")
    return labelled[0] if labelled else None


def _is_hidden(path: Path, root: Path) -> bool:
    return any(part.startswith((".", "_")) for part in path.relative_to(root).parts)


def _videos_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES)


def _trial_video(folder: Path, labels: TrialLabels, labels_path: Path) -> Path:
    if (folder / RECORDS_FILE).is_file() and labels.video is None:
        return folder
    if labels.period_frames is None or labels.fps is None:
        raise ConfigError(f"{labels_path}: period_frames and fps are required for a video trial")
    if labels.video is not None:
        video = (folder / labels.video).resolve()
        if not video.is_file():
            raise ConfigError(f"{labels_path}: video: {labels.video} does not exist in {folder}")
        return video
    videos = _videos_in(folder)
    if not videos:
        raise ConfigError(f"{labels_path}: no video in {folder} (suffixes {', '.join(VIDEO_SUFFIXES)})")
    if len(videos) > 1:
        names = ", ".join(v.name for v in videos)
        raise ConfigError(f"{labels_path}: several videos in {folder} ({names}); name one with `video:`")
    return videos[0]


def load_trial(folder: str | os.PathLike, root: str | os.PathLike | None = None) -> Trial:
    """The trial in ``folder`` (its id is the path relative to ``root``, default the folder name).

    Raises
    ------
    ConfigError
        Missing or invalid ``labels.yaml``, no video or several.
    """
    folder = Path(folder)
    labels_path = labels_file(folder)
    if labels_path is None:
        raise ConfigError(f"{folder}: no {LABELS_FILE} (nor a clip metadata file with labels)")
    trial_id = folder.relative_to(root).as_posix() if root is not None else folder.name
    if labels_path.name == LABELS_FILE:
        labels = load_labels(labels_path)
        return Trial(trial_id, folder, _trial_video(folder, labels, labels_path), labels, labels_path)
    labels = labels_from_clip(read_clip_meta(labels_path), labels_path)
    if labels.period_frames is None or labels.fps is None:
        raise ConfigError(f"{labels_path}: period_frames (or period_s) and fps are required for a video trial")
    video = folder / (labels.video or "")
    if not labels.video or not video.is_file():
        raise ConfigError(f"{labels_path}: video: {labels.video} does not exist in {folder}")
    return Trial(trial_id, folder, video.resolve(), labels, labels_path)


def discover_trials(root: str | os.PathLike) -> list[Trial]:
    """All trials under ``root``, sorted by trial id.

    Raises
    ------
    ValueError
        ``root`` missing or not a folder, no trials in it, a folder with
        videos but no ``labels.yaml`` (a mixed-up dataset), ``root``
        itself being a trial, or two trials with the same object, fill
        level and trial number.
    ConfigError
        A ``labels.yaml`` with missing or invalid keys (file and line named).
    """
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: dataset folder does not exist")
    if (root / LABELS_FILE).exists() or labels_file(root) is not None:
        raise UserError(f"{root} is a single trial (it holds {LABELS_FILE} or a labelled clip); "
                        "give the dataset folder above it")
    trials: list[Trial] = []
    unlabelled: list[str] = []
    for dirpath, dirnames, _ in os.walk(root):
        folder = Path(dirpath)
        dirnames[:] = sorted(d for d in dirnames if not d.startswith((".", "_")))
        if folder == root or _is_hidden(folder, root):
            continue
        if labels_file(folder) is None:
            if _videos_in(folder) or (folder / RECORDS_FILE).is_file():
                unlabelled.append(folder.relative_to(root).as_posix())
            continue
        trials.append(load_trial(folder, root))
    if unlabelled:
        shown = ", ".join(unlabelled[:3]) + (" ..." if len(unlabelled) > 3 else "")
        raise UserError(f"{root}: {len(unlabelled)} folder(s) hold a video or run but no {LABELS_FILE}: {shown} "
                         "(label them with a labels.yaml or a labels section in the clip's metadata, or finish an "
                         "interrupted `palpate dataset generate` by running it again)")
    if not trials:
        raise UserError(f"{root}: no trials found (expected sub-folders with a video and {LABELS_FILE})")
    seen: dict[tuple, str] = {}
    for t in trials:
        key = (t.labels.object, t.labels.fill_index, t.labels.trial, t.labels.take)
        if key in seen:
            take = "" if key[3] is None else f", take {key[3]}"
            raise UserError(
                f"{root}: trials {seen[key]} and {t.trial_id} both claim object {key[0]}, "
                f"fill {key[1]}, trial {key[2]}{take}"
            )
        seen[key] = t.trial_id
    return sorted(trials, key=lambda t: t.trial_id)


@dataclass(frozen=True)
class ProbeWindow:
    """The window of a probe run used as its trial.

    Attributes
    ----------
    frames : ndarray, shape (n, rows, cols), float32
    period_frames : float
    fps : float
        From the frame timestamps, Hz.
    gain : float or None
        Motion gain of the window's last analysis.
    summary : dict or None
        That analysis' summary, as the run recorded it.
    index : int
        Window number.
    """

    frames: np.ndarray
    period_frames: float
    fps: float
    gain: float | None
    summary: dict | None
    index: int


def read_probe_window(run_dir: str | os.PathLike) -> ProbeWindow:
    """The last accepted window of a ``palpate probe`` run (else its last recorded window).

    Raises
    ------
    ValueError
        Not a run folder, or no window with frames in it.
    """
    run = read_run(run_dir)
    windows = [e for e in run.of("window") if e.get("file")]
    if not windows:
        raise UserError(f"{run_dir}: the run recorded no window with frames")
    accepted = [w for w in windows if w.get("trials") and w["trials"][-1].get("action") == "enough"]
    chosen = (accepted or windows)[-1]
    rec = read_window(run.path, chosen["file"])
    frames = rec.grey_frames
    t = np.asarray(rec.frame_t, dtype=float)
    if frames.ndim != 3 or frames.shape[0] < 3 or t.size != frames.shape[0]:
        raise UserError(f"{run_dir}/{chosen['file']}: no usable frames (shape {frames.shape})")
    fps = 1.0 / float(np.median(np.diff(t)))
    last = chosen["trials"][-1] if chosen.get("trials") else {}
    period = rec.clip.stimulus_period_frames if rec.clip is not None else None  # the period the loop analysed at
    return ProbeWindow(
        frames=frames,
        period_frames=float(period) if period else float(chosen["period_s"]) * fps,
        fps=fps,
        gain=last.get("gain"),
        summary=last.get("analysis"),
        index=int(chosen.get("index", -1)),
    )


# --------------------------------------------------------------------------- generation


@dataclass(frozen=True)
class GenerationSettings(Validated):
    """The simulated design (defaults: the paper's Table I clip at 640x480).

    Attributes
    ----------
    objects : tuple of str
        Catalogue names.
    design : {"balanced", "paper"}
        Which videos (:mod:`palpate.policy.trials.designs`): ``paper``, seed
        000's Sect. VI-B counts per type (59 videos of the seven types;
        ``palpate dataset generate``'s default), or ``balanced`` (default
        here, so existing callers keep their designs), every object at every
        fill level in ``trials`` trials.
    trials : int, optional
        Balanced design: repetitions of every object at every fill level
        (default 2).  The paper design fixes them per type, so it takes none.
    seed : int
        Base seed; each trial's pose, lighting and noise derive from it and
        the trial's name, so a trial is the same whatever else is generated.
    size : tuple of int
        (width, height) in px.
    n_frames : int
    period_frames : float
        Stimulus period; 243/16 frames as in Table I.
    fps : float
    amplitude_mm : float
        Nominal travel of the gripper drive; each trial varies it by
        ``amplitude_jitter``.
    drive_stiffness_n_per_mm : float or None
        Series stiffness between drive and jaws, N/mm: a stiff object takes
        a smaller share of the travel than a soft one (as a compliant robot
        gripper squeezes); None imposes the travel on every object.
    amplitude_jitter, position_jitter, tilt_range_deg, scale_range, level_range,
    gradient_max, flicker_max : float
        Ranges of the per-trial variation (uniform): relative amplitude
        change; offset as a fraction of the image size; tilt in degrees;
        (min, max) scale and brightness; gradient and flicker as in
        :class:`Lighting`.
    noise_sigma : float
        Camera noise, grey levels.
    frame_fill : float
        Share of the frame the object spans at scale 1.
    roi_margin : float
        The annotated ROI is the object's bounding box shrunk by this share
        of its size on each side (clear of the jaws and the background).
    annotate : bool
        Write the true p, a and ROI into the labels (the paper's manual
        annotation); False leaves them to the automatic estimates.
    """

    objects: tuple[str, ...] = PAPER_OBJECTS
    design: str = field(default="balanced", metadata={"choices": DESIGNS})
    trials: int | None = field(default=None, metadata={"ge": 1, "le": 1000})
    seed: int = 0
    size: tuple[int, int] = field(default=(640, 480), metadata={"ge": 16, "le": 4096})
    n_frames: int = field(default=243, metadata={"ge": 3, "le": 100_000})
    period_frames: float = 243 / 16
    fps: float = 60.0
    amplitude_mm: float = 3.0
    drive_stiffness_n_per_mm: float | None = None
    amplitude_jitter: float = 0.15
    position_jitter: float = 0.06
    tilt_range_deg: float = 10.0
    scale_range: tuple[float, float] = (0.85, 1.15)
    level_range: tuple[float, float] = (0.7, 1.3)
    gradient_max: float = 0.4
    flicker_max: float = 0.02
    noise_sigma: float = 2.0
    frame_fill: float = 0.5
    roi_margin: float = 0.1
    annotate: bool = True

    def __post_init__(self) -> None:  # types and ranges are checked first, from the metadata (Validated)
        if self.design == "paper" and self.trials is not None:
            raise UserError("trials: the paper design fixes the trials per type (two for C1-C3, one for the "
                            "others); repeat every object with the balanced design")
        if self.n_frames < 3 * self.period_frames:
            raise UserError(
                f"{self.n_frames} frames hold fewer than three periods of {self.period_frames:.2f} frames"
            )


@dataclass(frozen=True)
class PlannedTrial:
    """One trial of the design before it is rendered (``take`` None: the only video of its trial)."""

    trial_id: str
    object: str
    fill_index: int | None
    trial: int
    take: int | None = None


def _repetitions(settings: GenerationSettings, name: str, spec) -> tuple[int, int]:
    """(trials, takes) of object ``name`` in the design; the paper's levels checked against the catalogue."""
    if settings.design != "paper":
        return (DEFAULT_BALANCED_TRIALS if settings.trials is None else settings.trials), 1
    row = paper_row(name)
    if row.fill_levels != spec.fill_levels:
        raise UserError(f"object {name}: the catalogue has {spec.fill_levels} fill levels, "
                        f"the paper's design {row.fill_levels}")
    return row.trials, row.takes


def planned_trials(settings: GenerationSettings, catalogue: dict) -> list[PlannedTrial]:
    """Every (object, fill level, trial, take) of the design, in a stable order.

    Trial ids are ``{object}[_fill{level}]_trial{trial}[_take{take}]``; the
    take is named only where a trial holds several videos (the paper's T1).
    """
    plan = []
    for name in settings.objects:
        if name not in catalogue:
            raise UserError(f"unknown object {name!r} (known: {', '.join(catalogue)})")
        spec = catalogue[name]
        trials, takes = _repetitions(settings, name, spec)
        levels: Iterable[int | None] = range(spec.fill_levels) if spec.is_container else [None]
        for level in levels:
            for trial in range(1, trials + 1):
                for take in range(1, takes + 1):
                    fill = "" if level is None else f"_fill{level}"
                    suffix, number = (f"_take{take}", take) if takes > 1 else ("", None)
                    plan.append(PlannedTrial(f"{name}{fill}_trial{trial}{suffix}", name, level, trial, number))
    return plan


def _trial_rng(settings: GenerationSettings, trial_id: str) -> np.random.Generator:
    return np.random.default_rng([settings.seed, zlib.crc32(trial_id.encode("utf-8"))])


def draw_conditions(settings: GenerationSettings, trial_id: str) -> tuple[Pose, Lighting, float, int]:
    """Pose, lighting, amplitude (mm) and noise seed of one trial (deterministic)."""
    rng = _trial_rng(settings, trial_id)
    width, height = settings.size
    pose = Pose(
        x_px=float(rng.uniform(-1, 1) * settings.position_jitter * width),
        y_px=float(rng.uniform(-1, 1) * settings.position_jitter * height),
        tilt_deg=float(rng.uniform(-1, 1) * settings.tilt_range_deg),
        scale=float(rng.uniform(*settings.scale_range)),
    )
    lighting = Lighting(
        level=float(rng.uniform(*settings.level_range)),
        gradient=float(rng.uniform(0, settings.gradient_max)),
        gradient_deg=float(rng.uniform(0, 360)),
        flicker=float(rng.uniform(0, settings.flicker_max)),
    )
    amplitude = settings.amplitude_mm * float(1 + rng.uniform(-1, 1) * settings.amplitude_jitter)
    return pose, lighting, amplitude, int(rng.integers(0, 2**31 - 1))


def object_roi(mask: np.ndarray, margin: float) -> tuple[int, int, int, int]:
    """Bounding box ``(x, y, w, h)`` px of a mask ``(rows, cols)`` shrunk by ``margin`` of its size per side."""
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        raise ValueError("the object mask is empty")
    x0, x1, y0, y1 = int(cols.min()), int(cols.max()) + 1, int(rows.min()), int(rows.max()) + 1
    dx, dy = int(round(margin * (x1 - x0))), int(round(margin * (y1 - y0)))
    return (x0 + dx, y0 + dy, max(4, x1 - x0 - 2 * dx), max(4, y1 - y0 - 2 * dy))


def generate_dataset(
    out: str | os.PathLike,
    settings: GenerationSettings,
    *,
    force: bool = False,
    progress: Callable[[int, int, str, bool], None] | None = None,
) -> list[Path]:
    """Render the design into ``out`` (one folder per trial).

    Parameters
    ----------
    out : path-like
        Dataset folder (created).  Trials already complete (``labels.yaml``
        present) are kept unless ``force``.
    settings : GenerationSettings
    force : bool
        Re-render trials that exist.
    progress : callable, optional
        ``progress(done, total, trial_id, skipped)`` after each trial.

    Returns
    -------
    list of Path
        The trial folders of the design, in order.
    """
    from palpate.mocks.render import render_clip
    from palpate.mocks.catalogue import load_catalogue
    from palpate.sensing.video_writer import write_video

    catalogue = load_catalogue()
    plan = planned_trials(settings, catalogue)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    folders = []
    for done, item in enumerate(plan, start=1):
        folder = out / item.trial_id
        folders.append(folder)
        meta_path = meta_path_for(folder / GENERATED_VIDEO)
        if ((folder / LABELS_FILE).is_file() or is_clip_meta(meta_path)) and not force:
            if progress:
                progress(done, len(plan), item.trial_id, True)
            continue
        folder.mkdir(exist_ok=True)
        (folder / LABELS_FILE).unlink(missing_ok=True)  # the folder is incomplete until its labels are back
        meta_path.unlink(missing_ok=True)
        spec = catalogue[item.object]
        pose, lighting, amplitude, seed = draw_conditions(settings, item.trial_id)
        clip = render_clip(
            spec,
            fill_index=item.fill_index,
            amplitude_mm=amplitude,
            period_frames=settings.period_frames,
            n_frames=settings.n_frames,
            size=settings.size,
            fps=settings.fps,
            noise_sigma=settings.noise_sigma,
            seed=seed,
            tilt_deg=pose.tilt_deg,
            center_offset_px=(pose.x_px, pose.y_px),
            frame_fill=settings.frame_fill * pose.scale,
            flicker=lighting.flicker,
            illumination_level=lighting.level,
            illumination_gradient=lighting.gradient,
            illumination_gradient_deg=lighting.gradient_deg,
            drive_stiffness_n_per_mm=settings.drive_stiffness_n_per_mm,
        )
        video_name = GENERATED_VIDEO
        write_video(folder / video_name, clip.video, settings.fps)
        labels = TrialLabels(
            object=item.object,
            trial=item.trial,
            take=item.take,
            period_frames=float(settings.period_frames),
            fps=float(settings.fps),
            fill_index=item.fill_index,
            fill_ml=None if item.fill_index is None else float(spec.fill_ml(item.fill_index)),
            video=video_name,
            source="simulated",
            amplitude_mm=float(amplitude),
            drive_stiffness_n_per_mm=settings.drive_stiffness_n_per_mm,
            seed=seed,
            pose=pose,
            lighting=lighting,
            geometry=Geometry(
                center_xy=(float(clip.center_xy[0]), float(clip.center_xy[1])),
                axis_xy=(float(clip.axis_xy[0]), float(clip.axis_xy[1])),
                roi_xywh=object_roi(clip.mask, settings.roi_margin),
            ) if settings.annotate else Geometry(),
        )
        truth = {"center_xy": [float(v) for v in clip.center_xy], "axis_xy": [float(v) for v in clip.axis_xy],
                 "px_per_mm": float(clip.px_per_mm), "bulge_ratio": float(clip.bulge_ratio)}
        finite_nu = clip.nu[np.isfinite(clip.nu)]
        truth["nu_median"] = float(np.median(finite_nu)) if finite_nu.size else None
        write_clip_meta(meta_path, trial_clip_meta(labels, size=settings.size, frames=len(clip.video),
                                                   truth=truth, design=settings.design))
        log.info("generated %s", item.trial_id)
        if progress:
            progress(done, len(plan), item.trial_id, False)
    return folders


def trial_clip_meta(labels: TrialLabels, *, size: tuple[int, int] | None = None, frames: int | None = None,
                    truth: dict | None = None, design: str | None = None) -> ClipMeta:
    """The clip metadata of a trial: its labels, period and fps, annotation, and (simulated) truth and conditions."""
    g = labels.geometry
    drive = labels.drive_stiffness_n_per_mm
    return ClipMeta(
        source="simulated" if labels.source == "simulated" else ("probe" if labels.source == "probe" else "recorded"),
        video=labels.video,
        frames=frames,
        fps=labels.fps,
        size=size,
        period_frames=labels.period_frames,
        stimulus=ClipStimulus(amplitude_mm=labels.amplitude_mm,
                              amplitude_is=None if labels.amplitude_mm is None else (
                                  "drive travel" if drive is not None else "compression")),
        labels=ClipLabels(object=labels.object, trial=labels.trial, take=labels.take,
                          fill_index=labels.fill_index, fill_ml=labels.fill_ml),
        geometry=ClipGeometry(center_xy=g.center_xy, axis_xy=g.axis_xy, roi_xywh=g.roi_xywh),
        truth=dict(truth or {}),
        files={"video": labels.video, "meta": meta_path_for(labels.video).name} if labels.video else {},
        extra={k: v for k, v in {
            "seed": labels.seed, "drive_stiffness_n_per_mm": drive, "pose": to_plain(labels.pose),
            "lighting": to_plain(labels.lighting), "design": design,
        }.items() if v is not None},
        notes=labels.notes,
    )


def select_objects(text: str, known: Sequence[str] = PAPER_OBJECTS) -> tuple[str, ...]:
    """``"all"`` -> the paper's seven; else a comma list of names."""
    if text.strip().lower() == "all":
        return tuple(known)
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise UserError("--objects: give 'all' or a comma-separated list of object names")
    return names

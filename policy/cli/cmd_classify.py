"""``palpate classify VIDEO|TRIAL|RUN --model FILE``: object class, probabilities and fill level."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from types import SimpleNamespace

from palpate.errors import UserError
from palpate.perception.features import classify_summary
from palpate.perception.pipeline import DEFAULT_ANALYSIS, AnalysisSettings, analyze_video
from palpate.config import load_config
from palpate.policy.trials.model_file import load_model_and_profile
from palpate.policy.trials.dataset import LABELS_FILE, labels_file, load_labels, load_trial, read_probe_window
from palpate.sensing.clip_meta import find_clip_meta, meta_path_for
from palpate.policy.loop.records import RECORDS_FILE
from palpate.sensing.video_file import read_video


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="a video file, a trial folder (video + its metadata or labels.yaml) or a "
                        "`palpate probe` run folder")
    parser.add_argument("--model", required=True, help="model.npz written by `palpate train`")
    parser.add_argument("--period-frames", type=float, default=None,
                        help="stimulus period in frames (default: the clip's metadata, labels.yaml or the run's)")
    parser.add_argument("--config", default=None, help="analysis settings YAML (default: built-in)")
    parser.add_argument("--auto-geometry", action="store_true", help="ignore p, a and ROI annotated in the clip's metadata or labels.yaml")
    parser.add_argument("--fps", type=float, default=None,
                        help="frame rate of a video, Hz (default: its metadata's, else the container's)")
    parser.add_argument("--strict", action="store_true",
                        help="a video with fewer frames than its container lists is an error (default: a warning)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _labels_for(path: Path):
    """What the input's metadata says: ``object``, ``period_frames``, ``fps``, ``geometry`` (None: nothing).

    A run folder: its ``labels.yaml``; a trial folder: its labels (``labels.yaml`` or the clip's
    metadata); a video: its clip metadata (``<clip>.yaml``, or an old ``labels.yaml``/``meta.yaml`` beside it).
    """
    if path.is_dir():
        if (path / RECORDS_FILE).is_file():
            return load_labels(path / LABELS_FILE) if (path / LABELS_FILE).is_file() else None
        return load_trial(path).labels if labels_file(path) is not None else None
    found = find_clip_meta(path) if path.is_file() else None
    if found is None:
        return None
    meta = found[0]
    return SimpleNamespace(object=meta.labels.object, period_frames=meta.stimulus_period_frames, fps=meta.fps,
                           geometry=meta.geometry)


def _geometry(labels, auto: bool) -> dict:
    """Annotated p, a and ROI from labels (keyword arguments of analyze_video); empty when none or ``auto``."""
    if labels is None or auto:
        return {}
    g = labels.geometry
    found = {"center_xy": g.center_xy, "axis_xy": g.axis_xy, "roi": g.roi_xywh}
    return found if any(v is not None for v in found.values()) else {}


def _summary(args: argparse.Namespace) -> tuple[dict, str]:
    """The analysis summary of the input and a description of where it came from."""
    path = Path(args.path)
    if not path.exists():
        raise UserError(f"{path}: no such file or folder")
    settings = load_config(args.config, AnalysisSettings) if args.config else DEFAULT_ANALYSIS
    labels = _labels_for(path)
    geometry = _geometry(labels, args.auto_geometry)
    if path.is_dir() and (path / RECORDS_FILE).is_file():
        window = read_probe_window(path)
        if window.summary is not None and not (args.config or args.period_frames or geometry):
            return window.summary, f"run window {window.index} (as analysed during the run)"
        period = args.period_frames or window.period_frames
        result = analyze_video(window.frames, period, settings, gain=window.gain, **geometry)
        return result.summary(), f"run window {window.index} (re-analysed)"
    if path.is_dir():
        if labels is None:
            raise UserError(f"{path}: a folder must hold a labelled clip or {LABELS_FILE} (a trial), or "
                            f"{RECORDS_FILE} (a probe run)")
        video_path = load_trial(path).video
    else:
        video_path = path
    period = args.period_frames or (labels.period_frames if labels else None)
    if period is None:
        raise UserError(f"{path}: stimulus period unknown (no {meta_path_for(video_path).name} or {LABELS_FILE} "
                        "beside the video names it): give --period-frames T")
    fps = args.fps if args.fps is not None else (labels.fps if labels and labels.fps else None)
    video, _ = read_video(video_path, fps=fps, strict=args.strict)
    return analyze_video(video, period, settings, **geometry).summary(), str(video_path)


def run(args: argparse.Namespace) -> int:
    model, profile = load_model_and_profile(args.model)
    summary, source = _summary(args)
    if not summary.get("periodic", True):
        raise UserError(f"{args.path}: no periodic motion at the stimulus period ({summary.get('note', '')}); "
                         "cannot classify")
    prediction = classify_summary(model, summary)
    label = prediction.labels[0]
    probabilities = dict(zip(prediction.classes, (float(p) for p in prediction.probabilities[0])))
    fill = float(prediction.fill[0])
    check = input_check(Path(args.path), model, profile, summary)
    for line in check.warnings + ([UNRELIABLE] if check.warnings else []):
        print(f"palpate classify: warning: {line}", file=sys.stderr)
    if args.json:
        print(json.dumps({"class": label, "probabilities": probabilities,
                          "fill_level": fill if math.isfinite(fill) else None, "source": source,
                          "nu": summary.get("nu"), "reliable": check.reliable,
                          "warnings": check.warnings + ([UNRELIABLE] if check.warnings else []),
                          "notes": check.notes, "feature_distance": check.distance,
                          "distance_threshold": check.threshold}))
        return 0
    print(f"{args.path}: {label} (p = {probabilities[label]:.2f}{'' if check.reliable else ', unreliable'})")
    ranked = sorted(probabilities.items(), key=lambda kv: -kv[1])
    print("probabilities: " + ", ".join(f"{c} {p:.2f}" for c, p in ranked)
          + ("" if check.reliable else " (unreliable: the input is unlike the training data, see the warnings)"))
    for note in check.notes:
        print(f"note: {note}")
    if math.isfinite(fill):
        print(f"fill level: {fill:.1f} (model range {model.fill_regressors[label].fill_range[0]:.0f}"
              f"..{model.fill_regressors[label].fill_range[1]:.0f})")
    print(f"from {source}")
    return 0


# --------------------------------------------------------------------------- is the input like the training data?

#: said whenever a warning is given: a linear model's softmax is near 1 for some class however far the input lies
UNRELIABLE = ("the probabilities are unreliable for this input: the model answers one of the classes it was "
              "trained on however unlike them the input is")


def input_frame_size(path: Path) -> tuple[int, int] | None:
    """The frame size ``(cols, rows)`` px of what ``classify`` reads at ``path`` (None: not known)."""
    from palpate.policy.trials.training_profile import clip_frame_size

    if path.is_dir() and (path / RECORDS_FILE).is_file():
        frames = read_probe_window(path).frames
        return (int(frames.shape[2]), int(frames.shape[1])) if frames.ndim >= 3 and frames.size else None
    size = clip_frame_size(path)
    if size is None:
        meta = _clip_meta(path)
        size = None if meta is None or meta.size is None else (int(meta.size[0]), int(meta.size[1]))
    return size


def _clip_meta(path: Path):
    from palpate.sensing.clip_meta import find_clip_meta

    try:
        found = find_clip_meta(path)
    except ValueError:  # an invalid metadata file: the analysis part reports it
        return None
    return None if found is None else found[0]


def input_object(path: Path) -> str | None:
    """The object type the input's labels name (``labels.yaml``, or the clip's metadata), None when unlabelled."""
    labels = _labels_for(path)
    if labels is not None and getattr(labels, "object", None):
        return str(labels.object)
    meta = _clip_meta(path) if path.is_file() else None
    labels = None if meta is None else getattr(meta, "labels", None)
    return None if labels is None or not labels.object else str(labels.object)


def input_check(path: Path, model, profile, summary: dict):
    """Compare the input at ``path`` (its analysis ``summary``) with what ``model`` was trained on.

    Returns
    -------
    palpate.policy.trials.training_profile.InputCheck
        Warnings (feature distance beyond the training spread, another
        frame size, an object type the model never saw) and notes (checks
        unavailable for a model file without a training profile).
    """
    from palpate.perception.features import feature_vector, flatten_summary
    from palpate.policy.trials.training_profile import check_input

    features = feature_vector(flatten_summary(summary), model.feature_names)
    size = input_frame_size(path) if profile is not None and profile.frame_sizes_px else None
    return check_input(profile, model.classes, features, frame_size_px=size, object_label=input_object(path))

"""Trained models on disk: parameters only, so loading cannot execute code.

One ``.npz`` archive of numeric arrays plus a JSON header stored as a
``uint8`` array.  It is read with ``allow_pickle=False`` and every entry's
dtype is checked, so a crafted file is refused, never run.  The header
carries the palpate version and the feature names; a mismatch with the
running palpate or with the expected features is refused with
:class:`~palpate.perception.errors.InputError` (one line, exit 2 on the
command line).

Nothing half-valid is returned: the header must hold exactly the known
fields with their types, the names must be distinct, every array must have
the shape the names imply (coefficients against features and classes) and
hold finite numbers only, and every scale must be positive; a model with a
NaN coefficient would otherwise classify everything with ``p = nan``.

A model file may also hold the training set's profile
(:class:`~palpate.policy.trials.training_profile.TrainingProfile`: per-class
feature means, the within-class covariance, the training frame sizes),
which ``palpate classify`` compares an input with: the header's optional
``training_profile`` entry and the arrays ``profile_*``.  A file without
it (written before profiles were stored) loads as before;
:func:`load_model_and_profile` then returns None for the profile.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from palpate.atomic import atomic_write_bytes
from palpate.perception.classification import FillRegressor, LinearModel, palpate_version
from palpate.perception.errors import InputError
from palpate.policy.trials.training_profile import TrainingProfile

__all__ = ["save_model", "load_model", "load_model_and_profile", "MODEL_FORMAT", "MODEL_FORMAT_VERSION"]

MODEL_FORMAT = "palpate-linear-model"
MODEL_FORMAT_VERSION = 1
_HEADER_KEY = "header_json"
_NUMERIC_KINDS = "fiu"
#: header fields a model file holds, and their JSON types
_HEADER_FIELDS = {
    "format": str,
    "format_version": int,
    "palpate_version": str,
    "kind": str,
    "feature_names": list,
    "classes": list,
    "fill_regressors": dict,
}
#: header fields a model file may hold (added after format version 1; a file without them still loads)
_OPTIONAL_HEADER_FIELDS = {"training_profile": dict}
#: fields of one fill regressor's header entry
_FILL_FIELDS = {"prefix": str, "intercept": (int, float), "fill_range": list}
#: fields of the training profile's header entry (its arrays are profile_class_means, _counts, _within_covariance)
_PROFILE_FIELDS = {"largest_training_distance": (int, float), "frame_sizes_px": list}
_PROFILE_ARRAYS = ("profile_class_means", "profile_class_counts", "profile_within_covariance")


def _model_arrays(model: LinearModel) -> tuple[dict, dict[str, np.ndarray]]:
    arrays = {
        "scaler_mean": model.scaler_mean,
        "scaler_scale": model.scaler_scale,
        "pca_mean": model.pca_mean,
        "pca_components": model.pca_components,
        "coef": model.coef,
        "intercept": model.intercept,
    }
    fill = {}
    for i, (cls, reg) in enumerate(sorted(model.fill_regressors.items())):
        prefix = f"fill{i}_"
        arrays[prefix + "mean"] = reg.mean
        arrays[prefix + "scale"] = reg.scale
        arrays[prefix + "coef"] = reg.coef
        fill[cls] = {"prefix": prefix, "intercept": reg.intercept, "fill_range": list(reg.fill_range)}
    header = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "palpate_version": model.palpate_version,
        "kind": model.kind,
        "feature_names": list(model.feature_names),
        "classes": list(model.classes),
        "fill_regressors": fill,
    }
    return header, {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}


def _profile_arrays(profile: TrainingProfile) -> tuple[dict, dict[str, np.ndarray]]:
    header = {"largest_training_distance": float(profile.largest_training_distance),
              "frame_sizes_px": [list(size) for size in profile.frame_sizes_px]}
    arrays = {"profile_class_means": profile.class_means, "profile_class_counts": profile.class_counts,
              "profile_within_covariance": profile.within_covariance}
    return header, {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}


def save_model(path: str | os.PathLike, model: LinearModel, *, profile: TrainingProfile | None = None) -> Path:
    """Write ``model`` as parameters only (``.npz``; written atomically).

    Parameters
    ----------
    path : path-like
    model : LinearModel
    profile : TrainingProfile, optional
        The training set's profile (its feature names and classes must be
        the model's), for the checks of ``palpate classify``.

    Returns
    -------
    Path
        The file written (``path`` with suffix ``.npz`` added when missing).
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    header, arrays = _model_arrays(model)
    if profile is not None:
        if profile.feature_names != tuple(model.feature_names) or profile.classes != tuple(model.classes):
            raise ValueError("save_model: the profile's features and classes must be the model's")
        header["training_profile"], more = _profile_arrays(profile)
        arrays.update(more)
    arrays[_HEADER_KEY] = np.frombuffer(json.dumps(header, indent=1).encode("utf-8"), dtype=np.uint8)
    return atomic_write_bytes(path, lambda fh: np.savez(fh, allow_pickle=False, **arrays))


def _read_archive(path: Path) -> dict[str, np.ndarray]:
    if not zipfile.is_zipfile(path):
        raise InputError(f"{path}: not a palpate model (expected an .npz archive of parameters)")
    arrays = {}
    try:
        with np.load(path, allow_pickle=False) as archive:
            for key in archive.files:
                arrays[key] = archive[key]
    except ValueError as exc:  # object arrays / pickled entries are refused by numpy
        raise InputError(f"{path}: refused: the model file holds pickled or object data ({exc})") from None
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{path}: cannot read model ({exc})") from None
    for key, value in arrays.items():
        if value.dtype.kind not in _NUMERIC_KINDS:
            raise InputError(f"{path}: refused: entry {key!r} has dtype {value.dtype} (numbers only)")
    return arrays


def _expect(cond: bool, path: Path, what: str) -> None:
    if not cond:
        raise InputError(f"{path}: corrupt model: {what}")


def _check_header(header: dict, path: Path) -> None:
    """Exactly the known fields, each of its JSON type (after format and version were checked)."""
    unknown = sorted(set(header) - set(_HEADER_FIELDS) - set(_OPTIONAL_HEADER_FIELDS))
    _expect(not unknown, path, f"unknown header fields {unknown}")
    for key, kind in _OPTIONAL_HEADER_FIELDS.items():
        _expect(key not in header or isinstance(header[key], kind), path,
                f"header field {key!r} is not a {kind.__name__}")
    for key, kind in _HEADER_FIELDS.items():
        _expect(key in header, path, f"header field {key!r} is missing")
        _expect(isinstance(header[key], kind) and not isinstance(header[key], bool), path,
                f"header field {key!r} is not a {kind.__name__}")
    for cls, spec in header["fill_regressors"].items():
        _expect(isinstance(spec, dict) and set(spec) == set(_FILL_FIELDS), path,
                f"fill regressor {cls!r} does not hold exactly {sorted(_FILL_FIELDS)}")
        for key, kind in _FILL_FIELDS.items():
            _expect(isinstance(spec[key], kind) and not isinstance(spec[key], bool), path,
                    f"fill regressor {cls!r}: {key} has the wrong type")


def _check_numbers(model: LinearModel, path: Path) -> None:
    """Finite numbers everywhere and positive scales: what a NaN would otherwise turn into ``p = nan``."""
    arrays = {"scaler_mean": model.scaler_mean, "scaler_scale": model.scaler_scale, "pca_mean": model.pca_mean,
              "pca_components": model.pca_components, "coef": model.coef, "intercept": model.intercept}
    for cls, reg in model.fill_regressors.items():
        arrays.update({f"fill regressor {cls} mean": reg.mean, f"fill regressor {cls} scale": reg.scale,
                       f"fill regressor {cls} coef": reg.coef,
                       f"fill regressor {cls} intercept": np.asarray(reg.intercept),
                       f"fill regressor {cls} fill_range": np.asarray(reg.fill_range)})
    for name, values in arrays.items():
        bad = int(np.count_nonzero(~np.isfinite(values)))
        _expect(bad == 0, path, f"{name} holds {bad} NaN or infinite value{'s' if bad > 1 else ''}")
    scales = {"scaler_scale": model.scaler_scale}
    scales.update({f"fill regressor {cls} scale": reg.scale for cls, reg in model.fill_regressors.items()})
    for name, values in scales.items():
        _expect(bool(np.all(values > 0)), path, f"{name} must be > 0 (features are divided by it)")
    for cls, reg in model.fill_regressors.items():
        _expect(reg.fill_range[0] <= reg.fill_range[1], path, f"fill regressor {cls}: fill_range is reversed")


def _read_profile(header: dict, arrays: dict[str, np.ndarray], model: LinearModel, path: Path) -> TrainingProfile | None:
    """The training profile a model file holds (None: none), checked as strictly as the model."""
    spec = header.get("training_profile")
    if spec is None:
        return None
    _expect(set(spec) == set(_PROFILE_FIELDS), path, f"training_profile does not hold exactly {sorted(_PROFILE_FIELDS)}")
    for key, kind in _PROFILE_FIELDS.items():
        _expect(isinstance(spec[key], kind) and not isinstance(spec[key], bool), path,
                f"training_profile: {key} has the wrong type")
    d, c = len(model.feature_names), len(model.classes)
    for key, shape in zip(_PROFILE_ARRAYS, ((c, d), (c,), (d, d))):
        _expect(key in arrays, path, f"training_profile: array {key} is missing")
        _expect(arrays[key].shape == shape, path, f"{key} has shape {arrays[key].shape}, expected {shape}")
        _expect(bool(np.all(np.isfinite(arrays[key]))), path, f"{key} holds NaN or infinite values")
    sizes = spec["frame_sizes_px"]
    _expect(all(isinstance(s, list) and len(s) == 2 and all(isinstance(v, int) and v > 0 for v in s) for s in sizes),
            path, "training_profile: frame_sizes_px must be [cols, rows] pairs of positive integers")
    cov = arrays["profile_within_covariance"]
    _expect(bool(np.allclose(cov, cov.T)), path, "profile_within_covariance is not symmetric")
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise InputError(f"{path}: corrupt model: profile_within_covariance is not positive definite") from None
    counts = arrays["profile_class_counts"]
    _expect(bool(np.all(counts >= 1)), path, "profile_class_counts must be >= 1")
    largest = float(spec["largest_training_distance"])
    _expect(math.isfinite(largest) and largest >= 0, path, "training_profile: largest_training_distance must be >= 0")
    return TrainingProfile(
        feature_names=tuple(model.feature_names), classes=tuple(model.classes),
        class_means=arrays["profile_class_means"], class_counts=counts.astype(np.int64), within_covariance=cov,
        largest_training_distance=largest, frame_sizes_px=tuple((int(a), int(b)) for a, b in sizes),
    )


def load_model(path: str | os.PathLike, *, feature_names: Sequence[str] | None = None) -> LinearModel:
    """Read a model written by :func:`save_model`, refusing anything else (its training profile is checked too).

    See :func:`load_model_and_profile` for the parameters and errors.
    """
    return load_model_and_profile(path, feature_names=feature_names)[0]


def load_model_and_profile(path: str | os.PathLike, *, feature_names: Sequence[str] | None = None
                           ) -> tuple[LinearModel, TrainingProfile | None]:
    """Read a model written by :func:`save_model` and its training profile, refusing anything else.

    Parameters
    ----------
    path : path-like
    feature_names : sequence of str, optional
        When given, the model's feature names must equal these.

    Returns
    -------
    model : LinearModel
    profile : TrainingProfile or None
        None for a file written without one (before profiles were stored).

    Raises
    ------
    InputError
        The file is not a model, holds pickled/object data, is corrupt
        (unknown or missing header fields, shapes that do not match the
        names, NaN or infinite numbers, scales <= 0; a training profile of
        the wrong shape or not positive definite), was written by another
        palpate version, or has other features.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: model file not found")
    arrays = _read_archive(path)
    _expect(_HEADER_KEY in arrays and arrays[_HEADER_KEY].dtype == np.uint8, path, "no header")
    try:
        header = json.loads(arrays.pop(_HEADER_KEY).tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise InputError(f"{path}: corrupt model: header is not JSON") from None
    _expect(isinstance(header, dict) and header.get("format") == MODEL_FORMAT, path, f"format is not {MODEL_FORMAT}")
    if header.get("format_version") != MODEL_FORMAT_VERSION:
        raise InputError(f"{path}: model format version {header.get('format_version')} is not {MODEL_FORMAT_VERSION}")
    version = palpate_version()
    if header.get("palpate_version") != version:
        raise InputError(
            f"{path}: model was trained by palpate {header.get('palpate_version')}, this is palpate {version}; "
            "retrain it with `palpate train`"
        )
    _check_header(header, path)
    names = tuple(header["feature_names"])
    classes = tuple(header["classes"])
    _expect(all(isinstance(n, str) and n for n in names + classes), path, "names are not non-empty strings")
    _expect(len(names) >= 1 and len(set(names)) == len(names), path, f"feature names {list(names)} are not distinct")
    _expect(len(classes) >= 2 and len(set(classes)) == len(classes), path,
            f"classes {list(classes)} are not two or more distinct names")
    if feature_names is not None and tuple(feature_names) != names:
        raise InputError(f"{path}: model features {list(names)} differ from the expected {list(feature_names)}")
    d, c = len(names), len(classes)
    try:
        pcs = arrays["pca_components"]
        _expect(pcs.ndim == 2 and 1 <= pcs.shape[0] <= d, path,
                f"pca_components has shape {pcs.shape}, expected (k, {d}) with 1 <= k <= {d}")
        k = pcs.shape[0]
        for key, shape in {
            "scaler_mean": (d,),
            "scaler_scale": (d,),
            "pca_mean": (d,),
            "pca_components": (k, d),
            "coef": ((1 if c == 2 else c), k),
            "intercept": ((1 if c == 2 else c),),
        }.items():
            _expect(arrays[key].shape == shape, path, f"{key} has shape {arrays[key].shape}, expected {shape}")
        regressors = {}
        for cls, spec in dict(header.get("fill_regressors", {})).items():
            _expect(cls in classes, path, f"fill regressor for unknown class {cls!r}")
            p = spec["prefix"]
            parts = [arrays[p + "mean"], arrays[p + "scale"], arrays[p + "coef"]]
            _expect(all(a.shape == (d,) for a in parts), path, f"fill regressor {cls} has wrong shapes")
            lo, hi = (float(v) for v in spec["fill_range"])
            regressors[cls] = FillRegressor(*parts, intercept=float(spec["intercept"]), fill_range=(lo, hi))
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise InputError(f"{path}: corrupt model: {exc.__class__.__name__} {exc}") from None
    _expect(header.get("kind") in ("logistic", "lda"), path, f"unknown classifier kind {header.get('kind')!r}")
    model = LinearModel(
        feature_names=names,
        classes=classes,
        kind=header["kind"],
        scaler_mean=arrays["scaler_mean"],
        scaler_scale=arrays["scaler_scale"],
        pca_mean=arrays["pca_mean"],
        pca_components=pcs,
        coef=arrays["coef"],
        intercept=arrays["intercept"],
        fill_regressors=regressors,
        palpate_version=header["palpate_version"],
    )
    _check_numbers(model, path)
    return model, _read_profile(header, arrays, model, path)

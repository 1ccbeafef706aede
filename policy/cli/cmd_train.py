"""``palpate train TABLE``: classifier + fill regressors, grouped cross-validation, Figs. 10 and 11.

The model file also holds the training set's profile (per-class feature
means and spread, the training frame sizes) that ``palpate classify``
compares each input with.  A cross-validation over fewer than
:data:`MIN_TRUSTED_GROUPS` held-out groups is warned about (stderr,
``report.txt`` and ``report.json``'s ``warnings``): its accuracy is not
to be trusted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from palpate.errors import UserError
from palpate.perception.classification import (
    TrainingSettings,
    cross_validate,
    fit_model,
    pca_scores,
)
from palpate.policy.trials.designs import PAPER_FILL_OBJECT
from palpate.policy.trials.model_file import save_model
from palpate.policy.trials.training_profile import TrainingProfile, clip_frame_size
from palpate.perception.features import (
    DEFAULT_FEATURE_SET,
    FEATURE_SETS,
    NU_CYCLE_AVERAGED,
    NU_PER_FRAME,
    feature_matrix,
    standardized_by_default,
)
from palpate.policy.trials.batch import read_table
from palpate.policy.cli.figures_training import nu_against_fill, pca_scatter

#: kinds of the catalogue shown in the cups panel of Fig. 10
_CUP_KINDS = ("cup", "can")
#: fewest groups (trials, or videos of a single-trial class) a cross-validation holds out for its accuracy to be
#: trusted: with fewer, each fold leaves out a large share of the data and the folds are too few to show the spread
#: of the estimate (two groups give one train/test swap: 58 % on two classes is chance plus noise)
MIN_TRUSTED_GROUPS = 5
#: table columns that may hold a trial's frame size (cols, rows), px, in the order they are looked for
_SIZE_COLUMNS = (("frame_cols", "frame_rows"), ("size.0", "size.1"), ("frame_size_px.0", "frame_size_px.1"))
#: the forms of nu drawn in Fig. 11, with their table columns (read from the table whatever the feature set)
_NU_FORMS = {"per frame (eq. 7)": NU_PER_FRAME, "cycle-averaged": NU_CYCLE_AVERAGED}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("table", help="CSV table written by `palpate batch`")
    parser.add_argument("--out", default=None, help="output folder (default: <table folder>/training)")
    parser.add_argument("--features", default=DEFAULT_FEATURE_SET, choices=sorted(FEATURE_SETS),
                        help=f"feature set (default {DEFAULT_FEATURE_SET}; 'paper' = exactly the paper's four "
                             "per-frame normalized statistics; 'normalized' adds their cycle-averaged form)")
    parser.add_argument("--standardize", action=argparse.BooleanOptionalAction, default=None,
                        help="scale every feature to unit variance before the PCA (default: no for 'paper' and "
                             "'normalized', whose ratios share one unit, as in the paper; yes for the others)")
    parser.add_argument("--classifier", default="lda", choices=("lda", "logistic"),
                        help="linear discriminant analysis (default) or logistic regression")
    parser.add_argument("--pca-components", type=float, default=None,
                        help="components kept: a count, or a variance fraction in (0, 1) (default all)")
    parser.add_argument("--fill-object", default=None,
                        help=f"container shown in Fig. 11 (default {PAPER_FILL_OBJECT}, the paper's; else the one "
                             "whose nu tracks fill best)")


def _pca_components(value: float | None) -> int | float | None:
    if value is None:
        return None
    if 0 < value < 1:
        return float(value)
    if value >= 1 and float(value).is_integer():
        return int(value)
    raise UserError(f"--pca-components must be a count >= 1 or a fraction in (0, 1), got {value}")


def _usable_rows(rows: list[dict[str, str]], names: tuple[str, ...]) -> tuple[list[dict], list[str], np.ndarray]:
    """Rows with every feature, the ids and reasons of those left out, and the features matrix."""
    kept, excluded = [], []
    for row in rows:
        if row.get("error"):
            excluded.append(f"{row['trial_id']}: {row['error']}")
        elif row.get("periodic", "true").lower() != "true":
            excluded.append(f"{row['trial_id']}: no periodic motion detected")
        else:
            kept.append(row)
    if not kept:
        raise UserError("no trial of the table has statistics (every analysis failed)")
    x = feature_matrix(kept, names)
    finite = np.isfinite(x).all(axis=1)
    for row, ok in zip(kept, finite):
        if not ok:
            excluded.append(f"{row['trial_id']}: missing statistics")
    if not finite.any():
        raise UserError(f"no trial of the table has every feature of the set ({', '.join(names)})")
    return [r for r, ok in zip(kept, finite) if ok], excluded, x[finite]


def _fill(rows: list[dict]) -> np.ndarray:
    return np.array([float(r["fill_index"]) if r.get("fill_index") not in (None, "") else math.nan for r in rows])


def _panels(classes: list[str]) -> dict[str, list[str]] | None:
    """The paper's two panels of Fig. 10 (bottles and toy; cups) when the classes are catalogue objects."""
    from palpate.mocks.catalogue import load_catalogue

    catalogue = load_catalogue()
    if not all(c in catalogue for c in classes):
        return None
    cups = [c for c in classes if catalogue[c].kind in _CUP_KINDS]
    others = [c for c in classes if c not in cups]
    if not cups or not others:
        return None
    return {"(a) bottles and toys": others, "(b) cups": cups}


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(spearmanr(a, b).statistic)


def _nu_fill_spearman(rows: list[dict], labels: list[str], fill: np.ndarray) -> dict[str, dict[str, float]]:
    """Per container with two or more fill levels: Spearman's rho of each form of nu with the fill level.

    Empty when the table has no nu columns (a table not written by ``palpate batch``).
    """
    if not all(col in rows[0] for col in _NU_FORMS.values()):
        return {}
    nu = feature_matrix(rows, tuple(_NU_FORMS.values()))
    out = {}
    for cls in sorted(set(labels)):
        sel = np.array([lab == cls for lab in labels]) & np.isfinite(fill)
        if np.unique(fill[sel]).size >= 2:
            out[cls] = {col: _spearman(nu[sel, j], fill[sel]) for j, col in enumerate(_NU_FORMS.values())}
    return out


def _fill_object(rhos: dict[str, dict[str, float]], requested: str | None) -> tuple[str | None, str]:
    """The container of Fig. 11 and why it was chosen."""
    if requested is not None:
        if requested not in rhos:
            raise UserError(f"--fill-object {requested}: not a container with several fill levels "
                            f"(containers: {', '.join(sorted(rhos)) or 'none'})")
        return requested, "as asked"
    if PAPER_FILL_OBJECT in rhos:
        return PAPER_FILL_OBJECT, "the paper's Fig. 11 cup"
    finite = {k: v[NU_PER_FRAME] for k, v in rhos.items() if math.isfinite(v[NU_PER_FRAME])}
    if not finite:
        return None, "no container with several fill levels"
    best = max(finite, key=lambda k: abs(finite[k]))
    return best, f"no {PAPER_FILL_OBJECT} in the table: the container whose per-frame nu tracks fill best"


def _grouping_text(report) -> str:
    by_trial = [c for c, how in report.grouping.items() if how == "trials"]
    by_video = [c for c, how in report.grouping.items() if how == "videos"]
    parts = []
    if by_trial:
        parts.append(f"{', '.join(by_trial)} held out a whole trial at a time")
    if by_video:
        parts.append(f"{', '.join(by_video)} recorded in a single trial: cross-validated over videos within it "
                     "(one video held out at a time; its trial's other videos stay in the training)")
    return "; ".join(parts)


def group_warnings(report) -> list[str]:
    """Warnings about a cross-validation too small to trust (empty when it held out enough groups)."""
    if report.n_groups >= MIN_TRUSTED_GROUPS:
        return []
    chance = 100.0 / max(len(report.classes), 1)
    return [f"the cross-validation held out only {report.n_groups} group(s) in {report.n_splits} fold(s): the "
            f"accuracy {100 * report.accuracy:.0f} % is not trustworthy below {MIN_TRUSTED_GROUPS} groups "
            f"(chance is {chance:.0f} % for {len(report.classes)} classes); record more trials"]


def _row_frame_size(row: dict[str, str], root: Path) -> tuple[int, int] | None:
    """A table row's frame size: from its columns, else from its trial's video under ``root``."""
    for cols_key, rows_key in _SIZE_COLUMNS:
        try:
            cols, rows = int(float(row[cols_key])), int(float(row[rows_key]))
        except (KeyError, TypeError, ValueError):
            continue
        if cols > 0 and rows > 0:
            return cols, rows
    if not row.get("trial_id"):
        return None
    return clip_frame_size(root / row["trial_id"])


def training_frame_sizes(rows: list[dict[str, str]], table: Path) -> list[tuple[int, int]]:
    """The distinct frame sizes ``(cols, rows)`` of the trials of a table; empty when none is known.

    A size comes from the table's columns when it has them, else from the
    trial's video in the dataset the table sits in (``palpate batch``'s
    default ``DIR/table.csv``).  A table with some sizes unknown gives the
    ones known.
    """
    sizes = {_row_frame_size(row, table.parent) for row in rows}
    return sorted(s for s in sizes if s is not None)


def _report_text(report, excluded: list[str], names: tuple[str, ...], standardize: bool,
                 nu_rhos: dict[str, dict[str, float]], fill_object: str | None, fill_reason: str,
                 warnings: list[str] = ()) -> str:
    lines = [
        f"samples {report.n_samples}, cross-validation groups {report.n_groups}, folds {report.n_splits}",
        f"grouping: {_grouping_text(report)}",
        f"features: {', '.join(names)}",
        f"PCA on {'standardized' if standardize else 'raw (centred, unscaled)'} features",
        f"accuracy {100 * report.accuracy:.1f} %",
        "per class: " + ", ".join(f"{c} {100 * a:.0f} %" for c, a in report.per_class_accuracy.items()),
        "confusion (rows true, columns predicted): " + " ".join(report.classes),
    ]
    width = max(len(c) for c in report.classes)
    for cls, counts in zip(report.classes, report.confusion):
        lines.append(f"  {cls:>{width}} " + " ".join(f"{int(v):>3d}" for v in counts))
    for cls, err in report.fill_error.items():
        lines.append(f"fill {cls}: MAE {err['mae']:.2f} levels, RMSE {err['rmse']:.2f}, "
                     f"Spearman {err['spearman']:.2f} (n={err['n']})")
    for cls, corr in nu_rhos.items():
        lines.append(f"nu vs fill {cls}: Spearman {corr[NU_PER_FRAME]:.2f} (per-frame), "
                     f"{corr[NU_CYCLE_AVERAGED]:.2f} (cycle-averaged)")
    lines.append(f"Fig. 11 shows {fill_object} ({fill_reason})" if fill_object else f"no Fig. 11: {fill_reason}")
    if excluded:
        lines.append(f"left out {len(excluded)} trial(s): " + "; ".join(excluded))
    lines.extend(f"warning: {w}" for w in warnings)
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    table = Path(args.table)
    out = Path(args.out) if args.out else table.parent / "training"
    standardize = standardized_by_default(args.features) if args.standardize is None else bool(args.standardize)
    settings = TrainingSettings(classifier=args.classifier, pca_components=_pca_components(args.pca_components),
                                standardize=standardize)
    names = FEATURE_SETS[args.features]
    rows, excluded, x = _usable_rows(read_table(table), names)
    labels = [r["object"] for r in rows]
    groups = [r["trial"] for r in rows]
    fill = _fill(rows)
    nu_rhos = _nu_fill_spearman(rows, labels, fill)
    fill_object, fill_reason = _fill_object(nu_rhos, args.fill_object)
    out.mkdir(parents=True, exist_ok=True)

    # the figures first: they need no cross-validation, so a table that cannot be cross-validated still shows them
    scores, explained = pca_scores(x, standardize=standardize)
    pca_scatter(out / "fig10_pca.png", scores, labels, explained, _panels(sorted(set(labels))),
                title=f"PCA of the {args.features} features ({'standardized' if standardize else 'unstandardized'})")
    if fill_object is not None:
        sel = np.array([lab == fill_object for lab in labels]) & np.isfinite(fill)
        nu = feature_matrix([r for r, keep in zip(rows, sel) if keep], tuple(_NU_FORMS.values()))
        nu_against_fill(
            out / "fig11_nu_fill.png",
            fill[sel],
            {form: nu[:, j] for j, form in enumerate(_NU_FORMS)},
            np.array(groups)[sel],
            object_name=fill_object,
            spearman=nu_rhos[fill_object][NU_PER_FRAME],
        )

    report = cross_validate(x, labels, groups, feature_names=names, fill_levels=fill, settings=settings)
    model = fit_model(x, labels, feature_names=names, fill_levels=fill, settings=settings)
    sizes = training_frame_sizes(rows, table)
    profile = TrainingProfile.fit(x, labels, feature_names=names, classes=model.classes, frame_sizes_px=sizes)
    model_path = save_model(out / "model.npz", model, profile=profile)
    warnings = group_warnings(report)
    text = _report_text(report, excluded, names, standardize, nu_rhos, fill_object, fill_reason, warnings)
    (out / "report.txt").write_text(text, encoding="utf-8")
    plain = report.to_plain()
    plain.update({"features": list(names), "feature_set": args.features, "excluded": excluded,
                  "model": model_path.name,
                  "settings": {"classifier": settings.classifier, "pca_components": settings.pca_components,
                               "standardize": standardize},
                  "pca_explained_variance": explained.tolist(), "fill_object": fill_object,
                  "warnings": warnings, "training_frame_sizes_px": [list(s) for s in sizes],
                  "nu_fill_spearman": {k: {c: (None if math.isnan(v) else v) for c, v in d.items()}
                                       for k, d in nu_rhos.items()}})
    (out / "report.json").write_text(json.dumps(plain, indent=1), encoding="utf-8")
    print(text, end="")
    print(f"model {model_path}; figures and report in {out}")
    for warning in warnings:
        print(f"palpate train: warning: {warning}", file=sys.stderr)
    return 0

"""Benchmark: nu, p, a and the object mask of the default analysis on independent squeeze videos, against exact truth.

The videos are :mod:`palpate.mocks.photo_squeeze` (real photographs warped by
known analytic fields, a camera model; no code shared with palpate's own
renderer or with palpate.perception).  The matrix: peak deflection
{0.2, 0.4, 1, 3, 6} px x texture std {3, 6, 20} grey levels x read noise
{0, 1, 2, 3} grey levels x tilt {-20, 0, 12} deg x bulge {0, 0.3, 0.6}
(540 cells); textures and the three fields (affine, nonuniform, barrel) are
assigned to the cells by a seeded shuffle, so that each appears about equally
often and none follows one axis of the matrix.  Each cell is analysed by
``palpate.perception.analyze_video(video, period_frames)`` with automatic
geometry and the default settings, whatever they are at the time.

Two disjoint sets: ``--set tune`` (textures brick, grass, camera; seeds from
1000) for developing the estimator, ``--set report`` (gravel, coffee, rocket
and the Sintel frame when ../shared/data has it; seeds from 2000) for the
figures in the README.

Goals (issue 11): |nu - truth| <= 0.03 on >= 90 % of the cells and on every
cell with deflection >= 0.4 px and texture std >= 4; p within 5 px; a within
5 deg; mask IoU >= 0.8.

    .venv/bin/python bench/bench_accuracy.py [--set tune|report] [--quick] [--workers 2]
        [--size 240,320] [--out results.json] [--cells 0,17,200]
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import multiprocessing
import sys
import time
from dataclasses import replace
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from palpate.mocks.photo_squeeze import FIELDS, make_squeeze_clip
from palpate.mocks.photo_textures import DATA_PHOTOS, data_folder
from palpate.perception import DEFAULT_ANALYSIS, analyze_video

DEFLECTIONS_PX = (0.2, 0.4, 1.0, 3.0, 6.0)
TEXTURE_STDS = (3.0, 6.0, 20.0)
NOISES = (0.0, 1.0, 2.0, 3.0)
TILTS_DEG = (-20.0, 0.0, 12.0)
BULGES = (0.0, 0.3, 0.6)

SETS = {
    "tune": {"textures": ("brick", "grass", "camera"), "seed": 1000},
    "report": {"textures": ("gravel", "coffee", "rocket"), "seed": 2000},
}
#: the real frames join the report set when the data folder has them
REPORT_EXTRA = tuple(DATA_PHOTOS)

#: goals of issue 11
NU_TOL = 0.03
NU_PASS_SHARE = 0.90
STRICT_MIN_DEFLECTION_PX = 0.4
STRICT_MIN_TEXTURE_STD = 4.0
P_TOL_PX = 5.0
A_TOL_DEG = 5.0
IOU_MIN = 0.8

#: cells of --quick per deflection (5 deflections: 30 cells)
QUICK_PER_DEFLECTION = 6


def textures_of(set_name: str) -> tuple[str, ...]:
    textures = SETS[set_name]["textures"]
    if set_name == "report":
        textures += tuple(name for name, rel in DATA_PHOTOS.items() if (data_folder() / rel).is_file())
    return textures


def matrix(set_name: str) -> list[dict[str, Any]]:
    """Every cell of the matrix for a set: its parameters, texture, background, field and seed."""
    textures = textures_of(set_name)
    base_seed = SETS[set_name]["seed"]
    combos = list(itertools.product(DEFLECTIONS_PX, TEXTURE_STDS, NOISES, TILTS_DEG, BULGES))
    rng = np.random.default_rng(base_seed)
    texture_pick = rng.permutation(len(combos)) % len(textures)
    field_pick = rng.permutation(len(combos)) % len(FIELDS)
    cells = []
    for i, (deflection, std, noise, tilt, bulge) in enumerate(combos):
        t = int(texture_pick[i])
        cells.append({"cell": i, "deflection_px": deflection, "texture_std": std, "noise": noise, "tilt_deg": tilt,
                      "bulge": bulge, "texture": textures[t], "background": textures[(t + 1) % len(textures)],
                      "field": FIELDS[int(field_pick[i])], "seed": base_seed + i})
    return cells


def quick_subset(cells: list[dict[str, Any]], seed: int) -> list[dict[str, Any]]:
    """:data:`QUICK_PER_DEFLECTION` cells of each deflection, drawn with a fixed seed."""
    rng = np.random.default_rng(seed)
    chosen = []
    for deflection in DEFLECTIONS_PX:
        pool = [c for c in cells if c["deflection_px"] == deflection]
        chosen += [pool[k] for k in sorted(rng.choice(len(pool), QUICK_PER_DEFLECTION, replace=False))]
    return chosen


def _axis_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = abs(float(np.dot(a, b))) / (float(np.linalg.norm(a)) * float(np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, cos)))


def _iou(found: np.ndarray, truth: np.ndarray) -> float:
    if found.shape != truth.shape:  # an analysis_scale < 1: compare at the clip's resolution
        found = cv2.resize(found.astype(np.uint8), truth.shape[::-1], interpolation=cv2.INTER_NEAREST).astype(bool)
    union = np.logical_or(found, truth).sum()
    return float(np.logical_and(found, truth).sum() / union) if union else 0.0


def run_cell(job: tuple[dict[str, Any], tuple[int, int], str]) -> dict[str, Any]:
    """Render one cell, analyse it with the defaults, compare with the truth."""
    cell, size, estimator = job
    row = dict(cell, estimator=estimator)
    t0 = time.perf_counter()
    clip = make_squeeze_clip(texture=cell["texture"], background=cell["background"], field=cell["field"],
                             deflection_px=cell["deflection_px"], texture_std=cell["texture_std"],
                             noise=cell["noise"], tilt_deg=cell["tilt_deg"], bulge=cell["bulge"], size=size,
                             seed=cell["seed"])
    row["render_s"] = time.perf_counter() - t0
    row["nu_truth"] = clip.nu
    row["nu_truth_rest_mask"] = clip.nu_rest_mask
    t0 = time.perf_counter()
    try:
        result = analyze_video(clip.video, clip.period_frames, replace(DEFAULT_ANALYSIS, estimator=estimator))
    except Exception as exc:  # a cell that raises is a failed cell, reported with its reason
        row.update(error=f"{type(exc).__name__}: {exc}", analyze_s=time.perf_counter() - t0)
        return row
    row["analyze_s"] = time.perf_counter() - t0
    nu, nu_pf = (None if v is None or not math.isfinite(v) else float(v) for v in (result.nu, result.nu_per_frame))
    row.update(
        periodic=bool(result.periodic), nu=nu, nu_per_frame=nu_pf,
        nu_error=None if nu is None else abs(nu - clip.nu),
        nu_per_frame_error=None if nu_pf is None else abs(nu_pf - clip.nu),
        p_error_px=float(np.hypot(*(np.asarray(result.center_xy, float) - clip.center_xy))),
        a_error_deg=_axis_error_deg(np.asarray(result.axis_xy, float), clip.axis_xy),
        mask_iou=_iou(np.asarray(result.mask, bool), clip.mask),
        axis_source=getattr(result, "axis_source", None), flow_method=getattr(result, "flow_method", None),
        analysis_scale=float(getattr(result, "analysis_scale", 1.0)),
        nu_std=result.nu_std, center_std_px=result.center_std_px, axis_std_deg=result.axis_std_deg)
    return row


def _passes(row: dict[str, Any], key: str = "nu_error") -> bool:
    return row.get(key) is not None and row[key] <= NU_TOL


def _share(rows: list[dict[str, Any]], test) -> tuple[float, int, int]:
    hits = sum(1 for r in rows if test(r))
    return (hits / len(rows) if rows else float("nan")), hits, len(rows)


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Pass rates against the goals, for the default nu and the paper's per-frame nu."""
    strict = [r for r in rows if r["deflection_px"] >= STRICT_MIN_DEFLECTION_PX
              and r["texture_std"] >= STRICT_MIN_TEXTURE_STD]
    out: dict[str, Any] = {"cells": len(rows), "errors": sum(1 for r in rows if "error" in r),
                           "not_periodic": sum(1 for r in rows if r.get("nu") is None)}
    for key, label in (("nu_error", "nu"), ("nu_per_frame_error", "nu_per_frame")):
        share, hits, n = _share(rows, lambda r, k=key: _passes(r, k))
        s_share, s_hits, s_n = _share(strict, lambda r, k=key: _passes(r, k))
        errors = [r[key] for r in rows if r.get(key) is not None]
        out[label] = {"pass_share": share, "pass": hits, "of": n, "strict_pass_share": s_share,
                      "strict_pass": s_hits, "strict_of": s_n,
                      "median_error": float(np.median(errors)) if errors else None,
                      "goal_met": share >= NU_PASS_SHARE and s_hits == s_n}
    for key, test in (("p", lambda r: r.get("p_error_px") is not None and r["p_error_px"] <= P_TOL_PX),
                      ("a", lambda r: r.get("a_error_deg") is not None and r["a_error_deg"] <= A_TOL_DEG),
                      ("mask", lambda r: r.get("mask_iou") is not None and r["mask_iou"] >= IOU_MIN)):
        share, hits, n = _share(rows, test)
        out[key] = {"pass_share": share, "pass": hits, "of": n}
    for key, err_key, std_key in (("nu_coverage", "nu_error", "nu_std"), ("p_coverage", "p_error_px", "center_std_px"),
                                  ("a_coverage", "a_error_deg", "axis_std_deg")):
        rated = [r for r in rows if r.get(err_key) is not None and r.get(std_key)]
        share, hits, n = _share(rated, lambda r, e=err_key, k=std_key: r[e] <= 2.0 * r[k])
        out[key] = {"within_2_std_share": share, "within": hits, "of": n}  # the lock-in's uncertainties
    times = [r["analyze_s"] for r in rows if "analyze_s" in r]
    out["analyze_s_mean"] = float(np.mean(times)) if times else None
    out["render_s_mean"] = float(np.mean([r["render_s"] for r in rows])) if rows else None
    return out


def _fmt(value: float | None, digits: int = 3) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def markdown(rows: list[dict[str, Any]], summary: dict[str, Any]) -> str:
    """The summary and a table per deflection x noise: median |nu error| (pass rate) | paper's per-frame."""
    lines = [
        f"cells: {summary['cells']} ({summary['errors']} raised, {summary['not_periodic']} without nu)",
        "",
        "| goal | default nu | paper's per-frame nu |",
        "|---|---|---|",
    ]
    nu, pf = summary["nu"], summary["nu_per_frame"]
    lines.append(f"| \\|ν − truth\\| ≤ {NU_TOL} on ≥ {NU_PASS_SHARE:.0%} of the cells | "
                 f"{nu['pass_share']:.0%} ({nu['pass']}/{nu['of']}) | "
                 f"{pf['pass_share']:.0%} ({pf['pass']}/{pf['of']}) |")
    lines.append(f"| … on every cell with deflection ≥ {STRICT_MIN_DEFLECTION_PX} px, texture std ≥ "
                 f"{STRICT_MIN_TEXTURE_STD:g} | {nu['strict_pass']}/{nu['strict_of']} | "
                 f"{pf['strict_pass']}/{pf['strict_of']} |")
    lines.append(f"| median \\|ν − truth\\| | {_fmt(nu['median_error'])} | {_fmt(pf['median_error'])} |")
    for key, label in (("p", f"p within {P_TOL_PX:g} px"), ("a", f"a within {A_TOL_DEG:g}°"),
                       ("mask", f"mask IoU ≥ {IOU_MIN}")):
        lines.append(f"| {label} | {summary[key]['pass_share']:.0%} ({summary[key]['pass']}/{summary[key]['of']}) | |")
    for key, label in (("nu_coverage", "ν"), ("p_coverage", "p"), ("a_coverage", "a")):
        c = summary[key]
        if c["of"]:
            lines.append(f"| {label} within 2 of its standard uncertainty | {c['within_2_std_share']:.0%} "
                         f"({c['within']}/{c['of']}) | |")
    lines += ["", "median \\|ν − truth\\| (share within 0.03) · paper's per-frame ν median error, per peak "
              "deflection (rows) and read noise (columns):", "",
              "| deflection px | " + " | ".join(f"noise {n:g}" for n in NOISES) + " |",
              "|---|" + "---|" * len(NOISES)]
    for d in DEFLECTIONS_PX:
        cells = []
        for n in NOISES:
            group = [r for r in rows if r["deflection_px"] == d and r["noise"] == n]
            if not group:
                cells.append("–")
                continue
            errs = [r["nu_error"] for r in group if r.get("nu_error") is not None]
            pf_errs = [r["nu_per_frame_error"] for r in group if r.get("nu_per_frame_error") is not None]
            share = sum(_passes(r) for r in group) / len(group)
            cells.append(f"{_fmt(float(np.median(errs)) if errs else None)} ({share:.0%}) · "
                         f"{_fmt(float(np.median(pf_errs)) if pf_errs else None)}")
        lines.append(f"| {d:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _worker_init() -> None:
    cv2.setNumThreads(1)  # one process per core; OpenCV's own threads would fight the pool


@contextlib.contextmanager
def results_of(run: Callable[[Any], Any], jobs: list[Any], workers: int) -> Iterator[Iterator[Any]]:
    """``run`` of each job, in order: in this process (one worker) or in a pool of ``workers`` spawned processes."""
    if workers == 1:
        _worker_init()
        yield map(run, jobs)
        return
    pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_worker_init)
    try:
        yield pool.imap(run, jobs)
    finally:
        pool.close()
        pool.join()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", choices=sorted(SETS), default="tune")
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_PER_DEFLECTION} cells per deflection")
    parser.add_argument("--cells", default=None, help="comma-separated cell numbers to run (0..539)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--estimator", choices=("lockin", "flow"), default="lockin",
                        help="the analysis' estimator (default lockin; flow is the paper's path alone)")
    parser.add_argument("--size", default="240,320", help="ROWS,COLS of the frames")
    parser.add_argument("--out", default=None, help="write every cell and the summary to this JSON file")
    args = parser.parse_args(argv)
    try:
        size = tuple(int(v) for v in args.size.split(","))
        assert len(size) == 2
    except (ValueError, AssertionError):
        parser.error(f"--size must be ROWS,COLS, got {args.size!r}")
    if args.workers < 1:
        parser.error("--workers must be >= 1")
    cells = matrix(args.set)
    if args.cells:
        wanted = {int(v) for v in args.cells.split(",")}
        cells = [c for c in cells if c["cell"] in wanted]
    elif args.quick:
        cells = quick_subset(cells, SETS[args.set]["seed"] + 7)
    print(f"set {args.set}, estimator {args.estimator}: {len(cells)} cells of {size[0]}x{size[1]} px, textures {', '.join(textures_of(args.set))}, "
          f"{args.workers} worker(s)", flush=True)
    start = time.perf_counter()
    jobs = [(c, size, args.estimator) for c in cells]
    rows: list[dict[str, Any]] = []
    with results_of(run_cell, jobs, args.workers) as results:
        for k, row in enumerate(results, 1):
            rows.append(row)
            verdict = row.get("error") or (
                f"nu {_fmt(row.get('nu'))} (per-frame {_fmt(row.get('nu_per_frame'))}) truth {row['nu_truth']:.3f} "
                f"p {_fmt(row.get('p_error_px'), 1)} px a {_fmt(row.get('a_error_deg'), 1)}° "
                f"IoU {_fmt(row.get('mask_iou'), 2)} {row['analyze_s']:.1f} s")
            print(f"[{k}/{len(jobs)}] cell {row['cell']}: {row['deflection_px']:g} px std {row['texture_std']:g} "
                  f"noise {row['noise']:g} tilt {row['tilt_deg']:g} bulge {row['bulge']:g} {row['field']} "
                  f"{row['texture']}/{row['background']}: {verdict}", flush=True)
    elapsed = time.perf_counter() - start
    summary = summarize(rows)
    summary["wall_s"] = elapsed
    print()
    print(markdown(rows, summary))
    print(f"\nwall time {elapsed:.0f} s ({elapsed / max(1, len(rows)):.1f} s per cell with {args.workers} worker(s); "
          f"render {_fmt(summary['render_s_mean'], 1)} s, analyse {_fmt(summary['analyze_s_mean'], 1)} s per cell)")
    if args.out:
        payload = {"set": args.set, "size": list(size), "quick": args.quick, "workers": args.workers,
                   "summary": summary, "cells": rows}
        Path(args.out).write_text(json.dumps(payload, indent=1, default=float), encoding="utf-8")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

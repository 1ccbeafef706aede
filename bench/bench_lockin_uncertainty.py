"""Benchmark: are the lock-in's nu_std, center_std_px and axis_std_deg honest?  Tune-set cells, several noise seeds.

Each chosen cell of ``bench/bench_accuracy.py --set tune`` is rendered once
without read noise and without quantization (its scene, texture cut and p
fixed by the cell's seed), then recorded again and again by the same camera
as the cell's (read noise of the cell's std, rounding and clipping to 8 bits)
with a different noise seed each time, and analysed with the default
settings and the lock-in estimator.  For each quantity the table gives

* ``z``: the error over the reported uncertainty (``|nu - truth| / nu_std``,
  ``|p - truth| / center_std_px``, the axis angle error over ``axis_std_deg``):
  its RMS is about 1 and ``|z| <= 2`` holds about 95 % of the time for an
  honest uncertainty (for p, whose uncertainty is an RMS distance in 2-D,
  ``|z| <= 2`` holds 98 % of the time);
* ``scatter / std``: the spread of the estimate over the noise seeds of one
  cell over the RMS reported uncertainty there: 1 when the uncertainty
  captures what noise does, whatever the estimator's bias;
* the bias: the mean error over the seeds of a cell, which no noise
  uncertainty covers.

    .venv/bin/python bench/bench_lockin_uncertainty.py [--cells 122,200,266] [--seeds 5] [--workers 2]
        [--size 240,320] [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from palpate.mocks.camera_model import CameraModel
from palpate.mocks.photo_squeeze import make_squeeze_clip
from palpate.perception import DEFAULT_ANALYSIS, analyze_video

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_accuracy import _axis_error_deg, _iou, matrix, results_of  # noqa: E402  (the tune set's cells, one definition)

#: default cells: two tune-set cells of each deflection 0.4 .. 6 px with texture std >= 6 and read noise >= 1
#: (drawn with a fixed seed), over every field; noise 0 (only quantization) and the faint cells: see --cells
DEFAULT_CELLS = (197, 205, 286, 312, 384, 411, 479, 492)

LOCKIN = replace(DEFAULT_ANALYSIS, estimator="lockin")

#: the noise seeds of a cell start here (far from the matrix's seeds)
NOISE_SEED_BASE = 50_000


def _record(clean: np.ndarray, read_noise: float, seed: int) -> np.ndarray:
    """The camera's last two steps on a clean (blurred, unquantized) clip: read noise, then 8-bit rounding."""
    rng = np.random.default_rng(seed)
    video = clean + np.float32(read_noise) * rng.standard_normal(clean.shape, dtype=np.float32)
    return np.clip(np.rint(video), 0, 255).astype(np.float32)


def run_cell(job: tuple[dict[str, Any], tuple[int, int], int]) -> list[dict[str, Any]]:
    """All noise seeds of one cell: a row per analysis."""
    cell, size, seeds = job
    clip = make_squeeze_clip(texture=cell["texture"], background=cell["background"], field=cell["field"],
                             deflection_px=cell["deflection_px"], texture_std=cell["texture_std"], noise=0.0,
                             tilt_deg=cell["tilt_deg"], bulge=cell["bulge"], size=size, seed=cell["seed"],
                             camera=CameraModel(read_noise_std=0.0, quantize=False))
    rows = []
    for k in range(seeds):
        video = _record(clip.video, cell["noise"], NOISE_SEED_BASE + 100 * cell["cell"] + k)
        cpu = time.process_time()
        result = analyze_video(video, clip.period_frames, LOCKIN)
        row = {"cell": cell["cell"], "noise_seed": k, "analyze_cpu_s": time.process_time() - cpu,
               "uncertainty_s": result.timings.get("uncertainty"), "nu_truth": clip.nu, "nu": result.nu,
               "nu_std": result.nu_std, "center_std_px": result.center_std_px, "axis_std_deg": result.axis_std_deg,
               "p_error_px": float(np.hypot(*(np.asarray(result.center_xy) - clip.center_xy))),
               "a_error_deg": _axis_error_deg(np.asarray(result.axis_xy, float), clip.axis_xy)}
        row["nu_error"] = None if result.nu is None else result.nu - clip.nu
        row["mask_iou"] = _iou(np.asarray(result.mask, bool), clip.mask)
        row["edge_error_px"] = _edge_error_px(np.asarray(result.mask, bool), clip.mask)
        rows.append(row)
    return rows


def _edge_error_px(found: np.ndarray, truth: np.ndarray) -> float:
    """Mean distance of the found object edge from the true one, px: the masks' difference over the edge's length."""
    inner = ndimage.binary_erosion(truth)
    edge = int(np.count_nonzero(truth & ~inner))
    return float(np.count_nonzero(found ^ truth)) / max(edge, 1)


QUANTITIES = (("nu", "nu_error", "nu_std"), ("p", "p_error_px", "center_std_px"), ("a", "a_error_deg", "axis_std_deg"))


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per quantity: RMS z, share of |z| <= 1 and <= 2, the median scatter-over-std ratio, the median uncertainty."""
    out: dict[str, Any] = {"analyses": len(rows)}
    for name, err_key, std_key in QUANTITIES:
        ok = [r for r in rows if r.get(err_key) is not None and r.get(std_key)]
        z = np.array([abs(r[err_key]) / r[std_key] for r in ok])
        ratios, biases = [], []
        for cell in sorted({r["cell"] for r in ok}):
            group = [r for r in ok if r["cell"] == cell]
            if len(group) >= 3:
                scatter = float(np.std([r[err_key] for r in group], ddof=1)) if name == "nu" else \
                    math.sqrt(float(np.mean(np.square([r[err_key] for r in group]))))  # p, a: errors are >= 0
                ratios.append(scatter / math.sqrt(float(np.mean(np.square([r[std_key] for r in group])))))
                biases.append(float(np.mean([r[err_key] for r in group])))
        out[name] = {"n": int(z.size), "rms_z": float(np.sqrt(np.mean(z**2))) if z.size else None,
                     "within_1": float(np.mean(z <= 1)) if z.size else None,
                     "within_2": float(np.mean(z <= 2)) if z.size else None,
                     "median_scatter_over_std": float(np.median(ratios)) if ratios else None,
                     "median_std": float(np.median([r[std_key] for r in ok])) if ok else None,
                     "median_abs_cell_bias": float(np.median(np.abs(biases))) if biases else None}
    edges = [r["edge_error_px"] for r in rows if r.get("edge_error_px") is not None]
    out["median_edge_error_px"] = float(np.median(edges)) if edges else None
    cpu = [r["uncertainty_s"] for r in rows if r.get("uncertainty_s") is not None]
    out["uncertainty_s_mean"] = float(np.mean(cpu)) if cpu else None
    out["analyze_cpu_s_mean"] = float(np.mean([r["analyze_cpu_s"] for r in rows])) if rows else None
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", default=",".join(map(str, DEFAULT_CELLS)), help="tune-set cell numbers")
    parser.add_argument("--seeds", type=int, default=5, help="noise seeds per cell")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--size", default="240,320", help="ROWS,COLS")
    parser.add_argument("--out", default=None, help="write the rows and the summary to this JSON file")
    args = parser.parse_args(argv)
    size = tuple(int(v) for v in args.size.split(","))
    wanted = {int(v) for v in args.cells.split(",")}
    cells = [c for c in matrix("tune") if c["cell"] in wanted]
    jobs = [(c, size, args.seeds) for c in cells]
    print(f"{len(cells)} tune cells x {args.seeds} noise seeds, {size[0]}x{size[1]} px", flush=True)
    rows: list[dict[str, Any]] = []
    with results_of(run_cell, jobs, args.workers) as results:
        for cell, group in zip(cells, results):
            rows += group
            nus = [r["nu"] for r in group if r["nu"] is not None]
            stds = [r["nu_std"] for r in group if r["nu_std"] is not None]
            print(f"cell {cell['cell']}: {cell['deflection_px']:g} px std {cell['texture_std']:g} "
                  f"noise {cell['noise']:g} {cell['field']} {cell['texture']}: truth {group[0]['nu_truth']:.4f}, nu mean "
                  f"{np.mean(nus) if nus else math.nan:.4f} sd {np.std(nus, ddof=1) if len(nus) > 1 else math.nan:.4f}, "
                  f"nu_std rms {math.sqrt(np.mean(np.square(stds))) if stds else math.nan:.4f}", flush=True)
    summary = summarize(rows)
    print()
    print("| quantity | RMS z | share |z| <= 1 | share |z| <= 2 | scatter over seeds / std (median of cells) | "
          "median std | median |bias| of a cell |")
    print("|---|---|---|---|---|---|---|")
    for name, _, _ in QUANTITIES:
        s = summary[name]
        fmt = (lambda v, d=3: "–" if v is None else f"{v:.{d}f}")
        print(f"| {name} | {fmt(s['rms_z'], 2)} | {fmt(s['within_1'], 2)} | {fmt(s['within_2'], 2)} | "
              f"{fmt(s['median_scatter_over_std'], 2)} | {fmt(s['median_std'], 4)} | "
              f"{fmt(s['median_abs_cell_bias'], 4)} |")
    print(f"\nmedian distance of the found object edge from the true one: {summary['median_edge_error_px']:.2f} px")
    print(f"uncertainty stage {summary['uncertainty_s_mean']:.3f} s of {summary['analyze_cpu_s_mean']:.1f} CPU s "
          f"per analysis (wall/CPU, {summary['analyses']} analyses)")
    if args.out:
        Path(args.out).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())

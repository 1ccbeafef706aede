"""Benchmark: the whole analysis of a Table I-sized clip (243 frames of 640x480 at 60 fps) vs its duration.

The clip is the simulator's F1 foam (rendered once, not timed, and saved
as float32 to a temporary file).  For the LK and DIS backends (DIS also
with its "fast" preset), at full resolution and at ``analysis_scale`` 0.5,
each analysis runs in a fresh process that loads the clip and calls
``analyze_video`` once; it prints the wall time per stage, the CPU time of
that process (all threads; the machine is shared, so wall time depends on
its load), the real-time factor (analysis wall time / clip duration), the
process's peak resident memory (``ru_maxrss``: the loaded clip, 299 MB at
640x480x243, plus the analysis and its result), the share of the frame the
flow was estimated on, and nu next to the true cycle-averaged nu over the
object's true mask.

    .venv/bin/python bench/bench_analyze.py [--frames 243 --size 640x480 --scales 1,0.5 --flows lk,dis,dis-fast]
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing
import os
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _analyse_once(path: str, period: float, method: str, params: dict[str, Any], scale: float) -> dict[str, Any]:
    """In a fresh process: load the clip, analyse it once, report times, memory and the result's numbers."""
    logging.basicConfig(level=logging.ERROR)
    from palpate.perception.pipeline import AnalysisSettings, analyze_video

    video = np.load(path)
    settings = AnalysisSettings(flow=method, flow_params=params, analysis_scale=scale)
    cpu0, t0 = _cpu_seconds(), time.perf_counter()
    result = analyze_video(video, period, settings)
    elapsed, cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
    rows, cols = result.mask.shape
    x, y, w, h = getattr(result, "flow_region", None) or (0, 0, cols, rows)
    return {"elapsed": elapsed, "cpu": cpu, "nu": result.nu, "periodic": result.periodic,
            "timings": result.timings, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "crop_share": w * h / (rows * cols)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=243)
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--fps", type=float, default=60.0)
    parser.add_argument("--scales", default="1,0.5", help="analysis scales to run, comma-separated")
    parser.add_argument("--flows", default="lk,dis,dis-fast", help="backends to run, comma-separated: lk, dis, "
                        "dis-fast (DIS with its fast preset)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from palpate.mocks.catalogue import get_object
    from palpate.mocks.render import render_clip
    from palpate.perception.decomposition import unit_fields
    from palpate.perception.statistics import cycle_averaged_statistics, fit_harmonics

    cols, rows = (int(v) for v in args.size.split("x"))
    period = args.frames / 16
    t0 = time.perf_counter()
    clip = render_clip(get_object("F1"), amplitude_mm=2.0, period_frames=period, n_frames=args.frames,
                       size=(cols, rows), fps=args.fps)
    render_s = time.perf_counter() - t0
    fields = unit_fields(clip.mask.shape, clip.center_xy, clip.axis_xy)
    truth = cycle_averaged_statistics(fit_harmonics(clip.flow, period, 3), fields, clip.mask)["par_a"]
    duration = args.frames / args.fps
    print(f"clip: F1, {args.frames} frames of {cols}x{rows} at {args.fps:g} fps = {duration:.2f} s "
          f"(rendered in {render_s:.1f} s, not timed); true nu {truth:.3f}; load average "
          + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    print(f"{'flow':<9}{'scale':>6}{'wall s':>8}{'cpu s':>8}{'x duration':>11}{'goal':>6}{'peak MB':>8}{'crop':>6}"
          f"{'nu':>7}{'periodic':>9}  stages s")
    with tempfile.TemporaryDirectory() as folder:
        path = str(Path(folder) / "clip.npy")
        np.save(path, np.asarray(clip.video, np.float32))
        del clip
        context = multiprocessing.get_context("spawn")  # a fresh process per analysis: its own peak memory
        backends = {"lk": ("lk", "lk", {}, 1.0), "dis": ("dis", "dis", {}, 0.5),
                    "dis-fast": ("dis fast", "dis", {"preset": "fast"}, 0.5)}
        chosen = [backends[name] for name in args.flows.split(",")]
        for scale in (float(v) for v in args.scales.split(",")):
            for label, method, params, goal in chosen:
                with context.Pool(1) as pool:
                    out = pool.apply(_analyse_once, (path, period, method, params, scale))
                nu = f"{out['nu']:.3f}" if out["nu"] is not None else "-"
                stages = " ".join(f"{k}={v:.2f}" for k, v in out["timings"].items())
                print(f"{label:<9}{scale:>6g}{out['elapsed']:>8.2f}{out['cpu']:>8.2f}{out['elapsed'] / duration:>11.2f}"
                      f"{goal:>6.1f}{out['peak_mb']:>8.0f}{out['crop_share']:>6.2f}{nu:>7}{str(out['periodic']):>9}  {stages}",
                      flush=True)
    print("peak MB: ru_maxrss of a fresh process that loads the clip (float32) and analyses it once; "
          "crop: share of the frame the flow was estimated on")


if __name__ == "__main__":
    main()

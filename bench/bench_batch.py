"""Batch throughput: videos per minute at 640x480, 243 frames (Table I), on this machine.

Renders a few simulated trials once, then runs ``palpate batch`` on them
side by side: in this process (1 worker, the reference) and with local
worker processes; prints videos per minute, the speed-up over the
reference, and the analysis time per video against the clip's duration,
and how far the two tables differ (threads sum in another order, so the
statistics may differ in their last digits; nothing else may differ).
Then where a video's time goes, in this process: decoding it, analysing
it, and a worker's start-up (its imports, in a fresh process, once per
worker).

    .venv/bin/python bench/bench_batch.py [--videos 4] [--workers 2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from palpate.perception.pipeline import DEFAULT_ANALYSIS
from palpate.policy.trials.batch import TrialJob, analyze_trial, run_batch
from palpate.policy.trials.dataset import GenerationSettings, discover_trials, generate_dataset
from palpate.sensing.video_file import read_video

#: largest relative difference between the two tables' numbers taken as the same result (float32 sums in another
#: order across threads differ near 1e-7 of the value; a different analysis differs far more)
SAME_RELATIVE = 1e-5
#: what a worker process imports before its first trial
WORKER_IMPORTS = "import palpate.policy.trials.batch, palpate.perception.pipeline, palpate.sensing.video_file"


def _dataset(root: Path, videos: int) -> float:
    """Render ``videos`` Table I-sized trials of the toy T1 (each its own pose and lighting); seconds spent."""
    start = time.perf_counter()
    generate_dataset(root, GenerationSettings(objects=("T1",), trials=videos))
    return time.perf_counter() - start


def _timed_batch(root: Path, table: Path, workers: int) -> float:
    start = time.perf_counter()
    summary = run_batch(root, table, workers=workers, force=True)
    elapsed = time.perf_counter() - start
    if summary.computed != summary.total:
        raise RuntimeError(f"only {summary.computed} of {summary.total} trials analysed")
    return elapsed


def where_the_time_goes(root: Path) -> tuple[float, float, float]:
    """Seconds to decode the first trial's video, to analyse it as a worker does, and a worker's imports."""
    trial = discover_trials(root)[0]
    geometry = trial.labels.geometry
    job = TrialJob(trial.trial_id, str(trial.video), trial.labels.period_frames, DEFAULT_ANALYSIS,
                   center_xy=geometry.center_xy, axis_xy=geometry.axis_xy, roi=geometry.roi_xywh, fps=trial.labels.fps)
    start = time.perf_counter()
    read_video(trial.video, fps=trial.labels.fps)
    decode = time.perf_counter() - start
    start = time.perf_counter()
    if analyze_trial(job)["error"] is not None:
        raise RuntimeError(f"{trial.trial_id}: the analysis rejected it")
    whole = time.perf_counter() - start
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", WORKER_IMPORTS], check=True)
    return decode, whole - decode, time.perf_counter() - start


def largest_difference(first: Path, second: Path) -> float:
    """Largest relative difference between two tables' numbers; inf when any other cell or the layout differs."""
    with open(first, newline="") as a, open(second, newline="") as b:
        rows_a, rows_b = list(csv.reader(a)), list(csv.reader(b))
    if len(rows_a) != len(rows_b) or any(len(x) != len(y) for x, y in zip(rows_a, rows_b)):
        return math.inf
    largest = 0.0
    for x, y in ((x, y) for row_a, row_b in zip(rows_a, rows_b) for x, y in zip(row_a, row_b) if x != y):
        try:
            u, v = float(x), float(y)
        except ValueError:
            return math.inf
        largest = max(largest, abs(u - v) / max(abs(u), abs(v), 1e-300))
    return largest


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--videos", type=int, default=4)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--keep", default=None, help="keep the rendered dataset in this folder")
    args = parser.parse_args()
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="palpate-bench-batch-"))
    try:
        render_s = _dataset(root, args.videos)
        n = args.videos
        duration_s = GenerationSettings().n_frames / GenerationSettings().fps
        print(f"{n} videos 640x480x243 rendered in {render_s:.1f} s; clip duration {duration_s:.2f} s each")
        serial = _timed_batch(root, root / "serial.csv", 1)
        parallel = _timed_batch(root, root / "parallel.csv", args.workers)
        difference = largest_difference(root / "serial.csv", root / "parallel.csv")
        print(f"{'run':<22} {'s':>8} {'videos/min':>11} {'s/video':>8} {'x clip duration':>16}")
        for name, seconds in (("1 worker (reference)", serial), (f"{args.workers} worker processes", parallel)):
            print(f"{name:<22} {seconds:8.1f} {60 * n / seconds:11.2f} {seconds / n:8.1f} "
                  f"{seconds / n / duration_s:16.2f}")
        print(f"speed-up {serial / parallel:.2f}x with {args.workers} workers; the same table: "
              f"{difference <= SAME_RELATIVE} (largest relative difference {difference:.1e}, "
              f"allowed {SAME_RELATIVE:g}); goal 20 videos/min; load average "
              + " ".join(f"{v:.2f}" for v in os.getloadavg()))
        decode, analysis, imports = where_the_time_goes(root)
        print(f"one video in this process: decode {decode:.2f} s + analysis {analysis:.2f} s (the default settings); "
              f"a worker's start-up (its imports, once per worker) {imports:.2f} s; with {args.workers} free cores "
              f"at most {60 * args.workers / (decode + analysis):.1f} videos/min")
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()

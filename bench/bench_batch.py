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
import resource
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
#: the environment under which batch leaves malloc as glibc has it (a user's malloc tuning, here glibc's defaults)
GLIBC_DEFAULT_MALLOC = {"GLIBC_TUNABLES": ""}
#: what a worker process imports before its first trial
WORKER_IMPORTS = "import palpate.policy.trials.batch, palpate.perception.pipeline, palpate.sensing.video_file"


def _dataset(root: Path, videos: int) -> float:
    """Render ``videos`` Table I-sized trials of the toy T1 (each its own pose and lighting); seconds spent."""
    start = time.perf_counter()
    generate_dataset(root, GenerationSettings(objects=("T1",), trials=videos))
    return time.perf_counter() - start


def _cpu() -> tuple[float, float]:
    """User and system seconds of this process and of its finished workers."""
    own, workers = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + workers.ru_utime, own.ru_stime + workers.ru_stime


def _timed_batch(root: Path, table: Path, workers: int, environment: dict[str, str] | None = None
                 ) -> tuple[float, float, float]:
    """Wall, user and system seconds of one forced batch (under ``environment`` added to this process's)."""
    saved = {name: os.environ.get(name) for name in environment or {}}
    os.environ.update(environment or {})
    try:
        (user0, sys0), start = _cpu(), time.perf_counter()
        summary = run_batch(root, table, workers=workers, force=True)
        elapsed = time.perf_counter() - start
        user1, sys1 = _cpu()
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
    if summary.computed != summary.total:
        raise RuntimeError(f"only {summary.computed} of {summary.total} trials analysed")
    return elapsed, user1 - user0, sys1 - sys0


def where_the_time_goes(root: Path) -> dict[str, tuple[float, float, float]]:
    """Wall, user and system seconds to decode the first trial's video, to analyse it as a worker does, and a
    worker's imports (in a fresh process)."""
    trial = discover_trials(root)[0]
    geometry = trial.labels.geometry
    job = TrialJob(trial.trial_id, str(trial.video), trial.labels.period_frames, DEFAULT_ANALYSIS,
                   center_xy=geometry.center_xy, axis_xy=geometry.axis_xy, roi=geometry.roi_xywh, fps=trial.labels.fps)

    def measured(call) -> tuple[float, float, float]:
        (user0, sys0), start = _cpu(), time.perf_counter()
        call()
        user1, sys1 = _cpu()
        return time.perf_counter() - start, user1 - user0, sys1 - sys0

    def analysed() -> None:
        if analyze_trial(job)["error"] is not None:
            raise RuntimeError(f"{trial.trial_id}: the analysis rejected it")

    decode = measured(lambda: read_video(trial.video, fps=trial.labels.fps))
    whole = measured(analysed)
    imports = measured(lambda: subprocess.run([sys.executable, "-c", WORKER_IMPORTS], check=True))
    return {"decode": decode, "analysis": tuple(w - d for w, d in zip(whole, decode)), "imports": imports}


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
    parser.add_argument("--no-ab", action="store_true", help="skip the runs with glibc's default malloc")
    args = parser.parse_args()
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="palpate-bench-batch-"))
    try:
        if not discover_trials_or_none(root):
            render_s = _dataset(root, args.videos)
            print(f"{args.videos} videos 640x480x243 rendered in {render_s:.1f} s")
        n = len(discover_trials(root))
        duration_s = GenerationSettings().n_frames / GenerationSettings().fps
        print(f"{n} videos; clip duration {duration_s:.2f} s each; {os.cpu_count()} CPUs")
        runs = [("1 worker (reference)", 1, None, "serial"), (f"{args.workers} worker processes", args.workers, None,
                                                                 "parallel")]
        if not args.no_ab:
            runs += [(f"{args.workers} workers, glibc malloc", args.workers, GLIBC_DEFAULT_MALLOC, "parallel_glibc"),
                     ("1 worker, glibc malloc", 1, GLIBC_DEFAULT_MALLOC, "serial_glibc")]
        times = {name: _timed_batch(root, root / f"{table}.csv", workers, environment)
                 for name, workers, environment, table in runs}
        print(f"{'run':<30} {'s':>7} {'videos/min':>11} {'s/video':>8} {'x clip':>7} {'CPU s/video':>12} "
              f"{'of it sys':>10}")
        for name, (wall, user, system) in times.items():
            print(f"{name:<30} {wall:7.1f} {60 * n / wall:11.2f} {wall / n:8.2f} {wall / n / duration_s:7.2f} "
                  f"{(user + system) / n:12.2f} {system / n:10.2f}")
        serial, parallel = times[runs[0][0]][0], times[runs[1][0]][0]
        differences = [largest_difference(root / "serial.csv", root / f"{table}.csv") for *_, table in runs[1:]]
        difference = max(differences)
        print(f"speed-up {serial / parallel:.2f}x with {args.workers} workers; the same tables: "
              f"{difference <= SAME_RELATIVE} (largest relative difference {difference:.1e}, "
              f"allowed {SAME_RELATIVE:g}); goal 20 videos/min; load average "
              + " ".join(f"{v:.2f}" for v in os.getloadavg()))
        _, user, system = times[runs[1][0]]
        print(f"with {args.workers} free cores, {args.workers} workers at most "
              f"{60 * args.workers * n / (user + system):.1f} videos/min (their CPU s per video)")
        parts = where_the_time_goes(root)
        print("one video in this process, outside a batch (wall / user / sys s): "
              + "; ".join(f"{k} {w:.2f} / {u:.2f} / {s_:.2f}" for k, (w, u, s_) in parts.items()))
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)


def discover_trials_or_none(root: Path) -> list | None:
    """The trials under ``root`` (a kept dataset is analysed again, not rendered again); None when there are none."""
    try:
        return discover_trials(root) or None
    except (OSError, ValueError):
        return None


if __name__ == "__main__":
    main()

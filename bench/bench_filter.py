"""Benchmark: the matched filter on a 243x480x640 float32 clip vs a bare scipy rfftn+irfftn.

Each variant runs in its own subprocess so its peak memory (ru_maxrss, and
tracemalloc's peak of Python/numpy allocations) is its own; "RSS over
input" is the peak above the process with its input clip loaded.  Best time
of ``--repeat`` runs (the machine is shared).  Prints a table.

    .venv/bin/python bench/bench_filter.py [--frames 243 --rows 480 --cols 640 --repeat 2]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import tracemalloc


def _run_variant(variant: str, shape: tuple[int, int, int], repeat: int) -> dict:
    import numpy as np
    import scipy.fft

    from palpate.perception.matched_filter import FilterSettings, matched_filter

    video = np.random.default_rng(0).standard_normal(shape, dtype=np.float32)
    video *= 10.0
    video += 128.0
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    settings = FilterSettings()  # Table I
    best = float("inf")
    tracemalloc.start()
    for _ in range(repeat):
        t0 = time.perf_counter()
        if variant == "bare":
            spectrum = scipy.fft.rfftn(video, axes=(0, 1, 2), workers=-1)
            out = scipy.fft.irfftn(spectrum, s=shape, axes=(0, 1, 2), workers=-1, overwrite_x=True)
            del spectrum
        else:
            out = matched_filter(video, 243 / 16, settings)
        best = min(best, time.perf_counter() - t0)
        del out
    _, traced = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "seconds": best,
        "peak_rss_mb": peak_rss / 1024,
        "rss_over_input_mb": (peak_rss - base_rss) / 1024,
        "traced_peak_mb": traced / 2**20,
        "input_mb": video.nbytes / 2**20,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=243)
    parser.add_argument("--rows", type=int, default=480)
    parser.add_argument("--cols", type=int, default=640)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--variant", choices=("bare", "filter"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    shape = (args.frames, args.rows, args.cols)
    if args.variant:
        print(json.dumps(_run_variant(args.variant, shape, args.repeat)))
        return
    results = {}
    for variant in ("bare", "filter"):
        cmd = [sys.executable, __file__, "--variant", variant, "--frames", str(args.frames), "--rows", str(args.rows),
               "--cols", str(args.cols), "--repeat", str(args.repeat)]
        results[variant] = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
    bare, filt = results["bare"], results["filter"]
    print(f"matched filter vs bare rfftn+irfftn on {shape[0]}x{shape[1]}x{shape[2]} float32 "
          f"({bare['input_mb']:.0f} MB), best of {args.repeat}")
    print(f"{'variant':<22}{'time s':>9}{'peak RSS MB':>13}{'RSS-input MB':>14}{'traced MB':>11}")
    for name, r in (("rfftn+irfftn", bare), ("matched_filter (T I)", filt)):
        print(f"{name:<22}{r['seconds']:>9.2f}{r['peak_rss_mb']:>13.0f}{r['rss_over_input_mb']:>14.0f}{r['traced_peak_mb']:>11.0f}")
    print(f"time ratio filter/bare: {filt['seconds'] / bare['seconds']:.2f} (goal <= 1.3); "
          f"filter peak RSS {filt['peak_rss_mb'] / 1024:.2f} GB (goal <= 1.6 GB)")


if __name__ == "__main__":
    main()

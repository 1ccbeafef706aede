"""The lock-in estimator's CPU time per analysis stage on a Table I clip (243 frames of 640x480), in fresh processes.

The clip is the simulator's F1 foam (as bench/bench_analyze.py), rendered
once (not timed), rounded to 8-bit grey levels as a decoded file would be,
and saved as float32 to a temporary file.  Each run is a fresh process
that loads it and calls ``analyze_video`` once with the lock-in estimator
(``DEFAULT_ANALYSIS``, ``estimator="lockin"``); its stage timings are taken
with ``time.process_time`` in place of ``time.perf_counter`` (CPU seconds of
the process, all threads: the machine is shared, CPU time is what the code
costs), and it prints them beside the results (nu, p, a, E, SNR, nu's
standard uncertainty), so two versions of the code can be compared figure
for figure.

``--trees name=PATH,...`` runs each named tree in turn, interleaved over
the repeats (an empty PATH is the installed palpate; a PATH is put first on
PYTHONPATH and must hold a ``palpate`` package, e.g. a copy of the tree with
the old files).  ``--profile N`` prints the N functions of the last run
with the most CPU time of their own (cProfile with ``time.process_time``).

    .venv/bin/python bench/bench_lockin.py [--repeats 2 --trees new=,old=/tmp/old --profile 0]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import cProfile, io, json, pstats, sys, time
import numpy as np
time.perf_counter = time.process_time  # the analysis's stage timings become CPU seconds
from dataclasses import replace
from palpate.perception.pipeline import DEFAULT_ANALYSIS, analyze_video
video = np.load(sys.argv[1])
period, profile = float(sys.argv[2]), int(sys.argv[3])
settings = replace(DEFAULT_ANALYSIS, estimator="lockin")
profiler = cProfile.Profile(time.process_time) if profile else None
start = time.process_time()
if profiler:
    profiler.enable()
result = analyze_video(video, period, settings)
if profiler:
    profiler.disable()
cpu = time.process_time() - start
text = ""
if profiler:
    stream = io.StringIO()
    pstats.Stats(profiler, stream=stream).sort_stats("tottime").print_stats(profile)
    text = stream.getvalue()
print(json.dumps({"cpu": cpu, "timings": result.timings, "nu": result.nu, "center": list(result.center_xy),
                  "axis": list(result.axis_xy), "energy": result.energy, "snr": result.snr,
                  "nu_std": result.nu_std, "roi": list(result.roi), "mask_px": int(result.mask.sum()),
                  "profile": text}))
"""


def render(path: Path, frames: int, size: tuple[int, int], fps: float) -> float:
    """Render the F1 clip, rounded to 8 bits, to ``path`` (.npy float32); returns its period in frames."""
    import numpy as np

    from palpate.mocks.catalogue import get_object
    from palpate.mocks.render import render_clip

    period = frames / 16
    clip = render_clip(get_object("F1"), amplitude_mm=2.0, period_frames=period, n_frames=frames, size=size, fps=fps)
    np.save(path, np.clip(np.round(clip.video), 0, 255).astype(np.float32))
    return period


def run(tree: str, clip: Path, period: float, profile: int) -> dict:
    """One fresh process analysing the clip with the palpate found at ``tree`` (empty: the installed one)."""
    env = dict(os.environ)
    if tree:
        env["PYTHONPATH"] = tree + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", CHILD, str(clip), repr(period), str(profile)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=243)
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--fps", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--trees", default="installed=", help="name=PATH,... (empty PATH: the installed palpate)")
    parser.add_argument("--profile", type=int, default=0, help="print this many functions of the last run's profile")
    args = parser.parse_args()
    cols, rows = (int(v) for v in args.size.split("x"))
    trees = [item.split("=", 1) for item in args.trees.split(",")]
    with tempfile.TemporaryDirectory(prefix="palpate-bench-lockin-") as workdir:
        clip = Path(workdir) / "clip.npy"
        period = render(clip, args.frames, (cols, rows), args.fps)
        duration = args.frames / args.fps
        print(f"clip: F1, {args.frames} frames of {cols}x{rows} (8-bit grey levels) = {duration:.2f} s at "
              f"{args.fps:g} fps; load average " + " ".join(f"{v:.2f}" for v in os.getloadavg()))
        results: dict[str, list[dict]] = {name: [] for name, _ in trees}
        for repeat in range(args.repeats):
            for name, path in trees:
                profile = args.profile if repeat == args.repeats - 1 else 0
                results[name].append(run(path, clip, period, profile))
        for name, runs in results.items():
            stages = {k: statistics.median(r["timings"][k] for r in runs) for k in runs[0]["timings"]}
            cpu = statistics.median(r["cpu"] for r in runs)
            last = runs[-1]
            print(f"\n{name}: analysis CPU {cpu:.2f} s (median of {len(runs)}), {cpu / duration:.2f}x the clip; "
                  "stages CPU s: " + " ".join(f"{k}={v:.2f}" for k, v in stages.items()))
            print(f"  nu {last['nu']:.6f}  p ({last['center'][0]:.3f}, {last['center'][1]:.3f})  "
                  f"a ({last['axis'][0]:.6f}, {last['axis'][1]:.6f})  E {last['energy']:.6g}  SNR {last['snr']:.6g}  "
                  f"nu_std {last['nu_std']}  ROI {last['roi']}  mask {last['mask_px']} px")
            if last["profile"]:
                print(last["profile"])


if __name__ == "__main__":
    main()

"""Benchmark: the whole analysis of a Table I-sized clip (243 frames of 640x480 at 60 fps) vs its duration.

The clip is the simulator's F1 foam (rendered once, not timed).  Prints the
time per stage and the real-time factor (analysis time / clip duration) for
the LK and DIS backends.

    .venv/bin/python bench/bench_analyze.py [--frames 243 --size 640x480]
"""

from __future__ import annotations

import argparse
import logging
import time

from palpate.mocks.render import render_clip
from palpate.perception.pipeline import AnalysisSettings, analyze_video
from palpate.policy.catalogue import get_object


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=243)
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--fps", type=float, default=60.0)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    cols, rows = (int(v) for v in args.size.split("x"))
    period = args.frames / 16
    t0 = time.perf_counter()
    clip = render_clip(get_object("F1"), amplitude_mm=2.0, period_frames=period, n_frames=args.frames,
                       size=(cols, rows), fps=args.fps)
    render_s = time.perf_counter() - t0
    duration = args.frames / args.fps
    print(f"clip: F1, {args.frames} frames of {cols}x{rows} at {args.fps:g} fps = {duration:.2f} s "
          f"(rendered in {render_s:.1f} s, not timed)")
    print(f"{'flow':<6}{'analysis s':>12}{'x duration':>12}{'goal':>8}{'nu':>8}{'periodic':>10}  stages s")
    for method, goal in (("lk", 1.0), ("dis", 0.5)):
        t0 = time.perf_counter()
        result = analyze_video(clip.video, period, AnalysisSettings(flow=method))
        elapsed = time.perf_counter() - t0
        nu = f"{result.nu:.3f}" if result.nu is not None else "-"
        stages = " ".join(f"{k}={v:.1f}" for k, v in result.timings.items())
        print(f"{method:<6}{elapsed:>12.2f}{elapsed / duration:>12.2f}{goal:>8.1f}{nu:>8}{str(result.periodic):>10}  {stages}")


if __name__ == "__main__":
    main()

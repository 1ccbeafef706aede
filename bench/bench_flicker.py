"""Benchmark: false alarms and detection rate of the mains-flicker check (``palpate cameras --preview``).

Synthetic mean-brightness series: white noise of sigma 1 on a mean of 100,
with or without a 100 Hz lamp flicker seen at the camera's rate.

    .venv/bin/python bench/bench_flicker.py
"""

from __future__ import annotations

import math

import numpy as np

from palpate.sensing.flicker import measure_flicker

SEED = 2
NOISE_TRIALS = 4000
FLICKER_TRIALS = 1000


def main() -> None:
    rng = np.random.default_rng(SEED)
    for fps, n in ((30.0, 60), (47.0, 120), (50.0, 120), (60.0, 120), (60.0, 600)):
        calls = sum(measure_flicker(rng.normal(100, 1, n), fps).present for _ in range(NOISE_TRIALS))
        print(f"noise alone, {n} frames at {fps:g} fps: flicker called in {100 * calls / NOISE_TRIALS:.3f} % "
              f"of {NOISE_TRIALS}")
    n, fps = 120, 60.0
    t = np.arange(n) / fps
    for factor in (0.5, 1.0, 1.5, 2.0):
        amplitude = factor * math.sqrt(100 / n)  # in units of the per-frame noise sigma
        hits = 0
        for _ in range(FLICKER_TRIALS):
            series = 100 + amplitude * np.sin(2 * np.pi * 100 * t + rng.uniform(0, 2 * np.pi)) + rng.normal(0, 1, n)
            hits += measure_flicker(series, fps).at(50).present
        print(f"flicker of {amplitude:.2f} sigma ({factor:g} x sigma*sqrt(100/n)), {n} frames at {fps:g} fps: "
              f"found in {100 * hits / FLICKER_TRIALS:.1f} % of {FLICKER_TRIALS}")


if __name__ == "__main__":
    main()

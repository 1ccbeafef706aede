"""Benchmark: how well ``palpate calibrate``'s opening map follows a non-linear jaw, by points and interpolation.

The truth is the Dynamixel emulator's bent linkage (RH-P12-RN-like: 1060
ticks for 102.5 mm, about 9 mm off a straight line mid-stroke).  The
calibration's points are read as a person with calipers would (0.01 mm at
whole ticks); the figure is the largest error over the whole stroke, mm.

    .venv/bin/python bench/bench_jaw_map.py
"""

from __future__ import annotations

import numpy as np

from palpate.actuators.jaw_map import JawMap
from palpate.mocks.dynamixel_emulator import JawMechanics

TRUTH = JawMechanics(ticks_closed=1100, ticks_open=40, closed_mm=1.5, open_mm=104.0, stops=True, bend=0.35)
INTERMEDIATE_POINTS = (0, 2, 3, 5, 8)


def largest_error_mm(points: int, interpolation: str) -> float:
    """Largest |map - truth| over the stroke for ``points`` evenly spaced points between the two stops, mm."""
    ticks = np.linspace(40, 1100, 2001)
    exact = np.array([TRUTH.opening_mm(t) for t in ticks])
    knots = np.round(np.linspace(40, 1100, points + 2))
    jaw_map = JawMap([(t, round(TRUTH.opening_mm(t), 2)) for t in knots], interpolation)
    return float(np.max(np.abs(np.array([jaw_map.to_mm(t) for t in ticks]) - exact)))


def main() -> None:
    print("| intermediate points | straight segments | PCHIP |")
    print("|---|---|---|")
    for points in INTERMEDIATE_POINTS:
        print(f"| {points} | {largest_error_mm(points, 'linear'):.3f} mm | {largest_error_mm(points, 'pchip'):.3f} mm |")


if __name__ == "__main__":
    main()

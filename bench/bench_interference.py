"""Benchmark: nu under interference that overlaps the object, single sine against a coded (multisine) stimulus.

Rows: interference kind (a shadow band moving across the block, a thin cable
swinging across it, light flicker on it; :mod:`palpate.mocks.distractors`)
x its frequency (0.9x and 2x the sine's), each with 3x the object's motion
(displacement amplitude 3x the block's peak deflection; for the flicker a
brightness amplitude 3x the brightness change of the block's motion at its
texture's gradient), plus a row without interference.  Each row renders two
clips of the same length from the same photographs and seed
(:mod:`palpate.mocks.photo_squeeze`): one squeezed by the raised cosine of
period ``--period`` frames, one by the multisine code (levels = reference /
max).  Columns: true nu; the single sine's nu and error by the lock-in and by
the per-frame flow (``analyze_video``, estimators ``lockin`` and ``flow``);
the coded stimulus's nu and error (:func:`palpate.perception.coded_filter.coded_analysis`)
and which of its frequencies it rejected.

The code: equal cosines at odd harmonics of a repetition of ``--code-period``
frames (default 160, three repetitions in 480 frames; harmonics 7, 9, 11, 13,
17, 21 put its lines at 0.7x .. 2.1x the sine's frequency), from
``palpate.actuators.stimulus_codes.MultisineWaveform`` (a numpy stand-in with
Schroeder phases if that module is absent).

    .venv/bin/python bench/bench_interference.py                 # the table (about 5 min on 2 cores)
    .venv/bin/python bench/bench_interference.py --size 96,128   # smaller, faster frames
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace

import numpy as np

from palpate.mocks.distractors import INTERFERENCE_KINDS, make_distractor
from palpate.mocks.photo_squeeze import make_squeeze_clip
from palpate.perception.coded_filter import coded_analysis
from palpate.perception.pipeline import DEFAULT_ANALYSIS, analyze_video

#: odd harmonics: a second-order product of two odd lines (their sum or difference) is even, so the object's
#: own nonlinearity (brightness is not linear in displacement) never lands on a code line
CODE_HARMONICS = (7, 9, 11, 13, 17, 21)
#: the interference frequencies, in multiples of the sine's
FACTORS = (0.9, 2.0)
#: the goal of issue 15: the coded nu within this of the truth
GOAL = 0.03


def multisine_reference(n_frames: int, code_period: float, harmonics: tuple[int, ...]) -> tuple[np.ndarray, str]:
    """The code's squeeze depth per frame (0..1 of its range) and where it came from."""
    t = np.arange(n_frames, dtype=np.float64)
    try:
        from palpate.actuators.stimulus_codes import MultisineWaveform
    except ImportError:
        k = np.asarray(harmonics, np.float64)
        phases = -np.pi * k * (k - 1) / k.size  # Schroeder's phases: a low crest factor
        s = np.cos(2 * np.pi * np.outer(t, k) / code_period + phases).sum(axis=1)
        return (s - s.min()) / np.ptp(s), "numpy multisine (Schroeder phases)"
    wave = MultisineWaveform(contact_mm=10.0, amplitude_mm=1.0, period_s=code_period, harmonics=harmonics)
    return np.asarray(wave.depth_at(t), np.float64), "palpate.actuators.stimulus_codes.MultisineWaveform"


def run_row(kind: str | None, factor: float | None, args: argparse.Namespace, reference: np.ndarray) -> dict:
    size = tuple(int(v) for v in args.size.split(","))
    common = dict(size=size, n_frames=args.frames, period_frames=args.period, deflection_px=args.deflection,
                  texture=args.texture, background=args.background, seed=args.seed)
    extras = () if kind is None else (make_distractor(kind, factor / args.period, args.motion),)
    row: dict = {"interference": kind or "none", "factor": factor}
    start = time.perf_counter()
    sine = make_squeeze_clip(**common, distractors=extras)
    row["truth_sine"] = sine.nu
    for name, settings in (("lockin", replace(DEFAULT_ANALYSIS, estimator="lockin")), ("flow", DEFAULT_ANALYSIS)):
        result = analyze_video(sine.video, args.period, settings)
        row[f"sine_{name}"] = result.nu
    coded_clip = make_squeeze_clip(**common, levels=reference / reference.max(), distractors=extras)
    row["truth_coded"] = coded_clip.nu
    coded = coded_analysis(coded_clip.video, reference)
    row["coded"] = coded.nu
    row["coded_rejected_cpf"] = [f for f, bad in zip(coded.frequencies_cpf, coded.rejected) if bad]
    row["coded_periodic"] = coded.periodic
    row["seconds"] = time.perf_counter() - start
    return row


def _fmt(value: float | None, truth: float) -> tuple[str, str]:
    if value is None or not math.isfinite(value):
        return "  none", "   n/a"
    return f"{value:6.3f}", f"{value - truth:+6.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="144,192", help="ROWS,COLS of the frames")
    parser.add_argument("--frames", type=int, default=480)
    parser.add_argument("--period", type=float, default=16.0, help="the sine's period, frames")
    parser.add_argument("--code-period", type=float, default=160.0, help="one repetition of the code, frames")
    parser.add_argument("--deflection", type=float, default=2.0, help="the block's peak deflection, px")
    parser.add_argument("--motion", type=float, default=3.0, help="the interference's strength over the object's")
    parser.add_argument("--texture", default="gravel")
    parser.add_argument("--background", default="grass")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--kinds", default=",".join(INTERFERENCE_KINDS))
    parser.add_argument("--out", default=None, help="write the rows to this JSON file")
    args = parser.parse_args()
    reference, source = multisine_reference(args.frames, args.code_period, CODE_HARMONICS)
    f0 = 1.0 / args.period
    lines = [k / args.code_period for k in CODE_HARMONICS]
    print(f"{args.frames} frames of {args.size.replace(',', 'x')} px, texture {args.texture}, peak deflection "
          f"{args.deflection:g} px; sine period {args.period:g} frames ({f0:.4g} cycles/frame); code: {source}, "
          f"lines at {', '.join(f'{f / f0:.2f}' for f in lines)} x the sine's frequency; interference at "
          f"{args.motion:g}x the object's motion")
    rows = [run_row(None, None, args, reference)]
    for kind in args.kinds.split(","):
        for factor in FACTORS:
            rows.append(run_row(kind, factor, args, reference))
    header = (f"{'interference':>12} {'freq':>5} | {'true nu':>7} | {'sine lock-in':>13} {'err':>6} | "
              f"{'sine flow':>9} {'err':>6} | {'true nu':>7} | {'coded':>6} {'err':>6} | rejected (cpf)")
    print(header)
    print("-" * len(header))
    for row in rows:
        freq = "-" if row["factor"] is None else f"{row['factor']:g}x"
        lock, lock_err = _fmt(row["sine_lockin"], row["truth_sine"])
        flow, flow_err = _fmt(row["sine_flow"], row["truth_sine"])
        coded, coded_err = _fmt(row["coded"], row["truth_coded"])
        rejected = ", ".join(f"{f:.4g}" for f in row["coded_rejected_cpf"]) or "-"
        print(f"{row['interference']:>12} {freq:>5} | {row['truth_sine']:7.3f} | {lock:>13} {lock_err} | "
              f"{flow:>9} {flow_err} | {row['truth_coded']:7.3f} | {coded} {coded_err} | {rejected}")
    coded_errors = [abs(r["coded"] - r["truth_coded"]) if r["coded"] is not None else math.inf for r in rows]
    print(f"coded within {GOAL} of the truth on {sum(e <= GOAL for e in coded_errors)} of {len(rows)} rows "
          f"(worst {max(coded_errors):.3f}); {sum(r['seconds'] for r in rows):.0f} s")
    if args.out:
        with open(args.out, "w", encoding="utf-8") as handle:
            json.dump({"args": vars(args), "reference": source, "rows": rows}, handle, indent=1)


if __name__ == "__main__":
    main()

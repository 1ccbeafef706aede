"""Benchmark: storage stiffness and loss tangent of the viscoelastic catalogue objects over a decade of frequency.

Each viscoelastic object of the catalogue (a standard linear solid: V1 gel,
V2 dough, V3 rubber ball) is squeezed on the mock rig (``configs/rigs/mock.yaml``:
the mock gripper driver with its 5 N/mm fingers, the safety limits, a
simulated clock) by the :class:`~palpate.actuators.stimulus.StimulusStreamer`
at 100 Hz: at each period a raised-cosine squeeze of ``--amplitude`` mm about
a ``--preload`` mm mean depth (so the effort never falls to zero), for
``--cycles`` cycles.  :func:`palpate.perception.frequency_response.mechanical_point`
turns the trace's measured compression and effort into a complex stiffness per
frequency; the fingers' series compliance is removed with a reference measured
the same way on the RIGID block at the same frequency
(:func:`~palpate.perception.frequency_response.remove_series_compliance`), as a
lab would.  The truth is :meth:`ObjectSpec.complex_stiffness`.

With ``--video`` the rig's synthetic camera films every squeeze (the stream
then runs at the camera's frame rate, one frame per setpoint) and
:func:`~palpate.perception.frequency_response.visual_strain_ratio` gives the
visible axial strain per mm of command and its lag behind the command; the
truth is the world's jaw compression over the object's mean visible length
(the rest width minus the mean compression: the strain a camera sees is
relative to the squeezed object's size); it lags the command by the motor's
lag and the fingers' give.  Slow: ~10 s per 1000 frames.

Goal (issue 15): storage stiffness and loss tangent within 10 % at every
frequency of the decade, for every object.  Exit status 1 when missed.

    .venv/bin/python bench/bench_spectroscopy.py [--objects V1,V2] [--periods 4,2,1,0.4]
        [--amplitude 1.0] [--preload 4.0] [--cycles 5] [--effort-noise 0.02] [--plot DIR] [--raw] [--video]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import dataclasses

import numpy as np

from palpate.actuators.stimulus import SqueezeWaveform, StimulusStreamer
from palpate.mocks.catalogue import load_catalogue
from palpate.mocks.objects import ObjectSpec
from palpate.perception.frequency_response import (
    FrequencyPoint,
    FrequencyResponse,
    lockin_amplitude,
    mechanical_point,
    remove_series_compliance,
    visual_strain_ratio,
)
from palpate.policy.loop.contact import move_to
from palpate.policy.loop.rig import build_rig, load_rig_config

#: a decade: 0.25 .. 2.5 Hz; the fastest keeps pi A / T (8 mm/s at 1 mm) far below the rig's 80 mm/s limit
PERIODS_S = (4.0, 2.0, 1.0, 0.4)
#: peak-to-peak squeeze depth, mm: small-signal (the objects are linear) yet 1e4 x any encoder step
AMPLITUDE_MM = 1.0
#: mean depth below contact, mm: keeps the most dissipative object (V2 at 2.5 Hz: |K*| ~ 3 N/mm, k 0.4 N/mm)
#: loaded through the whole cycle (k x0 > |K*| A / 2)
PRELOAD_MM = 4.0
#: the rigid reference sits on the 5 N/mm fingers: a smaller preload keeps its force (~5 N/mm) under the limits
REFERENCE_OBJECT = "RIGID"
REFERENCE_PRELOAD_MM = 1.0
#: cycles per frequency (mechanical_point drops the first, settling one)
CYCLES = 5
RATE_HZ = 100.0
APPROACH_SPEED_MM_S = 5.0
GOAL_RELATIVE = 0.10


def measure(name: str, periods: tuple[float, ...], amplitude_mm: float, preload_mm: float, cycles: int,
            rate_hz: float, effort_noise: float = 0.0, seed: int = 0,
            video: bool = False) -> tuple[list[FrequencyPoint], list[complex]]:
    """Raw (motor-side) frequency points of one catalogue object on the mock rig.

    ``effort_noise`` (N, std) is added to the mock's effort readings, which have none (a force sensor's noise).
    With ``video`` each point carries the visible strain (the stream runs at the camera's rate); the second
    list holds the true strain ratios then (jaw compression / rest width per mm of command).
    """
    rng = np.random.default_rng(seed)
    cfg = load_rig_config(overrides=[f"camera.synthetic.object={name}"])
    rig = build_rig(cfg)
    actuator, clock, world, camera = rig.actuator, rig.clock, rig.world, rig.camera
    points, truths = [], []
    try:
        actuator.connect()
        actuator.enable()
        contact = world.rest_width_mm  # the truth; the AC ratio does not depend on it
        actuator.set_contact(contact)
        if video:
            camera.open()
            rate_hz = camera.fps
        for period in periods:
            centre = contact - preload_mm
            move_to(actuator, clock, centre, APPROACH_SPEED_MM_S, rate_hz)
            frames: list[np.ndarray] = []
            jaw: list[float] = []
            tick_t: list[float] = []

            def grab(t: float) -> None:
                frames.append(np.asarray(camera.read().image))
                jaw.append(world.compression_mm)
                tick_t.append(t)

            waveform = SqueezeWaveform(centre, amplitude_mm, period)
            trace = StimulusStreamer(actuator, clock, rate_hz, on_tick=grab if video else None).run(waveform, cycles)
            effort = trace.effort + rng.normal(0.0, effort_noise, trace.effort.shape) if effort_noise else trace.effort
            point = mechanical_point(trace.measured_t, contact - trace.measured_mm, effort, 1.0 / period,
                                     trace.effort_unit)
            if video:
                n = len(frames) - 1  # the last tick closes the last cycle: whole cycles without it
                command = np.asarray(waveform.depth_at(np.asarray(tick_t[:n])))
                period_frames = period * rate_hz
                ratio, lag = visual_strain_ratio(np.stack(frames[:n]), period_frames, command)
                point = dataclasses.replace(point, strain_ratio=ratio, strain_lag_rad=lag)
                index = np.arange(n, dtype=float)
                squeezed = np.asarray(jaw[:n])
                visible_mm = world.spec.rest_width_mm - float(squeezed.mean())  # the camera sees the squeezed length
                truths.append(lockin_amplitude(index, squeezed, 1.0 / period_frames).amplitude / visible_mm
                              / lockin_amplitude(index, command, 1.0 / period_frames).amplitude)
            points.append(point)
    finally:
        rig.close(opening_mm=cfg.limits.max_opening_mm)
    return points, truths


def truth_curve(spec: ObjectSpec, freqs: np.ndarray, compression_mm: float) -> np.ndarray:
    return np.array([spec.complex_stiffness(float(f), compression_mm) for f in freqs])


def relative(estimate: float, truth: float) -> float:
    return abs(estimate - truth) / abs(truth)


def plot(path: Path, spec: ObjectSpec, response: FrequencyResponse, raw: FrequencyResponse, preload_mm: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    freqs = np.array([p.frequency_hz for p in response.points])
    dense = np.geomspace(freqs.min() / 2, freqs.max() * 2, 200)
    truth = truth_curve(spec, dense, preload_mm)
    fig, (ax_mag, ax_phase) = plt.subplots(2, 1, sharex=True, figsize=(6, 6))
    ax_mag.plot(dense, np.abs(truth), "k-", label="truth |K*|")
    ax_mag.plot(dense, truth.real, "k--", lw=0.8, label="truth storage K'")
    ax_mag.errorbar(freqs, [abs(p.stiffness) for p in response.points],
                    yerr=[p.stiffness_std for p in response.points], fmt="o", label="estimate |K*|")
    ax_mag.plot(freqs, [p.storage for p in response.points], "s", mfc="none", label="estimate K'")
    ax_mag.plot(freqs, [abs(p.stiffness) for p in raw.points], "x", color="grey", label="raw (motor side)")
    ax_mag.set_xscale("log")
    ax_mag.set_yscale("log")
    ax_mag.set_ylabel(f"stiffness, {response.points[0].effort_unit}/mm")
    ax_mag.legend(fontsize=8)
    ax_mag.set_title(f"{spec.name}: {spec.description}", fontsize=8, wrap=True)
    ax_phase.plot(dense, np.degrees(np.angle(truth)), "k-", label="truth")
    ax_phase.plot(freqs, [math.degrees(math.atan(p.loss_tangent)) for p in response.points], "o", label="estimate")
    ax_phase.plot(freqs, [math.degrees(math.atan(p.loss_tangent)) for p in raw.points], "x", color="grey",
                  label="raw (motor side)")
    ax_phase.set_xlabel("frequency, Hz")
    ax_phase.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax_phase.set_xticks(freqs, [f"{f:g}" for f in freqs])
    ax_phase.set_ylabel("phase of K* (loss angle), deg")
    ax_phase.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", default="", help="comma-separated names (default: every viscoelastic object)")
    parser.add_argument("--periods", default=",".join(f"{p:g}" for p in PERIODS_S), help="periods, s")
    parser.add_argument("--amplitude", type=float, default=AMPLITUDE_MM, help="peak-to-peak depth, mm")
    parser.add_argument("--preload", type=float, default=PRELOAD_MM, help="mean depth below contact, mm")
    parser.add_argument("--cycles", type=int, default=CYCLES)
    parser.add_argument("--plot", type=Path, default=None, help="write one figure per object into DIR")
    parser.add_argument("--effort-noise", type=float, default=0.0,
                        help="Gaussian noise added to every effort reading, N std (the mock has none)")
    parser.add_argument("--video", action="store_true", help="film each squeeze and measure the visible strain")
    parser.add_argument("--raw", action="store_true", help="also show the uncorrected (motor-side) estimate")
    args = parser.parse_args(argv)
    catalogue = load_catalogue()
    names = [n for n in args.objects.split(",") if n] or [n for n, s in catalogue.items() if s.is_viscoelastic]
    periods = tuple(float(p) for p in args.periods.split(","))
    start = time.perf_counter()
    reference, _ = measure(REFERENCE_OBJECT, periods, args.amplitude, REFERENCE_PRELOAD_MM, args.cycles, RATE_HZ,
                           args.effort_noise, seed=1)
    print(f"drive reference ({REFERENCE_OBJECT}): " + ", ".join(
        f"{p.frequency_hz:g} Hz {p.stiffness.real:.4f}{p.stiffness.imag:+.4f}i" for p in reference) + " N/mm")
    if args.plot is not None:
        args.plot.mkdir(parents=True, exist_ok=True)
    worst = 0.0
    header = (f"{'object':6} {'f Hz':>5} {'K_true':>8} {'K_est':>8} {'err':>6} {'tan_true':>8} {'tan_est':>8} "
              f"{'+-std':>7} {'err':>6}")
    if args.raw:
        header += f" {'raw K':>8} {'raw tan':>8}"
    print(header)
    for name in names:
        spec = catalogue[name]
        raw, strain_truth = measure(name, periods, args.amplitude, args.preload, args.cycles, RATE_HZ,
                                    args.effort_noise, seed=2 + sum(map(ord, name)), video=args.video)
        corrected = [remove_series_compliance(p, r.stiffness) for p, r in zip(raw, reference)]
        for p, q in zip(corrected, raw):
            truth = spec.complex_stiffness(p.frequency_hz, args.preload)
            tan_truth = truth.imag / truth.real
            e_storage, e_tan = relative(p.storage, truth.real), relative(p.loss_tangent, tan_truth)
            worst = max(worst, e_storage, e_tan)
            line = (f"{name:6} {p.frequency_hz:5.2f} {truth.real:8.4f} {p.storage:8.4f} {100 * e_storage:5.1f}% "
                    f"{tan_truth:8.4f} {p.loss_tangent:8.4f} {p.loss_tangent_std:7.4f} {100 * e_tan:5.1f}%")
            if args.raw:
                line += f" {q.storage:8.4f} {q.loss_tangent:8.4f}"
            print(line)
        for p, truth in zip(corrected, strain_truth):
            print(f"{'':6} {p.frequency_hz:5.2f} visible strain {abs(p.strain_ratio):.5f}/mm (truth {abs(truth):.5f}, "
                  f"{100 * relative(abs(p.strain_ratio), abs(truth)):.1f} %), lag {p.strain_lag_rad:.3f} rad "
                  f"(truth {-np.angle(truth):.3f})")
        if args.plot is not None:
            out = args.plot / f"spectroscopy_{name}.png"
            plot(out, spec, FrequencyResponse(tuple(corrected)), FrequencyResponse(tuple(raw)), args.preload)
            print(f"  figure: {out}")
    ok = worst <= GOAL_RELATIVE
    print(f"worst relative error {100 * worst:.2f} % (goal <= {100 * GOAL_RELATIVE:.0f} %): "
          f"{'met' if ok else 'MISSED'}; {time.perf_counter() - start:.1f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: what each stimulus family offers per mm of depth and per mm/s of speed.

For each waveform (one repetition of ``period_s``, depth ``0..A``), sampled
densely over a repetition:

* crest factor: half the depth range over the r.m.s. of the depth about its
  mean (sqrt 2 = 1.41 for the raised cosine);
* speed factor: peak speed over the raised cosine's ``pi A / T`` at the same
  depth and repetition (the amplitude a speed limit allows is ``1 / factor``
  of the sine's);
* r.m.s. at the speed limit: the r.m.s. depth about its mean when the
  amplitude is the largest the speed limit allows, relative to the sine's;
* speed-matched repetition: the repetition at which the code is exactly as
  fast as that sine (:func:`speed_matched_period_s`);
* lines: how many frequencies carry the code (``frequencies_hz``), the share
  of the non-DC power on them (for the stepped sine: each step's power at its
  own frequency), and their spread (strongest over weakest, dB; the PRBS's
  lines follow the smoothed chip's envelope).

Every figure compares with the raised cosine of period ``PERIOD_S`` and the
same depth ``A``.

    .venv/bin/python bench/bench_stimulus_codes.py
"""

from __future__ import annotations

import math

import numpy as np

from palpate.actuators.stimulus import SqueezeWaveform
from palpate.actuators.stimulus_codes import SteppedSineWaveform, speed_matched_period_s, waveform_from_settings

PERIOD_S = 2.0
AMPLITUDE_MM = 1.0
CONTACT_MM = 40.0
SAMPLES = 1 << 16  # per repetition: far beyond the highest line of every case below
CASES = [
    ("sine", {}),
    ("multisine", {"harmonics": (1, 2, 3)}),
    ("multisine", {}),  # the default lines
    ("multisine", {"harmonics": tuple(range(1, 9))}),
    ("multisine", {"harmonics": tuple(range(1, 33))}),
    ("prbs", {"order": 3}),
    ("prbs", {}),  # the default order
    ("prbs", {"order": 5}),
    ("prbs", {"order": 7}),
    ("stepped", {}),  # the default decade
]


def figures(kind: str, params: dict) -> dict[str, float | str]:
    """The figures of one waveform (see the module docstring)."""
    wave = waveform_from_settings(kind, CONTACT_MM, AMPLITUDE_MM, PERIOD_S, **params)
    sine = SqueezeWaveform(CONTACT_MM, AMPLITUDE_MM, PERIOD_S)
    t = wave.period_s * np.arange(SAMPLES) / SAMPLES
    depth = np.asarray(wave.depth_at(t + wave.period_s))
    rms = float(depth.std())
    sine_rms = AMPLITUDE_MM / (2.0 * math.sqrt(2.0))
    speed_factor = wave.peak_speed_mm_s / sine.peak_speed_mm_s
    if isinstance(wave, SteppedSineWaveform):  # each step's power at its own frequency, averaged over the steps
        shares = []
        for start, end, _ in wave.steps():
            segment = np.asarray(wave.depth_at(start + (end - start) * (np.arange(4096) + 0.5) / 4096))
            power = np.abs(np.fft.rfft(segment)) ** 2
            shares.append(power[wave.cycles] / power[1:].sum())
        on_lines, spread = float(np.mean(shares)), "n/a"
    else:
        power = np.abs(np.fft.rfft(depth)) ** 2
        lines = power[np.rint(np.asarray(wave.frequencies_hz) * wave.period_s).astype(int)]
        on_lines, spread = float(lines.sum() / power[1:].sum()), f"{10 * math.log10(lines.max() / lines.min()):.1f} dB"
    label = kind + "".join(f" {k}={v if not isinstance(v, tuple) or len(v) < 6 else f'1..{v[-1]}'}"
                           for k, v in params.items())
    matched = f"{speed_matched_period_s(kind, PERIOD_S, **params):.3g} s" if kind != "stepped" else "n/a"
    return {
        "waveform": label,
        "repetition": f"{wave.period_s:.3g} s",
        "crest": f"{0.5 * float(depth.max() - depth.min()) / rms:.2f}",
        "speed_factor": f"{speed_factor:.2f}",
        "rms_at_speed_limit": f"{rms / speed_factor / sine_rms:.2f}",
        "matched": matched,
        "lines": str(len(wave.frequencies_hz)),
        "on_lines": f"{100 * on_lines:.2f} %",
        "spread": spread,
    }


def main() -> None:
    print(f"A = {AMPLITUDE_MM:g} mm, period_s = {PERIOD_S:g} s ({SAMPLES} samples per repetition); "
          f"the sine compared with has period {PERIOD_S:g} s")
    print("| waveform | repetition | crest factor | peak speed / sine's | r.m.s. at the speed limit / sine's "
          "| speed-matched repetition | lines | power on the lines | line spread |")
    print("|---|---|---|---|---|---|---|---|---|")
    for kind, params in CASES:
        f = figures(kind, params)
        print("| " + " | ".join(f.values()) + " |")


if __name__ == "__main__":
    main()

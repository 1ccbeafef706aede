"""The matched filter for a coded stimulus (perception/coded_filter.py), against the photo-squeeze truth.

Clips from :mod:`palpate.mocks.photo_squeeze` (photographs warped by an
analytic field, exact nu) squeezed by a multisine code, with interference
from :mod:`palpate.mocks.distractors` overlapping the block; the single
sine (the lock-in of :func:`palpate.perception.pipeline.analyze_video`) sees
the same interference on the same scene for comparison.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from palpate.mocks.distractors import Cable, Flicker
from palpate.mocks.photo_squeeze import make_squeeze_clip
from palpate.perception.coded_filter import CodedSettings, code_frequencies, coded_analysis
from palpate.perception.errors import InputError
from palpate.perception.pipeline import DEFAULT_ANALYSIS, analyze_video

N_FRAMES = 480
PERIOD = 16.0  # the single sine's period, frames: "the stimulus frequency" is 1/16 cycles/frame
CODE_PERIOD = 160.0  # one repetition of the code (three in the clip)
CODE_HARMONICS = (7, 9, 11, 13, 17, 21)  # lines at 0.7x .. 2.1x the sine's frequency; 9 is 0.9x exactly
CELL = {"size": (96, 128), "n_frames": N_FRAMES, "deflection_px": 2.0, "texture": "gravel", "background": "grass",
        "period_frames": PERIOD, "seed": 1}
TOLERANCE = 0.03  # issue 15: the coded stimulus keeps nu within 0.03 of the truth


def _code() -> np.ndarray:
    """The multisine's depth per frame (0 .. max), equal cosines at CODE_HARMONICS / CODE_PERIOD."""
    t = np.arange(N_FRAMES, dtype=np.float64)
    k = np.asarray(CODE_HARMONICS, np.float64)
    s = np.cos(2 * np.pi * np.outer(t, k) / CODE_PERIOD - np.pi * k * (k - 1) / k.size).sum(axis=1)
    return 0.5 + 1.5 * (s - s.min()) / np.ptp(s)  # any unit and offset: only the shape matters


@lru_cache(maxsize=None)
def _coded_clip(distractor=None):
    ref = _code()
    extras = () if distractor is None else (distractor,)
    clip = make_squeeze_clip(**CELL, levels=(ref - ref.min()) / np.ptp(ref), distractors=extras)
    return clip, coded_analysis(clip.video, ref)


def test_the_code_frequencies_are_the_references_lines():
    bins, amplitude = code_frequencies(_code())
    assert tuple(bins) == tuple(3 * k for k in CODE_HARMONICS)  # 480 frames hold three repetitions
    assert np.allclose(np.abs(amplitude), np.abs(amplitude[0]), rtol=1e-6)  # equal lines


def test_without_interference_the_coded_nu_is_the_truth():
    clip, found = _coded_clip()
    assert found.periodic and not any(found.rejected)
    assert abs(found.nu - clip.nu) < TOLERANCE
    assert np.all(np.abs(np.asarray(found.nu_per_frequency) - clip.nu) < TOLERANCE)
    assert np.hypot(*(found.center_xy - clip.center_xy)) < 3.0
    assert abs(found.axis_xy @ clip.axis_xy) > 0.99
    # the object found is the block (at rest it is 36 % of the frame)
    overlap = np.count_nonzero(found.mask & clip.mask) / np.count_nonzero(found.mask | clip.mask)
    assert overlap > 0.8


def test_a_2x_cable_across_the_object_leaves_the_coded_nu_where_the_sine_drifts():
    cable = Cable(frequency_cpf=2.0 / PERIOD, motion=3.0)  # on the sine's second harmonic
    clip, found = _coded_clip(cable)
    assert found.periodic and abs(found.nu - clip.nu) < TOLERANCE, (found.nu, clip.nu)
    # the interfered line is the one beside 2/T (0.125 cpf: the code's 0.13125 cpf line); the others are kept
    freqs = np.asarray(found.frequencies_cpf)
    interfered = int(np.argmin(np.abs(freqs - 2.0 / PERIOD)))
    assert found.rejected[interfered] and found.reasons[interfered]
    assert sum(found.rejected) <= 2
    # the single sine at the same interference (same scene, its own raised cosine) drifts
    sine = make_squeeze_clip(**CELL, distractors=(cable,))
    result = analyze_video(sine.video, PERIOD, replace(DEFAULT_ANALYSIS, estimator="lockin"))
    assert result.nu is None or abs(result.nu - sine.nu) > TOLERANCE, (result.nu, sine.nu)
    # E is that of the object's motion: the cable raises it no more than noise would
    clean = _coded_clip()[1]
    assert found.energy == pytest.approx(clean.energy, rel=0.25)


def test_an_interferer_on_a_code_line_is_rejected_by_the_consensus():
    flicker = Flicker(frequency_cpf=0.9 / PERIOD, motion=3.0)  # exactly the code's 9th harmonic line
    clip, found = _coded_clip(flicker)
    line = CODE_HARMONICS.index(9)
    assert found.rejected[line] and ("pattern" in found.reasons[line] or "nu" in found.reasons[line])
    assert found.periodic and abs(found.nu - clip.nu) < TOLERANCE
    kept = [f for f, bad in zip(found.frequencies_cpf, found.rejected) if not bad]
    assert len(kept) >= 3


def test_noise_alone_is_not_periodic():
    rng = np.random.default_rng(4)
    video = rng.normal(128.0, 2.0, (N_FRAMES, 96, 128)).astype(np.float32)
    found = coded_analysis(video, _code())
    assert not found.periodic and found.nu is None


def test_a_still_scene_is_not_periodic():
    ref = _code()
    clip = make_squeeze_clip(**{**CELL, "deflection_px": 0.0}, levels=(ref - ref.min()) / np.ptp(ref))
    found = coded_analysis(clip.video, ref)
    assert not found.periodic and found.nu is None


def test_motion_that_does_not_follow_the_code_is_not_periodic():
    sine = make_squeeze_clip(**CELL)  # the raised cosine at 1/16: 3 bins from the nearest code line
    found = coded_analysis(sine.video, _code())
    assert not found.periodic and found.nu is None


@pytest.mark.parametrize("reference, words", [
    (np.ones(N_FRAMES - 1), "shape"),
    (np.full(N_FRAMES, 2.0), "no power"),
    (1.0 - np.cos(2 * np.pi * np.arange(N_FRAMES) * 2 / N_FRAMES), "cycles"),  # 2 cycles of its only line
    (np.r_[np.zeros(N_FRAMES - 1), np.nan], "NaN"),
])
def test_bad_references_are_one_clear_error(reference, words):
    video = np.zeros((N_FRAMES, 16, 16), np.float32)
    with pytest.raises(InputError, match=words) as info:
        coded_analysis(video, reference)
    assert "\n" not in str(info.value)


def test_settings_are_validated():
    with pytest.raises(Exception, match="max_misfit"):
        CodedSettings(max_misfit=0.0)

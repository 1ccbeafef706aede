"""Matched filter (seed 000, eq. 4) against analytic signals: harmonics pass x G, noise is rejected."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.perception.errors import InputError
from palpate.perception.matched_filter import (
    FilterPreset,
    FilterSettings,
    filter_response,
    filtered_video,
    gain_separated_filter,
    harmonic_response,
    matched_filter,
    rolloff,
)
from palpate.perception.preprocess import clahe, temporal_taper, trim_to_cycles, whole_cycle_length
from palpate.config import ConfigError, load_config, parse_config

PERIOD = 96 / 8  # 8 cycles in 96 frames


def _moving_grating(n: int, shape: tuple[int, int], period: float, amplitude_px: float) -> np.ndarray:
    """A static sinusoidal grating along x displaced by amplitude * sin(2 pi t / T) (analytic)."""
    rows, cols = shape
    t = np.arange(n)[:, None, None]
    x = np.arange(cols)[None, None, :]
    shift = amplitude_px * np.sin(2 * np.pi * t / period)
    return (128 + 10 * np.sin(2 * np.pi * (x - shift) / 16.0) * np.ones((1, rows, 1))).astype(np.float32)


def test_rolloff_shapes_are_one_inside_and_half_at_bw():
    for shape in ("gaussian", "butterworth"):
        r = rolloff(np.array([-1.0, 0.0, 0.01, 0.03]), 0.01, shape)
        assert r[0] == pytest.approx(1.0) and r[1] == pytest.approx(1.0)
        assert r[2] == pytest.approx(0.5, abs=1e-6)
        assert r[3] < 0.5


def test_harmonic_response_peaks_at_multiples_of_the_period_for_non_integer_periods():
    settings = FilterSettings(bw_harmonic=0.002)
    period = 243 / 16
    f = np.array([1 / period, 2 / period, 7 / period, 1.5 / period, 0.0])
    h = harmonic_response(f, period, settings)
    np.testing.assert_allclose(h[:3], 1.0, atol=1e-6)
    assert h[3] < 1e-6 and h[4] < 1e-6


def test_filter_response_low_cone_passes_static_content_and_clips_band():
    settings = FilterSettings(gain=4.0)
    h = filter_response((48, 16, 16), 12.0, settings)
    assert h.shape == (48, 16, 9)
    assert h[0].min() == pytest.approx(1.0)  # w_n = 0: everything static passes unamplified
    assert h.max() <= 4.0 + 1e-5 and h.min() >= 0.0
    assert h[4, 4, 4] == pytest.approx(4.0, rel=1e-4)  # harmonic bin 4/48 = 1/T at mid spatial frequency


def test_gain_one_keeps_a_periodic_motion_and_removes_white_noise(rng):
    clean = _moving_grating(96, (16, 64), PERIOD, 0.5)
    noisy = clean + rng.normal(0, 2.0, clean.shape).astype(np.float32)
    out = matched_filter(noisy, PERIOD, FilterSettings(gain=1.0))
    assert out.dtype == np.float32 and out.shape == clean.shape
    residual_before = np.std(noisy - clean)
    residual_after = np.std(out - clean)
    assert residual_after < 0.45 * residual_before


def test_gain_amplifies_the_periodic_part_by_g():
    clean = _moving_grating(96, (8, 64), PERIOD, 0.2)
    mean = clean.mean(axis=0)
    g1 = matched_filter(clean, PERIOD, FilterSettings(gain=1.0, v_min_px_per_frame=0.0))
    g5 = matched_filter(clean, PERIOD, FilterSettings(gain=1.0, v_min_px_per_frame=0.0), gain=5.0)
    ratio = np.std(g5 - mean) / np.std(g1 - mean)
    assert ratio == pytest.approx(5.0, rel=0.05)


def test_float64_and_float32_inputs_agree(rng):
    video = rng.normal(128, 5, (48, 12, 20))
    a = matched_filter(video, 12.0, FilterSettings())
    b = matched_filter(video.astype(np.float32), 12.0, FilterSettings())
    np.testing.assert_allclose(a, b, atol=1e-3)


def test_v_max_rejects_fast_content_and_must_exceed_v_min():
    with pytest.raises(ValueError, match="v_max"):
        FilterSettings(v_min_px_per_frame=0.5, v_max_px_per_frame=0.1)
    fast = _moving_grating(96, (8, 64), 2.4, 2.0)  # large, fast oscillation
    settings = FilterSettings(v_max_px_per_frame=0.05, gain=1.0)
    out = matched_filter(fast, 2.4, settings)
    assert np.std(out - fast.mean(0)) < 0.5 * np.std(fast - fast.mean(0))


def test_bad_period_and_shape_are_input_errors():
    with pytest.raises(InputError, match="period"):
        matched_filter(np.zeros((10, 8, 8), np.float32), 1.5, FilterSettings())
    with pytest.raises(InputError, match="video"):
        matched_filter(np.zeros((8, 8), np.float32), 4.0, FilterSettings())


def test_cups_preset_is_table_one():
    from importlib.resources import files

    preset = load_config(files("palpate.configs") / "filters" / "cups.yaml", FilterPreset)
    assert preset.n_frames == 243
    assert preset.period_frames == pytest.approx(243 / 16)
    f = preset.filter
    assert f.v_max_px_per_frame is None
    assert f.v_min_px_per_frame == pytest.approx(1 / 30)
    assert f.bw_harmonic == pytest.approx(0.25 / 243)
    assert f.bw_rolloff == pytest.approx(2 / 243)
    assert f.gain == 1.0


def test_filter_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="gain: must be >= 0"):
        parse_config("filter:\n  gain: -1\n", FilterPreset, source="x.yaml")
    with pytest.raises(ConfigError, match="shape"):
        parse_config("shape: boxcar\n", FilterSettings, source="x.yaml")


def test_whole_cycles_and_trimming():
    assert whole_cycle_length(250, 243 / 16) == 243
    assert whole_cycle_length(100, 12.5) == 100
    assert whole_cycle_length(99, 12.5) == 75  # 7 cycles would be 87.5 frames; 6 cycles are exactly 75
    assert whole_cycle_length(99, 12.5, min_cycles=7) == 88  # keeps 7 cycles although 6 would be exact
    video = np.zeros((250, 4, 4), np.float32)
    assert trim_to_cycles(video, 243 / 16).shape[0] == 243


def test_taper_keeps_the_mean_and_fades_the_ends(rng):
    video = rng.normal(100, 10, (40, 4, 4)).astype(np.float32)
    tapered = temporal_taper(video, 0.5)
    assert abs(float(tapered.mean()) - float(video.mean())) < 0.5
    np.testing.assert_allclose(tapered[0], video.mean(axis=0), atol=1e-3)
    np.testing.assert_allclose(tapered[20], video[20], atol=1e-3)


def test_clahe_raises_local_contrast_of_faint_texture(rng):
    faint = (128 + rng.normal(0, 1.0, (2, 64, 64))).astype(np.float32)
    out = clahe(faint)
    assert out.dtype == np.float32 and out.shape == faint.shape
    assert out.std() > 5 * faint.std()


@pytest.mark.parametrize(
    "settings",
    [FilterSettings(gain=5.0), FilterSettings(gain=3.0, v_max_px_per_frame=0.5), FilterSettings(shape="butterworth")],
)
def test_plane_by_plane_filtering_equals_the_3d_dft_times_h(rng, settings):
    import scipy.fft

    video = (128 + 10 * rng.standard_normal((61, 18, 25))).astype(np.float32)
    period = 61 / 5
    h = filter_response(video.shape, period, settings)
    direct = scipy.fft.irfftn(scipy.fft.rfftn(video.astype(np.float64)) * h, s=video.shape)
    np.testing.assert_allclose(matched_filter(video, period, settings), direct, atol=2e-3)


def test_the_direct_dft_of_the_kept_frequencies_equals_the_3d_dft_times_h(rng, monkeypatch):
    """Two harmonics of a 120-frame clip keep a quarter of the frequencies: the direct-DFT path is taken."""
    import scipy.fft

    from palpate.perception import matched_filter as module

    calls = []
    direct_path = module._filter_kept_frequencies
    monkeypatch.setattr(module, "_filter_kept_frequencies", lambda *a: calls.append(1) or direct_path(*a))
    video = (128 + 10 * rng.standard_normal((120, 18, 25))).astype(np.float32)
    period = 120 / 8
    settings = FilterSettings(gain=4.0, max_harmonic=2)
    h = filter_response(video.shape, period, settings)
    direct = scipy.fft.irfftn(scipy.fft.rfftn(video.astype(np.float64)) * h, s=video.shape)
    out = module.matched_filter(video, period, settings)
    assert calls == [1]
    assert out.dtype == np.float32 and out.shape == video.shape
    np.testing.assert_allclose(out, direct, atol=2e-3)


@pytest.mark.parametrize("period", [61 / 4, 61 / 2])  # harmonics far from w_n = 0 (H = G H_n there), and one near it
def test_the_gain_separated_filter_equals_the_filter_at_every_gain(rng, period):
    """H = H_low + G H_band: the G-independent parts taken once give the filter of every gain (float32 rounding)."""
    video = (128 + 10 * rng.standard_normal((61, 18, 25))).astype(np.float32)
    settings = FilterSettings(max_harmonic=2)
    parts = gain_separated_filter(video, period, settings)
    assert parts is not None
    for gain in (1.0, 4.0, 16.0):
        fresh = matched_filter(video, period, settings, gain=gain)
        again = parts.at_gain(gain)
        assert again.dtype == np.float32 and again.shape == video.shape
        np.testing.assert_allclose(again, fresh, atol=2e-4 * gain)
        assert np.abs(fresh - video.mean(axis=0)).max() > 1.0  # the gains differ: the comparison can fail


def test_the_gain_separated_filter_declines_a_filter_that_keeps_most_frequencies(rng):
    video = (128 + rng.standard_normal((40, 8, 8))).astype(np.float32)
    assert gain_separated_filter(video, 10.0, FilterSettings(v_max_px_per_frame=0.5)) is None


def test_the_filter_passes_the_mean_frame_unchanged_at_every_gain(rng):
    """H = 1 at w_n = 0: the mean frame (what p and a's structure metric is taken of) does not depend on G."""
    video = _moving_grating(96, (16, 64), PERIOD, 0.5) + rng.normal(0, 2.0, (96, 16, 64)).astype(np.float32)
    for gain in (1.0, 16.0):
        out = matched_filter(video, PERIOD, FilterSettings(max_harmonic=2), gain=gain)
        np.testing.assert_allclose(out.mean(axis=0), video.mean(axis=0), atol=1e-3)


def test_a_filtered_video_synthesised_in_parts_holds_the_whole_filtered_videos_numbers(rng):
    """Rows, pixels and first frames of a :class:`FilteredVideo` are those of the whole filtered video (float32
    rounding), rows outside the one asked for are not synthesised, and the gain-separated filter's are the same."""
    video = _moving_grating(120, (30, 40), 120 / 8, 0.5) + rng.normal(0, 2.0, (120, 30, 40)).astype(np.float32)
    settings = FilterSettings(gain=8.0, max_harmonic=2)
    whole = matched_filter(video, 120 / 8, settings)
    box = (slice(7, 19), slice(5, 33))
    parts = gain_separated_filter(video, 120 / 8, settings)
    for lazy in (filtered_video(video, 120 / 8, settings), parts.video_at_gain(8.0)):
        atol = 1e-4 * float(np.abs(whole).max())  # float32 rounding of grey levels ~128
        np.testing.assert_allclose(lazy.region(box), whole[:, 7:19, 5:33], rtol=0, atol=atol)
        assert lazy.synthesised_rows.tolist() == [7 <= r < 19 for r in range(30)]
        np.testing.assert_allclose(lazy.pixels(7), whole.reshape(120, -1)[:, ::7], rtol=0, atol=atol)
        np.testing.assert_allclose(lazy.first_frames(9), whole[:9], rtol=0, atol=atol)
        assert not lazy.synthesised_rows[:7].any()  # neither of those synthesised rows for good
        np.testing.assert_allclose(lazy.full(), whole, rtol=0, atol=atol)  # the rows kept and the rest
        assert lazy.synthesised_rows.all()
    assert np.abs(whole - video).max() > 1.0  # the filter changed the video: the comparisons can fail

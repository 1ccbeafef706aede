"""analyze_video and ``palpate analyze`` against the simulator's ground truth (seed 000's claims)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from palpate.mocks.render import render_clip
from palpate.perception.decomposition import unit_fields
from palpate.perception.errors import InputError
from palpate.perception.geometry import mask_bounding_box
from palpate.perception.matched_filter import FilterSettings
from palpate.perception.pipeline import AnalysisSettings, DetectionCache, analyze_video
from palpate.perception.statistics import cycle_averaged_statistics, fit_harmonics, harmonic_design
from palpate.mocks.catalogue import get_object
from palpate.policy.cli.main import main

PERIOD = 12.5  # 8 cycles in 100 frames
SIZE = (128, 96)


@pytest.fixture(scope="module")
def f1_clip():
    return render_clip(get_object("F1"), amplitude_mm=1.0, period_frames=PERIOD, n_frames=100, size=SIZE)


@pytest.fixture(scope="module")
def f2_clip():
    return render_clip(get_object("F2"), amplitude_mm=1.0, period_frames=PERIOD, n_frames=100, size=SIZE)


@pytest.fixture(scope="module")
def f2_faint_clip():
    """F2-like: ~0.1-0.2 px peak deflection, texture std 2 grey levels, noise sigma 2."""
    return render_clip(
        get_object("F2"), amplitude_mm=0.15, period_frames=PERIOD, n_frames=100, size=SIZE, texture_contrast=2.0
    )


def _periodic_part(flow: np.ndarray, k: int = 3) -> np.ndarray:
    fit = fit_harmonics(flow, PERIOD, k)
    return np.tensordot(harmonic_design(flow.shape[0], PERIOD, k), fit.coefficients, axes=(1, 0))


def _peak_cosine(estimate: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float:
    """Speed-weighted mean cosine between flows at the frames of fastest true motion, over the mask."""
    speed = np.linalg.norm(truth[:, mask], axis=-1).mean(axis=1)
    peak = speed > 0.9 * speed.max()
    e, t = estimate[peak][:, mask], truth[peak][:, mask]
    w = np.linalg.norm(t, axis=-1)
    cos = (e * t).sum(-1) / (np.linalg.norm(e, axis=-1) * w + 1e-12)
    return float((cos * w).sum() / w.sum())


def test_f2_raw_flow_is_wrong_while_filtered_and_amplified_flow_is_right(f2_faint_clip):
    clip = f2_faint_clip
    deflection = np.abs(np.cumsum(clip.flow, axis=0)[:, clip.mask]).max()
    assert 0.05 < deflection < 0.3  # px: the faint, stiff case
    truth = _periodic_part(clip.flow)  # the squeeze's motion, without the grasp's random jitter
    # the stimulus is a sinusoid: H_n passes only its fundamental
    settings = AnalysisSettings(filter=FilterSettings(max_harmonic=1))
    geometry = dict(roi=(0, 0) + SIZE, center_xy=clip.center_xy, axis_xy=clip.axis_xy)
    cosines = {}
    for label, gain, apply_filter in [("raw", 1.0, False), ("filtered", 1.0, True), ("amplified", 10.0, True)]:
        run = AnalysisSettings(filter=settings.filter, apply_filter=apply_filter)
        result = analyze_video(clip.video, PERIOD, run, gain=gain, **geometry)
        cosines[label] = _peak_cosine(result.flow.flow / gain, truth, clip.mask)
    assert cosines["raw"] < 0.5, cosines
    assert cosines["filtered"] >= 0.9, cosines
    assert cosines["amplified"] >= 0.9, cosines


def _true_cycle_nu(clip) -> float:
    fields = unit_fields(clip.mask.shape, clip.center_xy, clip.axis_xy)
    return cycle_averaged_statistics(fit_harmonics(clip.flow, PERIOD, 3), fields, clip.mask)["par_a"]


def test_nu_matches_truth_and_separates_f1_from_f2(f1_clip, f2_clip):
    measured = {}
    for name, clip in [("F1", f1_clip), ("F2", f2_clip)]:
        result = analyze_video(
            clip.video,
            PERIOD,
            AnalysisSettings(),
            roi=mask_bounding_box(clip.mask),
            center_xy=clip.center_xy,
            axis_xy=clip.axis_xy,
        )
        truth = _true_cycle_nu(clip)
        assert result.periodic
        assert result.nu == pytest.approx(truth, abs=0.03), name
        measured[name] = (result.nu, truth)
    # Fig. 9: the softer foam has the lower compressibility ratio, clearly apart
    assert measured["F1"][1] < measured["F2"][1]
    assert measured["F2"][0] - measured["F1"][0] > 0.08


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(a, b))))))


def test_fully_automatic_center_axis_and_roi():
    clip = render_clip(
        get_object("F1"), amplitude_mm=1.0, period_frames=PERIOD, n_frames=100, size=SIZE,
        center_offset_px=(6.0, -4.0), seed=3,
    )
    result = analyze_video(clip.video, PERIOD, AnalysisSettings())
    assert result.periodic
    assert np.hypot(*(result.center_xy - clip.center_xy)) < 5.0
    assert _angle_deg(result.axis_xy, clip.axis_xy) < 5.0
    x, y, w, h = result.roi
    inside = clip.mask[y : y + h, x : x + w].sum() / clip.mask.sum()
    assert inside > 0.8  # the ROI holds the object


def test_a_still_scene_is_flagged_not_periodic_and_gets_no_nu():
    clip = render_clip(get_object("F1"), amplitude_mm=0.0, period_frames=PERIOD, n_frames=100, size=SIZE)
    result = analyze_video(clip.video, PERIOD, AnalysisSettings())
    assert not result.periodic
    assert result.nu is None
    assert "no periodic motion" in result.note
    assert result.summary()["nu"] is None


def test_float32_and_float64_videos_agree(f1_clip):
    small = f1_clip.video[:, 16:80, 24:104]
    a = analyze_video(small, PERIOD, AnalysisSettings())
    b = analyze_video(small.astype(np.float64), PERIOD, AnalysisSettings())
    assert a.nu == pytest.approx(b.nu, abs=1e-4)
    assert a.energy == pytest.approx(b.energy, rel=1e-3)


def test_gain_scales_absolute_flow_and_summary_is_json_ready(f1_clip):
    geometry = dict(roi=mask_bounding_box(f1_clip.mask), center_xy=f1_clip.center_xy, axis_xy=f1_clip.axis_xy)
    g1 = analyze_video(f1_clip.video, PERIOD, AnalysisSettings(), gain=1.0, **geometry)
    g3 = analyze_video(f1_clip.video, PERIOD, AnalysisSettings(), gain=3.0, **geometry)
    assert g3.abs_flow > 2.0 * g1.abs_flow
    assert g3.abs_flow_per_gain == pytest.approx(g3.abs_flow / 3.0)
    assert g3.abs_flow_per_gain == pytest.approx(g1.abs_flow_per_gain, rel=0.25)
    summary = json.loads(json.dumps(g3.summary()))
    for key in ("nu", "normalized", "abs_flow_px_per_frame", "abs_flow_per_unit_gain_px_per_frame",
                "energy_px2_per_frame2", "snr", "center_xy", "axis_xy", "roi_xywh", "period_frames",
                "gain", "frames_used", "periodic", "axis_confident", "axis_source"):
        assert key in summary
    assert set(summary["normalized"]) == {"par_p", "perp_p", "par_a", "perp_a"}


@pytest.mark.parametrize(
    ("frames", "period", "message"),
    [
        (0, 10.0, "empty"),
        (20, 1.5, "under 2 frames"),
        (40, 25.0, "beyond half the clip"),
        (50, 20.0, "at least 3 are needed"),
    ],
)
def test_bad_clips_are_input_errors(frames, period, message):
    with pytest.raises(InputError, match=message):
        analyze_video(np.zeros((frames, 16, 16), np.float32), period, AnalysisSettings())


def _write_video(path, video: np.ndarray, fps: float) -> None:
    rows, cols = video.shape[1:]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (cols, rows), isColor=True)
    assert writer.isOpened()
    for frame in np.clip(video, 0, 255).astype(np.uint8):
        writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
    writer.release()


def test_cli_analyze_prints_json_and_writes_figures(f1_clip, tmp_path, capsys):
    path = tmp_path / "f1.avi"
    _write_video(path, f1_clip.video, 60.0)
    out = tmp_path / "figs"
    code = main(["analyze", str(path), "--frequency-hz", str(60.0 / PERIOD), "--json", "--out", str(out)])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["period_frames"] == pytest.approx(PERIOD)
    assert summary["periodic"] is True
    assert abs(summary["nu"] - _true_cycle_nu(f1_clip)) < 0.06
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == ["fig5_flow.png", "fig6_slice.png", "fig7_fields.png", "fig8_running.png", "fig9_nu.png"]
    assert all((out / n).stat().st_size > 10_000 for n in names)


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["analyze", str(tmp_path / "missing.avi"), "--period-frames", "10"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such video file" in err[0]
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video at all")
    assert main(["analyze", str(junk), "--period-frames", "10"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_analysis_settings_load_from_yaml_and_reject_bad_keys(tmp_path):
    from palpate.config import ConfigError, load_config

    path = tmp_path / "a.yaml"
    path.write_text("flow: dis\nclahe: true\nfilter:\n  gain: 4\n  max_harmonic: 1\nflow_params:\n  preset: fast\n")
    settings = load_config(path, AnalysisSettings)
    assert settings.flow == "dis" and settings.clahe and settings.filter.gain == 4.0
    assert settings.flow_params == {"preset": "fast"}
    path.write_text("flow: magic\n")
    with pytest.raises(ConfigError, match=r"a.yaml:1: flow: must be one of"):
        load_config(path, AnalysisSettings)


def test_cli_geometry_overrides_are_used(f1_clip, tmp_path, capsys):
    path = tmp_path / "f1.avi"
    _write_video(path, f1_clip.video, 60.0)
    x, y, w, h = mask_bounding_box(f1_clip.mask)
    px, py = f1_clip.center_xy
    args = ["analyze", str(path), "--period-frames", str(PERIOD), "--json", "--flow", "dis",
            "--center", f"{px},{py}", "--axis", "0,1", "--roi", f"{x},{y},{w},{h}"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["roi_xywh"] == [x, y, w, h]
    assert summary["center_xy"] == pytest.approx([px, py])
    assert summary["axis_xy"] == pytest.approx([0.0, 1.0])
    assert summary["axis_confident"] is True and summary["axis_source"] == "given"
    assert summary["flow_method"] == "dis"
    assert summary["nu"] == pytest.approx(_true_cycle_nu(f1_clip), abs=0.05)


def test_analysis_at_half_resolution_reports_in_the_given_pixels():
    clip = render_clip(
        get_object("F1"), amplitude_mm=1.0, period_frames=PERIOD, n_frames=100, size=(256, 192),
        center_offset_px=(10.0, -6.0), seed=5,
    )
    full = analyze_video(clip.video, PERIOD, AnalysisSettings(flow_params={"sigma": 16.0}))
    half = analyze_video(clip.video, PERIOD, AnalysisSettings(analysis_scale=0.5))  # sigma 8 of the half frames
    assert half.periodic and half.analysis_scale == pytest.approx(0.5)
    assert half.mask.shape == (96, 128) and half.flow.flow.shape == (99, 96, 128, 2)
    assert np.hypot(*(half.center_xy - clip.center_xy)) < 5.0
    assert _angle_deg(half.axis_xy, clip.axis_xy) < 5.0
    x, y, w, h = half.roi
    assert clip.mask[y : y + h, x : x + w].sum() / clip.mask.sum() > 0.8
    # magnitudes in px of the given frames: as the full-resolution analysis with the same window
    assert half.abs_flow == pytest.approx(full.abs_flow, rel=0.15)
    assert half.energy == pytest.approx(full.energy, rel=0.3)
    assert half.nu == pytest.approx(full.nu, abs=0.03)
    # given geometry in given px is mapped onto the half frames
    given = analyze_video(
        clip.video, PERIOD, AnalysisSettings(analysis_scale=0.5),
        roi=mask_bounding_box(clip.mask), center_xy=clip.center_xy, axis_xy=clip.axis_xy,
    )
    assert given.roi == mask_bounding_box(clip.mask)
    assert given.center_xy == pytest.approx(clip.center_xy)
    fields = unit_fields(clip.mask.shape, clip.center_xy, clip.axis_xy)
    truth = cycle_averaged_statistics(fit_harmonics(clip.flow, PERIOD, 3), fields, clip.mask)["par_a"]
    assert given.nu == pytest.approx(truth, abs=0.03)


def test_cli_stimulus_phase_decides_the_axis_of_a_cup(tmp_path, capsys):
    """C1 ovalizes (bulge ~ compression): only the stimulus phase tells a from its perpendicular."""
    clip = render_clip(get_object("C1"), amplitude_mm=1.0, period_frames=PERIOD, n_frames=100, size=SIZE, tilt_deg=10.0)
    path = tmp_path / "c1.avi"
    _write_video(path, clip.video, 60.0)
    assert main(["analyze", str(path), "--period-frames", str(PERIOD), "--json", "--stimulus-phase", "0"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["axis_confident"] is True and summary["axis_source"] == "stimulus phase"
    assert _angle_deg(np.array(summary["axis_xy"]), clip.axis_xy) < 5.0
    assert np.hypot(*(np.array(summary["center_xy"]) - clip.center_xy)) < 5.0


def test_a_detection_cache_gives_the_same_analysis_at_every_gain_with_one_detection_flow():
    clip = render_clip(get_object("F1"), amplitude_mm=0.5, period_frames=PERIOD, n_frames=100, size=(96, 72), seed=3)
    other = render_clip(get_object("F2"), amplitude_mm=0.5, period_frames=PERIOD, n_frames=100, size=(96, 72), seed=4)
    cache = DetectionCache()
    for gain in (1.0, 4.0, 16.0):
        cached = analyze_video(clip.video, PERIOD, gain=gain, detection_cache=cache)
        fresh = analyze_video(clip.video, PERIOD, gain=gain)
        assert cached.summary() == fresh.summary()
        assert np.array_equal(cached.mask, fresh.mask)
    assert cache.computed == 1  # the unfiltered frames' detection flow does not depend on G
    assert cache.counts["filter"] == 1  # nor the matched filter's temporal DFT (H = H_low + G H_band)
    assert cache.counts["metric"] == 1  # nor the mean frame's structure metric p and a are fitted in
    analyze_video(other.video, PERIOD, detection_cache=cache)  # another clip: computed again, not reused
    analyze_video(clip.video, PERIOD, AnalysisSettings(detection_scale=0.25), detection_cache=cache)
    assert cache.computed == 3 and cache.counts["filter"] == 3


def test_given_p_and_a_are_not_fitted_again(f1_clip, monkeypatch):
    """With p and a given (the loop's later windows) the fit is skipped; nu is still the truth's."""
    from palpate.perception import geometry

    clip = f1_clip
    fitted = []
    fit = geometry.squeeze_geometry
    monkeypatch.setattr(geometry, "squeeze_geometry", lambda *a, **k: fitted.append(1) or fit(*a, **k))
    automatic = analyze_video(clip.video, PERIOD, gain=4.0)
    assert fitted == [1]
    given = analyze_video(clip.video, PERIOD, gain=4.0, center_xy=automatic.center_xy, axis_xy=automatic.axis_xy,
                          roi=automatic.roi)
    assert fitted == [1]
    assert given.nu == pytest.approx(_true_cycle_nu(clip), abs=0.03)
    assert given.axis_source == "given" and np.array_equal(given.center_xy, automatic.center_xy)


@pytest.fixture(scope="module")
def f1_small_in_frame():
    """F1 filling 40 % of a 192x144 frame: the detected region leaves room to crop."""
    return render_clip(get_object("F1"), amplitude_mm=1.0, period_frames=PERIOD, n_frames=100, size=(192, 144),
                       frame_fill=0.4)


def test_flow_on_the_detected_crop_gives_the_whole_frame_analysis(f1_small_in_frame):
    """The flow of the region plus its margin only: nu and E as with the whole frame's flow, and as the truth.

    Stated tolerance: 0.005 in nu and 3 % in E between the two (measured: 0.0004 and 0.3 %).
    """
    clip = f1_small_in_frame
    truth = _true_cycle_nu(clip)
    rows, cols = clip.mask.shape
    for geometry in ({}, dict(roi=mask_bounding_box(clip.mask), center_xy=clip.center_xy, axis_xy=clip.axis_xy)):
        cropped = analyze_video(clip.video, PERIOD, AnalysisSettings(), **geometry)
        whole = analyze_video(clip.video, PERIOD, AnalysisSettings(crop_flow=False), **geometry)
        assert whole.flow_region is None and cropped.flow_region is not None
        x, y, w, h = cropped.flow_region
        assert w * h < 0.8 * rows * cols  # the flow was estimated on a crop, not the frame
        bx, by, bw, bh = mask_bounding_box(clip.mask)
        assert x <= bx and y <= by and bx + bw <= x + w and by + bh <= y + h  # which holds the whole object
        outside = np.ones((rows, cols), bool)
        outside[y : y + h, x : x + w] = False
        assert not np.any(cropped.flow.flow[:, outside]) and not np.any(cropped.flow.confidence[:, outside])
        assert not np.any(cropped.mask & outside)
        assert cropped.periodic and whole.periodic
        assert cropped.nu == pytest.approx(whole.nu, abs=0.005)
        assert cropped.energy == pytest.approx(whole.energy, rel=0.03)
        if geometry:  # on the object itself, nu is the truth's (the automatic ROI also holds the jaws)
            assert cropped.nu == pytest.approx(truth, abs=0.01)


def test_the_filtered_frames_are_synthesised_on_the_flow_crop_only_with_the_whole_frames_numbers(f1_small_in_frame):
    """The analysis synthesises the filtered video's rows of the crop only; the flow there, the grey range of the
    8-bit backends and ``filtered`` (on demand) are those of the whole filtered video (float32 rounding)."""
    from palpate.perception import pipeline
    from palpate.perception.flow import estimate_flow
    from palpate.perception.matched_filter import matched_filter

    clip = f1_small_in_frame
    result = analyze_video(clip.video, PERIOD)
    x, y, w, h = result.flow_region
    rows = clip.video.shape[1]
    assert 0 < y and y + h < rows  # the crop leaves rows out: the test can tell
    assert result.filtered_video.synthesised_rows.tolist() == [y <= r < y + h for r in range(rows)]
    settings = pipeline.DEFAULT_ANALYSIS
    whole = matched_filter(result.prepared, PERIOD, settings.filter, gain=result.gain)
    atol = 1e-4 * float(np.abs(whole).max())
    np.testing.assert_allclose(result.filtered_in_flow_region(), whole[:, y : y + h, x : x + w], rtol=0, atol=atol)
    flow = estimate_flow(whole, settings.flow, region=result.flow_region)
    np.testing.assert_allclose(result.flow.flow, flow.flow, rtol=0, atol=1e-4)
    dis = replace(settings, flow="dis")
    for key, value in pipeline._flow_params(whole, dis).items():
        assert pipeline._flow_params(result.filtered_video, dis)[key] == pytest.approx(value, abs=atol)
    np.testing.assert_allclose(result.filtered, whole, rtol=0, atol=atol)
    assert np.abs(whole - result.prepared).max() > 1.0  # the filter changed the video: the comparisons can fail


def test_detection_from_the_video_spectrum_refuses_noise_and_another_period(f1_clip):
    rng = np.random.default_rng(7)
    noise = (120.0 + rng.normal(0.0, 2.0, (100, 96, 128))).astype(np.float32)
    result = analyze_video(noise, PERIOD, AnalysisSettings())
    assert not result.periodic and result.nu is None
    assert result.detection_snr < 1.5  # pure noise: the phase-locked SNR is ~1
    for other in (9.0, 17.0):  # F1 squeezed at 12.5 frames, analysed at other periods
        result = analyze_video(f1_clip.video, other, AnalysisSettings())
        assert not result.periodic and result.nu is None, other
    found = analyze_video(f1_clip.video, PERIOD, AnalysisSettings())
    assert found.periodic and found.detection_snr > 10.0


def test_a_squeeze_close_to_a_harmonic_of_another_period_is_not_periodic():
    """A photographed squeeze at T = 16 analysed at 13: its 3rd harmonic lies 1.4 bins from 2/13.

    The median noise floor ignores that energy (it is off the noise bins) and leakage puts some on the
    harmonic: the locked share (harmonics vs. the rest of the spectrum) refuses it.
    """
    pytest.importorskip("skimage.data", reason="scikit-image (the test extra) ships the photographs")
    from palpate.mocks import photo_squeeze

    clip = photo_squeeze.make_squeeze_clip(size=(120, 160), deflection_px=2.0, period_frames=16.0, n_frames=160)
    assert analyze_video(clip.video, 16.0, AnalysisSettings()).periodic
    for other in (11.0, 13.0):  # without the locked share, 13 would be called periodic (phase-locked SNR 4.1)
        result = analyze_video(clip.video, other, AnalysisSettings())
        assert not result.periodic and result.nu is None, other

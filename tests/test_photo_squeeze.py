"""The independent squeeze videos (mocks/photo_squeeze.py): their truth is exact, their parameters checked.

Every check is against something computed another way: the rendered frames
against the truth flow (warping), eq. 7 against its closed form and against
a literal sum, the mask against a polygon fill, the fields against their
documented strain profiles.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy import ndimage

from palpate.errors import UserError
from palpate.mocks.camera_model import CameraModel
from palpate.mocks.photo_squeeze import (BLOCK_HALF_LENGTH_FRAC, BLOCK_HALF_WIDTH_FRAC, analytic_affine_nu,
                                         make_squeeze_clip, squeeze_level)
from palpate.mocks.photo_textures import make_texture
from palpate.mocks.squeeze_fields import NONUNIFORM_CONTRAST, make_field

SMALL = (96, 128)
#: a short clip: 3 cycles of 8 frames
SHORT = {"n_frames": 24, "period_frames": 8.0, "size": SMALL}


def _ideal(**kwargs):
    return make_squeeze_clip(noise=0.0, camera=CameraModel.ideal(), **{**SHORT, **kwargs})


def _warp_residual(clip, t: int, scale: float = 1.0) -> tuple[float, float]:
    """RMS of frame t minus frame t+1 sampled at x + scale * flow(x), and without warping, over the block's inside."""
    rows, cols = clip.mask.shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    flow = clip.flow_truth[t].astype(np.float64)
    both = (clip.object_mask_at(t) & clip.object_mask_at(t + 1)).astype(np.uint8)
    inside = cv2.erode(both, np.ones((9, 9), np.uint8)).astype(bool)
    after = clip.video[t + 1].astype(np.float64)
    warped = ndimage.map_coordinates(after, [y + scale * flow[..., 1], x + scale * flow[..., 0]], order=3,
                                     mode="mirror")
    before = clip.video[t].astype(np.float64)
    return (float(np.sqrt(np.mean((warped - before)[inside] ** 2))),
            float(np.sqrt(np.mean((after - before)[inside] ** 2))))


@pytest.mark.parametrize("field", ["affine", "nonuniform", "barrel"])
@pytest.mark.parametrize("deflection", [0.2, 3.0])
def test_warping_by_the_truth_flow_reproduces_the_next_frame(field, deflection):
    clip = _ideal(field=field, deflection_px=deflection, tilt_deg=12.0, bulge=0.6)
    for t in (1, 3):  # fast and slow phases of the squeeze
        residual, still = _warp_residual(clip, t)
        assert residual < 0.03 * still, (t, residual, still)
        # a flow 10 % off is measurably worse: the residual resolves the flow's scale
        assert _warp_residual(clip, t, 0.9)[0] > 2 * residual
        assert _warp_residual(clip, t, 1.1)[0] > 2 * residual


def test_nu_of_the_affine_field_is_its_closed_form():
    length, width = BLOCK_HALF_LENGTH_FRAC * SMALL[0], BLOCK_HALF_WIDTH_FRAC * SMALL[1]
    assert _ideal(field="affine", bulge=0.0, deflection_px=1.0).nu == pytest.approx(1.0, abs=1e-9)
    previous = 1.0
    for bulge in (0.3, 0.6):
        clip = _ideal(field="affine", bulge=bulge, deflection_px=0.4)
        expected = analytic_affine_nu(length, width, bulge)
        assert clip.nu == pytest.approx(expected, abs=0.005), bulge
        assert clip.nu < previous
        previous = clip.nu
    # the closed form itself, against a fine numerical integral of sqrt(s^2 + b^2 r^2)
    s, r = np.meshgrid(np.linspace(-length, length, 801), np.linspace(-width, width, 801))
    numeric = np.abs(s).sum() / np.hypot(s, 0.6 * r).sum()
    assert analytic_affine_nu(length, width, 0.6) == pytest.approx(numeric, abs=1e-3)


def test_nu_is_eq7_summed_literally_over_each_frames_block():
    clip = _ideal(field="barrel", bulge=0.6, deflection_px=3.0, tilt_deg=-20.0)
    rows, cols = clip.mask.shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    a = clip.axis_xy
    f = -np.sign((x - clip.center_xy[0]) * a[0] + (y - clip.center_xy[1]) * a[1])[..., None] * a
    num = den = 0.0
    for t in range(clip.n_frames - 1):
        v = clip.flow_truth[t].astype(np.float64)
        m = clip.object_mask_at(t)
        num += np.abs((v * f).sum(axis=-1))[m].sum()
        den += np.hypot(v[..., 0], v[..., 1])[m].sum()
    assert clip.nu == pytest.approx(num / den, rel=1e-6)
    # over the rest mask the jaws' pure axial motion comes in and the bulged rim is left out: nu is larger
    assert clip.nu_rest_mask > clip.nu + 0.01


@pytest.mark.parametrize("field", ["affine", "nonuniform", "barrel"])
def test_the_centre_does_not_move(field):
    clip = _ideal(field=field, deflection_px=3.0, tilt_deg=12.0, bulge=0.6)
    rows, cols = clip.mask.shape
    y, x = np.mgrid[0:rows, 0:cols]
    for t in range(clip.n_frames):
        m = clip.object_mask_at(t)
        centroid = np.array([x[m].mean(), y[m].mean()])
        assert np.hypot(*(centroid - clip.center_xy)) < 0.5, t  # the block squeezes symmetrically about p
    # p's material point has no displacement, and the truth flow at the four pixels around p (each within
    # 1 px of it) is no more than 1 px times the field's largest gradient
    f = clip.displacement_field
    assert f.displacement(np.array([0.0]), np.array([0.0])) == (0.0, 0.0)
    px, py = clip.center_xy
    near = clip.flow_truth[:, int(py):int(py) + 2, int(px):int(px) + 2]
    largest_gradient = f.eps * (1 + NONUNIFORM_CONTRAST) * (1 + 1.5 * f.bulge)
    assert np.abs(near).max() <= 1.0 * largest_gradient * np.abs(np.diff(clip.squeeze)).max()
    assert np.abs(near).max() < 0.05 * np.abs(clip.flow_truth).max()


def test_the_mask_is_the_block_at_rest():
    clip = _ideal(tilt_deg=-20.0, deflection_px=4.0)
    rows, cols = clip.mask.shape
    length, width = BLOCK_HALF_LENGTH_FRAC * rows, BLOCK_HALF_WIDTH_FRAC * cols
    a = clip.axis_xy
    n = np.array([a[1], -a[0]])
    corners = [clip.center_xy + sl * length * a + sw * width * n for sl, sw in ((-1, -1), (-1, 1), (1, 1), (1, -1))]
    fine = 8  # the polygon drawn at 1/8 px, then each pixel's centre sample taken
    poly = np.zeros((rows * fine, cols * fine), np.uint8)
    pts = np.round((np.array(corners) + 0.5) * fine - 0.5).astype(np.int32)
    cv2.fillPoly(poly, [pts], 1)
    drawn = poly[fine // 2::fine, fine // 2::fine].astype(bool)
    iou = (drawn & clip.mask).sum() / (drawn | clip.mask).sum()
    assert iou > 0.97
    assert clip.mask.sum() == pytest.approx(4 * length * width, rel=0.02)
    assert not (clip.mask & clip.jaw_masks.any(axis=0)).any()
    # at full squeeze the block is shorter by the jaws' travel, and its ends touch the jaws
    t_full = int(np.argmax(clip.squeeze))
    sigma = (np.mgrid[0:rows, 0:cols][::-1].transpose(1, 2, 0) - clip.center_xy) @ a
    m = clip.object_mask_at(t_full)
    travel = clip.squeeze[t_full] * clip.jaw_travel_px
    assert sigma[m].max() == pytest.approx(length - travel, abs=1.0)
    assert sigma[m].min() == pytest.approx(-(length - travel), abs=1.0)


def test_peak_deflection_is_the_largest_end_displacement():
    length, width = 72.0, 96.0
    affine = make_field("affine", length, width, 3.0, 0.6)
    assert affine.eps * np.hypot(length, 0.6 * width) == pytest.approx(3.0, rel=1e-6)  # at a corner
    barrel = make_field("barrel", length, width, 3.0, 0.6)
    assert barrel.end_travel_px == pytest.approx(3.0, rel=1e-9)  # no bulge at the jaws
    us, ur = barrel.displacement(np.array([length, 0.0]), np.array([width, width]))
    assert ur[0] == pytest.approx(0.0, abs=1e-12)
    assert ur[1] == pytest.approx(1.5 * 0.6 * barrel.eps * width)  # largest at mid-height


def test_the_nonuniform_field_has_a_soft_core():
    f = make_field("nonuniform", 72.0, 96.0, 3.0, 0.3)
    sigma = np.linspace(-72.0, 72.0, 2001)
    us, _ = f.displacement(sigma, np.zeros_like(sigma))
    strain = -np.gradient(us, sigma)
    core, rim = strain[1000], strain[[5, -6]].mean()
    k = NONUNIFORM_CONTRAST
    assert core / rim == pytest.approx((1 + k) / (1 - k), rel=0.02)
    assert us[0] == pytest.approx(f.end_travel_px) and us[-1] == pytest.approx(-f.end_travel_px)


def test_squeeze_level_is_the_raised_cosine():
    s = squeeze_level(40, 16.0)
    assert s[0] == 0.0 and s[8] == pytest.approx(1.0) and s[16] == pytest.approx(0.0, abs=1e-12)
    s = squeeze_level(40, 12.5)  # a non-integer period
    assert s[25] == pytest.approx(0.0, abs=1e-12) and s.max() <= 1.0


def test_a_non_integer_period_renders_every_frame():
    clip = make_squeeze_clip(noise=0.0, camera=CameraModel.ideal(), n_frames=20, period_frames=6.3, size=SMALL)
    assert len(np.unique(clip.frame_level)) == 20
    residual, still = _warp_residual(clip, 2)
    assert residual < 0.03 * still


def test_texture_contrast_is_the_requested_std():
    rng = np.random.default_rng(1)
    for std in (3.0, 6.0, 20.0):
        tex = make_texture("gravel", (120, 160), std, 128.0, rng)
        assert tex.std() == pytest.approx(std, rel=0.02)
        assert tex.mean() == pytest.approx(128.0, abs=0.5)
    clip = make_squeeze_clip(texture_std=6.0, noise=0.0, camera=CameraModel.ideal(), **SHORT)
    assert clip.video[0][cv2.erode(clip.mask.astype(np.uint8), np.ones((5, 5))).astype(bool)].std() == \
        pytest.approx(6.0, rel=0.15)  # the block's contrast as rendered (cut, warped, supersampled)


def test_the_same_seed_gives_the_same_clip_and_another_does_not():
    one = make_squeeze_clip(seed=3, **SHORT)
    two = make_squeeze_clip(seed=3, **SHORT)
    other = make_squeeze_clip(seed=4, **SHORT)
    assert np.array_equal(one.video, two.video) and one.nu == two.nu
    assert np.array_equal(one.center_xy, two.center_xy)
    assert not np.array_equal(one.video, other.video)
    assert not np.array_equal(one.center_xy, other.center_xy)


def test_the_video_is_8_bit_after_the_default_camera():
    clip = make_squeeze_clip(noise=2.0, **SHORT)
    assert clip.video.dtype == np.float32 and clip.video.shape == (24, *SMALL)
    assert np.array_equal(clip.video, np.rint(clip.video)) and clip.video.min() >= 0 and clip.video.max() <= 255
    assert clip.camera.read_noise_std == 2.0


def test_a_sintel_frame_is_a_texture(shared_data, monkeypatch):
    if not (shared_data / "sintel_alley_1" / "frame_0002.png").is_file():
        pytest.skip("the Sintel frame is absent from the data folder")
    monkeypatch.setenv("PALPATE_DATA", str(shared_data))
    clip = make_squeeze_clip(texture="sintel_alley_1", background="gravel", noise=0.0, camera=CameraModel.ideal(),
                             **SHORT)
    residual, still = _warp_residual(clip, 1)
    assert residual < 0.05 * still


@pytest.mark.parametrize("kwargs, name", [
    ({"field": "twist"}, "field"),
    ({"deflection_px": -1.0}, "deflection_px"),
    ({"deflection_px": 50.0}, "deflection_px"),
    ({"texture_std": 0.0}, "texture_std"),
    ({"noise": float("nan")}, "noise"),
    ({"tilt_deg": 40.0}, "tilt_deg"),
    ({"bulge": 2.0}, "bulge"),
    ({"n_frames": 1}, "n_frames"),
    ({"period_frames": 1.0}, "period_frames"),
    ({"size": (20, 20)}, "size"),
    ({"texture": "marble"}, "marble"),
    ({"camera": "sharp"}, "camera"),
])
def test_bad_parameters_are_one_clear_error(kwargs, name):
    with pytest.raises(UserError, match=name) as info:
        make_squeeze_clip(**{**SHORT, **kwargs})
    assert "\n" not in str(info.value)


def test_without_scikit_image_the_error_names_the_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "skimage", None)  # makes `import skimage` fail
    with pytest.raises(UserError, match="pip install scikit-image"):
        make_squeeze_clip(**SHORT)


def test_the_family_shares_no_code_with_the_renderer_or_the_estimator():
    allowed = {"palpate.errors", "palpate.mocks.photo_squeeze", "palpate.mocks.photo_textures",
               "palpate.mocks.squeeze_fields", "palpate.mocks.camera_model"}
    root = Path(__file__).resolve().parents[1] / "mocks"
    for name in ("photo_squeeze", "photo_textures", "squeeze_fields", "camera_model"):
        tree = ast.parse((root / f"{name}.py").read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            targets = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                       else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for target in targets:
                if target.startswith("palpate"):
                    assert target in allowed, f"mocks/{name}.py imports {target}"


def test_zero_deflection_is_a_still_scene():
    clip = _ideal(deflection_px=0.0)
    assert np.isnan(clip.nu)
    assert not clip.flow_truth.any()
    assert np.array_equal(clip.video[0], clip.video[SHORT["n_frames"] // 2])  # jaws and block at rest throughout


def test_lagged_levels_give_a_clip_whose_truth_lags_by_as_much():
    lag = 2  # frames
    t = np.arange(SHORT["n_frames"], dtype=np.float64)
    lagged = 0.5 * (1.0 - np.cos(2.0 * np.pi * (t - lag) / SHORT["period_frames"]))
    ref, late = _ideal(deflection_px=2.0), _ideal(deflection_px=2.0, levels=lagged)
    np.testing.assert_array_equal(late.squeeze, lagged)
    # the same level pairs, `lag` frames later: flow, frames and masks are frame t - lag's of the raised cosine
    np.testing.assert_allclose(late.flow_truth[lag:], ref.flow_truth[:-lag], atol=1e-6)
    np.testing.assert_allclose(late.video[lag:], ref.video[:-lag], atol=1e-3)
    period = int(SHORT["period_frames"])
    assert np.array_equal(late.mask, ref.object_mask_at(period - lag)) and not np.array_equal(late.mask, ref.mask)
    # the lag shows as a phase of the truth flow at the stimulus frequency: 2 pi lag / T
    inside = cv2.erode(ref.mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    whole = 2 * period  # whole cycles of frame pairs (no leakage)
    phasor = np.exp(-2j * np.pi * np.arange(whole) / SHORT["period_frames"])
    y, x = np.mgrid[0:SMALL[0], 0:SMALL[1]]
    inward = -np.sign((x - ref.center_xy[0]) * ref.axis_xy[0] + (y - ref.center_xy[1]) * ref.axis_xy[1])[inside]

    def phase(clip) -> float:  # of the inward axial flow (the squeeze) over the block's inside
        axial = clip.flow_truth[:whole] @ clip.axis_xy.astype(np.float32)
        return float(np.angle(np.sum(phasor[:, None] * axial[:, inside] * inward)))
    assert np.angle(np.exp(1j * (phase(ref) - phase(late)))) == pytest.approx(2 * np.pi * lag / period, abs=0.05)
    assert late.nu == pytest.approx(ref.nu, abs=0.01)  # eq. 7 of the same motion


def test_a_coded_level_sequence_is_rendered_with_its_truth():
    rng = np.random.default_rng(5)
    levels = rng.uniform(0.0, 1.0, SHORT["n_frames"])
    clip = _ideal(deflection_px=2.0, levels=levels, tilt_deg=8.0)
    for t in (3, 11):
        residual, still = _warp_residual(clip, t)
        assert residual < 0.03 * still, (t, residual, still)
    np.testing.assert_allclose(clip.flow_truth[4], clip.level_fields[clip.frame_level[4]] * (levels[5] - levels[4]),
                               atol=1e-5)


@pytest.mark.parametrize("levels, words", [
    (np.zeros(SHORT["n_frames"] - 1), "shape"),
    (np.full(SHORT["n_frames"], 1.2), "0 .. 1"),
    (np.r_[np.zeros(SHORT["n_frames"] - 1), np.nan], "0 .. 1"),
    (np.zeros((SHORT["n_frames"], 2)), "shape"),
])
def test_bad_levels_are_one_clear_error(levels, words):
    with pytest.raises(UserError, match="levels") as info:
        make_squeeze_clip(**SHORT, levels=levels)
    assert words in str(info.value) and "\n" not in str(info.value)


def _with_and_without(distractor, **kwargs):
    base = {"deflection_px": 2.0, "n_frames": 32, "period_frames": 8.0, "size": SMALL, "tilt_deg": 6.0, **kwargs}
    clean = make_squeeze_clip(noise=0.0, camera=CameraModel.ideal(), **base)
    dirty = make_squeeze_clip(noise=0.0, camera=CameraModel.ideal(), distractors=(distractor,), **base)
    return clean, dirty


@pytest.mark.parametrize("kind", ["shadow", "cable", "flicker"])
def test_a_distractor_overlaps_the_block_and_leaves_the_truth_alone(kind):
    from palpate.mocks.distractors import make_distractor

    clean, dirty = _with_and_without(make_distractor(kind, 0.1, 3.0))
    assert dirty.nu == clean.nu and np.array_equal(dirty.flow_truth, clean.flow_truth)
    assert np.array_equal(dirty.mask, clean.mask)
    changed = np.abs(dirty.video - clean.video).max(axis=0) > 1.0
    assert np.count_nonzero(changed & clean.mask) > 0.05 * clean.mask.sum()  # it overlaps the block
    if kind == "flicker":  # on the block's region only (its soft edge aside)
        assert np.count_nonzero(changed & ~clean.mask) < 0.3 * np.count_nonzero(changed & clean.mask)


def test_the_cable_swings_by_3x_the_peak_deflection():
    from palpate.mocks.distractors import Cable

    clean, dirty = _with_and_without(Cable(frequency_cpf=1.0 / 16.0, motion=3.0, angle_deg=0.0, offset_frac=0.0),
                                     tilt_deg=0.0, n_frames=17)
    row = int(round(clean.center_xy[1]))  # a vertical cable crossing the block's middle row
    darkening = clean.video[:, row, :] - dirty.video[:, row, :]  # (frames, cols)
    cols = np.arange(darkening.shape[1], dtype=np.float64)
    where = (darkening * cols).sum(axis=1) / darkening.sum(axis=1)  # the cable's centre in each frame
    swing = where - where[0]
    assert np.ptp(swing) == pytest.approx(2 * 3.0 * clean.peak_deflection_px, rel=0.05)
    assert np.argmax(np.abs(swing)) in (4, 12)  # a quarter period of 16 frames: the swing's extremes


def test_the_flicker_strength_is_3x_the_brightness_change_of_the_motion():
    from palpate.mocks.distractors import Flicker

    clean, dirty = _with_and_without(Flicker(frequency_cpf=0.125, motion=3.0, region="frame"), n_frames=9)
    inside = cv2.erode(clean.mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    ratio = (dirty.video[:, inside] / clean.video[:, inside]).mean(axis=1) - 1.0  # the light's modulation m cos
    m = 0.5 * np.ptp(ratio)
    # the block's brightness change from rest to full squeeze (frame 4 at period 8), measured on the frames
    motion_change = np.abs(clean.video[4] - clean.video[0])[inside].mean()
    assert m * 128.0 == pytest.approx(3.0 * motion_change, rel=0.15)  # first order vs the whole change
    assert ratio[0] == pytest.approx(m, rel=1e-3)  # cos: at its peak at frame 0


@pytest.mark.parametrize("make, name", [
    (lambda: __import__("palpate.mocks.distractors", fromlist=["Cable"]).Cable(frequency_cpf=0.7), "frequency_cpf"),
    (lambda: __import__("palpate.mocks.distractors", fromlist=["ShadowBand"]).ShadowBand(0.1, depth=2.0), "depth"),
    (lambda: __import__("palpate.mocks.distractors", fromlist=["Flicker"]).Flicker(0.1, region="sky"), "region"),
    (lambda: __import__("palpate.mocks.distractors", fromlist=["make_distractor"]).make_distractor("smoke", 0.1),
     "smoke"),
])
def test_bad_distractors_are_one_clear_error(make, name):
    with pytest.raises(UserError, match=name) as info:
        make()
    assert "\n" not in str(info.value)


def test_a_distractor_without_a_render_method_is_refused():
    with pytest.raises(UserError, match="render"):
        make_squeeze_clip(**SHORT, distractors=("cable",))


def test_the_distractors_share_no_code_with_the_renderer_or_the_estimator():
    allowed = {"palpate.errors", "palpate.mocks.photo_squeeze"}
    tree = ast.parse((Path(__file__).resolve().parents[1] / "mocks" / "distractors.py").read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        targets = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                   else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        for target in targets:
            if target.startswith("palpate"):
                assert target in allowed, f"mocks/distractors.py imports {target}"

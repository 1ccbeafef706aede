"""Dense flow backends against known translations of band-limited textures."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from palpate.perception.errors import InputError
from palpate.perception.flow import FLOW_BACKENDS, endpoint_error, estimate_flow, get_backend


def _texture(rng: np.random.Generator, shape=(96, 128), blur=2.0, std=20.0) -> np.ndarray:
    noise = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), blur)
    return 128 + noise * (std / noise.std())


def _shift(image: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """The image content moved by (+dx, +dy) px (sampled at x - dx)."""
    rows, cols = image.shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float32)
    return cv2.remap(image, x - dx, y - dy, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("method", ["lk", "dis", "farneback"])
@pytest.mark.parametrize("motion", [(0.3, -0.2), (2.5, 1.5)])
def test_backends_recover_a_translation(rng, method, motion):
    image = _texture(rng)
    video = np.stack([image, _shift(image, *motion)])
    field = estimate_flow(video, method)
    assert field.flow.shape == (1, 96, 128, 2) and field.flow.dtype == np.float32
    assert field.confidence.shape == (1, 96, 128)
    inner = np.zeros((96, 128), bool)
    inner[16:-16, 16:-16] = True
    truth = np.broadcast_to(np.array(motion, np.float32), (96, 128, 2))
    tolerance = 0.1 if method == "lk" else 0.25
    assert endpoint_error(field.flow[0], truth, inner) < tolerance


def test_lk_confidence_is_zero_on_flat_regions_and_flow_stays_finite(rng):
    image = _texture(rng)
    image[:, :48] = 100.0  # a flat left part
    video = np.stack([image, _shift(image, 0.5, 0.0)])
    field = estimate_flow(video, "lk", sigma=2.0)
    assert np.all(field.confidence[0, :, :30] == 0)
    assert np.all(field.confidence[0, 20:-20, 70:-20] > 0)
    assert np.all(np.isfinite(field.flow))
    masked = estimate_flow(video, "lk", sigma=2.0, min_confidence=1e-3)
    assert np.all(np.isnan(masked.flow[0, :, :30]))
    assert not np.any(masked.valid(1e-3)[0, :, :30])


def test_lk_informed_initialisation_reaches_a_large_motion_with_one_level(rng):
    image = _texture(rng, blur=3.0)
    video = np.stack([image, _shift(image, 7.0, 0.0), _shift(image, 14.0, 0.0)])
    cold = estimate_flow(video, "lk", levels=1, informed_init=False)
    warm = estimate_flow(video, "lk", levels=1, informed_init=True)
    inner = (slice(20, -20), slice(20, -20))
    err_cold = np.abs(cold.flow[1][inner][..., 0] - 7.0).mean()  # 5 steps of at most 1 px cannot reach 7 px
    err_warm = np.abs(warm.flow[1][inner][..., 0] - 7.0).mean()
    assert err_warm < 0.2 < err_cold


def test_registry_names_and_unknown_method():
    assert set(FLOW_BACKENDS) == {"lk", "dis", "farneback", "relaxation"}
    assert callable(get_backend("lk"))
    with pytest.raises(InputError, match="unknown flow method 'nope'"):
        get_backend("nope")
    with pytest.raises(InputError, match="at least 2 frames"):
        estimate_flow(np.zeros((1, 8, 8), np.float32))


@pytest.mark.parametrize("method", ["lk", "dis"])
def test_pairs_computed_in_threads_equal_the_sequential_result(rng, method):
    image = _texture(rng)
    video = np.stack([_shift(image, 0.4 * k, -0.3 * k) for k in range(6)])
    one = estimate_flow(video, method, workers=1)
    two = estimate_flow(video, method, workers=2)
    np.testing.assert_array_equal(one.flow, two.flow)
    np.testing.assert_array_equal(one.confidence, two.confidence)


def test_lk_stopping_at_level_one_recovers_a_translation_with_full_grid_units(rng):
    image = _texture(rng, shape=(192, 256), blur=3.0)
    video = np.stack([image, _shift(image, 1.2, -0.7)])
    full = estimate_flow(video, "lk")
    half = estimate_flow(video, "lk", finest_level=1)
    assert half.flow.shape == full.flow.shape and half.confidence.shape == full.confidence.shape
    inner = np.zeros((192, 256), bool)
    inner[24:-24, 24:-24] = True
    truth = np.broadcast_to(np.array([1.2, -0.7], np.float32), (192, 256, 2))
    assert endpoint_error(half.flow[0], truth, inner) < 0.1
    # the confidence is in (grey/px)^2 of the given frames at either level
    ratio = np.median(half.confidence[0][inner] / full.confidence[0][inner])
    assert 0.4 < ratio < 1.6  # pyrDown smooths some gradient energy away; without the unit change it is ~2.5


@pytest.mark.parametrize("sigma", [2.0, 4.0, 8.0, 16.0])
def test_lk_window_is_a_centred_gaussian_of_the_stated_width(sigma):
    from palpate.perception.flow_lk import _blur

    impulse = np.zeros((256, 256), np.float32)
    impulse[129, 128] = 1.0
    window = _blur(impulse, sigma).astype(np.float64)
    y, x = np.mgrid[0:256, 0:256]
    mass = window.sum()
    cx, cy = (window * x).sum() / mass, (window * y).sum() / mass
    assert mass == pytest.approx(1.0, abs=1e-3)
    assert (cx, cy) == pytest.approx((128.0, 129.0), abs=1e-3)
    assert np.sqrt((window * (x - cx) ** 2).sum() / mass) == pytest.approx(sigma, rel=0.02)
    assert np.sqrt((window * (y - cy) ** 2).sum() / mass) == pytest.approx(sigma, rel=0.02)


def test_lk_follows_a_smooth_non_uniform_flow_at_least_as_well_as_scikit_image_ilk(rng):
    """A sinusoidal shear (what the halved-grid solve and the median must leave intact), against ilk r=7."""
    from skimage.registration import optical_flow_ilk

    rows, cols = 120, 160
    texture = _texture(rng, shape=(rows + 32, cols + 32))
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float32)
    u = (1.2 * np.sin(2 * np.pi * y / rows) + 0.3).astype(np.float32)
    v = (0.6 * np.cos(2 * np.pi * x / cols)).astype(np.float32)
    first = texture[16:-16, 16:-16].copy()
    second = cv2.remap(texture, x + 16 - u, y + 16 - v, cv2.INTER_CUBIC)  # content moved by (u, v)
    truth = np.dstack([u, v])
    inner = np.zeros((rows, cols), bool)
    inner[16:-16, 16:-16] = True
    flow, _ = get_backend("lk")(first, second, sigma=4.0)
    iv, iu = optical_flow_ilk(first, second, radius=7)
    ours, theirs = endpoint_error(flow, truth, inner), endpoint_error(np.dstack([iu, iv]), truth, inner)
    assert ours < 0.1
    assert ours <= theirs * 1.05, (ours, theirs)


def test_lk_reused_buffers_leave_no_trace_between_pairs(rng):
    """The per-thread buffers: a pair's answer does not depend on the pairs before it, nor change after."""
    from palpate.perception.flow_lk import lucas_kanade_pair

    image, other = _texture(rng), _texture(rng)
    first = lucas_kanade_pair(image, _shift(image, 0.6, -0.4), sigma=4.0)
    kept = (first[0].copy(), first[1].copy())
    lucas_kanade_pair(other, _shift(other, -2.0, 1.5), sigma=4.0)  # the same shapes: the same buffers
    again = lucas_kanade_pair(image, _shift(image, 0.6, -0.4), sigma=4.0)
    np.testing.assert_array_equal(first[0], kept[0])  # the returned arrays are the caller's own
    np.testing.assert_array_equal(first[1], kept[1])
    np.testing.assert_array_equal(again[0], kept[0])
    np.testing.assert_array_equal(again[1], kept[1])
    truth = np.broadcast_to(np.array([0.6, -0.4], np.float32), (96, 128, 2))
    inner = np.zeros((96, 128), bool)
    inner[16:-16, 16:-16] = True
    assert endpoint_error(again[0], truth, inner) < 0.1


@pytest.mark.parametrize("method", ["lk", "dis"])
def test_flow_of_a_region_is_the_flow_of_the_cropped_frames_and_zero_outside(rng, method):
    image = _texture(rng)
    video = np.stack([_shift(image, 0.4 * k, -0.3 * k) for k in range(4)])
    region = (10, 6, 30, 20)  # x, y, w, h
    x, y, w, h = region
    field = estimate_flow(video, method, region=region)
    crop = estimate_flow(np.ascontiguousarray(video[:, y : y + h, x : x + w]), method)
    assert field.flow.shape == (3, *video.shape[1:], 2)
    np.testing.assert_array_equal(field.flow[:, y : y + h, x : x + w], crop.flow)
    np.testing.assert_array_equal(field.confidence[:, y : y + h, x : x + w], crop.confidence)
    outside = np.ones(video.shape[1:], bool)
    outside[y : y + h, x : x + w] = False
    assert not field.flow[:, outside].any() and not field.confidence[:, outside].any()  # no information there
    with pytest.raises(InputError, match="region"):
        estimate_flow(video, method, region=(0, 0, video.shape[2] + 1, 4))

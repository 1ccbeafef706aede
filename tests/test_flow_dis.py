"""DIS's presets (palpate's ``lean`` default, OpenCV's ``medium`` on request) and its confidence's work images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from palpate.perception.errors import InputError
from palpate.perception.flow import endpoint_error
from palpate.perception.flow_lk import pixel_grid, structure_tensor_min_eigenvalue
from palpate.perception.flow_opencv import dis_pair, warp_confidence

SHAPE = (240, 320)


def _textured_pair(seed: int, shape=SHAPE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A band-limited texture and the same texture moved by a smooth sub-pixel field; the field (u, v) px/frame."""
    rng = np.random.default_rng(seed)
    rows, cols = shape
    texture = cv2.GaussianBlur(rng.standard_normal((rows + 32, cols + 32)).astype(np.float32), (0, 0), 2.0)
    texture = 128 + texture * (15 / texture.std())
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float32)
    u = 0.8 * np.sin(2 * np.pi * y / rows) + 0.3
    v = 0.5 * np.cos(2 * np.pi * x / cols)
    first = texture[16:-16, 16:-16].copy()
    second = cv2.remap(texture, x + 16 - u, y + 16 - v, cv2.INTER_CUBIC)
    return first, second, np.dstack([u, v]).astype(np.float32)


def _inner(shape=SHAPE, margin=16) -> np.ndarray:
    mask = np.zeros(shape, bool)
    mask[margin:-margin, margin:-margin] = True
    return mask


def test_the_lean_default_is_as_accurate_as_medium_on_a_subpixel_field():
    errors = {}
    for preset in ("lean", "medium"):
        errors[preset] = np.mean([endpoint_error(dis_pair(a, b, preset=preset)[0], truth, _inner())
                                  for a, b, truth in (_textured_pair(seed) for seed in (0, 1))])
    default = np.mean([endpoint_error(dis_pair(a, b)[0], truth, _inner())
                       for a, b, truth in (_textured_pair(seed) for seed in (0, 1))])
    assert default == errors["lean"]
    assert errors["lean"] <= 1.1 * errors["medium"] + 0.005
    assert errors["medium"] < 0.1  # a sub-pixel field is recovered to a tenth of a pixel


def test_lean_with_medium_s_stride_and_iterations_given_back_is_opencv_s_medium():
    a, b, _ = _textured_pair(2)
    medium = dis_pair(a, b, preset="medium")[0]
    given_back = dis_pair(a, b, preset="lean", patch_stride=3, gradient_descent_iterations=25)[0]
    np.testing.assert_array_equal(given_back, medium)  # the caller's settings override the preset's
    low, high = np.percentile(np.concatenate([a.ravel(), b.ravel()]), [0.1, 99.9])
    a8, b8 = (cv2.convertScaleAbs(cv2.max(f, float(low)), alpha=255 / (high - low), beta=-low * 255 / (high - low))
              for f in (a, b))
    opencv = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(a8, b8, None)
    np.testing.assert_array_equal(medium, opencv)
    assert not np.array_equal(dis_pair(a, b)[0], medium)  # the default is another setting


def test_an_unknown_preset_names_the_known_ones():
    a, b, _ = _textured_pair(3, (40, 48))
    with pytest.raises(InputError, match=r"unknown preset 'slow' \(known: .*lean.*medium"):
        dis_pair(a, b, preset="slow")


def _confidence_by_definition(prev, nxt, flow, sigma=2.0, residual_scale=2.0, min_eigenvalue=1e-3):
    """The module docstring's confidence, from the LK's structure tensor and OpenCV, with fresh arrays."""
    warped = cv2.remap(nxt, pixel_grid(*prev.shape) + flow, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    residual = cv2.GaussianBlur(cv2.absdiff(warped, prev), (0, 0), sigma) * np.float32(1.0 / residual_scale)
    eig = structure_tensor_min_eigenvalue(prev, sigma)
    conf = eig / (1.0 + residual * residual)
    conf[eig < min_eigenvalue] = 0.0
    return conf


def test_the_confidence_is_its_definition_whatever_the_thread_computed_before():
    a, b, truth = _textured_pair(4)
    a[:, :40] = 90.0  # a flat strip: confidence 0 there
    small = _textured_pair(5, (64, 80))
    first = warp_confidence(a, b, truth)
    kept = first.copy()
    warp_confidence(b, a, -truth)  # the same shape: the same work images
    warp_confidence(small[0], small[1], small[2])  # another shape
    again = warp_confidence(a, b, truth)
    np.testing.assert_array_equal(first, kept)  # the returned array is the caller's own
    np.testing.assert_array_equal(again, first)
    np.testing.assert_allclose(first, _confidence_by_definition(a, b, truth), rtol=1e-6, atol=0)
    assert np.all(first[:, :30] == 0) and np.all(first[20:-20, 60:-20] > 0)
    loose = warp_confidence(a, b, truth, sigma=1.0, residual_scale=4.0, min_eigenvalue=5.0)
    np.testing.assert_allclose(loose, _confidence_by_definition(a, b, truth, 1.0, 4.0, 5.0), rtol=1e-6, atol=0)

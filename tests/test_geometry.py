"""Least-squares focus, centre p, axis a and the periodic ROI against known geometry."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.perception.errors import InputError
from palpate.perception.geometry import (
    estimate_center,
    least_squares_focus,
    mask_bounding_box,
    periodic_region,
    principal_axis,
    roi_mask,
)


def test_focus_of_lines_through_a_known_point(rng):
    focus = np.array([12.0, -3.5])
    points = rng.uniform(-50, 50, (40, 2))
    directions = (points - focus) * rng.uniform(-2, 2, (40, 1))  # any length, either sign
    np.testing.assert_allclose(least_squares_focus(points, directions), focus, atol=1e-9)


def test_focus_is_weighted_and_robust_to_noise(rng):
    focus = np.array([5.0, 7.0])
    points = rng.uniform(-40, 40, (400, 2))
    directions = points - focus + rng.normal(0, 0.5, (400, 2))
    estimate = least_squares_focus(points, directions, weights=np.ones(400))
    assert np.hypot(*(estimate - focus)) < 0.5


def test_focus_rejects_parallel_lines_and_bad_shapes():
    with pytest.raises(InputError, match="parallel"):
        least_squares_focus(np.array([[0, 0], [1, 0], [2, 0]]), np.array([[0, 1], [0, 2], [0, -1]]))
    with pytest.raises(InputError, match="at least 2"):
        least_squares_focus(np.array([[0, 0], [1, 1]]), np.array([[0, 0], [1, 0]]))
    with pytest.raises(InputError, match=r"\(m, 2\)"):
        least_squares_focus(np.zeros((3, 3)), np.zeros((3, 3)))


def _squeeze_amplitude(shape, center, angle_deg, bulge):
    rows, cols = shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    t = np.radians(angle_deg)
    a = np.array([-np.sin(t), np.cos(t)])
    q = np.array([np.cos(t), np.sin(t)])
    dx, dy = x - center[0], y - center[1]
    s = dx * a[0] + dy * a[1]
    r = dx * q[0] + dy * q[1]
    field = -s[..., None] * a + bulge * r[..., None] * q
    return 0.01 * field * np.exp(0.7j), a


@pytest.mark.parametrize("angle", [0.0, 25.0, -60.0])
def test_center_and_axis_of_an_affine_squeeze_with_an_asymmetric_mask(angle):
    center = np.array([50.0, 38.0])
    amplitude, a = _squeeze_amplitude((80, 100), center, angle, 0.3)
    mask = np.zeros((80, 100), bool)
    mask[10:75, 30:95] = True  # not centred on p
    np.testing.assert_allclose(estimate_center(amplitude, mask), center, atol=1e-3)
    axis = principal_axis(amplitude, mask)
    assert abs(np.dot(axis, a)) == pytest.approx(1.0, abs=1e-9)
    assert axis[1] > 0


def test_center_of_a_purely_uniaxial_squeeze_is_still_defined():
    center = np.array([40.0, 30.0])
    amplitude, _ = _squeeze_amplitude((60, 80), center, 0.0, 0.0)
    mask = np.zeros((60, 80), bool)
    mask[5:55, 20:60] = True  # symmetric about x = 39.5 across the axis
    estimate = estimate_center(amplitude, mask)
    assert estimate[1] == pytest.approx(30.0, abs=1e-3)
    assert estimate[0] == pytest.approx(39.5, abs=1.0)


def test_periodic_region_finds_the_moving_blob(rng):
    harmonic = np.full((60, 80), 1e-4)
    harmonic[20:40, 30:60] = 1.0
    residual = np.full((60, 80), 1.0)
    region = periodic_region(harmonic, residual, dof_ratio=0.05)
    x, y, w, h = mask_bounding_box(region)
    assert abs(x - 30) <= 2 and abs(y - 20) <= 2 and abs(w - 30) <= 4 and abs(h - 20) <= 4
    assert not periodic_region(np.full((60, 80), 0.01), residual, dof_ratio=0.05).any()


def test_roi_mask_checks_the_frame():
    mask = roi_mask((10, 20), (2, 3, 5, 4))
    assert mask.sum() == 20 and mask[3, 2] and not mask[2, 2]
    with pytest.raises(InputError, match="does not fit"):
        roi_mask((10, 20), (15, 0, 10, 5))

"""The object mask's mean-position correction (perception/object_mask.py) against exact geometry.

A squeezed block's moving region is found at the envelope of its motion:
its sides where they bulge out furthest, its ends where the jaws' plateau
starts (their innermost position).  :func:`mean_position_mask` moves each
back by the first harmonic's half swing; here on rectangles whose envelope
and displacement field are known exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from palpate.perception.object_mask import mean_position_mask

SHAPE = (160, 200)
CENTER = np.array([100.0, 80.0])  # (x, y) px
HALF_LENGTH, HALF_WIDTH = 50.0, 60.0  # along a (y) and across (x), px: the block at its mean position


def _rectangle(half_length: float, half_width: float) -> np.ndarray:
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    return (np.abs(y - CENTER[1]) <= half_length) & (np.abs(x - CENTER[0]) <= half_width)


def _first_harmonic(strain: float, bulge: float) -> np.ndarray:
    """D_1 of an affine squeeze about CENTER along y: half the full squeeze's displacement, px."""
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    d1 = np.zeros(SHAPE + (2,), np.complex64)
    d1[..., 0] = 0.5 * bulge * strain * (x - CENTER[0])
    d1[..., 1] = -0.5 * strain * (y - CENTER[1])
    return d1


def _extent(mask: np.ndarray) -> tuple[float, float]:
    """Half length (rows) and half width (columns) of a mask through CENTER, px."""
    rows = np.flatnonzero(mask[:, int(CENTER[0])])
    cols = np.flatnonzero(mask[int(CENTER[1]), :])
    return (rows[-1] - rows[0]) / 2.0, (cols[-1] - cols[0]) / 2.0


@pytest.mark.parametrize("strain", [0.04, 0.1])
def test_the_envelope_of_a_squeeze_is_moved_back_to_its_mean_position(strain):
    bulge, spread = 0.6, 1.5
    d1 = _first_harmonic(strain, bulge)
    end_swing = 0.5 * strain * HALF_LENGTH  # |D_1 . a| at the ends
    side_swing = 0.5 * bulge * strain * HALF_WIDTH  # |D_1 . n| at the sides
    # as found: ends at their innermost, sides at their outermost plus the estimator's spread
    found = _rectangle(HALF_LENGTH - end_swing, HALF_WIDTH + side_swing + spread)
    corrected = mean_position_mask(found, d1, np.array([0.0, 1.0]), spread_px=spread)
    half_length, half_width = _extent(corrected)
    assert half_length == pytest.approx(HALF_LENGTH, abs=1.0)
    assert half_width == pytest.approx(HALF_WIDTH, abs=1.0)
    truth = _rectangle(HALF_LENGTH, HALF_WIDTH)
    iou = (corrected & truth).sum() / (corrected | truth).sum()
    assert iou > (found & truth).sum() / (found | truth).sum()
    assert iou > 0.97


def test_a_tilted_squeeze_is_corrected_in_its_own_frame():
    tilt = np.radians(30.0)
    axis = np.array([-np.sin(tilt), np.cos(tilt)])
    normal = np.array([axis[1], -axis[0]])
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    sigma = (x - CENTER[0]) * axis[0] + (y - CENTER[1]) * axis[1]
    rho = (x - CENTER[0]) * normal[0] + (y - CENTER[1]) * normal[1]
    strain, bulge = 0.1, 0.6
    d1 = np.zeros(SHAPE + (2,), np.complex64)
    along, across = -0.5 * strain * sigma, 0.5 * bulge * strain * rho
    d1[..., 0] = along * axis[0] + across * normal[0]
    d1[..., 1] = along * axis[1] + across * normal[1]
    half_length, half_width = 45.0, 40.0
    end_swing, side_swing = 0.5 * strain * half_length, 0.5 * bulge * strain * half_width
    found = (np.abs(sigma) <= half_length - end_swing) & (np.abs(rho) <= half_width + side_swing + 1.0)
    truth = (np.abs(sigma) <= half_length) & (np.abs(rho) <= half_width)
    corrected = mean_position_mask(found, d1, axis, spread_px=1.0)
    inside = corrected[truth].mean()
    outside = corrected[~truth].sum() / truth.sum()
    assert inside > 0.97 and outside < 0.03
    assert (corrected & truth).sum() / (corrected | truth).sum() > 0.95


def test_a_thin_object_is_kept_as_found():
    """A vibrating string is all boundary: eroding its sides would remove it."""
    found = np.zeros(SHAPE, bool)
    found[78:82, 20:180] = True  # 4 px wide along x, moving across its length (y), across a (x)
    d1 = np.zeros(SHAPE + (2,), np.complex64)
    d1[..., 1] = 1.0
    corrected = mean_position_mask(found, d1, np.array([1.0, 0.0]))
    assert np.array_equal(corrected, found)

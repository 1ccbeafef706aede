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


def _jaw_frame(tilt_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """a, its normal, and each pixel's coordinates along and across a about CENTER, px."""
    tilt = np.radians(tilt_deg)
    axis = np.array([np.sin(tilt), np.cos(tilt)])
    normal = np.array([-axis[1], axis[0]])
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    along = (x - CENTER[0]) * axis[0] + (y - CENTER[1]) * axis[1]
    across = (x - CENTER[0]) * normal[0] + (y - CENTER[1]) * normal[1]
    return axis, normal, along, across


def _jaw_edges(along: np.ndarray, across: np.ndarray, inner: float, half_width: float) -> tuple[np.ndarray, ...]:
    """The rigid pixels of two dark jaws 12 px thick with inner faces at +-inner: bands 4 px wide on both edges."""
    bands = []
    for side in (-1.0, 1.0):
        s = side * along
        bands.append(((np.abs(s - inner) <= 2.0) | (np.abs(s - inner - 12.0) <= 2.0)) & (np.abs(across) <= half_width))
    return tuple(bands)


@pytest.mark.parametrize("tilt_deg", [0.0, -20.0])
def test_the_region_between_two_jaws_moving_against_each_other_is_found(tilt_deg):
    """Jaws seen only along their straight edges: the solve's displacement along an edge is noise (aperture).

    The structure tensor says which component was measured; the region between the inner edges, over the
    width both jaws share, is the object's place.
    """
    from palpate.perception.object_mask import between_the_jaws

    axis, normal, along, across = _jaw_frame(tilt_deg)
    inner, half_width = 45.0, 55.0
    upper, lower = _jaw_edges(along, across, inner, half_width)
    rng = np.random.default_rng(0)
    inphase = 2.0 * rng.standard_normal(SHAPE)[..., None] * normal  # along the edges: unmeasured, large
    inphase[upper] += 0.2 * axis  # the upper jaw (-a side) moves down while the lower moves up
    inphase[lower] -= 0.2 * axis
    structure = 400.0 * axis[:, None] * axis[None, :] + 1e-2 * np.eye(2)  # only the gradient across the edge
    region = between_the_jaws(upper | lower, inphase, np.broadcast_to(structure, SHAPE + (2, 2)))
    truth = (np.abs(along) < inner) & (np.abs(across) <= half_width)
    assert region is not None
    assert (region & truth).sum() / (region | truth).sum() >= 0.9


def test_rigid_parts_moving_together_are_not_jaws():
    """A rigid shake of the whole scene (both parts moving the same way) bounds nothing: None."""
    from palpate.perception.object_mask import between_the_jaws

    axis, _, along, across = _jaw_frame(0.0)
    upper, lower = _jaw_edges(along, across, 45.0, 55.0)
    inphase = np.zeros(SHAPE + (2,))
    inphase[upper | lower] = 0.2 * axis
    structure = np.broadcast_to(400.0 * np.eye(2), SHAPE + (2, 2))
    assert between_the_jaws(upper | lower, inphase, structure) is None


def test_a_faint_flat_block_is_found_between_its_jaws():
    """A brick face of texture std 3 moving 0.4 px under read noise 3 (the tune set's cell 138, smaller frames).

    Only the jaws' edges are phase-locked and they are rigid: the few non-rigid pixels left made a sliver
    (IoU 0.39 here); the region between the jaws is the block.
    """
    from palpate.mocks import photo_squeeze
    from palpate.perception.lockin import lockin_displacement
    from palpate.perception.object_mask import object_mask

    clip = photo_squeeze.make_squeeze_clip(
        size=(150, 200), n_frames=129, texture="brick", background="grass", field="affine", deflection_px=0.4,
        texture_std=3.0, noise=3.0, tilt_deg=12.0, bulge=0.0, seed=1069)
    lockin = lockin_displacement(clip.video, clip.period_frames, 7, sigma_px=2.0)
    mask = object_mask(lockin).mask
    assert (mask & clip.mask).sum() / (mask | clip.mask).sum() >= 0.75

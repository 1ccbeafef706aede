"""Signs of the four decomposed fields (DESIGN.md) on hand-made flows."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.perception.decomposition import decompose, unit_fields
from palpate.perception.errors import InputError

SHAPE = (41, 61)
P = np.array([30.0, 20.0])


def _grid():
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    return x - P[0], y - P[1]


def test_radial_inflow_is_positive_par_p_and_zero_perp_p():
    dx, dy = _grid()
    flow = np.stack([-dx, -dy], axis=-1) * 0.01
    parts = decompose(flow, unit_fields(SHAPE, P, (0, 1)))
    r = np.hypot(dx, dy)
    np.testing.assert_allclose(parts["par_p"], 0.01 * r, atol=1e-6)
    np.testing.assert_allclose(parts["perp_p"], 0.0, atol=1e-6)


def test_counter_clockwise_on_screen_is_positive_perp_p():
    # right of p, moving up the screen (-y) is counter-clockwise as seen
    flow = np.zeros(SHAPE + (2,))
    flow[20, 40] = (0.0, -1.0)  # right of p, going up
    flow[20, 20] = (0.0, 1.0)  # left of p, going down
    flow[10, 30] = (-1.0, 0.0)  # above p, going left
    parts = decompose(flow, unit_fields(SHAPE, P, (0, 1)))
    assert parts["perp_p"][20, 40] == pytest.approx(1.0)
    assert parts["perp_p"][20, 20] == pytest.approx(1.0)
    assert parts["perp_p"][10, 30] == pytest.approx(1.0)


def test_squeeze_along_a_is_positive_par_a_and_bulge_is_positive_perp_a():
    dx, dy = _grid()
    flow = np.stack([0.3 * dx, -dy], axis=-1) * 0.01  # vertical squeeze, sideways bulge
    for axis in [(0, 1), (0, -1)]:  # the sign of a does not matter
        parts = decompose(flow, unit_fields(SHAPE, P, axis))
        off_axis = (np.abs(dy) > 0) & (np.abs(dx) > 0)
        assert np.all(parts["par_a"][off_axis] > 0)
        assert np.all(parts["perp_a"][off_axis] > 0)
        np.testing.assert_allclose(parts["par_a"], 0.01 * np.abs(dy), atol=1e-6)
        np.testing.assert_allclose(parts["perp_a"], 0.003 * np.abs(dx), atol=1e-6)


def test_tilted_axis_and_complex_amplitudes():
    a = np.array([np.sin(0.3), np.cos(0.3)])
    fields = unit_fields(SHAPE, P, 5 * a)  # any length
    flow = np.zeros(SHAPE + (2,), complex)
    flow[35, 35] = -(1 + 1j) * a  # below p along +a, moving back toward p
    parts = decompose(flow, fields)
    assert parts["par_a"][35, 35] == pytest.approx(1 + 1j)


def test_bad_geometry_is_an_input_error():
    with pytest.raises(InputError, match="non-zero axis"):
        unit_fields(SHAPE, P, (0, 0))
    with pytest.raises(InputError, match="does not match"):
        decompose(np.zeros((3, 4, 2)), unit_fields(SHAPE, P, (0, 1)))

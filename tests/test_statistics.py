"""Harmonic fit, running means, nu, E and SNR on analytic flows with known values."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.perception.decomposition import unit_fields
from palpate.perception.statistics import (
    cycle_averaged_statistics,
    fit_harmonics,
    frame_statistics,
    normalized_statistics,
    periodic_energy,
    running_mean,
)

SHAPE = (32, 40)
P = np.array([19.5, 15.5])


def _affine_flow(n: int, period: float, bulge: float, scale: float = 0.01) -> np.ndarray:
    """Squeeze along y about P with sideways bulge; rate follows d/dt of (1 - cos)/2."""
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    rate = np.sin(2 * np.pi * np.arange(n) / period)[:, None, None]
    return (scale * rate[..., None] * np.stack([bulge * (x - P[0]), -(y - P[1])], axis=-1)).astype(np.float32)


def _true_nu(bulge: float) -> float:
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    dx, dy = x - P[0], y - P[1]
    return float(np.abs(dy).sum() / np.hypot(bulge * dx, dy).sum())


@pytest.mark.parametrize("period", [10.0, 243 / 16, 13.7])
def test_harmonic_fit_recovers_amplitude_and_phase_for_non_integer_periods(period):
    n = 120
    t = np.arange(n)
    signal = 2.0 + 0.7 * np.cos(2 * np.pi * t / period - 0.4) + 0.2 * np.sin(4 * np.pi * t / period)
    fit = fit_harmonics(signal[:, None], period, 3)
    assert fit.amplitude(1)[0] == pytest.approx(0.7 * np.exp(-0.4j), abs=1e-6)
    assert fit.amplitude(2)[0] == pytest.approx(-0.2j, abs=1e-6)
    assert fit.residual_energy[0] == pytest.approx(0.0, abs=1e-9)


def test_white_noise_snr_sits_at_its_floor(rng):
    noise = rng.normal(0, 1, (200, 30, 30, 2)).astype(np.float32)
    fit = fit_harmonics(noise, 12.5, 3)
    energy, snr = periodic_energy(fit, np.ones((30, 30), bool))
    assert snr == pytest.approx(fit.dof_ratio, rel=0.1)
    assert energy == pytest.approx(2 * fit.dof_ratio, rel=0.1)  # two components, each of unit variance


def test_energy_of_a_known_periodic_flow_and_high_snr(rng):
    flow = _affine_flow(120, 12.0, 0.4)
    expected = np.mean(flow.astype(np.float64) ** 2) * 2  # mean over pixels and frames of |V|^2
    fit = fit_harmonics(flow + rng.normal(0, 1e-4, flow.shape).astype(np.float32), 12.0, 3)
    energy, snr = periodic_energy(fit, np.ones(SHAPE, bool))
    assert energy == pytest.approx(expected, rel=1e-3)
    assert snr > 1e3


@pytest.mark.parametrize("bulge", [0.0, 0.45, 1.0])
def test_nu_per_frame_and_cycle_averaged_match_the_analytic_value(bulge):
    flow = _affine_flow(120, 12.0, bulge)
    fields = unit_fields(SHAPE, P, (0, 1))
    mask = np.ones(SHAPE, bool)
    truth = _true_nu(bulge)
    per_frame = normalized_statistics(frame_statistics(flow, fields, mask))
    cycle = cycle_averaged_statistics(fit_harmonics(flow, 12.0, 3), fields, mask)
    assert per_frame["par_a"] == pytest.approx(truth, abs=1e-3)
    assert cycle["par_a"] == pytest.approx(truth, abs=1e-3)


def test_isotropic_noise_biases_per_frame_nu_but_not_the_cycle_averaged_form(rng):
    flow = _affine_flow(240, 12.0, 0.2, scale=0.004)
    noisy = flow + rng.normal(0, 0.02, flow.shape).astype(np.float32)
    fields = unit_fields(SHAPE, P, (0, 1))
    mask = np.ones(SHAPE, bool)
    truth = _true_nu(0.2)
    per_frame = normalized_statistics(frame_statistics(noisy, fields, mask))["par_a"]
    cycle = cycle_averaged_statistics(fit_harmonics(noisy, 12.0, 1), fields, mask)["par_a"]
    assert abs(per_frame - 2 / np.pi) < abs(per_frame - truth)  # pulled toward 2/pi
    assert abs(cycle - truth) < 0.5 * abs(per_frame - truth)


def test_running_means_signed_go_to_zero_and_absolute_converge():
    flow = _affine_flow(240, 12.0, 0.3)
    stats = frame_statistics(flow, unit_fields(SHAPE, P, (0, 1)), np.ones(SHAPE, bool))
    signed = running_mean(stats.signed["par_a"])
    absolute = running_mean(stats.absolute["par_a"])
    assert abs(signed[-1]) < 0.02 * absolute[-1]
    assert absolute[-1] == pytest.approx(absolute[-13], rel=0.02)
    np.testing.assert_allclose(running_mean(np.array([1.0, 3.0, 5.0])), [1.0, 2.0, 3.0])
    assert stats.nu_running[-1] == pytest.approx(_true_nu(0.3), abs=1e-3)


def test_a_fit_on_a_region_equals_the_whole_fit_there_and_is_zero_elsewhere(rng):
    flow = rng.normal(0.0, 1.0, (40, 24, 30, 2)).astype(np.float32) + 5.0  # an offset: variance without cancellation
    whole = fit_harmonics(flow, 8.0, 2)
    part = fit_harmonics(flow, 8.0, 2, region=(4, 3, 17, 11))
    inside = (slice(3, 14), slice(4, 21))
    np.testing.assert_allclose(part.coefficients[:, inside[0], inside[1]], whole.coefficients[:, inside[0], inside[1]],
                               atol=1e-5)
    np.testing.assert_allclose(part.total_energy[inside], whole.total_energy[inside], rtol=1e-4)
    outside = np.ones((24, 30), bool)
    outside[inside] = False
    assert not part.coefficients[:, outside].any() and not part.total_energy[outside].any()

"""The smooth squeeze model (perception/squeeze_model.py) against exactly known displacement fields."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.perception.squeeze_model import fit_displacement_model

SHAPE = (60, 80)


def _affine_field(k: int = 1) -> np.ndarray:
    """A squeeze's first harmonic: compression along y, bulge along x about (40, 30), px; shape (k, rows, cols, 2)."""
    y, x = np.mgrid[0:SHAPE[0], 0:SHAPE[1]].astype(np.float64)
    field = np.zeros((k, *SHAPE, 2), np.complex128)
    field[0, ..., 0] = 0.004 * (x - 40.0)
    field[0, ..., 1] = -0.01 * (y - 30.0) * np.exp(0.4j)
    return field


def _structure(rng: np.random.Generator) -> np.ndarray:
    """Per-pixel structure tensors: a fifth of the pixels a strong edge along x or y, the rest weak texture."""
    s = np.zeros((*SHAPE, 2, 2))
    strong = rng.random(SHAPE) < 0.2
    along_x = rng.random(SHAPE) < 0.5
    s[..., 0, 0] = np.where(strong, np.where(along_x, 400.0, 4.0), 1.0)
    s[..., 1, 1] = np.where(strong, np.where(along_x, 4.0, 400.0), 1.0)
    return s


def test_the_fit_undoes_the_solves_shrinkage_of_weakly_textured_pixels():
    """A solve with Tikhonov term lambda returns ``(S + lambda I)^-1 S D``: shrunk where S is weak.

    Fitted to the solve's own equations the model is the true field; fitted to the shrunk displacements
    as if they were measurements it is low (here by half).
    """
    rng = np.random.default_rng(0)
    truth = _affine_field()
    s = _structure(rng)
    lam = 2.0
    shrunk = np.einsum("rcab,krcb->krca", np.linalg.inv(s + lam * np.eye(2)), np.einsum("rcab,krcb->krca", s, truth))
    mask = np.ones(SHAPE, bool)
    model = fit_displacement_model(shrunk, s, mask, degree=1, robust_iterations=0, regularization=lam)
    assert np.allclose(model.evaluate(SHAPE), truth, atol=1e-6)
    naive = fit_displacement_model(shrunk, s, mask, degree=1, robust_iterations=0)
    ratio = np.abs(naive.evaluate(SHAPE)[0, 5, 5, 1]) / np.abs(truth[0, 5, 5, 1])
    assert ratio < 0.6


def test_what_the_frames_were_warped_by_is_not_unshrunk():
    """After warping by a prior estimate only the residual is shrunk: ``D = prior + (S + lambda I)^-1 S (truth - prior)``."""
    rng = np.random.default_rng(1)
    truth = _affine_field()
    s = _structure(rng)
    lam = 2.0
    prior = 0.7 * truth
    residual = np.einsum("rcab,krcb->krca", np.linalg.inv(s + lam * np.eye(2)),
                         np.einsum("rcab,krcb->krca", s, truth - prior))
    mask = np.ones(SHAPE, bool)
    model = fit_displacement_model(prior + residual, s, mask, degree=1, robust_iterations=0, regularization=lam,
                                   prior=prior)
    assert np.allclose(model.evaluate(SHAPE), truth, atol=1e-6)


def test_a_harmonic_that_is_only_noise_is_shrunk_away_and_a_strong_one_kept():
    rng = np.random.default_rng(2)
    s = _structure(rng)
    cov = np.linalg.inv(s)  # the solve's noise covariance per pixel (unit grey-level noise)
    chol = np.linalg.cholesky(cov)

    def noise(count: int) -> np.ndarray:
        white = rng.normal(size=(count, *SHAPE, 2)) + 1j * rng.normal(size=(count, *SHAPE, 2))
        return np.einsum("rcab,krcb->krca", chol, white) * 0.05

    amplitude = np.concatenate([_affine_field(), np.zeros((1, *SHAPE, 2))]) + noise(2)
    mask = np.ones(SHAPE, bool)
    model = fit_displacement_model(amplitude, s, mask, degree=1, robust_iterations=0, noise=noise(12))
    snr = model.harmonic_snr(mask)
    assert snr[0] > 100 and snr[1] < 3  # a driven harmonic stands far out; pure noise is ~1
    kept = model.shrunk(mask)
    assert np.allclose(kept.coefficients[0], model.coefficients[0], rtol=0.02)
    assert np.abs(kept.coefficients[1]).max() <= 0.7 * np.abs(model.coefficients[1]).max()


def test_no_noise_frequencies_leave_the_model_as_it_is():
    s = _structure(np.random.default_rng(3))
    mask = np.ones(SHAPE, bool)
    model = fit_displacement_model(_affine_field(), s, mask, degree=1)
    assert model.noise_coefficients is None
    assert np.all(np.isinf(model.harmonic_snr(mask)))
    assert np.array_equal(model.shrunk(mask).coefficients, model.coefficients)


@pytest.mark.parametrize("degree", [1, 3])
def test_a_few_strong_edges_with_the_wrong_motion_barely_move_the_fit(degree):
    """Precision is capped at the median texture: 2 % of pixels with 100x the precision and a motion 5x too
    large (the LK window blending a jaw's edge with the block) count as 2 % of the pixels, so the fit is ~8 %
    off (without the cap they would hold 2/3 of the weight: the fit would be ~3x too large)."""
    rng = np.random.default_rng(4)
    truth = _affine_field()
    s = np.zeros((*SHAPE, 2, 2))
    s[..., 0, 0] = s[..., 1, 1] = 10.0
    edges = rng.random(SHAPE) < 0.02
    s[edges] *= 100.0
    measured = truth.copy()
    measured[:, edges] *= 5.0
    mask = np.ones(SHAPE, bool)
    model = fit_displacement_model(measured, s, mask, degree=degree, robust_iterations=0)
    inner = (slice(5, -5), slice(5, -5))
    error = np.abs(model.evaluate(SHAPE)[0][inner] - truth[0][inner]).max()
    assert error <= 0.12 * np.abs(truth[0][inner]).max()


def test_the_noise_draws_scatter_as_the_fit_itself_does_over_noise_seeds():
    """Each noise frequency's refit is a draw of the error noise puts into the model's coefficients.

    Over 40 clips of the same squeeze with fresh noise (the solve's per-pixel covariance S^-1), the RMS
    error of the fitted coefficients against the truth matches the RMS of the draws within 25 %
    (12 draws a clip: 480 in all), per harmonic, monomial and component (12 ratios: each RMS error, of
    40 complex samples, is within 11 % of its expectation with one standard deviation).  A shrunk model's draws are
    its gain times the unshrunk model's.
    """
    rng = np.random.default_rng(5)
    s = _structure(rng)
    chol = np.linalg.cholesky(np.linalg.inv(s))
    mask = np.zeros(SHAPE, bool)
    mask[15:45, 20:60] = True  # 1200 pixels: fast
    truth = fit_displacement_model(_affine_field(2), s, mask, degree=1, robust_iterations=0).coefficients

    def noise(count: int) -> np.ndarray:  # chol @ white in the mask, written out (a lower triangle)
        white = (rng.normal(size=(count, 30, 40, 2)) + 1j * rng.normal(size=(count, 30, 40, 2))) * 0.05
        out = np.zeros((count, *SHAPE, 2), np.complex128)
        low = chol[15:45, 20:60]
        out[:, 15:45, 20:60] = low[None, ..., 0] * white[..., :1]
        out[:, 15:45, 20:60, 1] += low[None, ..., 1, 1] * white[..., 1]
        return out

    errors, draws = [], []
    for _ in range(40):
        model = fit_displacement_model(_affine_field(2) + noise(2), s, mask, degree=1, noise=noise(12))
        errors.append(model.coefficients - truth)
        draws.append(model.noise_draws())
    rms_error = np.sqrt(np.mean(np.abs(np.array(errors)) ** 2, axis=0))  # (K, J, 2)
    rms_draw = np.sqrt(np.mean(np.abs(np.concatenate(draws)) ** 2, axis=0))
    assert draws[0].shape == (12, 2, 3, 2)
    assert np.all(rms_draw / rms_error > 0.75) and np.all(rms_draw / rms_error < 1.25)
    kept = model.shrunk(mask)
    assert kept.gain[0] > 0.99 and kept.gain[1] < 1.0  # the undriven second harmonic is shrunk
    assert np.allclose(kept.noise_draws(), model.noise_draws() * kept.gain[None, :, None, None])

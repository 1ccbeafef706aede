"""The lock-in's shortcuts (perception/lockin.py, squeeze_model.py) against the computations they replace.

Each shortcut removes work without changing the result beyond float rounding: the warp interpolates only
the pixels it moves, a warped projection recomputes only those pixels, the mean is a row of the projection,
the noise median is a sort, the squeeze model's sums are matrix products.  Each is checked here against a
plain computation written out in the test (a full-frame remap, a float64 projection, numpy's median, a
whitened least-squares fit).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from scipy import ndimage

from palpate.perception import lockin
from palpate.perception.lockin import FrameWarp, lockin_displacement, median_first_axis, project_frames
from palpate.perception.squeeze_model import combine_monomials, fit_displacement_model

PERIOD = 8.0


def _texture(shape: tuple[int, int], seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return ndimage.gaussian_filter(rng.uniform(0.0, 255.0, shape), 1.5).astype(np.float32)


def _displacement(shape: tuple[int, int], seed: int = 1) -> np.ndarray:
    """K = 2 harmonics of a smooth complex displacement, (2, rows, cols, 2), zero on the left third."""
    rows, cols = shape
    rng = np.random.default_rng(seed)
    raw = rng.normal(size=(2, rows, cols, 2)) + 1j * rng.normal(size=(2, rows, cols, 2))
    smooth = ndimage.gaussian_filter(raw.real, (0, 4, 4, 0)) + 1j * ndimage.gaussian_filter(raw.imag, (0, 4, 4, 0))
    amplitude = (3.0 * smooth / np.abs(smooth).max()).astype(np.complex64)
    amplitude[:, :, : cols // 3] = 0.0
    return amplitude


def _reference_warp(frames: np.ndarray, amplitude: np.ndarray, frequencies: np.ndarray) -> np.ndarray:
    """Every pixel remapped by ``d_t = Re sum_k D_k exp(2 pi i f_k t)``, evaluated in float64."""
    rows, cols = frames.shape[1:]
    gy, gx = np.mgrid[0:rows, 0:cols].astype(np.float64)
    out = np.empty_like(frames)
    for t, frame in enumerate(frames):
        d = np.real(np.tensordot(np.exp(2j * np.pi * frequencies * t), amplitude.astype(np.complex128), axes=1))
        out[t] = cv2.remap(frame, (gx + d[..., 0]).astype(np.float32), (gy + d[..., 1]).astype(np.float32),
                           cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out


def _clip(shape=(80, 120), n=24) -> np.ndarray:
    base = _texture(shape)
    return np.stack([np.roll(base, t % 3, axis=1) + t for t in range(n)]).astype(np.float32)


def test_the_warp_of_the_moving_pixels_is_the_full_frame_remap_and_still_pixels_are_kept_exactly():
    frames = _clip()
    amplitude = _displacement(frames.shape[1:])
    frequencies = np.array([1.0, 2.0]) / PERIOD
    warp = FrameWarp(amplitude, frequencies)
    assert warp.moving.size > lockin.REMAP_ROW_PX  # the maps span more than one padded row
    warped = np.concatenate([warp.frames(frames, 0, 10), warp.frames(frames, 10, frames.shape[0])])
    reference = _reference_warp(frames, amplitude, frequencies)
    assert np.abs(warped - reference).max() < 0.02  # grey levels of 0..280: float32 rounding of the maps
    cols = frames.shape[2]
    assert np.array_equal(warped[:, :, : cols // 3], frames[:, :, : cols // 3])  # no displacement: untouched


def test_a_warped_projection_recomputed_at_the_moving_pixels_is_the_full_projection():
    frames = _clip()
    n = frames.shape[0]
    weights = np.random.default_rng(2).normal(size=(6, n)).astype(np.float32)
    warp = FrameWarp(_displacement(frames.shape[1:]), np.array([1.0, 2.0]) / PERIOD)
    mean, projected = project_frames(weights, frames, warp, unwarped=project_frames(weights, frames))
    reference = _reference_warp(frames, _displacement(frames.shape[1:]), np.array([1.0, 2.0]) / PERIOD)
    flat = reference.reshape(n, -1).astype(np.float64)
    np.testing.assert_allclose(mean.ravel(), flat.mean(axis=0), atol=0.02)
    np.testing.assert_allclose(projected, weights.astype(np.float64) @ flat, atol=0.05 * math.sqrt(n))


def test_the_whole_estimate_is_that_of_full_frame_warped_projections(monkeypatch):
    rows, cols = 64, 80
    base = np.fft.fft2(_texture((rows, cols), seed=3))
    video = np.stack([np.fft.ifft2(ndimage.fourier_shift(base, (0.0, 2.5 * math.cos(2 * math.pi * t / PERIOD)))).real
                      for t in range(48)]).astype(np.float32)
    fast = lockin_displacement(video, PERIOD, 2, levels=2)

    def full_frame(weights_and_mean, frames, warp, unwarped):
        return project_frames(weights_and_mean[:-1], frames, warp)  # every pixel warped and projected

    monkeypatch.setattr(lockin, "_project_moving", full_frame)
    slow = lockin_displacement(video, PERIOD, 2, levels=2)
    assert np.abs(slow.amplitude[0, 8:-8, 8:-8, 0]).mean() > 2.0  # the warps did follow a large motion
    np.testing.assert_allclose(fast.amplitude, slow.amplitude, atol=1e-4)
    np.testing.assert_allclose(fast.noise, slow.noise, atol=1e-4)
    np.testing.assert_allclose(fast.mean, slow.mean, atol=1e-3)


@pytest.mark.parametrize("planes", [1, 2, 5, 12])
def test_the_median_over_planes_is_numpys(planes):
    values = np.random.default_rng(planes).exponential(size=(planes, 30, 20, 2)).astype(np.float32)
    assert np.array_equal(median_first_axis(values), np.median(values, axis=0))


def test_the_noise_floor_kept_with_a_solve_is_not_carried_into_a_replaced_one():
    video = _clip((48, 64), n=40) + np.random.default_rng(4).normal(0, 2.0, (40, 48, 64)).astype(np.float32)
    estimate = lockin_displacement(video, PERIOD, 2, levels=0, iterations=1)
    first = estimate.flow_fit().total_energy
    assert np.array_equal(estimate.flow_fit().total_energy, first)
    louder = dataclasses.replace(estimate, noise=estimate.noise * 3)
    np.testing.assert_allclose(louder.flow_fit().total_energy - louder.flow_fit().harmonic_energy(),
                               9 * (first - estimate.flow_fit().harmonic_energy()), rtol=1e-5)
    np.testing.assert_allclose(louder.noise_power(), 9 * estimate.noise_power(), rtol=1e-5)


def test_the_monomial_sums_are_the_einsum():
    rng = np.random.default_rng(5)
    phi = rng.normal(size=(500, 10))
    coefficients = rng.normal(size=(3, 10, 2)) + 1j * rng.normal(size=(3, 10, 2))
    np.testing.assert_allclose(combine_monomials(phi, coefficients), np.einsum("mj,kjc->kmc", phi, coefficients),
                               rtol=1e-12, atol=1e-12)


def _whitened_fit(phi, s, raw, d, targets, robust_iterations):
    """Reference: minimise sum_i w_i |L_i^T (D'_i - P(x_i))|^2 (S_i = L_i L_i^T) by least squares, reweighted
    by Cauchy on the raw displacement's Mahalanobis residual (``raw``), as the fit documents."""
    m, terms = phi.shape
    design = np.zeros((m, 2, 2 * terms))
    design[:, 0, :terms], design[:, 1, terms:] = phi, phi
    chol_t = np.linalg.cholesky(s).transpose(0, 2, 1)  # L^T
    a = np.einsum("mab,mbj->maj", chol_t, design)
    w = np.ones(m)
    for iteration in range(robust_iterations + 1):
        root = np.sqrt(w)[:, None, None]
        lhs = (root * a).reshape(2 * m, 2 * terms)

        def solve(b, lhs=lhs, root=root):
            whitened = root[..., 0] * np.einsum("mab,mb->ma", chol_t, b)
            return np.linalg.lstsq(lhs, whitened.ravel(), rcond=None)[0]

        theta = np.array([solve(t.real) + 1j * solve(t.imag) for t in d])  # (K, 2J)
        if iteration == robust_iterations:
            break
        r = raw - np.einsum("maj,kj->kma", design, theta)
        mahal = np.real(np.einsum("kma,mab,kmb->m", r.conj(), s, r))
        w = 1.0 / (1.0 + mahal / (2.0 * np.median(mahal)))
    noise = np.array([solve(t.real) + 1j * solve(t.imag) for t in targets])
    return theta, noise


@pytest.mark.parametrize("robust_iterations", [0, 2])
def test_the_squeeze_model_is_the_whitened_least_squares_fit(robust_iterations):
    rng = np.random.default_rng(6)
    rows, cols = 30, 40
    yy, xx = np.mgrid[0:rows, 0:cols]
    amplitude = 0.05 * (rng.normal(size=(2, rows, cols, 2)) + 1j * rng.normal(size=(2, rows, cols, 2)))
    amplitude[..., 0] += 0.02 * (xx - 20) + 0.001j * (yy - 15) ** 2
    noise = 0.05 * (rng.normal(size=(3, rows, cols, 2)) + 1j * rng.normal(size=(3, rows, cols, 2)))
    g = rng.uniform(1.0, 50.0, (rows, cols, 2))
    sxy = rng.uniform(-0.6, 0.6, (rows, cols)) * np.sqrt(g[..., 0] * g[..., 1])
    structure = np.stack([np.stack([g[..., 0], sxy], -1), np.stack([sxy, g[..., 1]], -1)], -2)
    mask = np.ones((rows, cols), bool)
    lam = 5.0
    model = fit_displacement_model(amplitude, structure, mask, degree=2, robust_iterations=robust_iterations,
                                   noise=noise, regularization=lam)
    # reference: the same fit written out, the precision capped at its median trace as the fit documents
    y, x = np.nonzero(mask)
    phi = model.basis(x, y)
    s = structure[y, x]
    trace = s[:, 0, 0] + s[:, 1, 1]
    s_capped = s * np.minimum(1.0, np.percentile(trace, 50.0) / trace)[:, None, None]
    unshrunk = lambda v: np.linalg.solve(s, (s + lam * np.eye(2)) @ v[..., None])[..., 0]  # S^-1 (S + lambda) D
    targets = np.array([unshrunk(v[y, x]) for v in amplitude])
    noise_targets = np.array([unshrunk(v[y, x]) for v in noise])
    raw = amplitude[:, y, x, :]
    theta, noise_theta = _whitened_fit(phi, s_capped, raw, targets, noise_targets, robust_iterations)
    terms = phi.shape[1]
    as_coefficients = lambda t: t.reshape(t.shape[0], 2, terms).transpose(0, 2, 1)
    np.testing.assert_allclose(model.coefficients, as_coefficients(theta), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(model.noise_coefficients, as_coefficients(noise_theta), rtol=1e-6, atol=1e-8)

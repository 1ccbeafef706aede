"""A smooth model of the squeeze's displacement over the object: polynomials in the object's frame.

The lock-in displacement of one pixel (:mod:`palpate.perception.lockin`) is
unbiased but noisy where the texture is weak, and 8-bit quantization of a
periodic motion is itself periodic, so it does not average out over cycles
at a single pixel.  A squeeze is smooth over the object, though: an affine
part (compression along a, bulge across it) plus low-order curvature (a
barrel bulge, a soft core in a stiffer rim).  Fitting each harmonic's
complex displacement with a polynomial of degree 3 in coordinates
centred and scaled on the object averages both errors over thousands of
pixels.

The fit is weighted by each pixel's structure tensor ``S`` (the precision
of its Lucas-Kanade solve: along an edge only the normal component is
trusted), capped at the median texture (:data:`PRECISION_CAP_PERCENTILE`),
and made robust by Cauchy reweighting of the Mahalanobis residual
``r^H S r`` (scale: twice its median), so pixels the smooth model cannot
explain (an occluding cable, a specular glint, a jaw left in the mask)
barely count.

Displacements in px; points ``(x, y)`` px; harmonics as in
:class:`~palpate.perception.lockin.LockinDisplacement`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from palpate.perception.errors import InputError

__all__ = ["DisplacementModel", "fit_displacement_model", "combine_monomials", "DEFAULT_DEGREE"]

#: degree 3: affine (the squeeze and its bulge) + quadratic (a barrel) + cubic (a soft core's S-shaped
#: profile); degree 4 and up starts fitting the noise of small objects (fewer than ~1000 pixels)
DEFAULT_DEGREE = 3

#: the degree is lowered until every unknown (2 components per monomial) has at least this many pixels: a
#: cubic over a few hundred noisy pixels of a small object bends wherever the noise does
SAMPLES_PER_UNKNOWN = 40

#: Cauchy scale of the robust reweighting, in medians of the Mahalanobis residual (as the affine fit of
#: :mod:`palpate.perception.geometry`): a residual of a few typical ones still counts, gross outliers do not
ROBUST_SCALE_PER_MEDIAN = 2.0

#: each pixel's precision (its structure tensor) is capped at this percentile of the fitted pixels' trace:
#: beyond the typical texture a pixel's error is no longer its noise but the solve's model error (the LK
#: window straddling a motion boundary, a strong jaw or block edge whose motion is blended with its
#: neighbour's), and a few such edges would otherwise outweigh thousands of textured pixels.  On the tune
#: set's cell 266 (bench/bench_accuracy.py --set tune) the uncapped fit over the found mask is 0.057 low, the
#: capped one 0.015
PRECISION_CAP_PERCENTILE = 50.0


def _exponents(degree: int) -> list[tuple[int, int]]:
    return [(i - j, j) for i in range(degree + 1) for j in range(i + 1)]


def combine_monomials(phi: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
    """``sum_j phi[m, j] coefficients[k, j, c]``: a model's displacements at points, shape (K, m, 2) complex128.

    Parameters
    ----------
    phi : ndarray, shape (m, J), float
        Monomials at m points (:meth:`DisplacementModel.basis`).
    coefficients : ndarray, shape (K, J, 2), complex
        Per harmonic (or noise draw), per monomial, (x, y) components, px.
    """
    k, terms, _ = coefficients.shape
    stacked = np.asarray(coefficients, np.complex128).transpose(0, 2, 1).reshape(2 * k, terms)  # (K * 2, J)
    values = np.empty((2 * k, phi.shape[0]), np.complex128)
    # two real matrix products, not a complex einsum; as (K * 2, J) @ (J, m): OpenBLAS takes several times
    # longer for the same product laid out as (m, J) @ (J, K * 2)
    values.real = np.ascontiguousarray(stacked.real) @ phi.T
    values.imag = np.ascontiguousarray(stacked.imag) @ phi.T
    return values.reshape(k, 2, -1).transpose(0, 2, 1)


def _times_matrix(matrices: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Per point ``matrices[m] @ vectors[k, m]``: (m, 2, 2) real times (K, m, 2) complex, shape (K, m, 2)."""
    out = np.empty(vectors.shape, np.result_type(matrices, vectors))
    for a in range(2):
        out[..., a] = matrices[:, a, 0] * vectors[..., 0] + matrices[:, a, 1] * vectors[..., 1]
    return out


def _weighted_products(left: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """``sum_m left[k, m, a] phi[m, j]`` for complex ``left`` (K, m, 2): shape (K, 2 J), ordered (a, j)."""
    rows = left.transpose(0, 2, 1).reshape(-1, left.shape[1])  # (K * 2, m)
    out = np.empty((rows.shape[0], phi.shape[1]), np.complex128)
    out.real = np.ascontiguousarray(rows.real) @ phi
    out.imag = np.ascontiguousarray(rows.imag) @ phi
    return out.reshape(left.shape[0], 2 * phi.shape[1])


@dataclass(frozen=True)
class DisplacementModel:
    """Polynomial displacement per harmonic: ``D_k(x) = sum_j c[k, j] * u^e_j v^f_j``.

    ``(u, v) = ((x, y) - origin) / scale`` are the object's normalised coordinates.

    Attributes
    ----------
    coefficients : ndarray, shape (K, J, 2), complex128
        Per harmonic, per monomial, (x, y) components, px.
    origin : ndarray, shape (2,)
        px.
    scale : float
        px.
    degree : int
    noise_coefficients : ndarray, shape (M, J, 2), complex128, optional
        The same fit (same weights) of the displacements at the noise
        frequencies: M draws of what noise alone makes of the model, px.
    gain : ndarray, shape (K,), optional
        The Wiener gain :meth:`shrunk` scaled each harmonic by (None: not shrunk).
    """

    coefficients: np.ndarray
    origin: np.ndarray
    scale: float
    degree: int
    noise_coefficients: np.ndarray | None = None
    gain: np.ndarray | None = None

    def basis(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Monomials at points: shape (m, J)."""
        u = (np.asarray(x, np.float64) - self.origin[0]) / self.scale
        v = (np.asarray(y, np.float64) - self.origin[1]) / self.scale
        powers_u, powers_v = [np.ones_like(u)], [np.ones_like(v)]
        for _ in range(self.degree):  # powers by products (a float power costs several times more)
            powers_u.append(powers_u[-1] * u)
            powers_v.append(powers_v[-1] * v)
        return np.stack([powers_u[e] * powers_v[f] for e, f in _exponents(self.degree)], axis=-1)

    def evaluate(self, shape: tuple[int, int], mask: np.ndarray | None = None) -> np.ndarray:
        """The model on a (rows, cols) grid: shape (K, rows, cols, 2) complex64 (zero outside ``mask``)."""
        rows, cols = shape
        out = np.zeros((self.coefficients.shape[0], rows, cols, 2), np.complex64)
        where = np.ones(shape, bool) if mask is None else mask
        y, x = np.nonzero(where)
        phi = self.basis(x, y)
        out[:, y, x, :] = combine_monomials(phi, self.coefficients)
        return out

    def harmonic_snr(self, mask: np.ndarray) -> np.ndarray:
        """Per harmonic, the model's mean square displacement over ``mask`` over what noise alone makes of it.

        The noise's share is the mean over the noise frequencies of the same
        fit's mean square (:attr:`noise_coefficients`); shape (K,), inf
        without noise frequencies.
        """
        y, x = np.nonzero(mask)
        phi = self.basis(x, y)
        power = np.mean(np.abs(combine_monomials(phi, self.coefficients)) ** 2, axis=(1, 2))
        if self.noise_coefficients is None or self.noise_coefficients.shape[0] == 0:
            return np.full(power.shape, np.inf)
        noise = float(np.mean(np.abs(combine_monomials(phi, self.noise_coefficients)) ** 2))
        return power / noise if noise > 0 else np.full(power.shape, np.inf)

    def shrunk(self, mask: np.ndarray) -> DisplacementModel:
        """Each harmonic scaled by ``max(0, 1 - 1 / snr)`` (:meth:`harmonic_snr`): its noise's power taken out.

        A harmonic the stimulus does not drive (the second of a raised
        cosine) is fitted noise, and noise adds motion in every direction, so
        it lowers nu; the frame difference amplifies harmonic k by
        ``2 sin(pi k / T)``, four times as much at k = 2 as at k = 1 for T = 16.
        Scaling by the power's share above the noise (a Wiener gain) leaves a
        strong harmonic as it is and removes one that is noise.
        """
        snr = self.harmonic_snr(mask)
        gain = np.where(np.isfinite(snr), np.clip(1.0 - 1.0 / np.maximum(snr, 1e-300), 0.0, 1.0), 1.0)
        return replace(self, coefficients=self.coefficients * gain[:, None, None], gain=gain)

    def noise_draws(self) -> np.ndarray:
        """What noise alone does to the coefficients, one draw per noise frequency: shape (M, K, J, 2) complex.

        Draw m gives harmonic k the refit of noise frequency ``(m + k) mod M``
        (:attr:`noise_coefficients`): noise at different frequencies is
        independent, as it is at the K harmonics, and a harmonic image is the
        same projection of the frames as a noise frequency's, so each draw is
        a sample of the error the harmonics' own noise put into
        :attr:`coefficients`.  A shrunk model's draws are scaled by its
        :attr:`gain` as its coefficients were.  Empty (M = 0) without noise
        frequencies.
        """
        k_count, terms = self.coefficients.shape[:2]
        if self.noise_coefficients is None or self.noise_coefficients.shape[0] == 0:
            return np.zeros((0, k_count, terms, 2), np.complex128)
        m_count = self.noise_coefficients.shape[0]
        pick = (np.arange(m_count)[:, None] + np.arange(k_count)[None, :]) % m_count  # (M, K)
        draws = self.noise_coefficients[pick]  # (M, K, J, 2)
        gain = np.ones(k_count) if self.gain is None else np.asarray(self.gain, np.float64)
        return draws * gain[None, :, None, None]


def fit_displacement_model(
    amplitude: np.ndarray,
    structure: np.ndarray,
    mask: np.ndarray,
    *,
    degree: int = DEFAULT_DEGREE,
    robust_iterations: int = 3,
    stride: int = 1,
    noise: np.ndarray | None = None,
    regularization: float = 0.0,
    prior: np.ndarray | None = None,
) -> DisplacementModel:
    """Robust, precision-weighted polynomial fit of complex displacements over a mask.

    Minimises ``sum_i w_i r_i^H S_i r_i``, ``r_i = D_i - P(x_i)``, for each
    harmonic alike (one normal matrix: the weights are the harmonics' pooled
    residuals, so all harmonics keep the same pixels).

    Parameters
    ----------
    amplitude : ndarray, shape (K, rows, cols, 2), complex
        Lock-in displacements, px.
    structure : ndarray, shape (rows, cols, 2, 2)
        Per-pixel precision (the LK structure tensor).
    mask : ndarray, shape (rows, cols), bool
        The object's pixels.
    degree : int
        Largest polynomial degree (>= 1); lowered while the mask holds fewer
        than ``SAMPLES_PER_UNKNOWN`` pixels per unknown.
    robust_iterations : int
        Cauchy reweightings after the first fit.
    stride : int
        Use every ``stride``-th row and column of the mask (speed; 1 = all).
    noise : ndarray, shape (M, rows, cols, 2), complex, optional
        Displacements at the noise frequencies: fitted with the final
        weights into :attr:`DisplacementModel.noise_coefficients`.
    regularization : float
        The Tikhonov term lambda of the solve that gave ``amplitude``
        (:attr:`palpate.perception.lockin.LockinDisplacement.regularization`):
        the fit is made to the solve's own equations ``S P = (S + lambda I) D``,
        so the shrinkage lambda put on weakly textured pixels does not bias the
        model towards 0 (on a brick wall's flat faces it halves the raw
        displacement; the model of tune cell 200 was 7 % low along a).
    prior : ndarray, shape (K, rows, cols, 2), complex, optional
        The part of ``amplitude`` that was not shrunk (what a warped solve
        warped the frames by, :attr:`~palpate.perception.lockin.LockinDisplacement.prior`):
        the right-hand side is then ``(S + lambda I) D - lambda prior``.

    Returns
    -------
    DisplacementModel

    Raises
    ------
    InputError
        Fewer mask pixels than the model has unknowns, or no texture in them.
    """
    if degree < 1:
        raise InputError(f"fit_displacement_model: degree must be >= 1, got {degree}")
    sub = np.zeros_like(mask, dtype=bool)
    sub[::stride, ::stride] = mask[::stride, ::stride]
    y, x = np.nonzero(sub)
    while degree > 1 and x.size < SAMPLES_PER_UNKNOWN * 2 * len(_exponents(degree)):
        degree -= 1  # a small or sparsely textured object: fewer terms rather than an extrapolating polynomial
    terms = len(_exponents(degree))
    if x.size < 3 * terms:
        raise InputError(f"the object holds {x.size} usable pixels, too few for a degree-{degree} squeeze model")
    origin = np.array([x.mean(), y.mean()])
    scale = float(max(np.ptp(x), np.ptp(y), 1)) / 2.0
    model = DisplacementModel(np.zeros((amplitude.shape[0], terms, 2), np.complex128), origin, scale, degree)
    phi = model.basis(x, y)  # (m, J)
    s = np.asarray(structure)[y, x].astype(np.float64)  # (m, 2, 2): the pixels first, then the conversion
    trace = s[:, 0, 0] + s[:, 1, 1]
    if not float(np.median(trace)) > 0:
        raise InputError("the object has no texture the squeeze could be measured on (flat grey levels)")
    cap = np.minimum(1.0, float(np.percentile(trace, PRECISION_CAP_PERCENTILE)) / np.maximum(trace, 1e-300))
    solved = (s + regularization * np.eye(2)) * cap[:, None, None]  # the solve's own matrix, capped alike
    s = s * cap[:, None, None]
    d = np.asarray(amplitude)[:, y, x, :].astype(np.complex128)  # (K, m, 2)
    sd = _times_matrix(solved, d)  # the solve's right-hand side, (S_i + lambda) D_i
    if prior is not None and regularization > 0:  # ... less lambda times what the frames were warped by
        sd -= regularization * cap[None, :, None] * np.asarray(prior)[:, y, x, :].astype(np.complex128)
    w = np.ones(x.size)
    coef = np.zeros((amplitude.shape[0], terms, 2), np.complex128)
    normal = np.zeros((2 * terms, 2 * terms))
    for iteration in range(robust_iterations + 1):
        # theta ordered (component a, monomial j); normal[a j, b l] = sum_i w_i S_i[a, b] phi_ij phi_il
        ws = w[:, None, None] * s
        for a in range(2):
            for b in range(2):
                normal[a * terms:(a + 1) * terms, b * terms:(b + 1) * terms] = phi.T @ (ws[:, a, b, None] * phi)
        rhs = _weighted_products(w[None, :, None] * sd, phi)  # (K, 2J)
        normal += np.eye(2 * terms) * 1e-9 * np.trace(normal) / (2 * terms)
        theta = np.linalg.solve(normal, rhs.T).T  # (K, 2J)
        coef = theta.reshape(amplitude.shape[0], 2, terms).transpose(0, 2, 1)
        if iteration == robust_iterations:
            break
        r = d - combine_monomials(phi, coef)
        power = np.abs(r) ** 2  # r^H S r with S real: S00 |r0|^2 + S11 |r1|^2 + (S01 + S10) Re(conj(r0) r1)
        cross = (r[..., 0].conj() * r[..., 1]).real
        mahal = (s[:, 0, 0] * power[..., 0] + s[:, 1, 1] * power[..., 1] + (s[:, 0, 1] + s[:, 1, 0]) * cross).sum(0)
        scale_r = ROBUST_SCALE_PER_MEDIAN * float(np.median(mahal)) + 1e-30
        w = 1.0 / (1.0 + mahal / scale_r)
    noise_coef = None
    if noise is not None and np.asarray(noise).shape[0]:
        dn = np.asarray(noise)[:, y, x, :].astype(np.complex128)  # (M, m, 2)
        rhs_n = _weighted_products(w[None, :, None] * _times_matrix(solved, dn), phi)  # (M, 2J)
        noise_coef = np.linalg.solve(normal, rhs_n.T).T.reshape(dn.shape[0], 2, terms).transpose(0, 2, 1)
    return DisplacementModel(coef, origin, scale, degree, noise_coef)

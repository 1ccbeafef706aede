"""Lock-in displacement: the complex displacement of every stimulus harmonic, per pixel, from all frames.

A squeeze moves each material point periodically; its displacement from
the mean position is ``d_t(x) = Re sum_k D_k(x) exp(i w_k t)``,
``w_k = 2 pi k / T``.  Brightness moves with the material,
``I_t(x) = J(x - d_t(x))``, so to first order ``I_t = J - grad J . d_t`` and
the video's temporal spectrum at ``w_k`` (its *harmonic image*
``C_k(x)``, :func:`harmonic_images`) is ``C_k = -grad J . D_k``: a
Lucas-Kanade problem per harmonic, solved once on images in which every
frame has already been summed.  Averaging over cycles before any magnitude
is taken is the point: noise averages down by ``sqrt(n / 2)`` before the
solve, where the per-frame flow of the paper's path first estimates a
noisy vector per frame and then takes its length, which biases every
magnitude upward (small, low-contrast motion loses a third of nu that
way).

Large motion leaves the linear range (the mean image is a blur of the
moving texture), so the solve runs coarse to fine on an image pyramid, and
at each level the frames are warped back by the current estimate
(``W_t(x) = I_t(x + d_t(x))``: the material at rest) and the residual
displacement is solved on the harmonic images of the warped frames.

The same solve on the spectrum at frequencies away from the harmonics
(bins of the DFT grid at least two bins from every harmonic) gives, per
pixel, the displacement that noise alone produces at a frequency: the
noise floor of the phase-locked detection.  Its median over those
frequencies (divided by ln 2: the median of an exponential variable) is
robust to one frequency that carries an interferer (mains flicker aliased
onto one bin, a distractor moving at another period).

Video ``(n, rows, cols)`` grey levels; displacements in px of the given
frames; periods in frames; points ``(x, y)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import cv2
import numpy as np

from palpate.perception.errors import InputError
from palpate.perception.statistics import HarmonicFit, harmonic_design

__all__ = [
    "HarmonicImages",
    "LockinDisplacement",
    "harmonic_images",
    "noise_frequencies",
    "lockin_displacement",
    "median_first_axis",
    "solve_displacement",
    "FrameWarp",
    "project_frames",
    "pyramid_down",
    "upsample_displacement",
]

#: noise frequencies are DFT bins at least this many bins away from every harmonic of the stimulus (and from
#: 0): leakage of a harmonic onto its neighbours (a period that is not a whole number of frames, a taper) then
#: stays out of the noise floor
NOISE_GUARD_BINS = 2.0

#: a short clip holds few bins between its harmonics (3 cycles: two between each pair); when the guard
#: leaves fewer than this many, the bins next to the harmonics are used (a whole-cycle clip puts a
#: harmonic exactly on its bin, so it does not leak there)
MIN_NOISE_FREQUENCIES = 4

#: at most this many noise frequencies (spread evenly over the allowed bins): the floor's median over 12
#: exponential variables is within about 30 % of the truth, and each frequency costs one more solve
MAX_NOISE_FREQUENCIES = 12

#: Tikhonov term of the 2x2 solve, as a share of the frame's median structure-tensor trace: in a flat
#: region the solve returns ~0 instead of amplified noise, and a coarse level cannot warp by nonsense
REGULARIZATION_SHARE = 1e-2

#: the coarsest pyramid level keeps at least this many px on its shorter side (its LK window must still hold
#: texture); levels halve the resolution, so 3 levels take 6 px of motion to 0.75 px
MIN_LEVEL_SIDE_PX = 24
MAX_LEVELS = 3

#: the least noise a pixel's modulation is compared with: 8-bit quantization's 1/12 grey^2 (a noise-free
#: still pixel then has no modulation, rather than 0 over 0)
QUANTIZATION_VARIANCE = 1.0 / 12.0

#: the warp's interpolation: OpenCV's cubic remap shifts sub-pixel content by the wrong amount (its 1/32 px
#: tables bias a 0.2 px motion by ~20 %), bilinear and Lanczos do not; bilinear costs a tenth of Lanczos
WARP_INTERPOLATION = cv2.INTER_LINEAR

#: warped frames are projected in chunks of this many frames (one matrix product each, bounded memory)
CHUNK_FRAMES = 32

#: the moving pixels' maps are laid out in rows of this many (OpenCV's remap takes maps of fewer than 32767
#: columns); the last row is padded with pixel (0, 0)
REMAP_ROW_PX = 4096


@dataclass(frozen=True)
class HarmonicImages:
    """A video's temporal spectrum at the stimulus harmonics (and at noise frequencies), per pixel.

    Convention: ``I_t(x) ~ mean(x) + Re sum_k coefficients[k-1](x) exp(2 pi i k t / T)``
    (least-squares projection; for whole cycles ``C_k = (2/n) sum_t I_t exp(-2 pi i k t / T)``).

    Attributes
    ----------
    mean : ndarray, shape (rows, cols), float32
        Temporal mean, grey levels.
    coefficients : ndarray, shape (K, rows, cols), complex64
        Harmonic images ``C_k``, grey levels.
    period_frames : float
    n_frames : int
    noise : ndarray, shape (M, rows, cols), complex64
        The same projection at :attr:`noise_frequencies` (M may be 0).
    noise_frequencies : ndarray, shape (M,)
        Cycles per frame.
    """

    mean: np.ndarray
    coefficients: np.ndarray
    period_frames: float
    n_frames: int
    noise: np.ndarray
    noise_frequencies: np.ndarray

    @property
    def n_harmonics(self) -> int:
        return int(self.coefficients.shape[0])


def noise_frequencies(n_frames: int, period_frames: float, count: int = MAX_NOISE_FREQUENCIES) -> np.ndarray:
    """DFT-bin frequencies (cycles/frame) away from DC and from every stimulus harmonic below Nyquist.

    Parameters
    ----------
    n_frames : int
        Clip length.
    period_frames : float
        Stimulus period T.
    count : int
        At most this many, spread evenly over the allowed bins.

    Returns
    -------
    ndarray, shape (M,), M <= count
        Possibly empty for very short clips.
    """
    bins = np.arange(1, (n_frames - 1) // 2 + 1, dtype=np.float64)
    harmonic_bins = n_frames / period_frames * np.arange(0, int(period_frames // 2) + 2)
    distance = np.min(np.abs(bins[:, None] - harmonic_bins[None, :]), axis=1)
    allowed = bins[distance >= NOISE_GUARD_BINS - 1e-9]
    if allowed.size < MIN_NOISE_FREQUENCIES:  # a short clip (a loop's window of 3 cycles): the next bins over
        allowed = bins[distance >= 1.0 - 1e-9]
    if allowed.size > count:
        allowed = allowed[np.round(np.linspace(0, allowed.size - 1, count)).astype(int)]
    return allowed / n_frames


def median_first_axis(values: np.ndarray) -> np.ndarray:
    """The median over axis 0 of a few planes ``(m, ...)`` of finite values: ``np.median(values, axis=0)``'s numbers.

    An odd-even merge sorting network of elementwise minima and maxima over
    the m planes (16 comparators for m = 7, 42 for m = 12): for the dozen
    noise frequencies of a clip, a tenth of the time of ``np.median``'s
    partition along a strided axis (640x480: 5 ms against 49 ms for m = 7).
    Shape ``values.shape[1:]``, dtype kept.
    """
    m = values.shape[0]
    rows = [np.array(plane) for plane in values]
    spare = np.empty_like(rows[0])
    for a, b in _sorting_network(m):
        np.minimum(rows[a], rows[b], out=spare)
        np.maximum(rows[a], rows[b], out=rows[b])
        rows[a], spare = spare, rows[a]
    if m % 2:
        return rows[m // 2]
    return (rows[m // 2 - 1] + rows[m // 2]) * rows[0].dtype.type(0.5)


def _sorting_network(m: int) -> list[tuple[int, int]]:
    """Comparators ``(i, j)``, i < j, of Batcher's odd-even merge sort of m items (padded to a power of two).

    The padding items count as +inf, so comparators that touch them change nothing and are left out.
    """
    n = 1
    while n < m:
        n *= 2
    pairs = []
    p = 1
    while p < n:
        k = p
        while k >= 1:
            for j in range(k % p, n - k, 2 * k):
                for i in range(min(k, n - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p):
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return [(i, j) for i, j in pairs if j < m]


def _design(n: int, period_frames: float, n_harmonics: int, noise_freqs: np.ndarray) -> np.ndarray:
    """Zero-mean cos/sin regressors: the K harmonics first, then the noise frequencies; shape (n, 2(K+M))."""
    harmonics = harmonic_design(n, period_frames, n_harmonics)
    t = np.arange(n, dtype=np.float64)[:, None]
    phase = 2.0 * np.pi * noise_freqs[None, :] * t
    noise = np.empty((n, 2 * noise_freqs.size))
    noise[:, 0::2] = np.cos(phase)
    noise[:, 1::2] = np.sin(phase)
    return np.hstack([harmonics, noise - noise.mean(axis=0)])


def project_frames(weights: np.ndarray, frames: np.ndarray, warp: FrameWarp | None = None,
                   unwarped: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Every pixel's time series projected on ``weights``, chunk by chunk (bounded memory).

    Parameters
    ----------
    weights : ndarray, shape (J, n), float32
        One row of weights over the ``n`` frames per output image.
    frames : ndarray, shape (n, rows, cols), float32
    warp : FrameWarp, optional
        Frames are warped back by it before they are projected.
    unwarped : (mean, projected), optional
        This function's result for the same ``weights`` and ``frames`` without
        a warp: only the pixels the warp moves (:attr:`FrameWarp.moving`) are
        then warped and projected, the others are taken from it (a pixel the
        warp does not move keeps its value exactly).

    Returns
    -------
    mean : ndarray, shape (rows, cols), float32
        The (warped) frames' mean.
    projected : ndarray, shape (J, rows * cols), float32
    """
    n, rows, cols = frames.shape
    weights_and_mean = _with_mean_row(weights)
    if warp is not None and unwarped is not None:
        return _project_moving(weights_and_mean, frames, warp, unwarped)
    acc = np.zeros((weights_and_mean.shape[0], rows * cols), np.float32)
    for start in range(0, n, CHUNK_FRAMES):
        stop = min(start + CHUNK_FRAMES, n)
        chunk = frames[start:stop] if warp is None else warp.frames(frames, start, stop)
        acc += weights_and_mean[:, start:stop] @ chunk.reshape(stop - start, -1)
    return acc[-1].reshape(rows, cols), acc[:-1]


def _with_mean_row(weights: np.ndarray) -> np.ndarray:
    """``weights`` (J, n) and a last row of ``1 / n``: the mean is one more row of the same matrix product (no
    separate pass over the frames), shape (J + 1, n) float32."""
    n = weights.shape[1]
    return np.vstack([np.asarray(weights, np.float32), np.full((1, n), 1.0 / n, np.float32)])


def _project_moving(weights_and_mean: np.ndarray, frames: np.ndarray, warp: FrameWarp,
                    unwarped: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project_frames` of warped frames, recomputed at the warp's moving pixels only."""
    n, rows, cols = frames.shape
    mean0, acc0 = unwarped
    moving = warp.moving
    acc_moving = np.zeros((weights_and_mean.shape[0], moving.size), np.float32)
    for start in range(0, n, CHUNK_FRAMES):
        stop = min(start + CHUNK_FRAMES, n)
        acc_moving += weights_and_mean[:, start:stop] @ warp.moving_values(frames, start, stop)  # (J + 1, m)
    acc = acc0.copy()
    acc[:, moving] = acc_moving[:-1]
    mean = mean0.copy().reshape(-1)
    mean[moving] = acc_moving[-1]
    return mean.reshape(rows, cols), acc


class _Projector:
    """Accumulates the least-squares projection of frames on the design, chunk by chunk."""

    def __init__(self, n: int, period_frames: float, n_harmonics: int, noise_freqs: np.ndarray) -> None:
        design = _design(n, period_frames, n_harmonics, noise_freqs)
        self.weights = np.linalg.pinv(design).astype(np.float32)  # (2(K+M), n)
        self.n, self.n_harmonics, self.noise_freqs = n, n_harmonics, noise_freqs
        self.period_frames = float(period_frames)

    def project(self, frames: np.ndarray, warp: FrameWarp | None = None,
                unwarped: tuple[np.ndarray, np.ndarray] | None = None) -> HarmonicImages:
        """The harmonic images of (warped) frames; ``unwarped``: :meth:`raw` of the same frames without a warp."""
        return self.images(self.raw(frames, warp, unwarped), frames.shape)

    def raw(self, frames: np.ndarray, warp: FrameWarp | None = None,
            unwarped: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:func:`project_frames` on the design's weights: the mean, and the projection (2(K+M), rows*cols)."""
        return project_frames(self.weights, frames, warp, unwarped)

    def images(self, raw: tuple[np.ndarray, np.ndarray], shape: tuple[int, ...]) -> HarmonicImages:
        """:class:`HarmonicImages` from a :meth:`raw` projection of frames of ``shape`` (n, rows, cols)."""
        n, rows, cols = shape
        mean, acc = raw
        k = self.n_harmonics
        complex_images = np.empty((acc.shape[0] // 2, rows * cols), np.complex64)
        complex_images.real, complex_images.imag = acc[0::2], -acc[1::2]
        complex_images = complex_images.reshape(-1, rows, cols)
        return HarmonicImages(
            mean=mean,
            coefficients=complex_images[:k],
            period_frames=self.period_frames,
            n_frames=n,
            noise=complex_images[k:],
            noise_frequencies=self.noise_freqs,
        )


def harmonic_images(
    video: np.ndarray, period_frames: float, n_harmonics: int, *, noise_count: int = MAX_NOISE_FREQUENCIES
) -> HarmonicImages:
    """Project every pixel's time series on the stimulus harmonics and on noise frequencies.

    Parameters
    ----------
    video : ndarray, shape (n, rows, cols)
        Grey levels.
    period_frames : float
        T (any value >= 2; best on whole cycles).
    n_harmonics : int
        K.
    noise_count : int
        Most noise frequencies (see :func:`noise_frequencies`).

    Returns
    -------
    HarmonicImages
    """
    frames = np.asarray(video, np.float32)
    if frames.ndim != 3 or frames.shape[0] < 2 * n_harmonics + 2:
        raise InputError(f"harmonic_images: need (n, rows, cols) with n >= {2 * n_harmonics + 2}, got {frames.shape}")
    freqs = noise_frequencies(frames.shape[0], period_frames, noise_count)
    return _Projector(frames.shape[0], period_frames, n_harmonics, freqs).project(frames)


@dataclass(frozen=True)
class LockinDisplacement:
    """Complex displacement amplitudes per pixel, and what the solve knew.

    Attributes
    ----------
    amplitude : ndarray, shape (K, rows, cols, 2), complex64
        ``D_k`` (x, y components), px: ``d_t = Re sum_k D_k exp(2 pi i k t / T)``.
    noise : ndarray, shape (M, rows, cols, 2), complex64
        The same solve at the noise frequencies, px.
    noise_frequencies : ndarray, shape (M,)
        Cycles/frame.
    structure : ndarray, shape (rows, cols, 2, 2), float32
        The windowed structure tensor of the rest image, grey^2/px^2: the
        precision of the solve (its inverse, times the noise variance, is
        the covariance of ``D_k``).
    mean : ndarray, shape (rows, cols), float32
        The rest image (the mean of the frames warped back), grey levels.
    period_frames : float
    n_frames : int
    residual, signal : ndarray, shape (rows, cols), float32
        Windowed power of the harmonic images left unexplained by ``amplitude``
        (``C_k + grad J . D_k``) and of the harmonic images themselves, grey^2
        (of the original frames: for a warped estimate, what the warp left).
    modulation : ndarray, shape (rows, cols), float32
        Each pixel's own brightness modulation at the harmonics over what
        noise puts there (no window: a still pixel next to a moving edge has
        none, although the LK window lends it the edge's motion).
    regularization : float
        The Tikhonov term lambda added to the structure tensor's diagonal in
        the solve, grey^2/px^2: ``(S + lambda I) D`` is the solve's right-hand
        side, the unbiased data a model of ``D`` should be fitted to (``D``
        itself is shrunk towards 0 where the texture is weak).
    prior : ndarray, shape (K, rows, cols, 2), complex64, optional
        The part of ``amplitude`` the frames were warped by before the last
        solve (only the residual was shrunk): the solve's right-hand side is
        then ``(S + lambda I) D - lambda prior``.  None for a direct solve.
    """

    amplitude: np.ndarray
    noise: np.ndarray
    noise_frequencies: np.ndarray
    structure: np.ndarray
    mean: np.ndarray
    period_frames: float
    n_frames: int
    residual: np.ndarray
    signal: np.ndarray
    modulation: np.ndarray
    regularization: float = 0.0
    prior: np.ndarray | None = None

    @property
    def n_harmonics(self) -> int:
        return int(self.amplitude.shape[0])

    def unexplained(self) -> np.ndarray:
        """Share of the harmonic images' power that motion does not explain, per pixel, (rows, cols).

        Near 0 where a texture moves; near 1 where the brightness changes
        without a motion (an occlusion edge, a flickering light, a uniform
        jaw's boundary sliding over the background).
        """
        return np.divide(self.residual, self.signal, out=np.ones_like(self.signal), where=self.signal > 0)

    def harmonic_power(self) -> np.ndarray:
        """``sum_k |D_k|^2 / 2`` per pixel (mean square of the periodic displacement), px^2, (rows, cols)."""
        return 0.5 * (np.abs(self.amplitude) ** 2).sum(axis=(0, -1))

    def noise_power(self) -> np.ndarray:
        """Mean square displacement noise alone puts at one frequency, px^2, (rows, cols).

        Median over the noise frequencies of ``|D_j|^2 / 2`` divided by ln 2
        (the median of an exponential variable is ln 2 times its mean);
        NaN when there is no noise frequency.
        """
        return self._noise_power

    @cached_property
    def _noise_power(self) -> np.ndarray:
        # kept with the instance: the mask, the significance weights and the SNR all ask for it (a frozen
        # dataclass's fields do not change, and ``replace`` makes a new instance without it)
        if self.noise.shape[0] == 0:
            return np.full(self.amplitude.shape[1:3], np.nan, np.float32)
        power = 0.5 * (np.abs(self.noise) ** 2).sum(axis=-1)
        return median_first_axis(power) / math.log(2.0)

    @cached_property
    def _noise_component_power(self) -> np.ndarray:
        """Median over the noise frequencies of ``|D_j|^2 / 2`` per component, (rows, cols, 2) (kept: every
        :meth:`flow_fit` of the same solve asks for it)."""
        return median_first_axis(0.5 * np.abs(self.noise) ** 2)

    def snr(self, smooth_px: float = 2.0) -> np.ndarray:
        """Phase-locked SNR per pixel: ``sum_k |D_k|^2`` over K times the noise power, both smoothed.

        About 1 where only noise moves; shape (rows, cols).

        Raises
        ------
        InputError
            When the clip has no noise frequency to set the floor (too short).
        """
        noise = self.noise_power()
        if not np.all(np.isfinite(noise)):
            raise InputError("the clip is too short to measure the noise floor of the periodic motion")
        power = _blur(self.harmonic_power().astype(np.float32), smooth_px)
        floor = _blur((self.n_harmonics * noise).astype(np.float32), smooth_px)
        return np.divide(power, floor, out=np.zeros_like(power), where=floor > 0)

    def flow_fit(self, amplitude: np.ndarray | None = None) -> HarmonicFit:
        """The frame-to-frame flow these displacements imply, as a :class:`HarmonicFit`.

        Flow frame t spans frames t -> t+1: ``v_t = d_{t+1} - d_t``, so the
        flow's harmonic k is ``V_k = D_k (exp(i w_k) - 1)``.  The residual
        (non-harmonic) energy is the noise floor's displacement power per
        frequency, as flow at the harmonics (times ``|exp(i w_k) - 1|^2``), times
        the number of non-harmonic frequency pairs: noise that is white in
        displacement then gives ``SNR ~ dof_ratio`` as white flow noise does
        in a fit of measured flow.

        Parameters
        ----------
        amplitude : ndarray, shape (K, rows, cols, 2), complex, optional
            Displacements to use instead of :attr:`amplitude` (e.g. a model of them).
        """
        d = self.amplitude if amplitude is None else amplitude
        n_flow = self.n_frames - 1
        k = np.arange(1, self.n_harmonics + 1)
        factor = np.exp(2j * np.pi * k / self.period_frames) - 1.0
        flow = d * factor[:, None, None, None]
        coefficients = np.empty((2 * self.n_harmonics,) + d.shape[1:], np.float32)
        coefficients[0::2] = flow.real
        coefficients[1::2] = -flow.imag
        design = harmonic_design(n_flow, self.period_frames, self.n_harmonics)
        fit = HarmonicFit(coefficients, design.T @ design / n_flow, np.zeros(d.shape[1:]), self.period_frames, n_flow)
        pairs = max((n_flow - 1 - 2 * self.n_harmonics) / 2.0, 1.0)
        if self.noise.shape[0]:
            # the displacement noise, as flow at the stimulus harmonics (the frame difference's gain there)
            gain2 = float(np.mean(np.abs(factor) ** 2))
            residual = self._noise_component_power / math.log(2.0) * gain2 * pairs
        else:
            residual = np.zeros(d.shape[1:])
        fit.total_energy = fit.harmonic_energy() + residual
        return fit


#: the five-point central difference ``(-1, 8, 0, -8, 1) / 12``: its response ``(8 sin w - sin 2w) / 6w`` is
#: within 3 % of the true derivative up to 1 rad/px, where the 3-point difference (Sobel) is 16 % low, and
#: a low gradient inflates every displacement by the same factor
DERIVATIVE_KERNEL = np.array([[-1.0, 8.0, 0.0, -8.0, 1.0]], np.float32)[:, ::-1] / 12.0


def _gradients(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    kernel = np.ascontiguousarray(DERIVATIVE_KERNEL)
    gx = cv2.filter2D(image, cv2.CV_32F, kernel, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.filter2D(image, cv2.CV_32F, np.ascontiguousarray(kernel.T), borderType=cv2.BORDER_REPLICATE)
    return gx, gy


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    return cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)


def solve_displacement(
    images: HarmonicImages, *, sigma_px: float = 3.0, presmooth_px: float = 1.0
) -> LockinDisplacement:
    """One Lucas-Kanade solve per harmonic (and noise frequency) on harmonic images: no warping.

    ``C_k = -grad J . D_k`` in a Gaussian window of ``sigma_px``: with the
    structure tensor ``S = G * [gx^2, gx gy; gx gy, gy^2]`` of the mean image
    J, ``D_k = -(S + lambda I)^-1 G * [gx C_k, gy C_k]`` (real and imaginary
    parts alike).  Valid while the motion stays well below the texture's
    scale; :func:`lockin_displacement` wraps it in a pyramid with warping.

    Parameters
    ----------
    images : HarmonicImages
    sigma_px : float
        LK window (Gaussian sigma), px.
    presmooth_px : float
        Gaussian pre-smoothing of the images (0: none), px.

    Returns
    -------
    LockinDisplacement
    """
    if sigma_px <= 0 or presmooth_px < 0:
        raise InputError(f"solve_displacement: need sigma_px > 0 and presmooth_px >= 0, got {sigma_px}, {presmooth_px}")

    def smooth(img: np.ndarray) -> np.ndarray:
        return _blur(img, presmooth_px) if presmooth_px > 0 else img

    mean = smooth(np.ascontiguousarray(images.mean, np.float32))
    gx, gy = _gradients(mean)
    sxx, sxy, syy = _blur(gx * gx, sigma_px), _blur(gx * gy, sigma_px), _blur(gy * gy, sigma_px)
    lam = REGULARIZATION_SHARE * float(np.median(sxx + syy)) + 1e-12
    a, b, d = sxx + lam, sxy, syy + lam
    det = a * d - b * b

    residual = np.zeros(gx.shape, np.float32)
    signal = np.zeros(gx.shape, np.float32)

    def solve(c: np.ndarray, explain: bool) -> np.ndarray:
        out = np.empty(c.shape + (2,), np.complex64)
        for index, raw in enumerate((c.real, c.imag)):
            part = smooth(np.ascontiguousarray(raw, np.float32))
            bx, by = -_blur(gx * part, sigma_px), -_blur(gy * part, sigma_px)
            ux, uy = (d * bx - b * by) / det, (a * by - b * bx) / det
            if index == 0:
                out[..., 0], out[..., 1] = ux, uy
            else:
                out[..., 0] += 1j * ux
                out[..., 1] += 1j * uy
            if explain:  # what the motion leaves of the harmonic image, in the same window
                residual[...] += _blur((part + gx * ux + gy * uy) ** 2, sigma_px)
                signal[...] += _blur(part * part, sigma_px)
        return out

    structure = np.stack([np.stack([sxx, sxy], -1), np.stack([sxy, syy], -1)], -2).astype(np.float32)
    shape = images.mean.shape
    empty = np.zeros((0, *shape, 2), np.complex64)
    amplitude = np.stack([solve(c, True) for c in images.coefficients]) if images.n_harmonics else empty
    noise = np.stack([solve(c, False) for c in images.noise]) if images.noise.shape[0] else empty
    return LockinDisplacement(amplitude, noise, images.noise_frequencies, structure, images.mean,
                              images.period_frames, images.n_frames, residual, signal, _modulation(images), lam)


def _modulation(images: HarmonicImages) -> np.ndarray:
    """Per-pixel brightness modulation at the harmonics over its noise floor (no window), shape (rows, cols)."""
    power = (np.abs(images.coefficients) ** 2).sum(axis=0)
    if images.noise.shape[0] == 0:
        return np.full(power.shape, np.inf, np.float32)
    floor = images.n_harmonics * np.maximum(
        median_first_axis(np.abs(images.noise) ** 2) / math.log(2.0),
        QUANTIZATION_VARIANCE * 4.0 / images.n_frames,  # |C|^2 of white noise is 4 var / n
    )
    return (power / floor).astype(np.float32)


class FrameWarp:
    """Frames warped back by a displacement estimate: ``W_t(x) = I_t(x + d_t(x))``.

    ``d_t = Re sum_k D_k exp(2 pi i f_k t)`` with ``amplitude`` D, shape
    ``(K, rows, cols, 2)`` complex px, at ``frequencies_cpf`` f, shape (K,),
    cycles per frame (the harmonics ``k / T`` of a period, or a code's lines).
    Only the pixels where some ``D_k`` is not 0 (:attr:`moving`, flat indices)
    are interpolated: the others keep their grey level exactly (a bilinear
    remap at a whole pixel returns that pixel).
    """

    def __init__(self, amplitude: np.ndarray, frequencies_cpf: np.ndarray) -> None:
        k, rows, cols, _ = amplitude.shape
        self.moving = np.flatnonzero(np.any(amplitude != 0, axis=(0, -1)))
        m = self.moving.size
        # the maps of a chunk are one matrix product: [1, cos w t, -sin w t] (chunk, 2K+1) times this basis
        # (2K+1, 2, m_padded): the pixel grid, then the real and the imaginary parts (x maps, then y maps)
        padded = max(REMAP_ROW_PX, -(-m // REMAP_ROW_PX) * REMAP_ROW_PX)
        basis = np.zeros((2 * k + 1, 2, padded), np.float32)
        ys, xs = np.divmod(self.moving, cols)
        basis[0, 0, :m], basis[0, 1, :m] = xs, ys
        picked = amplitude.reshape(k, rows * cols, 2)[:, self.moving, :]  # (K, m, 2)
        basis[1:k + 1, :, :m] = picked.real.transpose(0, 2, 1)
        basis[k + 1:, :, :m] = picked.imag.transpose(0, 2, 1)
        self.basis = basis.reshape(2 * k + 1, 2 * padded)
        self.padded = padded
        self.w = 2.0 * np.pi * np.asarray(frequencies_cpf, np.float64)
        self.shape = (rows, cols)

    def moving_values(self, frames: np.ndarray, start: int, stop: int) -> np.ndarray:
        """Frames ``start .. stop - 1`` warped back at the :attr:`moving` pixels: shape (stop - start, m), float32."""
        t = np.arange(start, stop, dtype=np.float64)[:, None]
        coefficients = np.hstack([np.ones_like(t), np.cos(self.w * t), -np.sin(self.w * t)]).astype(np.float32)
        # an einsum, not a matrix product: with an inner dimension of 2K+1 OpenBLAS spends 2-4x the CPU time
        maps = np.einsum("ck,kp->cp", coefficients, self.basis)
        maps = maps.reshape(stop - start, 2, self.padded // REMAP_ROW_PX, REMAP_ROW_PX)
        out = np.empty((stop - start, self.padded), np.float32)
        for i, frame in enumerate(frames[start:stop]):
            cv2.remap(frame, maps[i, 0], maps[i, 1], WARP_INTERPOLATION,
                      dst=out[i].reshape(maps.shape[2:]), borderMode=cv2.BORDER_REPLICATE)
        return out[:, :self.moving.size]

    def frames(self, frames: np.ndarray, start: int, stop: int) -> np.ndarray:
        """Frames ``start .. stop - 1`` of ``frames`` (n, rows, cols) warped back, float32."""
        out = np.array(frames[start:stop], np.float32)
        out.reshape(stop - start, -1)[:, self.moving] = self.moving_values(frames, start, stop)
        return out


#: the warp follows only motion that stands out of the noise: the estimate is weighted by
#: ``clip((snr - low) / (high - low), 0, 1)`` before frames are warped by it.  Where nothing moves (a still
#: background next to the object) a coarse level's leakage would otherwise be warped in, and interpolation
#: errors of a periodic warp are themselves periodic, so they would show up as phase-locked motion
SIGNIFICANT_SNR = (2.0, 6.0)


def _significance(estimate: LockinDisplacement) -> np.ndarray:
    if estimate.noise.shape[0] == 0:
        return np.ones(estimate.amplitude.shape[1:3], np.float32)
    low, high = SIGNIFICANT_SNR
    return np.clip((estimate.snr() - low) / (high - low), 0.0, 1.0).astype(np.float32)


def _pyramid_levels(shape: tuple[int, int], levels: int | None) -> int:
    if levels is not None:
        if levels < 0:
            raise InputError(f"lockin_displacement: levels must be >= 0, got {levels}")
        return int(levels)
    side = min(shape)
    return int(max(0, min(MAX_LEVELS, math.floor(math.log2(max(side, 1) / MIN_LEVEL_SIDE_PX)))))


def pyramid_down(frames: np.ndarray) -> np.ndarray:
    """Every frame of ``(n, rows, cols)`` float32 one pyramid level down (half size, rounded up)."""
    rows, cols = frames.shape[1:]
    size = ((cols + 1) // 2, (rows + 1) // 2)
    out = np.empty((frames.shape[0], size[1], size[0]), np.float32)
    for frame, dst in zip(frames, out):
        cv2.pyrDown(frame, dst=dst, dstsize=size)
    return out


def upsample_displacement(amplitude: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Displacements of a coarser level on a finer grid: resized and scaled by the size ratio."""
    k, rows, cols, _ = amplitude.shape
    out = np.empty((k, *shape, 2), np.complex64)
    scale = np.array([shape[1] / cols, shape[0] / rows], np.float32)
    for i in range(k):
        for c in range(2):
            re = cv2.resize(np.ascontiguousarray(amplitude[i, ..., c].real), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
            im = cv2.resize(np.ascontiguousarray(amplitude[i, ..., c].imag), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
            out[i, ..., c] = (re + 1j * im) * scale[c]
    return out


def lockin_displacement(
    video: np.ndarray,
    period_frames: float,
    n_harmonics: int = 2,
    *,
    sigma_px: float = 3.0,
    presmooth_px: float = 1.0,
    levels: int | None = None,
    iterations: int = 2,
    noise_count: int = MAX_NOISE_FREQUENCIES,
) -> LockinDisplacement:
    """Complex displacement amplitude of each stimulus harmonic per pixel, coarse to fine with warping.

    Parameters
    ----------
    video : ndarray, shape (n, rows, cols)
        Grey levels; best trimmed to whole cycles.
    period_frames : float
        Stimulus period T, frames.
    n_harmonics : int
        K, harmonics solved for.
    sigma_px : float
        LK window at every level (Gaussian sigma, px of that level).
    presmooth_px : float
        Gaussian pre-smoothing at every level, px.
    levels : int, optional
        Pyramid levels above the full resolution; default: as many as keep
        the shorter side >= 48 px, at most 3 (motion up to ~6 px).
    iterations : int
        Warp-and-solve passes per level (>= 1).
    noise_count : int
        Noise frequencies for the floor.

    Returns
    -------
    LockinDisplacement
        At the full resolution.
    """
    frames = np.asarray(video, np.float32)
    if frames.ndim != 3:
        raise InputError(f"lockin_displacement: the video must be (n, rows, cols), got {frames.shape}")
    if iterations < 1 or n_harmonics < 1:
        raise InputError(f"lockin_displacement: need iterations >= 1 and n_harmonics >= 1, got {iterations}, {n_harmonics}")
    n = frames.shape[0]
    projector = _Projector(n, period_frames, n_harmonics, noise_frequencies(n, period_frames, noise_count))
    pyramid = [frames]
    for _ in range(_pyramid_levels(frames.shape[1:], levels)):
        pyramid.append(pyramid_down(pyramid[-1]))
    full_raw = projector.raw(frames)  # the unwarped projection (the warped ones recompute moving pixels only)
    direct = solve_displacement(projector.images(full_raw, frames.shape), sigma_px=sigma_px,
                                presmooth_px=presmooth_px)
    if len(pyramid) == 1 and iterations == 1:
        return direct
    followed: np.ndarray | None = None  # the (significant part of the) estimate the frames are warped by
    result = direct
    for level_frames in reversed(pyramid):
        if followed is not None:
            followed = upsample_displacement(followed, level_frames.shape[1:])
        unwarped = full_raw if level_frames is frames else None
        for _ in range(iterations):
            if unwarped is None:
                unwarped = projector.raw(level_frames)
            if followed is None:
                images = projector.images(unwarped, level_frames.shape)
            else:
                warp = FrameWarp(followed, np.arange(1, followed.shape[0] + 1) / period_frames)
                images = projector.project(level_frames, warp, unwarped)
            result = solve_displacement(images, sigma_px=sigma_px, presmooth_px=presmooth_px)
            if followed is not None:
                result = replace(result, amplitude=followed + result.amplitude, prior=followed)
            followed = result.amplitude * _significance(result)[None, :, :, None]
    return _blend(direct, result)


#: where the direct (unwarped) solve sees less than the first value of peak displacement (px) it is kept:
#: small motion is in its linear range, and warping a still texture by a coarse level's leakage (a jaw's
#: occlusion edge seen through a 4x larger window) only adds interpolation error; above the second value the
#: warped estimate is taken, linearly blended in between
DIRECT_RANGE_PX = (0.3, 0.8)


def _blend(direct: LockinDisplacement, warped: LockinDisplacement) -> LockinDisplacement:
    peak = np.sqrt((np.abs(direct.amplitude) ** 2).sum(axis=(0, -1)))
    low, high = DIRECT_RANGE_PX
    w = np.clip((peak - low) / (high - low), 0.0, 1.0)[..., None]
    amplitude = (direct.amplitude * (1.0 - w[None]) + warped.amplitude * w[None]).astype(np.complex64)
    noise = (direct.noise * (1.0 - w[None]) + warped.noise * w[None]).astype(np.complex64)
    residual = direct.residual * (1.0 - w[..., 0]) + warped.residual * w[..., 0]
    prior = None if warped.prior is None else (warped.prior * w[None]).astype(np.complex64)
    return replace(warped, amplitude=amplitude, noise=noise, residual=residual, signal=direct.signal,
                   modulation=direct.modulation, prior=prior)

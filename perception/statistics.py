"""Flow statistics: per-frame ROI means, running means, nu, periodic energy E and SNR.

Two forms are offered side by side (DESIGN.md, "noise bias"):

- the paper's *per-frame* form (seed 000, Sect. V, eq. 7): means over the ROI
  of each decomposed field and of ``|V|`` per frame, their running means
  (Fig. 8) and ``nu = sum |V_par_a| / sum |V|`` over ROI and frames;
- the *cycle-averaged* form: each pixel's flow is first projected on the
  stimulus harmonics (least-squares fit of ``cos``/``sin`` at ``k/T``,
  ``k = 1..K``, exact for non-integer periods), and magnitudes are taken of
  that periodic part only: each pixel contributes the RMS over time of its
  periodic field.  Noise that is not periodic is averaged away instead of
  biasing every magnitude upward.

Flow is ``(n, rows, cols, 2)`` (n flow frames) in px/frame; periods in frames.
E is in px^2/frame^2; SNR is dimensionless.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from palpate.perception.decomposition import COMPONENTS, UnitFields
from palpate.perception.errors import InputError
from palpate.threads import thread_budget

__all__ = [
    "default_harmonics",
    "harmonic_design",
    "HarmonicFit",
    "fit_harmonics",
    "FrameStatistics",
    "frame_statistics",
    "running_mean",
    "normalized_statistics",
    "cycle_averaged_statistics",
    "periodic_energy",
]


def default_harmonics(period_frames: float) -> int:
    """Number of harmonics ``k/T`` strictly below the Nyquist rate 1/2 (at least 1)."""
    return max(1, int(math.ceil(period_frames / 2.0 - 1e-9)) - 1)


def harmonic_design(n: int, period_frames: float, n_harmonics: int) -> np.ndarray:
    """Zero-mean regressors ``[cos(2 pi k t / T), sin(2 pi k t / T)]_k``, shape (n, 2K), float64.

    Column ``2(k-1)`` is the cosine and ``2(k-1)+1`` the sine of harmonic k,
    each with its mean over the n samples removed (so the fit is orthogonal
    to the constant even for a non-integer number of cycles).
    """
    if period_frames <= 0 or n_harmonics < 1:
        raise InputError(f"harmonic_design: need period > 0 and K >= 1, got T={period_frames}, K={n_harmonics}")
    t = np.arange(n, dtype=np.float64)[:, None]
    k = np.arange(1, n_harmonics + 1, dtype=np.float64)[None, :]
    phase = 2.0 * np.pi * k * t / period_frames
    design = np.empty((n, 2 * n_harmonics))
    design[:, 0::2] = np.cos(phase)
    design[:, 1::2] = np.sin(phase)
    return design - design.mean(axis=0)


@dataclass
class HarmonicFit:
    """Least-squares projection of signals on the stimulus harmonics.

    Attributes
    ----------
    coefficients : ndarray, shape (2K, ...)
        cos/sin coefficients per harmonic (see :func:`harmonic_design`).
    gram : ndarray, shape (2K, 2K)
        ``D^T D / n`` of the design D: the RMS^2 over time of the fitted
        part is ``c^T gram c``.
    total_energy : ndarray, shape (...)
        Mean over time of the squared deviation from the temporal mean.
    period_frames : float
    n_samples : int
    """

    coefficients: np.ndarray
    gram: np.ndarray
    total_energy: np.ndarray
    period_frames: float
    n_samples: int

    @property
    def n_harmonics(self) -> int:
        return self.coefficients.shape[0] // 2

    def amplitude(self, k: int = 1) -> np.ndarray:
        """Complex amplitude of harmonic k: the part ``Re(C exp(2 pi i k t / T))``, shape (...)."""
        return self.coefficients[2 * (k - 1)] - 1j * self.coefficients[2 * (k - 1) + 1]

    def harmonic_energy(self, coefficients: np.ndarray | None = None) -> np.ndarray:
        """Mean square over time of the periodic part, shape (...)."""
        c = self.coefficients if coefficients is None else coefficients
        flat = c.reshape(c.shape[0], -1).astype(np.float64)
        return np.einsum("im,im->m", flat, self.gram @ flat).reshape(c.shape[1:])

    @property
    def residual_energy(self) -> np.ndarray:
        """Mean square over time of what is neither constant nor periodic, shape (...)."""
        return np.maximum(self.total_energy - self.harmonic_energy(), 0.0)

    @property
    def dof_ratio(self) -> float:
        """Share of white-noise energy a fit picks up relative to the residual: 2K / (n - 1 - 2K)."""
        return 2 * self.n_harmonics / max(self.n_samples - 1 - 2 * self.n_harmonics, 1)


def fit_harmonics(
    signal: np.ndarray, period_frames: float, n_harmonics: int | None = None, *,
    region: tuple[int, int, int, int] | None = None,
) -> HarmonicFit:
    """Project ``signal`` (time on axis 0) on the harmonics ``k/T``, ``k = 1..K``.

    Parameters
    ----------
    signal : ndarray, shape (n, ...)
        E.g. flow ``(n, rows, cols, 2)``; must be finite.
    period_frames : float
        T in frames, any value >= 2.
    n_harmonics : int, optional
        K; default :func:`default_harmonics`.
    region : (x, y, w, h), optional
        Fit only these columns ``x .. x+w-1`` and rows ``y .. y+h-1`` of a
        ``(n, rows, cols, ...)`` signal, px; the coefficients and energies
        are 0 elsewhere (the flow estimated on a crop is 0 there).

    Returns
    -------
    HarmonicFit
    """
    y = np.asarray(signal)
    n = y.shape[0]
    k = default_harmonics(period_frames) if n_harmonics is None else int(n_harmonics)
    if n < 2 * k + 2:
        raise InputError(f"fit_harmonics: {n} samples are too few for {k} harmonics")
    design = harmonic_design(n, period_frames, k)
    dtype = np.float32 if y.dtype == np.float32 else np.float64
    projector = np.linalg.pinv(design).astype(dtype)
    if region is None:
        coefficients, total = _project(projector, y.reshape(n, -1))
        coefficients, total = coefficients.reshape((2 * k,) + y.shape[1:]), total.reshape(y.shape[1:])
    else:
        x0, y0, w, h = (int(v) for v in region)
        coefficients = np.zeros((2 * k,) + y.shape[1:], dtype)
        total = np.zeros(y.shape[1:], np.float64)
        step = max(1, REGION_BLOCK_VALUES // max(1, n * w * int(np.prod(y.shape[3:], dtype=np.int64))))
        for r0 in range(y0, y0 + h, step):  # a block of rows at a time: one bounded copy of the crop each
            r1 = min(r0 + step, y0 + h)
            block = y[:, r0:r1, x0 : x0 + w]
            part, variance = _project(projector, block.reshape(n, -1))  # the one bounded copy of this block
            coefficients[:, r0:r1, x0 : x0 + w] = part.reshape((2 * k,) + block.shape[1:])
            total[r0:r1, x0 : x0 + w] = variance.reshape(block.shape[1:])
    return HarmonicFit(
        coefficients=coefficients,
        gram=design.T @ design / n,
        total_energy=total,
        period_frames=float(period_frames),
        n_samples=n,
    )


#: a region's signal is projected in blocks of rows holding about this many values (32 MB of float32: a
#: bounded copy; much smaller blocks make the products too thin to be fast)
REGION_BLOCK_VALUES = 8_000_000


def _project(projector: np.ndarray, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients ``projector @ flat`` (2K, m) and the variance over time of each column (m,), float64."""
    n = flat.shape[0]
    coefficients = projector @ flat
    mean = flat.mean(axis=0, dtype=np.float64)
    total = np.einsum("ij,ij->j", flat, flat, dtype=np.float64) / n - mean**2
    return coefficients, np.maximum(total, 0.0)


@dataclass
class FrameStatistics:
    """Per-frame means over the ROI (seed 000, Fig. 8), each shape (n,), px/frame.

    Attributes
    ----------
    signed : dict of str -> ndarray
        Mean of each decomposed field (``par_p``, ``perp_p``, ``par_a``, ``perp_a``).
    absolute : dict of str -> ndarray
        Mean of its absolute value.
    total_abs : ndarray
        Mean of ``|V|``.
    """

    signed: dict[str, np.ndarray]
    absolute: dict[str, np.ndarray]
    total_abs: np.ndarray

    @property
    def nu_per_frame(self) -> np.ndarray:
        """nu of each frame alone, shape (n,) (NaN where there is no flow)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.absolute["par_a"] / self.total_abs

    @property
    def nu_running(self) -> np.ndarray:
        """nu over frames 0..i for each i (seed 000, Fig. 9), shape (n,)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.cumsum(self.absolute["par_a"]) / np.cumsum(self.total_abs)


def frame_statistics(flow: np.ndarray, fields: UnitFields, mask: np.ndarray) -> FrameStatistics:
    """Per-frame ROI means of the decomposed fields.

    Parameters
    ----------
    flow : ndarray, shape (n, rows, cols, 2)
        px/frame.
    fields : UnitFields
    mask : ndarray, shape (rows, cols), bool
        The pixels that count.
    """
    if not np.any(mask):
        raise InputError("frame_statistics: the mask is empty")
    index = np.flatnonzero(mask)  # flat pixel indices: np.take gathers ~10x faster than a boolean mask
    count = float(index.size)
    named = fields.as_dict()
    unit = {name: (np.ascontiguousarray(f.reshape(-1, 2)[index, 0], np.float32),
                   np.ascontiguousarray(f.reshape(-1, 2)[index, 1], np.float32)) for name, f in named.items()}
    n = flow.shape[0]
    signed = {name: np.empty(n) for name in named}
    absolute = {name: np.empty(n) for name in named}
    total_abs = np.empty(n)

    def frames(start: int, stop: int) -> None:
        part, other = np.empty(index.size, np.float32), np.empty(index.size, np.float32)
        for t in range(start, stop):
            uv = np.take(flow[t].reshape(-1, 2), index, axis=0)  # (m, 2): one gather per frame, no (n, m) copy
            u = np.ascontiguousarray(uv[:, 0], np.float32)
            v = np.ascontiguousarray(uv[:, 1], np.float32)
            for name, (fx, fy) in unit.items():
                np.multiply(u, fx, out=part)
                np.multiply(v, fy, out=other)
                part += other
                signed[name][t] = float(part.sum(dtype=np.float64)) / count
                absolute[name][t] = cv2.norm(part, cv2.NORM_L1) / count
            np.multiply(u, u, out=part)
            np.multiply(v, v, out=other)
            part += other
            total_abs[t] = float(np.sqrt(part, out=part).sum(dtype=np.float64)) / count

    workers = max(1, min(thread_budget(), n // FRAMES_PER_WORKER))
    if workers == 1:
        frames(0, n)
    else:  # numpy and OpenCV release the GIL on these arrays: frames are shared out between threads
        bounds = np.linspace(0, n, workers + 1).astype(int)
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(lambda i: frames(bounds[i], bounds[i + 1]), range(workers)))
    return FrameStatistics(signed=signed, absolute=absolute, total_abs=total_abs)


#: frame statistics use another thread only for at least this many frames each (a thread costs ~0.1 ms)
FRAMES_PER_WORKER = 16


def running_mean(values: np.ndarray) -> np.ndarray:
    """Mean of ``values[:i+1]`` for every i (time on axis 0)."""
    x = np.asarray(values, np.float64)
    count = np.arange(1, x.shape[0] + 1).reshape((-1,) + (1,) * (x.ndim - 1))
    return np.cumsum(x, axis=0) / count


def normalized_statistics(stats: FrameStatistics) -> dict[str, float]:
    """Each component's ``sum |V_c| / sum |V|`` over ROI and frames (per-frame form; ``par_a`` is nu)."""
    total = float(np.sum(stats.total_abs))
    if total <= 0:
        return {k: math.nan for k in COMPONENTS}
    return {k: float(np.sum(stats.absolute[k]) / total) for k in COMPONENTS}


def cycle_averaged_statistics(fit: HarmonicFit, fields: UnitFields, mask: np.ndarray) -> dict[str, float]:
    """Normalized statistics of the periodic part of the flow (cycle-averaged form).

    Each pixel contributes the RMS over time of the periodic part of each
    decomposed field; the result is ``sum_x rms(V_c) / sum_x rms(|V|)`` with
    ``rms(|V|)^2 = rms(u)^2 + rms(v)^2``.  For a pixel whose periodic motion
    keeps one direction (any waveform), ``rms(V_c) / rms(|V|)`` equals the
    per-frame ``mean |V_c| / mean |V|``, so both forms agree without noise.

    Parameters
    ----------
    fit : HarmonicFit
        Of the flow, coefficients shape (2K, rows, cols, 2).
    fields : UnitFields
    mask : ndarray, shape (rows, cols), bool

    Returns
    -------
    dict of str -> float
        ``par_p``, ``perp_p``, ``par_a`` (= nu), ``perp_a``.
    """
    index = np.flatnonzero(mask)
    c = np.take(fit.coefficients.reshape(fit.coefficients.shape[0], -1, 2), index, axis=1)  # (2K, m, 2)
    total = np.sqrt(fit.harmonic_energy(c[..., 0]) + fit.harmonic_energy(c[..., 1])).sum()
    if total <= 0:
        return {k: math.nan for k in COMPONENTS}
    out = {}
    for name, f in fields.as_dict().items():
        fm = np.take(f.reshape(-1, 2), index, axis=0)
        comp = c[..., 0] * fm[None, :, 0] + c[..., 1] * fm[None, :, 1]
        out[name] = float(np.sqrt(fit.harmonic_energy(comp)).sum() / total)
    return out


def periodic_energy(fit: HarmonicFit, mask: np.ndarray) -> tuple[float, float]:
    """Periodic flow energy E and its SNR over the ROI (DESIGN.md).

    E is the mean over ROI pixels and frames of ``|V_h|^2``, ``V_h`` the
    flow's part at the harmonics ``k/T`` (px^2/frame^2); SNR is E over the
    mean energy at all other non-zero temporal frequencies.  Pure white
    noise gives ``SNR ~ fit.dof_ratio``.

    Parameters
    ----------
    fit : HarmonicFit
        Of the flow, coefficients shape (2K, rows, cols, 2).
    mask : ndarray, shape (rows, cols), bool

    Returns
    -------
    (E, SNR) : tuple of float
    """
    index = np.flatnonzero(mask)  # only the mask's pixels, gathered with np.take (fast)
    c = fit.coefficients
    harmonic = fit.harmonic_energy(np.take(c.reshape(c.shape[0], mask.size, -1), index, axis=1))  # (m, ...)
    total = np.take(fit.total_energy.reshape(mask.size, -1), index, axis=0)
    residual = np.maximum(total - harmonic, 0.0).sum(axis=-1)
    harmonic = harmonic.sum(axis=-1)
    energy = float(harmonic.mean())
    noise = float(residual.mean())
    snr = energy / noise if noise > 0 else (math.inf if energy > 0 else 0.0)
    return energy, snr


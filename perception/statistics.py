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
from dataclasses import dataclass

import numpy as np

from palpate.perception.decomposition import COMPONENTS, UnitFields
from palpate.perception.errors import InputError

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


def fit_harmonics(signal: np.ndarray, period_frames: float, n_harmonics: int | None = None) -> HarmonicFit:
    """Project ``signal`` (time on axis 0) on the harmonics ``k/T``, ``k = 1..K``.

    Parameters
    ----------
    signal : ndarray, shape (n, ...)
        E.g. flow ``(n, rows, cols, 2)``; must be finite.
    period_frames : float
        T in frames, any value >= 2.
    n_harmonics : int, optional
        K; default :func:`default_harmonics`.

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
    flat = y.reshape(n, -1)
    coefficients = projector @ flat
    mean = flat.mean(axis=0, dtype=np.float64)
    total = np.einsum("ij,ij->j", flat, flat, dtype=np.float64) / n - mean**2
    return HarmonicFit(
        coefficients=coefficients.reshape((2 * k,) + y.shape[1:]),
        gram=design.T @ design / n,
        total_energy=np.maximum(total, 0.0).reshape(y.shape[1:]),
        period_frames=float(period_frames),
        n_samples=n,
    )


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
    rows, cols = np.nonzero(mask)
    u = flow[:, rows, cols, 0].astype(np.float32, copy=False)  # (n, m)
    v = flow[:, rows, cols, 1].astype(np.float32, copy=False)
    count = float(len(rows))
    signed, absolute = {}, {}
    part = np.empty_like(u)
    for name, f in fields.as_dict().items():
        fx, fy = f[rows, cols, 0], f[rows, cols, 1]
        np.multiply(u, fx, out=part)
        part += v * fy
        signed[name] = part.sum(axis=1, dtype=np.float64) / count
        np.abs(part, out=part)
        absolute[name] = part.sum(axis=1, dtype=np.float64) / count
    np.hypot(u, v, out=part)
    return FrameStatistics(signed=signed, absolute=absolute, total_abs=part.sum(axis=1, dtype=np.float64) / count)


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
    c = fit.coefficients[:, mask, :]  # (2K, m, 2)
    total = np.sqrt(fit.harmonic_energy(c[..., 0]) + fit.harmonic_energy(c[..., 1])).sum()
    if total <= 0:
        return {k: math.nan for k in COMPONENTS}
    out = {}
    for name, f in fields.as_dict().items():
        fm = f[mask]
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
    harmonic = fit.harmonic_energy()[mask].sum(axis=-1)
    residual = fit.residual_energy[mask].sum(axis=-1)
    energy = float(harmonic.mean())
    noise = float(residual.mean())
    snr = energy / noise if noise > 0 else (math.inf if energy > 0 else 0.0)
    return energy, snr


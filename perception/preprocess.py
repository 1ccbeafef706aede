"""Preparing a video for the matched filter: whole cycles, temporal taper, CLAHE.

Videos are ``(n, rows, cols)`` arrays of grey levels (float32, nominally
0..255); periods are in frames.
"""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np

from palpate.perception.errors import InputError

__all__ = ["whole_cycle_length", "trim_to_cycles", "temporal_taper", "clahe", "to_uint8"]

log = logging.getLogger(__name__)


def whole_cycle_length(
    n_frames: int, period_frames: float, *, tolerance_frames: float = 0.1, min_cycles: int = 1
) -> int:
    """The longest clip length ``<= n_frames`` that holds (nearly) a whole number of cycles.

    The number of cycles ``m`` is chosen as the largest one whose length
    ``m * T`` lies within ``tolerance_frames`` of an integer; when no ``m``
    down to half the available cycles qualifies, the ``m`` with the smallest
    rounding error is taken.

    Parameters
    ----------
    n_frames : int
        Frames available.
    period_frames : float
        Period T in frames (> 0).
    tolerance_frames : float
        Accepted difference between ``m * T`` and an integer, frames.
    min_cycles : int
        Never keep fewer cycles than this (when available).

    Returns
    -------
    int
        Number of frames to keep (``round(m * T)``).
    """
    if period_frames <= 0 or not math.isfinite(period_frames):
        raise InputError(f"period must be a positive number of frames, got {period_frames}")
    m_max = int(math.floor(n_frames / period_frames + 1e-9))
    if m_max < 1:
        raise InputError(f"{n_frames} frames hold less than one period of {period_frames:.3f} frames")
    candidates = range(m_max, max(1, min(min_cycles, m_max), m_max // 2) - 1, -1)
    best_m, best_err = m_max, float("inf")
    for m in candidates:
        length = m * period_frames
        err = abs(length - round(length))
        if round(length) > n_frames:
            continue
        if err <= tolerance_frames:
            best_m, best_err = m, err
            break
        if err < best_err - 1e-12:
            best_m, best_err = m, err
    return int(min(n_frames, round(best_m * period_frames)))


def trim_to_cycles(video: np.ndarray, period_frames: float, *, tolerance_frames: float = 0.1) -> np.ndarray:
    """The first :func:`whole_cycle_length` frames of ``video`` (a view, shape (n', rows, cols))."""
    n_keep = whole_cycle_length(video.shape[0], period_frames, tolerance_frames=tolerance_frames)
    if n_keep < video.shape[0]:
        log.info("trimmed %d -> %d frames (%.2f cycles)", video.shape[0], n_keep, n_keep / period_frames)
    return video[:n_keep]


def temporal_taper(video: np.ndarray, fraction: float) -> np.ndarray:
    """Fade the temporal variation in and out with a Tukey window.

    Each pixel's deviation from its temporal mean is multiplied by a Tukey
    window whose cosine flanks cover ``fraction`` of the clip (split between
    both ends); the mean image is kept, so the brightness does not dip.

    Parameters
    ----------
    video : ndarray, shape (n, rows, cols)
    fraction : float
        0 (no taper) .. 1 (Hann window).

    Returns
    -------
    ndarray, shape (n, rows, cols), float32
    """
    if not 0.0 <= fraction <= 1.0:
        raise InputError(f"taper fraction must be in [0, 1], got {fraction}")
    x = np.asarray(video, dtype=np.float32)
    if fraction == 0.0:
        return x
    n = x.shape[0]
    t = np.arange(n) / max(n - 1, 1)
    w = np.ones(n)
    half = fraction / 2.0
    lo, hi = t < half, t > 1.0 - half
    w[lo] = 0.5 * (1 - np.cos(np.pi * t[lo] / half))
    w[hi] = 0.5 * (1 - np.cos(np.pi * (1.0 - t[hi]) / half))
    mean = x.mean(axis=0, dtype=np.float64).astype(np.float32)
    return mean + (x - mean) * w.astype(np.float32)[:, None, None]


def to_uint8(video: np.ndarray, *, low: float | None = None, high: float | None = None) -> np.ndarray:
    """Map grey levels linearly to uint8, the same mapping for every frame.

    ``low``/``high`` default to the 0.1 and 99.9 percentiles of the whole
    clip (subsampled), so faint texture is stretched over the 8-bit range.

    Returns
    -------
    ndarray, shape like ``video``, uint8
    """
    x = np.asarray(video)
    if low is None or high is None:
        sample = x.reshape(-1)[:: max(1, x.size // 1_000_000)]
        p_lo, p_hi = np.percentile(sample, [0.1, 99.9])
        low = float(p_lo) if low is None else low
        high = float(p_hi) if high is None else high
    scale = 255.0 / max(high - low, 1e-6)
    frames = x.reshape((-1,) + x.shape[-2:])
    out = np.empty(frames.shape, np.uint8)
    for src, dst in zip(frames, out):
        cv2.convertScaleAbs(np.clip(np.asarray(src, np.float32) - np.float32(low), 0, None), dst, alpha=scale)
    return out.reshape(x.shape)


def clahe(video: np.ndarray, *, clip_limit: float = 2.0, tile_grid: int = 8) -> np.ndarray:
    """Contrast-limited adaptive histogram equalisation of every frame (seed 000, Fig. 6d).

    Frames are mapped to uint8 with one clip-wide linear mapping
    (:func:`to_uint8`), equalised with ``cv2.createCLAHE``, and returned as
    float32 grey levels 0..255.

    Parameters
    ----------
    video : ndarray, shape (n, rows, cols)
    clip_limit : float
        OpenCV's contrast limit.
    tile_grid : int
        Tiles per image side.

    Returns
    -------
    ndarray, shape (n, rows, cols), float32
    """
    x = np.asarray(video)
    if x.ndim != 3:
        raise InputError(f"clahe: video must be (n, rows, cols), got shape {x.shape}")
    eq = cv2.createCLAHE(clipLimit=float(clip_limit), tileGridSize=(int(tile_grid), int(tile_grid)))
    frames8 = to_uint8(x)
    out = np.empty(x.shape, np.float32)
    for i in range(x.shape[0]):
        out[i] = eq.apply(frames8[i])
    return out

"""Pyramidal, iterative Lucas-Kanade flow with a Gaussian window (seed 000, Sect. V-A).

For every pixel the flow ``(u, v)`` solves the Gaussian-weighted
least-squares brightness-constancy system ``S [du, dv] = -b`` with the
structure tensor ``S = G_sigma * [[Ix Ix, Ix Iy], [Ix Iy, Iy Iy]]`` and
``b = G_sigma * [Ix It, Iy It]``, iterated with the second frame warped by
the current flow, coarse to fine on an image pyramid.  The gradients (and
the tensor) are the mean of both frames' (the first and the warped second),
recomputed at every iteration, which converges in fewer iterations than the
first frame's alone; the coarser levels, which only initialise the finer
ones, get fewer iterations.  Everything is vectorised with OpenCV
primitives (``GaussianBlur``, ``Scharr``, ``remap``, ``pyrDown``/``pyrUp``).

``finest_level`` > 0 stops the refinement on a reduced level and
interpolates the flow (and confidence) back onto the full grid: for
smooth motion whose statistics are ROI means this costs a quarter (level
1) of the work for nearly the same answer.

Confidence is the smaller eigenvalue of ``S`` on the finest computed level,
in (grey level / px)^2 of the full-resolution frame, set to exactly 0 below
``min_eigenvalue`` (flat regions whose flow is only the coarse levels'
guess).
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from palpate.perception.errors import InputError

__all__ = ["lucas_kanade_pair", "structure_tensor_min_eigenvalue", "pixel_grid"]

_SCHARR_SCALE = 1.0 / 32.0
_PYR_VARIANCE = 1.0  # variance (px^2 of the finer level) of the 5-tap kernel of pyrDown and of pyrUp


def _gradients(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ix = cv2.Scharr(image, cv2.CV_32F, 1, 0, scale=_SCHARR_SCALE, borderType=cv2.BORDER_REPLICATE)
    iy = cv2.Scharr(image, cv2.CV_32F, 0, 1, scale=_SCHARR_SCALE, borderType=cv2.BORDER_REPLICATE)
    return ix, iy


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian window of std ``sigma`` px, any channel count: wide windows are computed on a reduced copy.

    For ``sigma`` >= 2.5 the image is reduced with ``pyrDown``, blurred with
    the remaining width there and brought back with as many ``pyrUp``
    (reduced pixel i sits on finer pixel 2i for both).  Each halving and
    each doubling smooths with a variance of one pixel of the finer level,
    which is subtracted from the window's; the window is smooth, so nothing
    aliases, and it costs a fraction of a full-size 8-sigma kernel.
    """
    shapes, rest = _blur_plan(float(sigma), image.shape[0], image.shape[1])
    small = image
    for _ in shapes:
        small = cv2.pyrDown(small, borderType=cv2.BORDER_REPLICATE)
    if rest > 0.3:
        small = cv2.GaussianBlur(small, (0, 0), rest, borderType=cv2.BORDER_REPLICATE)
    for size in reversed(shapes):
        small = cv2.pyrUp(small, dstsize=size)
    return small


@lru_cache(maxsize=64)
def _blur_plan(sigma: float, rows: int, cols: int) -> tuple[tuple[tuple[int, int], ...], float]:
    """The (cols, rows) of each level :func:`_blur` halves, and the Gaussian std left for the smallest."""
    variance = 0.0  # of the halvings and doublings so far, px^2 of the full grid
    shapes: list[tuple[int, int]] = []
    while True:
        pair = 2.0 * _PYR_VARIANCE * 4 ** len(shapes)  # one more halving and its doubling
        if sigma * sigma - variance - pair < (2.0 * 2 ** len(shapes)) ** 2 or min(rows, cols) < 32:
            break
        variance += pair
        shapes.append((cols, rows))
        rows, cols = (rows + 1) // 2, (cols + 1) // 2
    return tuple(shapes), math.sqrt(max(sigma * sigma - variance, 0.0)) / 2 ** len(shapes)


def _tensor(ix: np.ndarray, iy: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return _blur(ix * ix, sigma), _blur(ix * iy, sigma), _blur(iy * iy, sigma)


def _min_eigenvalue(sxx: np.ndarray, sxy: np.ndarray, syy: np.ndarray) -> np.ndarray:
    half_trace = 0.5 * (sxx + syy)
    return np.maximum(half_trace - np.sqrt((0.5 * (sxx - syy)) ** 2 + sxy * sxy), 0.0).astype(np.float32)


def structure_tensor_min_eigenvalue(image: np.ndarray, sigma: float = 2.0) -> np.ndarray:
    """Smaller eigenvalue of the Gaussian-weighted structure tensor, (grey/px)^2, shape (rows, cols) float32."""
    ix, iy = _gradients(np.asarray(image, np.float32))
    return _min_eigenvalue(*_tensor(ix, iy, sigma))


def _level_count(shape: tuple[int, int], levels: int, min_side: int = 24) -> int:
    count = 1
    rows, cols = shape
    while count < levels and min(rows, cols) // 2 >= min_side:
        rows, cols = (rows + 1) // 2, (cols + 1) // 2
        count += 1
    return count


@lru_cache(maxsize=16)
def pixel_grid(rows: int, cols: int) -> np.ndarray:
    """Pixel coordinates ``(x, y)``, shape (rows, cols, 2) float32 (read-only, shared)."""
    x, y = np.meshgrid(np.arange(cols, dtype=np.float32), np.arange(rows, dtype=np.float32))
    grid = np.dstack([x, y])
    grid.flags.writeable = False
    return grid


def _resize_flow(flow: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    rows, cols = shape
    scale_x = cols / flow.shape[1]
    scale_y = rows / flow.shape[0]
    interp = cv2.INTER_LINEAR if scale_x > 1 else cv2.INTER_AREA
    out = cv2.resize(flow, (cols, rows), interpolation=interp)
    out *= np.array([scale_x, scale_y], np.float32)
    return out


def lucas_kanade_pair(
    prev: np.ndarray,
    nxt: np.ndarray,
    init: np.ndarray | None = None,
    *,
    sigma: float = 8.0,
    levels: int = 4,
    iterations: int = 5,
    coarse_iterations: int = 2,
    finest_level: int = 0,
    min_eigenvalue: float = 1e-3,
    regularization: float = 1e-3,
    max_step: float = 1.0,
    tolerance: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """Lucas-Kanade flow from ``prev`` to ``nxt``.

    Parameters
    ----------
    prev, nxt : ndarray, shape (rows, cols)
        Grey frames (converted to float32).
    init : ndarray, shape (rows, cols, 2), optional
        Starting flow, px/frame (u = +x, v = +y).
    sigma : float
        Standard deviation of the Gaussian window, px of the input frames;
        the same number of pixels at every coarser level (divided by
        ``2**finest_level`` when the refinement stops early, so the window
        covers the same part of the scene).  The default 8 suits faint
        texture and sub-pixel motion (it averages noise); 4 is better at
        motion boundaries (Sintel).
    levels : int
        Pyramid levels (1 = no pyramid); fewer when the image is small.
    iterations : int
        Warping iterations on the finest computed level.
    coarse_iterations : int
        Warping iterations on each coarser level (they only initialise the
        next finer one; more changes little but the cost).
    finest_level : int
        Pyramid level the refinement stops at (0 = full resolution); the
        flow and confidence are interpolated back to the full grid.  Clamped
        to the levels available.
    min_eigenvalue : float
        Pixels whose smaller structure-tensor eigenvalue is below this,
        (grey/px)^2, get confidence 0.
    regularization : float
        Added to the tensor's diagonal (relative to its mean trace) so flat
        pixels keep the coarser estimate instead of dividing by zero.
    max_step : float
        Largest update per iteration and level, px (per component); keeps
        ill-conditioned pixels from diverging.
    tolerance : float
        Stop iterating a level when the mean update is below this, px.

    Returns
    -------
    flow : ndarray, shape (rows, cols, 2), float32
        px/frame, u = +x (right), v = +y (down).
    confidence : ndarray, shape (rows, cols), float32
        Smaller eigenvalue of the structure tensor, (grey/px)^2; 0 where flat.
    """
    i0 = np.ascontiguousarray(prev, dtype=np.float32)
    i1 = np.ascontiguousarray(nxt, dtype=np.float32)
    if i0.ndim != 2 or i0.shape != i1.shape:
        raise InputError(f"lucas_kanade_pair: frames must be equal (rows, cols), got {i0.shape} and {i1.shape}")
    if levels < 1 or iterations < 1 or coarse_iterations < 1 or sigma <= 0 or finest_level < 0:
        raise InputError("lucas_kanade_pair: levels and iterations must be >= 1, sigma > 0, finest_level >= 0")
    count = _level_count(i0.shape, levels + finest_level)
    finest = min(finest_level, count - 1)
    pyramid = [(i0, i1)]
    for _ in range(count - 1):
        a, b = pyramid[-1]
        pyramid.append((cv2.pyrDown(a), cv2.pyrDown(b)))
    coarse_shape = pyramid[-1][0].shape
    if init is None:
        flow = np.zeros(coarse_shape + (2,), np.float32)
    else:
        init = np.asarray(init, np.float32)
        if init.shape != i0.shape + (2,):
            raise InputError(f"lucas_kanade_pair: init must be {i0.shape + (2,)}, got {init.shape}")
        flow = _resize_flow(np.nan_to_num(init), coarse_shape)
    step = np.float32(max_step)
    sigma = sigma / 2**finest
    for level in range(count - 1, finest - 1, -1):
        a, b = pyramid[level]
        if flow.shape[:2] != a.shape:
            flow = _resize_flow(flow, a.shape)
        ax, ay = _gradients(a)
        grid = pixel_grid(*a.shape)
        ridge = None
        for _ in range(iterations if level == finest else coarse_iterations):
            warped = cv2.remap(b, grid + flow, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            wx, wy = _gradients(warped)
            ix = cv2.addWeighted(ax, 0.5, wx, 0.5, 0.0)
            iy = cv2.addWeighted(ay, 0.5, wy, 0.5, 0.0)
            warped -= a
            sxx, sxy, syy = _tensor(ix, iy, sigma)
            bx = _blur(ix * warped, sigma)
            by = _blur(iy * warped, sigma)
            if ridge is None:
                ridge = np.float32(regularization * (float(sxx.mean()) + float(syy.mean())) + 1e-12)
            kxx = syy + ridge
            kyy = sxx + ridge
            inv_det = kxx * kyy
            inv_det -= sxy * sxy
            np.reciprocal(inv_det, out=inv_det)
            du = sxy * by
            du -= kxx * bx
            du *= inv_det
            dv = sxy * bx
            dv -= kyy * by
            dv *= inv_det
            delta = cv2.merge([du, dv])
            np.clip(delta, -step, step, out=delta)
            flow += delta
            if float(np.abs(delta[::4, ::4]).mean()) * 2.0 < tolerance:  # mean |du| + |dv|
                break
    # the tensor of the last iteration on the finest computed level, without the ridge
    confidence = _min_eigenvalue(sxx, sxy, syy)
    if finest > 0:
        flow = _resize_flow(flow, i0.shape)
        # (grey/px)^2 of the reduced level -> of the full grid: gradients shrink by 2 per level
        confidence = cv2.resize(confidence, i0.shape[::-1], interpolation=cv2.INTER_LINEAR) * np.float32(0.25**finest)
    confidence[confidence < min_eigenvalue] = 0.0
    return flow, confidence

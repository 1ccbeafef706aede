"""OpenCV flow backends: DIS (dense inverse search) and Farneback, with a confidence.

Both OpenCV methods work on 8-bit frames.  Frames are mapped to uint8 with
one linear stretch shared by the pair (``low``/``high``, default the pair's
0.1 and 99.9 percentiles), so faint texture fills the 8-bit range; the
pipeline passes the clip-wide values so all pairs share one mapping.

Confidence (both backends): the smaller eigenvalue of the Gaussian-weighted
structure tensor of the first frame, (grey/px)^2 in the input's grey
levels, multiplied by ``1 / (1 + (r / residual_scale)^2)`` where ``r`` is
the Gaussian-averaged absolute brightness residual after warping the second
frame by the flow (a flow that does not explain the pair is not trusted);
0 where the eigenvalue is below ``min_eigenvalue`` (flat regions).

Each thread keeps its own ``cv2.DISOpticalFlow`` per setting (creating one
per pair costs time; sharing one between threads is not safe).
"""

from __future__ import annotations

import threading

import cv2
import numpy as np

from palpate.perception.errors import InputError
from palpate.perception.flow_lk import pixel_grid, structure_tensor_min_eigenvalue

__all__ = ["dis_pair", "farneback_pair", "warp_confidence"]

_DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


_LOCAL = threading.local()  # one DIS object per thread and setting (an instance is not thread-safe)


def _dis(preset: str, variational_iterations: int | None, patch_size: int | None) -> cv2.DISOpticalFlow:
    cache = _LOCAL.__dict__.setdefault("dis", {})
    key = (preset, variational_iterations, patch_size)
    if key not in cache:
        dis = cv2.DISOpticalFlow_create(_DIS_PRESETS[preset])
        if variational_iterations is not None:
            dis.setVariationalRefinementIterations(int(variational_iterations))
        if patch_size is not None:
            dis.setPatchSize(int(patch_size))
        cache[key] = dis
    return cache[key]


def _pair_uint8(
    prev: np.ndarray, nxt: np.ndarray, low: float | None, high: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    a = np.ascontiguousarray(prev, np.float32)
    b = np.ascontiguousarray(nxt, np.float32)
    if a.ndim != 2 or a.shape != b.shape:
        raise InputError(f"flow: frames must be equal (rows, cols), got {a.shape} and {b.shape}")
    if low is None or high is None:
        p_lo, p_hi = np.percentile(np.concatenate([a.ravel(), b.ravel()]), [0.1, 99.9])
        low = float(p_lo) if low is None else low
        high = float(p_hi) if high is None else high
    scale = 255.0 / max(high - low, 1e-6)

    def to_uint8(frame: np.ndarray) -> np.ndarray:  # (x - low) * scale, saturated to 0..255
        return cv2.convertScaleAbs(cv2.max(frame, float(low)), alpha=scale, beta=-low * scale)

    return a, b, to_uint8(a), to_uint8(b)


def warp_confidence(
    prev: np.ndarray,
    nxt: np.ndarray,
    flow: np.ndarray,
    *,
    sigma: float = 2.0,
    residual_scale: float = 2.0,
    min_eigenvalue: float = 1e-3,
) -> np.ndarray:
    """Confidence of a flow field from texture and brightness constancy (see the module docstring).

    Parameters
    ----------
    prev, nxt : ndarray, shape (rows, cols), float32
    flow : ndarray, shape (rows, cols, 2), float32
    sigma : float
        Gaussian window, px.
    residual_scale : float
        Residual (grey levels) at which the confidence halves.
    min_eigenvalue : float
        Flat threshold, (grey/px)^2.

    Returns
    -------
    ndarray, shape (rows, cols), float32
    """
    warped = cv2.remap(nxt, pixel_grid(*prev.shape) + flow, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    residual = cv2.GaussianBlur(cv2.absdiff(warped, prev), (0, 0), sigma)
    residual *= np.float32(1.0 / residual_scale)
    eig = structure_tensor_min_eigenvalue(prev, sigma)
    conf = eig / (1.0 + residual * residual)
    conf[eig < min_eigenvalue] = 0.0
    return conf


def dis_pair(
    prev: np.ndarray,
    nxt: np.ndarray,
    init: np.ndarray | None = None,
    *,
    preset: str = "medium",
    low: float | None = None,
    high: float | None = None,
    variational_iterations: int | None = None,
    patch_size: int | None = None,
    min_eigenvalue: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """DIS flow (``cv2.DISOpticalFlow``) from ``prev`` to ``nxt``.

    Parameters
    ----------
    prev, nxt : ndarray, shape (rows, cols)
    init : ndarray, shape (rows, cols, 2), optional
        Initial flow (px/frame).
    preset : {"ultrafast", "fast", "medium"}
    low, high : float, optional
        Grey levels mapped to 0 and 255.
    variational_iterations, patch_size : int, optional
        Override the preset's values.
    min_eigenvalue : float
        Flat threshold for the confidence, (grey/px)^2.

    Returns
    -------
    flow : ndarray, shape (rows, cols, 2), float32
        u = +x, v = +y, px/frame.
    confidence : ndarray, shape (rows, cols), float32
    """
    if preset not in _DIS_PRESETS:
        raise InputError(f"dis: unknown preset {preset!r} (known: {', '.join(_DIS_PRESETS)})")
    a, b, a8, b8 = _pair_uint8(prev, nxt, low, high)
    dis = _dis(preset, variational_iterations, patch_size)
    if init is not None:  # DIS starts from a flow of the right size and type when given one
        flow = dis.calc(a8, b8, np.ascontiguousarray(np.nan_to_num(init), dtype=np.float32).copy())
    else:
        flow = dis.calc(a8, b8, None)
    flow = np.asarray(flow, np.float32)
    return flow, warp_confidence(a, b, flow, min_eigenvalue=min_eigenvalue)


def farneback_pair(
    prev: np.ndarray,
    nxt: np.ndarray,
    init: np.ndarray | None = None,
    *,
    pyr_scale: float = 0.5,
    levels: int = 4,
    winsize: int = 15,
    iterations: int = 3,
    poly_n: int = 5,
    poly_sigma: float = 1.1,
    low: float | None = None,
    high: float | None = None,
    min_eigenvalue: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """Farneback flow (``cv2.calcOpticalFlowFarneback``) from ``prev`` to ``nxt``.

    Parameters are OpenCV's (window ``winsize`` px, Gaussian window used);
    ``low``/``high`` and ``min_eigenvalue`` as for :func:`dis_pair`.

    Returns
    -------
    flow : ndarray, shape (rows, cols, 2), float32
    confidence : ndarray, shape (rows, cols), float32
    """
    a, b, a8, b8 = _pair_uint8(prev, nxt, low, high)
    flags = cv2.OPTFLOW_FARNEBACK_GAUSSIAN
    flow = None
    if init is not None:
        flow = np.ascontiguousarray(np.nan_to_num(init), dtype=np.float32).copy()
        flags |= cv2.OPTFLOW_USE_INITIAL_FLOW
    flow = cv2.calcOpticalFlowFarneback(a8, b8, flow, pyr_scale, levels, winsize, iterations, poly_n, poly_sigma, flags)
    flow = np.asarray(flow, np.float32)
    return flow, warp_confidence(a, b, flow, min_eigenvalue=min_eigenvalue)

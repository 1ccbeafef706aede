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

DIS's default preset is palpate's ``lean`` (OpenCV's ``medium`` with fewer
patches and iterations, as accurate here; see :data:`_DIS_PRESETS`);
``preset="medium"`` asks for OpenCV's.

Each thread keeps its own ``cv2.DISOpticalFlow`` per setting (creating one
per pair costs time; sharing one between threads is not safe), and its own
work images for the confidence (see :class:`_ConfidenceWork`).
"""

from __future__ import annotations

import threading

import cv2
import numpy as np

from palpate.perception.errors import InputError
from palpate.perception.flow_lk import pixel_grid, structure_tensor_min_eigenvalue

__all__ = ["dis_pair", "farneback_pair", "warp_confidence"]

#: DIS's settings by name: OpenCV's presets, and palpate's ``lean``, the default: OpenCV's ``medium`` (flow on the
#: half-resolution level, 8 px patches) with a patch every 4 px instead of 3 and 12 gradient-descent iterations per
#: patch instead of 25.  Measured (bench/bench_flow.py, the Table I clips, squeeze videos of bench/bench_accuracy.py,
#: bench/bench_foe.py): as accurate as ``medium`` (end-point error 0.284 px on the Sintel pair, 0.051 px on the
#: synthetic one, as medium's; nu within 0.005 of medium's on nine Table I objects, mean |nu error| 0.059 vs 0.066
#: on 30 squeeze videos; the FOE with a moving distractor as medium's) for 0.7x its CPU per pair.  4 iterations
#: (0.6x) were as accurate on all of these but the FOE (robust, with the distractor: 1.8-3.4 px against 0.9-1.9).
#: ``fast`` (the quarter-resolution level) costs a third of ``medium`` but 1.7-1.8x its end-point error and a worse
#: nu on the squeeze videos (0.080).
_DIS_PRESETS: dict[str, tuple[int, tuple[tuple[str, int], ...]]] = {
    "lean": (cv2.DISOPTICAL_FLOW_PRESET_MEDIUM, (("setPatchStride", 4), ("setGradientDescentIterations", 12))),
    "medium": (cv2.DISOPTICAL_FLOW_PRESET_MEDIUM, ()),
    "fast": (cv2.DISOPTICAL_FLOW_PRESET_FAST, ()),
    "ultrafast": (cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, ()),
}
#: the preset of :func:`dis_pair` when none is asked for
DEFAULT_DIS_PRESET = "lean"


_LOCAL = threading.local()  # one DIS object per thread and setting (an instance is not thread-safe)


def _dis(preset: str, overrides: tuple[tuple[str, int], ...]) -> cv2.DISOpticalFlow:
    """This thread's DIS object of ``preset`` with ``overrides`` (``(setter name, value)`` pairs) applied."""
    cache = _LOCAL.__dict__.setdefault("dis", {})
    key = (preset, overrides)
    if key not in cache:
        opencv_preset, preset_overrides = _DIS_PRESETS[preset]
        dis = cv2.DISOpticalFlow_create(opencv_preset)
        for setter, value in preset_overrides + overrides:  # the caller's last: they override the preset's
            getattr(dis, setter)(int(value))
        cache[key] = dis
    return cache[key]


def _rows_of_float32(frame: np.ndarray) -> np.ndarray:
    """``frame`` as float32 whose rows OpenCV reads in place (a crop's view is not copied: OpenCV takes its row step)."""
    image = np.asarray(frame, np.float32)
    if image.ndim == 2 and image.strides[1] == image.itemsize and image.strides[0] % image.itemsize == 0:
        return image
    return np.ascontiguousarray(image)


def _pair_uint8(
    prev: np.ndarray, nxt: np.ndarray, low: float | None, high: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    a = _rows_of_float32(prev)
    b = _rows_of_float32(nxt)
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


class _ConfidenceWork:
    """One thread's images for :func:`warp_confidence`'s warp and residual on (rows, cols) frames, allocated once.

    A fresh image for every step of every pair is memory that glibc (outside
    the ``palpate`` command's kept heap) gives back to the kernel and the
    next pair faults in again.
    """

    def __init__(self, rows: int, cols: int) -> None:
        self.shape = (rows, cols)
        self.coords = np.empty((rows, cols, 2), np.float32)
        self.warped, self.residual = np.empty((rows, cols), np.float32), np.empty((rows, cols), np.float32)


def _confidence_work(shape: tuple[int, int]) -> _ConfidenceWork:
    """This thread's :class:`_ConfidenceWork` for ``shape`` (only the last shape's is kept)."""
    work = getattr(_LOCAL, "confidence", None)
    if work is None or work.shape != shape:
        work = _LOCAL.confidence = _ConfidenceWork(*shape)
    return work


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
        A new array (the work images are this thread's, reused by its next call).
    """
    work = _confidence_work(prev.shape)
    np.add(pixel_grid(*prev.shape), flow, out=work.coords)
    cv2.remap(nxt, work.coords, None, cv2.INTER_LINEAR, dst=work.warped, borderMode=cv2.BORDER_REPLICATE)
    cv2.absdiff(work.warped, prev, dst=work.warped)
    cv2.GaussianBlur(work.warped, (0, 0), sigma, dst=work.residual)
    work.residual *= np.float32(1.0 / residual_scale)
    eig = structure_tensor_min_eigenvalue(prev, sigma)
    np.multiply(work.residual, work.residual, out=work.residual)
    work.residual += 1.0
    conf = np.divide(eig, work.residual)
    conf[eig < min_eigenvalue] = 0.0
    return conf


def dis_pair(
    prev: np.ndarray,
    nxt: np.ndarray,
    init: np.ndarray | None = None,
    *,
    preset: str = DEFAULT_DIS_PRESET,
    low: float | None = None,
    high: float | None = None,
    variational_iterations: int | None = None,
    patch_size: int | None = None,
    patch_stride: int | None = None,
    finest_scale: int | None = None,
    gradient_descent_iterations: int | None = None,
    min_eigenvalue: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """DIS flow (``cv2.DISOpticalFlow``) from ``prev`` to ``nxt``.

    Parameters
    ----------
    prev, nxt : ndarray, shape (rows, cols)
    init : ndarray, shape (rows, cols, 2), optional
        Initial flow (px/frame).
    preset : {"lean", "medium", "fast", "ultrafast"}
        See :data:`_DIS_PRESETS` (default ``lean``: ``medium``'s accuracy at 0.7x its cost).
    low, high : float, optional
        Grey levels mapped to 0 and 255.
    variational_iterations, patch_size, patch_stride, finest_scale, gradient_descent_iterations : int, optional
        Override the preset's values (OpenCV's ``setVariationalRefinementIterations``,
        ``setPatchSize``, ``setPatchStride`` (px), ``setFinestScale`` (0 = full
        resolution) and ``setGradientDescentIterations``).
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
    given = (("setVariationalRefinementIterations", variational_iterations), ("setPatchSize", patch_size),
             ("setPatchStride", patch_stride), ("setFinestScale", finest_scale),
             ("setGradientDescentIterations", gradient_descent_iterations))
    dis = _dis(preset, tuple((setter, int(value)) for setter, value in given if value is not None))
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

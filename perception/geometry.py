"""Geometry of a squeeze seen in the flow: focus point p, axis a, and the ROI.

Conventions (DESIGN.md): points are ``(x, y)`` in pixels with x = column
(right) and y = row (down); flow vectors are ``(u, v)`` in px/frame in the
same frame.  A ROI is ``(x, y, w, h)`` in pixels: columns ``x .. x+w-1``,
rows ``y .. y+h-1``.

p and a come from the affine model of the periodic motion (p: its
stagnation point, refined from the least-squares intersection of the motion
lines; a: its direction of strongest strain).  The estimators work on the
*harmonic amplitude* of the flow (the complex 2-vector ``C(x)`` of the
flow's component at the stimulus frequency 1/T, see
:func:`palpate.perception.statistics.fit_harmonics`), so noise that is not
periodic has little weight.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from palpate.perception.errors import InputError

__all__ = [
    "least_squares_focus",
    "motion_lines",
    "phase_aligned",
    "affine_fit",
    "estimate_center",
    "principal_axis",
    "periodic_region",
    "roi_mask",
    "mask_bounding_box",
]

def least_squares_focus(
    points_xy: np.ndarray, directions_xy: np.ndarray, weights: np.ndarray | None = None
) -> np.ndarray:
    """The point closest, in weighted least squares, to a set of lines.

    Line ``i`` passes through ``points_xy[i]`` along ``directions_xy[i]``;
    the returned point ``q`` minimises ``sum_i w_i * dist(q, line_i)**2``.
    This is the centre of compression p (lines along the motion of each
    pixel) and a focus of expansion (lines along the flow vectors).

    Parameters
    ----------
    points_xy : ndarray, shape (m, 2)
        Points ``(x, y)`` on the lines, px.
    directions_xy : ndarray, shape (m, 2)
        Line directions ``(dx, dy)``; any length, sign irrelevant.  Rows of
        zero length (or non-finite) are ignored.
    weights : ndarray, shape (m,), optional
        Non-negative weights; default all 1.

    Returns
    -------
    ndarray, shape (2,), float64
        The point ``(x, y)`` in px.

    Raises
    ------
    InputError
        On wrong shapes, negative weights, or when the lines do not fix a
        point (fewer than two usable lines, or all of them parallel).
    """
    points = np.asarray(points_xy, dtype=np.float64)
    directions = np.asarray(directions_xy, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or directions.shape != points.shape:
        raise InputError(
            f"least_squares_focus: points and directions must both be (m, 2), got {points.shape} and {directions.shape}"
        )
    w = np.ones(len(points)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape != (len(points),):
        raise InputError(f"least_squares_focus: weights must be ({len(points)},), got {w.shape}")
    if np.any(w < 0):
        raise InputError("least_squares_focus: weights must be >= 0")
    length = np.hypot(directions[:, 0], directions[:, 1])
    usable = (length > 0) & np.isfinite(length) & np.all(np.isfinite(points), axis=1) & np.isfinite(w) & (w > 0)
    if usable.sum() < 2:
        raise InputError(f"least_squares_focus: need at least 2 usable lines, got {int(usable.sum())}")
    d = directions[usable] / length[usable, None]
    p = points[usable]
    w = w[usable]
    # projector onto each line's normal: I - d d^T
    proj = np.eye(2)[None] - d[:, :, None] * d[:, None, :]
    a = np.einsum("m,mij->ij", w, proj)
    b = np.einsum("m,mij,mj->i", w, proj, p)
    eig = np.linalg.eigvalsh(a)
    if eig[0] <= 1e-9 * max(eig[1], 1e-300):
        raise InputError("least_squares_focus: the lines are (nearly) parallel, no single point is fixed")
    return np.linalg.solve(a, b)


def motion_lines(amplitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Direction and strength of each pixel's periodic motion.

    Parameters
    ----------
    amplitude : ndarray, shape (..., 2), complex
        Harmonic amplitude ``C = (C_u, C_v)`` of the flow per pixel; the
        pixel moves as ``Re(C exp(i w n))``.

    Returns
    -------
    direction : ndarray, shape (..., 2), float64
        Unit vector ``(dx, dy)`` of the major axis of the path the pixel
        traces (sign arbitrary).
    strength : ndarray, shape (...), float64
        Largest eigenvalue of ``Re(C C^H)``, px^2/frame^2 (0 where still).
    """
    c = np.asarray(amplitude)
    sxx = np.abs(c[..., 0]) ** 2
    syy = np.abs(c[..., 1]) ** 2
    sxy = np.real(c[..., 0] * np.conj(c[..., 1]))
    half_diff = 0.5 * (sxx - syy)
    root = np.hypot(half_diff, sxy)
    strength = 0.5 * (sxx + syy) + root
    angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    direction = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    return direction, strength


def _pixel_grid(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = shape
    y, x = np.mgrid[0:rows, 0:cols]
    return x.astype(np.float64), y.astype(np.float64)


def phase_aligned(amplitude: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Real motion field of in-phase periodic flow: ``Re(C exp(-i phi))`` with one global phase phi.

    phi maximises the real part's energy over the mask (``phi = arg(sum C.C) / 2``).

    Parameters
    ----------
    amplitude : ndarray, shape (rows, cols, 2), complex
    mask : ndarray, shape (rows, cols), bool

    Returns
    -------
    ndarray, shape (rows, cols, 2), float64
        px/frame (u, v); sign arbitrary (compression or release).
    """
    c = amplitude[mask]
    phi = 0.5 * np.angle(np.sum(c * c))
    return np.real(amplitude * np.exp(-1j * phi))


def affine_fit(field_xy: np.ndarray, mask: np.ndarray, *, robust_iterations: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Robust weighted least-squares affine model ``V(x) = A x + b`` of a motion field over a mask.

    Weights start as the square root of the vectors' lengths (still pixels
    count little); ``robust_iterations`` reweightings with a Cauchy weight
    of the residual (scale: 2 x the median absolute residual) then discount
    pixels the affine deformation does not explain, such as rigid jaws that
    move as a whole.

    Returns
    -------
    A : ndarray, shape (2, 2)
        1/frame (``V = A @ (x, y) + b``).
    b : ndarray, shape (2,)
        px/frame.
    """
    y, x = np.nonzero(mask)
    v = field_xy[mask]
    base = np.sqrt(np.hypot(v[:, 0], v[:, 1]))
    design = np.column_stack([x, y, np.ones_like(x)]).astype(np.float64)
    w = base
    for iteration in range(robust_iterations + 1):
        coef, *_ = np.linalg.lstsq(design * w[:, None], v * w[:, None], rcond=None)
        if iteration == robust_iterations:
            break
        residual = np.hypot(*(v - design @ coef).T)
        scale = 2.0 * float(np.median(residual)) + 1e-12
        w = base / np.sqrt(1.0 + (residual / scale) ** 2)
    return coef[:2].T, coef[2]


def estimate_center(amplitude: np.ndarray, mask: np.ndarray, *, prior_weight: float = 1e-3) -> np.ndarray:
    """Centre of compression p: the point the periodic motion converges to.

    First the lines through each masked pixel along its direction of
    periodic motion are intersected with :func:`least_squares_focus`,
    weighted by the motion's strength (two weak lines through the
    strength-weighted centroid, ``prior_weight`` of the total weight, keep
    the point defined when all lines are parallel, as in a purely uniaxial
    squeeze).  That point ``p0`` is then refined as the stagnation point of
    the affine model ``V = A x + b`` of the phase-aligned motion, solving
    ``A p = -b`` in least squares with a small pull toward ``p0``, so a ROI
    that is not symmetric about p does not bias it.

    Parameters
    ----------
    amplitude : ndarray, shape (rows, cols, 2), complex
        Harmonic amplitude of the flow per pixel.
    mask : ndarray, shape (rows, cols), bool
        Pixels to use.
    prior_weight : float
        Weight of the centroid lines relative to the sum of all weights.

    Returns
    -------
    ndarray, shape (2,)
        p as ``(x, y)`` in px.
    """
    if not np.any(mask):
        raise InputError("estimate_center: the mask is empty")
    direction, strength = motion_lines(amplitude[mask])
    x, y = _pixel_grid(mask.shape)
    points = np.stack([x[mask], y[mask]], axis=-1)
    total = float(strength.sum())
    if total <= 0:
        raise InputError("estimate_center: no periodic motion inside the mask")
    centroid = (points * strength[:, None]).sum(axis=0) / total
    points = np.vstack([points, centroid, centroid])
    direction = np.vstack([direction, [1.0, 0.0], [0.0, 1.0]])
    weights = np.concatenate([strength, [prior_weight * total] * 2])
    p0 = least_squares_focus(points, direction, weights)
    a, b = affine_fit(phase_aligned(amplitude, mask), mask)
    pull = 1e-6 * float(np.sum(a * a))
    lhs = a.T @ a + pull * np.eye(2)
    return np.linalg.solve(lhs, -a.T @ b + pull * p0)


def principal_axis(amplitude: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Axis of compression a: the principal axis of the periodic flow's deformation.

    The eigenvector with the largest absolute eigenvalue of the symmetric
    part of ``A`` in the affine model ``V = A x + b`` of the phase-aligned
    motion (the direction of strongest strain, independent of the ROI's
    shape); when that is degenerate, the principal eigenvector of
    ``sum Re(C C^H)`` over the mask.  The sign is fixed so that a points
    down the image (``a_y > 0``, or ``a_x > 0`` when horizontal); no
    statistic depends on it.

    Parameters
    ----------
    amplitude : ndarray, shape (rows, cols, 2), complex
        Harmonic amplitude of the flow per pixel.
    mask : ndarray, shape (rows, cols), bool

    Returns
    -------
    ndarray, shape (2,)
        Unit vector ``(ax, ay)``.
    """
    if not np.any(mask):
        raise InputError("principal_axis: the mask is empty")
    a, _ = affine_fit(phase_aligned(amplitude, mask), mask)
    values, vectors = np.linalg.eigh(0.5 * (a + a.T))
    order = np.argsort(np.abs(values))
    if np.abs(values[order[1]]) > 1.5 * np.abs(values[order[0]]):
        axis = vectors[:, order[1]]
    else:
        c = amplitude[mask]
        tensor = np.real(np.einsum("mi,mj->ij", c, np.conj(c)))
        values, vectors = np.linalg.eigh(tensor)
        if values[1] <= 0:
            raise InputError("principal_axis: no periodic motion inside the mask")
        axis = vectors[:, 1]
    if axis[1] < 0 or (axis[1] == 0 and axis[0] < 0):
        axis = -axis
    return axis / np.hypot(axis[0], axis[1])


def periodic_region(
    harmonic_energy: np.ndarray,
    residual_energy: np.ndarray,
    *,
    dof_ratio: float,
    min_snr: float = 4.0,
    min_fraction: float = 0.05,
    smooth_px: float = 2.0,
) -> np.ndarray:
    """Pixels whose motion is periodic and well above the background.

    A pixel is periodic when, after spatial smoothing, its harmonic energy
    exceeds ``min_snr`` times what noise alone would put at the harmonics
    (``residual_energy * dof_ratio``) and ``min_fraction`` of the 99th
    percentile of the harmonic energy.  The largest connected such region
    (with holes filled) is returned.

    Parameters
    ----------
    harmonic_energy, residual_energy : ndarray, shape (rows, cols)
        Mean square of the flow's harmonic part and of the rest (its
        non-periodic, non-constant part), px^2/frame^2.
    dof_ratio : float
        Number of harmonic regressors over the number of residual degrees of
        freedom: the share of noise energy a harmonic fit picks up.
    min_snr, min_fraction, smooth_px : float
        Thresholds and the Gaussian smoothing sigma in px.

    Returns
    -------
    ndarray, shape (rows, cols), bool
        All False when nothing is periodic.
    """
    eh = ndimage.gaussian_filter(np.asarray(harmonic_energy, np.float64), smooth_px)
    er = ndimage.gaussian_filter(np.asarray(residual_energy, np.float64), smooth_px)
    top = float(np.percentile(eh, 99))
    if top <= 0:
        return np.zeros(eh.shape, bool)
    periodic = (eh > min_snr * dof_ratio * er) & (eh > min_fraction * top)
    labels, count = ndimage.label(periodic)
    if count == 0:
        return periodic
    sizes = ndimage.sum_labels(eh, labels, index=np.arange(1, count + 1))
    region = labels == (int(np.argmax(sizes)) + 1)
    return ndimage.binary_fill_holes(region)


def mask_bounding_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Bounding box ``(x, y, w, h)`` in px of the True pixels of a (rows, cols) mask."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        raise InputError("mask_bounding_box: the mask is empty")
    return int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)


def roi_mask(shape: tuple[int, int], roi: tuple[int, int, int, int]) -> np.ndarray:
    """A (rows, cols) bool mask of the ROI ``(x, y, w, h)``; InputError if it lies outside the frame."""
    rows, cols = shape
    x, y, w, h = (int(v) for v in roi)
    if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > cols or y + h > rows:
        raise InputError(f"ROI {x},{y},{w},{h} does not fit in a {cols}x{rows} frame (x,y,w,h in px)")
    mask = np.zeros(shape, bool)
    mask[y : y + h, x : x + w] = True
    return mask

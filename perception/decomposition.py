"""Flow decomposed about the centre p and axis a of compression (seed 000, eqs. 5-6, Fig. 4).

Signs (DESIGN.md), image coordinates x right, y down, ``d = x - p``:

- ``par_p`` > 0: flow toward p, ``F = -d / |d|``;
- ``perp_p`` > 0: counter-clockwise about p as seen on screen,
  ``F = (d_y, -d_x) / |d|`` (right of p that is "up");
- ``par_a`` > 0: flow toward p along a, ``F = -sign(d . a) a``;
- ``perp_a`` > 0: flow away from the axis (bulging), ``F = sign(d . n) n``
  with ``n = (-a_y, a_x)``.

At p itself (and on the axis for the axis-relative fields) the unit field is
0, so that pixel contributes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from palpate.perception.errors import InputError

__all__ = ["COMPONENTS", "UnitFields", "unit_fields", "decompose"]

#: names of the four decomposed scalar fields, in the paper's order
COMPONENTS = ("par_p", "perp_p", "par_a", "perp_a")


@dataclass(frozen=True)
class UnitFields:
    """The four unit vector fields ``F`` of Fig. 4, each ``(rows, cols, 2)`` float32 (x, y components)."""

    par_p: np.ndarray
    perp_p: np.ndarray
    par_a: np.ndarray
    perp_a: np.ndarray

    def as_dict(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in COMPONENTS}


def unit_fields(shape: tuple[int, int], center_xy: np.ndarray, axis_xy: np.ndarray) -> UnitFields:
    """The unit fields F for a frame of ``shape`` = (rows, cols).

    Parameters
    ----------
    shape : (rows, cols)
    center_xy : array_like, shape (2,)
        p = (x, y) in px.
    axis_xy : array_like, shape (2,)
        a = (ax, ay), any non-zero length (normalised here).

    Returns
    -------
    UnitFields
    """
    p = np.asarray(center_xy, np.float64).reshape(2)
    a = np.asarray(axis_xy, np.float64).reshape(2)
    norm = float(np.hypot(*a))
    if not np.all(np.isfinite(p)) or not np.isfinite(norm) or norm == 0:
        raise InputError(f"decomposition needs a finite centre and a non-zero axis, got p={p}, a={a}")
    a = a / norm
    rows, cols = shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    dx, dy = x - p[0], y - p[1]
    r = np.hypot(dx, dy)
    inv_r = np.divide(1.0, r, out=np.zeros_like(r), where=r > 0)
    par_p = np.stack([-dx * inv_r, -dy * inv_r], axis=-1)
    perp_p = np.stack([dy * inv_r, -dx * inv_r], axis=-1)
    along = np.sign(dx * a[0] + dy * a[1])
    normal = np.array([-a[1], a[0]])
    across = np.sign(dx * normal[0] + dy * normal[1])
    par_a = -along[..., None] * a
    perp_a = across[..., None] * normal
    return UnitFields(*(f.astype(np.float32) for f in (par_p, perp_p, par_a, perp_a)))


def decompose(flow: np.ndarray, fields: UnitFields) -> dict[str, np.ndarray]:
    """Project flow on the four unit fields.

    Parameters
    ----------
    flow : ndarray, shape (..., rows, cols, 2)
        px/frame (u = +x, v = +y); real, or complex harmonic amplitudes.
    fields : UnitFields
        From :func:`unit_fields` for the same (rows, cols).

    Returns
    -------
    dict of str -> ndarray, shape (..., rows, cols)
        ``par_p``, ``perp_p``, ``par_a``, ``perp_a`` in px/frame.
    """
    if flow.shape[-3:] != fields.par_p.shape:
        raise InputError(f"decompose: flow {flow.shape} does not match the fields {fields.par_p.shape}")
    return {name: flow[..., 0] * f[..., 0] + flow[..., 1] * f[..., 1] for name, f in fields.as_dict().items()}

"""A monotone map between servo ticks and jaw opening in mm, built from measured points.

A linkage gripper (the ROBOTIS RH-P12-RN, a crank or a cam) does not open
in proportion to the horn angle, so a two-point line misplaces the jaws in
the middle of the stroke.  :class:`JawMap` takes several measured
``(ticks, mm)`` points (at least two, strictly monotone in both) and
interpolates them monotonically, both ways:

* ``"pchip"`` (default with three or more points): the shape-preserving
  piecewise cubic of Fritsch and Carlson (``scipy.interpolate.PchipInterpolator``),
  smooth and never overshooting between points;
* ``"linear"``: straight segments between the points.

The interpolant is evaluated once at every integer tick of the measured
span and kept as a table; :meth:`JawMap.to_mm` and :meth:`JawMap.to_ticks`
interpolate that one table linearly, so the two directions are exact
inverses of each other (between two integer ticks the table's chord and the
cubic differ by far less than a tick).  Outside the measured span the map
continues with the slope of its end segment (the jaws reach that far only
beyond the measured stops).

Units: ticks are Present / Goal Position units, openings in mm (larger is more open).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal, Protocol

import numpy as np

__all__ = ["INTERPOLATIONS", "OpeningMap", "JawMap", "map_problem"]

#: the interpolations a map may use
INTERPOLATIONS = ("pchip", "linear")


class OpeningMap(Protocol):
    """What the Dynamixel driver needs of a tick <-> mm calibration."""

    @property
    def closing_sign(self) -> int:
        """+1 when closing the jaws increases the ticks, -1 otherwise."""
        ...

    def to_mm(self, ticks: float) -> float:
        """Jaw opening in mm at ``ticks``."""
        ...

    def to_ticks(self, opening_mm: float) -> float:
        """Ticks (float) at which the jaws open ``opening_mm``."""
        ...


def map_problem(points: Sequence[Sequence[float]]) -> str | None:
    """Why ``points`` cannot make a monotone map (None: they can).

    Parameters
    ----------
    points : sequence of (ticks, mm)
        Measured pairs, in any order of ticks.

    Returns
    -------
    str or None
        A sentence naming the offending pair, or None when there are at least
        two finite points whose openings are strictly monotone in ticks.
    """
    if len(points) < 2:
        return f"needs at least 2 (ticks, mm) points, got {len(points)}"
    for i, point in enumerate(points):
        if len(point) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in point):
            return f"point {i} must be two finite numbers [ticks, mm], got {list(point)!r}"
    ordered = sorted((float(t), float(mm)) for t, mm in points)
    for (t0, mm0), (t1, mm1) in zip(ordered, ordered[1:]):
        if t1 == t0:
            return f"two points at {t0:g} ticks: ticks must all differ"
    rises = [mm1 > mm0 for (_, mm0), (_, mm1) in zip(ordered, ordered[1:])]
    flat = [mm1 == mm0 for (_, mm0), (_, mm1) in zip(ordered, ordered[1:])]
    if any(flat) or (any(rises) and not all(rises)):
        for (t0, mm0), (t1, mm1), (t2, mm2) in zip(ordered, ordered[1:], ordered[2:]):
            if (mm1 - mm0) * (mm2 - mm1) <= 0:
                return (f"not monotone: {mm0:g} mm at {t0:g} ticks, {mm1:g} mm at {t1:g}, {mm2:g} mm at {t2:g} "
                        "(the opening must grow, or shrink, with every tick)")
        (t0, mm0), (t1, mm1) = next((a, b) for a, b in zip(ordered, ordered[1:]) if a[1] == b[1])
        return f"not monotone: {mm0:g} mm at both {t0:g} and {t1:g} ticks"
    return None


def _interp_extended(x: float, xs: np.ndarray, ys: np.ndarray) -> float:
    """``np.interp`` of ``x`` over increasing ``xs``, continued straight beyond them by the end segments' slopes."""
    x = float(x)
    if x < xs[0]:
        return float(ys[0] + (x - xs[0]) * (ys[1] - ys[0]) / (xs[1] - xs[0]))
    if x > xs[-1]:
        return float(ys[-1] + (x - xs[-1]) * (ys[-1] - ys[-2]) / (xs[-1] - xs[-2]))
    return float(np.interp(x, xs, ys))


class JawMap:
    """A strictly monotone tick <-> mm map through measured points.

    Parameters
    ----------
    points : sequence of (ticks, mm)
        At least two measured pairs, strictly monotone (see :func:`map_problem`).
    interpolation : {"pchip", "linear"}
        Between the points; two points are always a line.

    Raises
    ------
    ValueError
        When the points do not make a monotone map, or the interpolation is unknown.
    """

    def __init__(self, points: Sequence[Sequence[float]],
                 interpolation: Literal["pchip", "linear"] = "pchip") -> None:
        problem = map_problem(points)
        if problem is not None:
            raise ValueError(problem)
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}")
        ordered = sorted((float(t), float(mm)) for t, mm in points)
        self.points: tuple[tuple[float, float], ...] = tuple(ordered)
        self.interpolation = interpolation if len(ordered) > 2 else "linear"
        knots = np.array([p[0] for p in ordered])
        values = np.array([p[1] for p in ordered])
        inner = np.arange(math.ceil(knots[0]), math.floor(knots[-1]) + 1, dtype=float)
        ticks = np.unique(np.concatenate([knots, inner]))
        if self.interpolation == "pchip":
            from scipy.interpolate import PchipInterpolator  # only a calibrated map needs scipy

            mm = PchipInterpolator(knots, values)(ticks)
        else:
            mm = np.interp(ticks, knots, values)
        self._ticks = ticks
        self._mm = mm
        increasing = values[-1] > values[0]
        self._closing_sign = -1 if increasing else 1
        # np.interp needs increasing sample points: the inverse table in ascending mm
        self._mm_up = mm if increasing else mm[::-1]
        self._ticks_by_mm = ticks if increasing else ticks[::-1]
        if np.any(np.diff(self._mm_up) <= 0):  # pragma: no cover - PCHIP of strictly monotone data is strict
            raise ValueError("the interpolated map is not strictly monotone")

    @property
    def closing_sign(self) -> int:
        """+1 when closing the jaws increases the ticks, -1 otherwise."""
        return self._closing_sign

    @property
    def tick_span(self) -> tuple[float, float]:
        """(lowest, highest) measured ticks."""
        return self.points[0][0], self.points[-1][0]

    @property
    def mm_span(self) -> tuple[float, float]:
        """(narrowest, widest) measured opening in mm."""
        ends = (self.points[0][1], self.points[-1][1])
        return min(ends), max(ends)

    def to_mm(self, ticks: float) -> float:
        """Jaw opening in mm at ``ticks`` (the end segments' slope beyond the measured span)."""
        return _interp_extended(ticks, self._ticks, self._mm)

    def to_ticks(self, opening_mm: float) -> float:
        """Ticks (float) at which the jaws open ``opening_mm`` (the exact inverse of :meth:`to_mm`)."""
        return _interp_extended(opening_mm, self._mm_up, self._ticks_by_mm)

    def describe(self) -> str:
        """``"pchip through 7 points, 2048..3072 ticks = 0..80 mm"``."""
        (t0, mm0), (t1, mm1) = self.points[0], self.points[-1]
        return f"{self.interpolation} through {len(self.points)} points, {t0:g}..{t1:g} ticks = {mm0:g}..{mm1:g} mm"

"""The simulated world: one deformable object between two parallel jaws.

The jaws are centred on the object; :meth:`World.update` says where they
are (opening in mm) at a time.  The object answers with a force (elastic
law plus damping while the jaws touch it), keeps a permanent set beyond
its yield strain and fails beyond its crush strain (see
:mod:`palpate.mocks.objects` for the model and units).

Strains used for yield and crush are total deformations relative to the
original rest width: ``(rest_width_0 - opening) / rest_width_0``.  The
set ratchets: it only grows with the deepest deformation reached.

A viscoelastic object (a standard linear solid: ``relaxation_stiffness_n_per_mm``
``k1`` and ``relaxation_time_s`` ``tau`` of its spec) carries the force of its
Maxwell arm ``s`` as state, ``ds/dt = k1 dx/dt - s / tau``.  Between two
updates the compression is taken to change linearly, for which the update
is exact, ``s <- s e + k1 tau (dx / dt) (1 - e)`` with ``e = exp(-dt / tau)``
(stable for any step; a zero step is the arm's instantaneous answer
``k1 dx``).  The world starts relaxed (``s = 0``) at its first update.
The force is ``k x**n + c dx/dt + s`` (never negative).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from palpate.mocks.objects import ObjectSpec

__all__ = ["World", "WorldSnapshot"]

_log = logging.getLogger(__name__)

_BISECTION_STEPS = 48


@dataclass(frozen=True)
class WorldSnapshot:
    """The world's state after an update.

    Attributes
    ----------
    t : float
        Time of the update, s (NaN before the first update).
    opening_mm : float
        Jaw opening, mm (NaN before the first update).
    rest_width_mm : float
        Current rest width along the axis, mm (original minus set).
    compression_mm : float
        Elastic compression ``max(0, rest_width - opening)``, mm.
    strain : float
        ``compression_mm / rest_width_mm``.
    force_n : float
        Squeeze force on the jaws, N (>= 0).
    permanent_set_mm : float
        Permanent shortening along the axis, mm.
    crushed : bool
        Whether the object has failed.
    touching : bool
        Whether the jaws touch the object.
    axial_scale : float
        Visible extent along the axis / original rest width.
    lateral_scale : float
        Visible extent across the axis / original rest height.
    bulge_ratio : float
        Effective bulge ratio (fill included) used for ``lateral_scale``.
    relaxation_force_n : float
        Force of the Maxwell arm, N (0 for an object without one); included
        in ``force_n``.
    """

    t: float
    opening_mm: float
    rest_width_mm: float
    compression_mm: float
    strain: float
    force_n: float
    permanent_set_mm: float
    crushed: bool
    touching: bool
    axial_scale: float
    lateral_scale: float
    bulge_ratio: float
    relaxation_force_n: float = 0.0


class World:
    """One object between two jaws, with elastic, plastic and crush behaviour.

    Parameters
    ----------
    spec : ObjectSpec
        The object.
    fill_index : int, optional
        Fill level for containers (default 0 = empty); must be None for
        objects that are not containers.

    Raises
    ------
    ValueError
        For a fill level the object does not have.
    """

    def __init__(self, spec: ObjectSpec, *, fill_index: int | None = None) -> None:
        self.spec = spec
        self.fill_index = spec.check_fill(fill_index)
        self._stiffness = spec.stiffness_at(self.fill_index)
        self._bulge = spec.bulge_at(self.fill_index)
        self._rest0 = spec.rest_width_mm
        self._set = 0.0
        self._crushed = False
        self._t = math.nan
        self._opening = math.nan
        self._compression = 0.0
        self._rate = 0.0
        self._arm = 0.0  # force of the Maxwell arm, N

    # -- parameters ------------------------------------------------------------
    @property
    def bulge_ratio(self) -> float:
        """Effective bulge ratio (fill included)."""
        return self._bulge

    @property
    def stiffness_n_per_mm(self) -> float:
        """Current stiffness coefficient ``k`` (fill and crush included), N at 1 mm."""
        return self._stiffness * (self.spec.crushed_stiffness_factor if self._crushed else 1.0)

    def elastic_force_n(self, compression_mm: float) -> float:
        """Elastic force at a compression (no damping, no state change), N."""
        if compression_mm <= 0:
            return 0.0
        return self.stiffness_n_per_mm * compression_mm**self.spec.stiffness_exponent

    def contact_opening(
        self, drive_opening_mm: float, series_stiffness_n_per_mm: float | None = None
    ) -> tuple[float, float]:
        """Quasi-static jaw opening and elastic force for a drive behind a series spring.

        The drive (motor) is at ``drive_opening_mm``; between it and the
        jaws is a spring of ``series_stiffness_n_per_mm`` (None: rigid).
        The jaws settle where spring and object forces balance.  No state
        changes.

        Returns
        -------
        jaw_opening_mm : float
        force_n : float
        """
        rest = self.rest_width_mm
        if drive_opening_mm >= rest:
            return drive_opening_mm, 0.0
        ks = series_stiffness_n_per_mm
        force_n = self._instant_force_n if self.spec.is_viscoelastic else self.elastic_force_n
        if ks is None:
            return drive_opening_mm, force_n(rest - drive_opening_mm)
        if self.spec.stiffness_exponent == 1.0 and not self.spec.is_viscoelastic:  # two springs in series
            k = self.stiffness_n_per_mm
            jaw = (ks * drive_opening_mm + k * rest) / (ks + k)
            return jaw, ks * (jaw - drive_opening_mm)
        lo, hi = drive_opening_mm, rest  # spring force rises with the jaw opening, object force falls
        for _ in range(_BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            if ks * (mid - drive_opening_mm) < force_n(rest - mid):
                lo = mid
            else:
                hi = mid
        jaw = 0.5 * (lo + hi)
        return jaw, ks * (jaw - drive_opening_mm)

    def _instant_force_n(self, compression_mm: float) -> float:
        """Force if the compression jumped to ``compression_mm`` now: the Maxwell arm answers with its spring.

        For :meth:`contact_opening` of an object with a Maxwell arm (its current force included).
        """
        if compression_mm <= 0:
            return 0.0
        arm = self._arm + self.spec.relaxation_stiffness_n_per_mm * (compression_mm - self._compression)
        return max(0.0, self.elastic_force_n(compression_mm) + arm)

    def _relax(self, compression_mm: float, dt: float) -> None:
        """Advance the Maxwell arm over ``dt`` s while the compression goes linearly to ``compression_mm``."""
        k1, tau = self.spec.relaxation_stiffness_n_per_mm, self.spec.relaxation_time_s
        change = compression_mm - self._compression
        if dt <= 0:
            self._arm += k1 * change
            return
        ratio = dt / tau
        decay = math.exp(-ratio)
        # tau (1 - e) / dt, accurate for small steps
        follow = -math.expm1(-ratio) / ratio
        self._arm = self._arm * decay + k1 * change * follow

    # -- state -----------------------------------------------------------------
    @property
    def rest_width_mm(self) -> float:
        """Rest width along the axis now (shrinks with permanent set), mm."""
        return self._rest0 - self._set

    @property
    def compression_mm(self) -> float:
        """Elastic compression by the jaws, mm (0 when not touching)."""
        return self._compression

    @property
    def strain(self) -> float:
        """Elastic axial strain: compression / current rest width."""
        return self._compression / self.rest_width_mm

    @property
    def permanent_set_mm(self) -> float:
        """Permanent shortening along the axis, mm."""
        return self._set

    @property
    def crushed(self) -> bool:
        """Whether the object has failed."""
        return self._crushed

    @property
    def touching(self) -> bool:
        """Whether the jaws touch the object."""
        return self._compression > 0

    @property
    def relaxation_force_n(self) -> float:
        """Force of the Maxwell arm now, N (0 without one; may be negative while unloading)."""
        return self._arm

    def force_n(self) -> float:
        """Squeeze force on the jaws, N: elastic + damping * rate + Maxwell arm, >= 0; 0 when not touching."""
        if self._compression <= 0:
            return 0.0
        return max(
            0.0, self.elastic_force_n(self._compression) + self.spec.damping_n_s_per_mm * self._rate + self._arm
        )

    def update(self, jaw_opening_mm: float, t: float) -> None:
        """The jaws are at ``jaw_opening_mm`` at time ``t`` (s, not decreasing).

        Raises
        ------
        ValueError
            For a non-finite or negative opening or a time going backwards.
        """
        if not (math.isfinite(jaw_opening_mm) and jaw_opening_mm >= 0):
            raise ValueError(f"jaw opening must be finite and >= 0 mm, got {jaw_opening_mm}")
        if not math.isfinite(t) or (math.isfinite(self._t) and t < self._t):
            raise ValueError(f"world time cannot go from {self._t} s to {t} s")
        deformation = self._rest0 - jaw_opening_mm
        total_strain = deformation / self._rest0
        spec = self.spec
        if spec.yield_strain is not None and total_strain > spec.yield_strain:
            plastic = spec.plastic_fraction * (deformation - spec.yield_strain * self._rest0)
            self._set = max(self._set, plastic)
        if spec.crush_strain is not None and total_strain > spec.crush_strain and not self._crushed:
            self._crushed = True
            self._set = max(self._set, spec.crush_set_fraction * deformation)
            _log.warning("%s crushed at strain %.3f (limit %.3f)", spec.name, total_strain, spec.crush_strain)
        compression = max(0.0, self.rest_width_mm - jaw_opening_mm)
        dt = t - self._t if math.isfinite(self._t) else 0.0
        if spec.is_viscoelastic and math.isfinite(self._t):
            self._relax(compression, dt)
        if dt > 0:  # a second update at the same time (a gripper's last substep, then its state) keeps the rate
            self._rate = (compression - self._compression) / dt
        self._compression = compression
        self._opening = float(jaw_opening_mm)
        self._t = float(t)

    def snapshot(self) -> WorldSnapshot:
        """The current state (see :class:`WorldSnapshot`)."""
        visible = self.rest_width_mm if math.isnan(self._opening) else min(self._opening, self.rest_width_mm)
        axial = visible / self._rest0
        return WorldSnapshot(
            t=self._t,
            opening_mm=self._opening,
            rest_width_mm=self.rest_width_mm,
            compression_mm=self._compression,
            strain=self.strain,
            force_n=self.force_n(),
            permanent_set_mm=self._set,
            crushed=self._crushed,
            touching=self.touching,
            axial_scale=axial,
            lateral_scale=1.0 + self._bulge * (1.0 - axial),
            bulge_ratio=self._bulge,
            relaxation_force_n=self._arm,
        )

"""The description of one simulated deformable object (a catalogue entry).

An :class:`ObjectSpec` holds the mechanical and visual parameters the
simulated world (:mod:`palpate.mocks.world`) and the synthetic camera
(:mod:`palpate.mocks.render`) need.  It is also the schema of one entry of
``configs/objects.yaml``: range limits live in the field metadata and are
checked by :mod:`palpate.config` when the catalogue is loaded;
relations between fields are checked in ``__post_init__``.

Mechanics (units: mm, N, s)
---------------------------
The object sits between two parallel jaws.  Along the squeeze axis it is
``rest_width_mm`` wide, across it ``rest_height_mm`` high.  Pressed by
``x`` mm it pushes back with the elastic force ``k * x**n`` (``k`` =
``stiffness_n_per_mm`` is the force at 1 mm, ``n`` =
``stiffness_exponent``; ``n > 1`` stiffens with compression) plus a
viscous term ``damping_n_s_per_mm * dx/dt``.  A viscoelastic object adds a
Maxwell arm in parallel (a standard linear solid): a spring
``relaxation_stiffness_n_per_mm`` (``k1``) in series with a dashpot of
viscosity ``k1 * relaxation_time_s`` (``tau``), so a sudden squeeze first
meets ``k + k1`` and relaxes to ``k`` with time constant ``tau``; at
frequency ``f`` its small-signal stiffness is
:meth:`ObjectSpec.complex_stiffness`.  Across the axis it bulges
by ``bulge_ratio`` times the axial strain (0: perfectly compressible, 1:
area-preserving, fluid-like).  Beyond ``yield_strain`` part of the
deformation (``plastic_fraction`` of the excess) stays as a permanent set;
beyond ``crush_strain`` the object fails: its stiffness drops to
``crushed_stiffness_factor`` and ``crush_set_fraction`` of the deformation
stays.  Containers take ``fill_levels`` levels of ``fill_step_ml`` each;
filling scales the stiffness up to ``fill_stiffness_factor`` and moves the
bulge ratio towards ``fill_bulge_ratio`` when full.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from palpate.errors import UserError
from palpate.config import Validated

__all__ = ["ObjectSpec", "FRAGILE_CRUSH_STRAIN", "OBJECT_KINDS"]

#: an object whose crush strain is below this is fragile (unless stated)
FRAGILE_CRUSH_STRAIN = 0.12

#: the kinds of object the catalogue knows
OBJECT_KINDS = ("foam", "cup", "can", "bottle", "toy", "block", "clay", "gel", "dough")


@dataclass(frozen=True)
class ObjectSpec(Validated):
    """Mechanical and visual parameters of one object.

    Attributes
    ----------
    name : str
        Catalogue name (``F1``, ``C2``, ...); set from the catalogue key.
    kind : str
        One of :data:`OBJECT_KINDS`.
    rest_width_mm, rest_height_mm : float
        Size at rest along the squeeze axis and across it, mm.
    stiffness_n_per_mm : float
        Elastic force at 1 mm compression, N (linear stiffness when the
        exponent is 1).
    stiffness_exponent : float
        ``n`` of the force law ``F = k x**n`` (x in mm).
    damping_n_s_per_mm : float
        Viscous force per compression rate, N s/mm.
    relaxation_stiffness_n_per_mm : float
        Spring ``k1`` of the Maxwell arm, N/mm (0: no arm, purely elastic
        plus ``damping_n_s_per_mm``).
    relaxation_time_s : float
        Relaxation time ``tau = eta1 / k1`` of the Maxwell arm, s (> 0 when
        ``k1 > 0``).
    bulge_ratio : float
        Lateral strain / axial strain (Poisson-like), empty container.
    yield_strain : float or None
        Axial strain beyond which compression leaves a permanent set;
        None: never.
    plastic_fraction : float
        Fraction of the deformation beyond yield that stays.
    crush_strain : float or None
        Axial strain at which the object fails; None: never.
    crushed_stiffness_factor : float
        Stiffness multiplier once crushed (force collapses).
    crush_set_fraction : float
        Fraction of the deformation at the crush that stays as set.
    fill_levels : int
        Number of fill levels (0: not a container); index 0 is empty.
    fill_step_ml : float
        Volume added per fill level, mL.
    fill_stiffness_factor : float
        Stiffness multiplier when full (1: fill does not stiffen).
    fill_bulge_ratio : float or None
        Bulge ratio when full; None: fill does not change the bulge.
    fill_exponent : float
        Shape of the fill effect: ``effect = (level / (levels-1))**exponent``.
    texture_contrast : float
        Standard deviation of the surface texture, grey levels (0..255).
    texture_scale_mm : float
        Correlation length of the surface texture, mm.
    surface_grey : float
        Mean grey level of the surface (0..255).
    fragile : bool or None
        Whether squeezing hard destroys it; None derives it from
        ``crush_strain < FRAGILE_CRUSH_STRAIN``.  Always a bool after
        construction.
    description : str
        Free text.
    """

    kind: str = field(metadata={"choices": OBJECT_KINDS})
    rest_width_mm: float = field(metadata={"gt": 0, "le": 500})
    rest_height_mm: float = field(metadata={"gt": 0, "le": 500})
    stiffness_n_per_mm: float = field(metadata={"gt": 0, "le": 1e6})
    bulge_ratio: float = field(metadata={"ge": 0, "le": 2})
    texture_contrast: float = field(metadata={"gt": 0, "le": 100})
    texture_scale_mm: float = field(metadata={"gt": 0, "le": 50})
    name: str = ""
    description: str = ""
    stiffness_exponent: float = field(default=1.0, metadata={"ge": 1, "le": 3})
    damping_n_s_per_mm: float = field(default=0.0, metadata={"ge": 0, "le": 10})
    relaxation_stiffness_n_per_mm: float = field(default=0.0, metadata={"ge": 0, "le": 1e6})
    relaxation_time_s: float = field(default=0.0, metadata={"ge": 0, "le": 1000})
    yield_strain: float | None = field(default=None, metadata={"gt": 0, "le": 1})
    plastic_fraction: float = field(default=0.5, metadata={"ge": 0, "le": 1})
    crush_strain: float | None = field(default=None, metadata={"gt": 0, "le": 1})
    crushed_stiffness_factor: float = field(default=0.1, metadata={"gt": 0, "le": 1})
    crush_set_fraction: float = field(default=0.8, metadata={"ge": 0, "le": 1})
    fill_levels: int = field(default=0, metadata={"ge": 0, "le": 20})
    fill_step_ml: float = field(default=94.0, metadata={"gt": 0, "le": 1000})
    fill_stiffness_factor: float = field(default=1.0, metadata={"gt": 0, "le": 20})
    fill_bulge_ratio: float | None = field(default=None, metadata={"ge": 0, "le": 2})
    fill_exponent: float = field(default=1.0, metadata={"gt": 0, "le": 5})
    surface_grey: float = field(default=128.0, metadata={"ge": 0, "le": 255})
    fragile: bool | None = None

    def __post_init__(self) -> None:
        if self.yield_strain is not None and self.crush_strain is not None:
            if self.yield_strain >= self.crush_strain:
                raise UserError(
                    f"yield_strain ({self.yield_strain}) must be below crush_strain ({self.crush_strain})"
                )
        if (self.relaxation_stiffness_n_per_mm > 0) != (self.relaxation_time_s > 0):
            raise UserError(
                "relaxation_stiffness_n_per_mm and relaxation_time_s: give both (> 0) for a viscoelastic "
                f"arm or neither, got {self.relaxation_stiffness_n_per_mm} N/mm and {self.relaxation_time_s} s"
            )
        if self.fill_levels == 1:
            raise UserError("fill_levels: a container needs at least 2 levels (0 = not a container)")
        if self.fill_levels == 0 and (self.fill_stiffness_factor != 1.0 or self.fill_bulge_ratio is not None):
            raise UserError("fill_stiffness_factor / fill_bulge_ratio need fill_levels >= 2")
        if self.fragile is None:
            derived = self.crush_strain is not None and self.crush_strain < FRAGILE_CRUSH_STRAIN
            object.__setattr__(self, "fragile", derived)

    # -- fill ------------------------------------------------------------------
    @property
    def is_container(self) -> bool:
        """True when the object takes fill levels."""
        return self.fill_levels > 0

    def check_fill(self, fill_index: int | None) -> int | None:
        """Validate a fill index; returns the index to use.

        Containers default to 0 (empty); non-containers take only None.

        Raises
        ------
        UserError (a ValueError)
            Naming the object and its valid levels.
        """
        if fill_index is None:
            return 0 if self.is_container else None
        if isinstance(fill_index, bool) or not isinstance(fill_index, int):
            raise UserError(f"object {self.name}: fill level must be an integer, got {fill_index!r}")
        if not self.is_container:
            raise UserError(f"object {self.name} is not a container: it has no fill level {fill_index}")
        if not 0 <= fill_index < self.fill_levels:
            raise UserError(
                f"object {self.name} has fill levels 0..{self.fill_levels - 1}, got {fill_index}"
            )
        return fill_index

    def fill_fraction(self, fill_index: int | None) -> float:
        """Fill level as a fraction 0 (empty) .. 1 (full) of the levels."""
        index = self.check_fill(fill_index)
        if index is None:
            return 0.0
        return index / (self.fill_levels - 1)

    def fill_ml(self, fill_index: int | None) -> float:
        """Liquid volume at a fill index, mL (0 for non-containers)."""
        index = self.check_fill(fill_index)
        return 0.0 if index is None else index * self.fill_step_ml

    def _fill_effect(self, fill_index: int | None) -> float:
        return self.fill_fraction(fill_index) ** self.fill_exponent

    def stiffness_at(self, fill_index: int | None = None) -> float:
        """Stiffness coefficient ``k`` (N at 1 mm) at a fill index."""
        effect = self._fill_effect(fill_index)
        return self.stiffness_n_per_mm * (1.0 + (self.fill_stiffness_factor - 1.0) * effect)

    def bulge_at(self, fill_index: int | None = None) -> float:
        """Bulge ratio (lateral / axial strain) at a fill index."""
        if self.fill_bulge_ratio is None:
            return self.bulge_ratio
        effect = self._fill_effect(fill_index)
        return self.bulge_ratio + (self.fill_bulge_ratio - self.bulge_ratio) * effect

    # -- mechanics -------------------------------------------------------------
    @property
    def is_viscoelastic(self) -> bool:
        """True when the object has a Maxwell (relaxation) arm."""
        return self.relaxation_stiffness_n_per_mm > 0

    def complex_stiffness(self, frequency_hz: float, compression_mm: float = 1.0) -> complex:
        """Small-signal complex stiffness at a frequency (the truth a frequency response estimates).

        ``K*(f) = k_t + i w c + k1 i w tau / (1 + i w tau)``, ``w = 2 pi f``,
        with ``k_t = n k x0**(n-1)`` the tangent of the equilibrium spring at
        the mean compression ``x0``, ``c`` the parallel dashpot, ``k1`` and
        ``tau`` the Maxwell arm.  Real part: storage, imaginary part: loss.
        The empty object (no fill, not crushed) is meant.

        Parameters
        ----------
        frequency_hz : float
            Frequency, Hz (>= 0; 0 gives the static tangent stiffness).
        compression_mm : float
            Mean compression ``x0`` about which the object oscillates, mm (> 0).

        Returns
        -------
        complex
            N/mm.
        """
        if not (math.isfinite(frequency_hz) and frequency_hz >= 0):
            raise ValueError(f"frequency must be finite and >= 0 Hz, got {frequency_hz}")
        if not (math.isfinite(compression_mm) and compression_mm > 0):
            raise ValueError(f"mean compression must be finite and > 0 mm, got {compression_mm}")
        n = self.stiffness_exponent
        tangent = n * self.stiffness_n_per_mm * compression_mm ** (n - 1.0)
        w = 2.0 * math.pi * frequency_hz
        k1, tau = self.relaxation_stiffness_n_per_mm, self.relaxation_time_s
        arm = k1 * (1j * w * tau) / (1.0 + 1j * w * tau) if k1 > 0 else 0.0
        return complex(tangent + 1j * w * self.damping_n_s_per_mm + arm)

    def compression_for_force(self, force_n: float, fill_index: int | None = None) -> float:
        """Elastic compression in mm that produces ``force_n`` (inverse force law)."""
        if not math.isfinite(force_n) or force_n < 0:
            raise ValueError(f"force must be finite and >= 0, got {force_n}")
        return (force_n / self.stiffness_at(fill_index)) ** (1.0 / self.stiffness_exponent)

"""The damage rule: when a fall in effort means the object was crushed or took a permanent set.

One comparison serves every phase that presses (the windows' cycles, the
grip check's presses, the touch probe's pad loads): an effort *fell* when
it dropped below a reference by more than a fraction of that reference
AND by more than the effort noise (``damage.effort_tolerance``)::

    fell(before, after) = before - after > max(fraction * before, tolerance)

* crushed: the peak effort fell from the previous cycle's (or press's)
  peak, fraction ``damage.peak_effort_drop`` (a window's cycle that
  travelled less than the previous one is compared at the previous stroke);
* permanent set: the effort at rest fell from the rest effort at contact,
  fraction ``damage.rest_effort_drop``, or the rest opening drifted more
  than ``damage.rest_opening_drift_mm`` from contact.  A fall is confirmed
  after holding still for ``damage.recovery_hold_s``
  (:func:`confirmed_rest_problem`): a viscoelastic object's relaxation
  recovers within a few relaxation times, a set does not.

A non-finite value (a device without effort sensing, no peak yet) never
counts as a fall.  Finding damage raises or reports
:class:`~palpate.policy.loop.errors.DamageError`'s kinds.
"""

from __future__ import annotations

import math

from palpate.actuators.base import Clock
from palpate.actuators.limits import GuardedActuator
from palpate.policy.loop.contact import Contact, settle, settled
from palpate.policy.loop.rig import DamageSettings

__all__ = ["effort_fell", "crushed", "rest_effort_fell", "check_rest", "confirmed_rest_problem"]


def effort_fell(before: float, after: float, fraction: float, tolerance: float) -> bool:
    """Whether ``after`` is below ``before`` by more than ``fraction`` of it and more than ``tolerance``.

    Efforts in one device unit; False when either is not finite.
    """
    if not (math.isfinite(before) and math.isfinite(after)):
        return False
    return before - after > max(fraction * before, tolerance)


def crushed(previous_peak: float, peak: float, damage: DamageSettings, *, previous_stroke_mm: float = math.nan,
            stroke_mm: float = math.nan) -> bool:
    """Whether a peak effort fell from the previous one enough to mean a crush.

    With the measured strokes of the two cycles (mm, the jaws' travel
    between their widest and narrowest reading), a cycle that travelled
    less (the command stream came late: a busy host, a network) pressed
    less, and its peak is compared as scaled to the previous stroke.  A
    crush gives way at the same or a deeper stroke, so it is never scaled.
    """
    if math.isfinite(previous_stroke_mm) and math.isfinite(stroke_mm) and 0.0 < stroke_mm < previous_stroke_mm:
        peak = peak * previous_stroke_mm / stroke_mm
    return effort_fell(previous_peak, peak, damage.peak_effort_drop, damage.effort_tolerance)


def rest_effort_fell(contact_rest: float, rest: float, damage: DamageSettings) -> bool:
    """Whether the effort (or pad load) at rest fell from its value at contact enough to mean a permanent set."""
    return effort_fell(contact_rest, rest, damage.rest_effort_drop, damage.effort_tolerance)


def check_rest(
    contact: Contact, opening_mm: float, effort: float, damage: DamageSettings, *, opening_check: bool = True
) -> str | None:
    """A sign of permanent set at the rest opening, in words; None when there is none.

    The effort at the rest point must not fall from the contact's rest
    effort (:func:`rest_effort_fell`); with ``opening_check`` the measured
    rest opening (mm) must stay within ``damage.rest_opening_drift_mm`` of contact.
    """
    base = contact.rest_effort
    if rest_effort_fell(base, effort, damage):
        return f"effort at rest fell from {base:.3g} to {effort:.3g}: permanent set"
    if opening_check and math.isfinite(opening_mm):
        drift = opening_mm - contact.opening_mm
        if abs(drift) > damage.rest_opening_drift_mm:
            return f"rest opening drifted by {drift:+.3f} mm from contact: permanent set"
    return None


def confirmed_rest_problem(
    actuator: GuardedActuator, clock: Clock, contact: Contact, opening_mm: float, effort: float,
    damage: DamageSettings,
) -> str | None:
    """:func:`check_rest` of a rest reading, read again after ``damage.recovery_hold_s`` at rest when it fails.

    The jaws are resting at contact; a second failure (the mean of the
    hold's second half) is the problem returned, a recovery returns None.
    """
    problem = check_rest(contact, opening_mm, effort, damage)
    if problem is None or damage.recovery_hold_s <= 0:
        return problem
    opening_mm, effort = settled(settle(actuator, clock, damage.recovery_hold_s))
    again = check_rest(contact, opening_mm, effort, damage)
    return None if again is None else f"{again} (still after a {damage.recovery_hold_s:g} s hold)"

"""Proving a grasp before recommending it: squeezes of growing depth, each checked for damage.

Once the visual windows have measured the object, the grip check presses
past contact in steps of ``step_mm`` (slowly, at ``speed_mm_s``), holds,
returns to contact and rests; after each press the rest effort and rest
opening are compared with those at contact (a drop is a permanent set),
and the press's peak effort with the previous one's (a drop while pressing
deeper is a crush).  It ends when a press reaches ``proof_factor`` times
the lifting effort (proved), when the allowed closing is exhausted
(limited), or at the first sign of damage (the probe then stops and flags
the object fragile).  Its closing-effort pairs are what the grasp decision
reads the recommended closing from.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from palpate.actuators.base import ActuatorState, Clock
from palpate.actuators.limits import GuardedActuator
from palpate.actuators.trace import Trace
from palpate.errors import OperatorStopError
from palpate.policy.loop.contact import Contact, move_to, settle, settled
from palpate.policy.loop.damage import confirmed_rest_problem, crushed
from palpate.policy.loop.errors import DamageKind
from palpate.policy.loop.rig import DamageSettings, GripCheckSettings

__all__ = ["GripCheckResult", "grip_check"]

_log = logging.getLogger(__name__)


@dataclass
class GripCheckResult:
    """The presses of a grip check.

    Attributes
    ----------
    proof_effort : float
        Effort the check aimed at, device unit.
    closing_mm : list of float
        Deepest measured closing past contact of each press, mm.
    peak_effort : list of float
        Peak effort of each press, device unit.
    rest_effort : list of float
        Effort at contact after each press, device unit.
    ended_by : str
        ``"proof"``, ``"limit"``, ``"damage"`` or ``"running"`` (cut short).
    damage_kind : str or None
        ``"permanent_set"`` or ``"crushed"`` when damage was seen.
    damage_reason : str or None
        What was seen, in words.
    trace : Trace
        One row per setpoint, times in s on the rig clock.

    Its JSON form (:meth:`to_plain`) leaves the trace out (it goes to ``grip_check.npz``)
    and adds :attr:`safe_closing_mm`.
    """

    proof_effort: float
    closing_mm: list[float] = field(default_factory=list)
    peak_effort: list[float] = field(default_factory=list)
    rest_effort: list[float] = field(default_factory=list)
    ended_by: str = "running"
    damage_kind: DamageKind | None = None
    damage_reason: str | None = None
    trace: Trace = field(default_factory=Trace)

    @property
    def safe_closing_mm(self) -> float:
        """Largest closing whose press left no damage, mm (0 when the first press already did)."""
        good = self.closing_mm[:-1] if self.damage_kind is not None else self.closing_mm
        return float(max(good)) if good else 0.0

    @property
    def damage_closing_mm(self) -> float | None:
        """Closing of the press after which damage was seen, mm."""
        return self.closing_mm[-1] if self.damage_kind is not None and self.closing_mm else None

    def to_plain(self) -> dict[str, object]:
        """The JSON form: the presses and how the check ended (no trace)."""
        return {
            "proof_effort": self.proof_effort,
            "closing_mm": self.closing_mm,
            "peak_effort": self.peak_effort,
            "rest_effort": self.rest_effort,
            "ended_by": self.ended_by,
            "safe_closing_mm": self.safe_closing_mm,
            "damage_kind": self.damage_kind,
            "damage_reason": self.damage_reason,
        }


def grip_check(
    actuator: GuardedActuator,
    clock: Clock,
    contact: Contact,
    settings: GripCheckSettings,
    damage: DamageSettings,
    *,
    lift_effort: float,
    max_closing_mm: float,
    rate_hz: float,
    stop_requested: Callable[[], bool] = lambda: False,
    result: GripCheckResult | None = None,
) -> GripCheckResult:
    """Press deeper step by step until the proof effort, the closing limit or damage.

    Parameters
    ----------
    actuator : GuardedActuator
        Enabled, resting at contact.
    clock : Clock
    contact : Contact
    settings : GripCheckSettings
    damage : DamageSettings
    lift_effort : float
        Effort needed to lift, device unit; the proof is ``proof_factor`` times it.
    max_closing_mm : float
        Deepest allowed press past contact, mm.
    rate_hz : float
        Setpoint rate, Hz.
    stop_requested : callable
        Polled between presses; True ends the check with :class:`~palpate.errors.OperatorStopError`.
    result : GripCheckResult, optional
        Filled in place (so a caller keeps the presses done before an error).

    Returns
    -------
    GripCheckResult
    """
    proof = settings.proof_factor * lift_effort
    out = result if result is not None else GripCheckResult(proof_effort=proof)
    out.proof_effort = proof
    target = 0.0
    while True:
        if stop_requested():
            raise OperatorStopError("operator stop during the grip check")
        target = min(target + settings.step_mm, max_closing_mm)
        peak = {"effort": -math.inf, "crushed": False, "low": 0}

        def pressing_done(state: ActuatorState) -> bool:
            if not math.isfinite(state.effort):
                return False
            if crushed(peak["effort"], state.effort, damage):
                peak["low"] += 1  # one low reading is noise; a lasting collapse is a crush
                peak["crushed"] = peak["low"] >= damage.confirm_readings
                return peak["crushed"]
            peak["low"] = 0
            peak["effort"] = max(peak["effort"], state.effort)
            return state.effort >= proof

        start = len(out.trace)
        move_to(actuator, clock, contact.opening_mm - target, settings.speed_mm_s, rate_hz,
                until=pressing_done, trace=out.trace)
        if not peak["crushed"]:
            clock.sleep(1.0 / rate_hz)
            held = actuator.read_state()
            actuator.command_opening(max(held.opening_mm, contact.opening_mm - target))
            for state in settle(actuator, clock, settings.hold_s):  # holding, not pressing: no crush test here
                out.trace.append(clock.now(), actuator.last_command_mm, state.t, state.opening_mm, state.effort)
        press = out.trace.since(start)
        closing = float(contact.opening_mm - np.nanmin(press.opening_mm))
        peak_effort = float(np.nanmax(press.effort)) if np.isfinite(press.effort).any() else math.nan
        previous_peak = out.peak_effort[-1] if out.peak_effort else math.nan
        out.closing_mm.append(closing)
        out.peak_effort.append(peak_effort)
        if peak["crushed"] or crushed(previous_peak, peak_effort, damage):  # stop at once: the caller opens the jaws
            out.ended_by, out.damage_kind = "damage", "crushed"
            out.damage_reason = f"effort collapsed while pressing {closing:.2f} mm past contact: crushed"
            return out
        move_to(actuator, clock, contact.opening_mm, settings.speed_mm_s, rate_hz, trace=out.trace)
        rest_opening, rest_effort = settled(settle(actuator, clock, settings.rest_s))
        out.rest_effort.append(rest_effort)
        problem = confirmed_rest_problem(actuator, clock, contact, rest_opening, rest_effort, damage)
        if problem is not None:
            out.ended_by, out.damage_kind = "damage", "permanent_set"
            out.damage_reason = f"{problem} after pressing {closing:.2f} mm past contact"
            return out
        if math.isfinite(peak_effort) and peak_effort >= proof:
            out.ended_by = "proof"
            return out
        if target >= max_closing_mm - 1e-9:
            out.ended_by = "limit"
            return out

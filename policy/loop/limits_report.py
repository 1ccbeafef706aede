"""The limits report of a run: what the guard clamped, what tripped, what went beyond a limit, with the readings.

:func:`limits_report` reads the guarded actuator's own log (every reading
passed it: :attr:`~palpate.actuators.limits.GuardedActuator.trips`,
:attr:`~palpate.actuators.limits.GuardedActuator.exceedances`,
:attr:`~palpate.actuators.limits.GuardedActuator.extremes`) and the run's
traces, and returns a :class:`LimitsReport` whose ``respected`` is derived,
never given: it is false whenever anything tripped or went beyond a limit.

Units: openings and squeeze depths in mm, speeds in mm/s, time in s on the
actuator's clock, effort in ``effort_unit``.

:func:`dry_run_lines` says, before a dry run, which numbers are the rig
file's own (its limits in its units) and which come from the simulated
world the dry run runs in (the object, and the mock gripper's efforts in N).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from palpate.actuators.limits import GuardedActuator, LimitEvent, SafetyLimits
from palpate.actuators.trace import Trace

__all__ = ["LimitsReport", "limits_report", "dry_run_lines"]


@dataclass(frozen=True)
class LimitsReport:
    """The measured openings, efforts and speeds of a run against the safety limits.

    Attributes
    ----------
    respected : bool
        Derived on construction: True only when nothing tripped, nothing
        went beyond a limit and no event was dropped (it cannot be given).
    samples : int
        Trace rows checked.
    readings : int
        Readings the guard checked (every phase, the safe open included).
    lowest_opening_mm, highest_opening_mm : float
        Extremes of the measured opening, mm (NaN: none measured).
    largest_effort : float
        Largest measured effort, ``effort_unit`` (NaN: none measured); a
        reading that tripped counts.
    effort_unit : str
    deepest_squeeze_mm : float
        Deepest measured squeeze below contact, mm (NaN: no contact).
    fastest_speed_mm_s : float
        Largest measured opening rate, mm/s, over spans of at least
        ``limits.rate_horizon_s`` (NaN: not measured).
    commands_clamped : int
        Commands the guarded actuator had to clamp.
    largest_clamp_mm : float
        Largest difference between a command asked for and the one sent, mm (0: none clamped).
    trips : list of LimitEvent
        Each reading that tripped the guard: time, kind, reading, limit.
    exceedances : list of LimitEvent
        Each episode of readings beyond a limit that did not trip (opening,
        effort, speed, squeeze depth), with its worst reading.
    events_dropped : int
        Trips and episodes beyond the guard's log size (counted, not kept).
    violations : list of str
        Each trip and exceedance in words.
    """

    respected: bool = field(init=False, default=True)
    samples: int = 0
    readings: int = 0
    lowest_opening_mm: float = math.nan
    highest_opening_mm: float = math.nan
    largest_effort: float = math.nan
    effort_unit: str = "N"
    deepest_squeeze_mm: float = math.nan
    fastest_speed_mm_s: float = math.nan
    commands_clamped: int = 0
    largest_clamp_mm: float = 0.0
    trips: list[LimitEvent] = field(default_factory=list)
    exceedances: list[LimitEvent] = field(default_factory=list)
    events_dropped: int = 0
    violations: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        clean = not (self.trips or self.exceedances or self.violations or self.events_dropped)
        object.__setattr__(self, "respected", clean)


def _lowest(*values: float) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return min(finite) if finite else math.nan


def _highest(*values: float) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return max(finite) if finite else math.nan


def _from_traces(data: Trace, limits: SafetyLimits, contact_mm: float | None) -> list[LimitEvent]:
    """Trace rows beyond a limit, one event per kind at its worst row (a check on the guard's own log)."""
    events = []
    margin = limits.fault_margin_mm
    t, opening, effort = data.state_t_s, data.opening_mm, data.effort

    def worst(values: np.ndarray, kind: str, limit: float, threshold: float, unit: str, above: bool,
              words: str) -> None:
        with np.errstate(invalid="ignore"):
            beyond = values > threshold if above else values < threshold
        if not beyond.any():
            return
        index = int(np.nanargmax(np.where(beyond, values if above else -values, -np.inf)))
        events.append(LimitEvent(float(t[index]), kind, float(values[index]), limit, threshold, unit, False,
                                 int(beyond.sum()), f"{words} {float(values[index]):.3f} {unit} (trace)"))

    if limits.min_opening_mm is not None:
        worst(opening, "opening", limits.min_opening_mm, limits.min_opening_mm - margin, "mm", False,
              f"measured opening below the window minimum {limits.min_opening_mm:g} mm:")
    if limits.max_opening_mm is not None:
        worst(opening, "opening", limits.max_opening_mm, limits.max_opening_mm + margin, "mm", True,
              f"measured opening above the window maximum {limits.max_opening_mm:g} mm:")
    if limits.max_effort is not None:
        worst(effort, "effort", limits.max_effort, limits.max_effort, limits.effort_unit, True,
              f"measured effort above the limit {limits.max_effort:g} {limits.effort_unit}:")
    if contact_mm is not None and limits.max_amplitude_mm is not None:
        worst(contact_mm - opening, "squeeze", limits.max_amplitude_mm, limits.max_amplitude_mm + margin, "mm", True,
              f"measured squeeze below contact beyond {limits.max_amplitude_mm:g} mm:")
    return events


def _words(event: LimitEvent) -> str:
    what = "trip" if event.tripped else "exceedance"
    count = f", {event.readings} readings" if event.readings > 1 else ""
    return f"{what} at t={event.t_s:.3f} s: {event.message}{count}"


def limits_report(actuator: GuardedActuator, contact_mm: float | None, traces: Sequence[Trace]) -> LimitsReport:
    """The limits report of a run from the guard's log and the run's traces.

    Parameters
    ----------
    actuator : GuardedActuator
        The run's guarded gripper (its trips, exceedances, extremes and clamps).
    contact_mm : float or None
        Contact opening, mm (None: no contact was found; no squeeze depth).
    traces : sequence of Trace
        Every phase's trace; rows beyond a limit of a kind the guard did not
        log are added as exceedances (the guard sees every reading, so this
        is a cross-check).

    Returns
    -------
    LimitsReport
    """
    lim = actuator.limits
    data = Trace.concatenate(list(traces))
    seen = actuator.extremes
    trips = [dataclasses.replace(e) for e in actuator.trips]
    exceedances = [dataclasses.replace(e) for e in actuator.exceedances]
    lowest, highest, strongest = seen.lowest_opening_mm, seen.highest_opening_mm, seen.largest_effort
    if len(data):
        logged = {e.kind for e in trips + exceedances}
        exceedances += [e for e in _from_traces(data, lim, contact_mm) if e.kind not in logged]
        opening, effort = data.opening_mm, data.effort
        opening, effort = opening[np.isfinite(opening)], effort[np.isfinite(effort)]
        if opening.size:
            lowest = _lowest(lowest, float(opening.min()))
            highest = _highest(highest, float(opening.max()))
        if effort.size:
            strongest = _highest(strongest, float(effort.max()))
    deepest = contact_mm - lowest if contact_mm is not None and math.isfinite(lowest) else math.nan
    return LimitsReport(
        samples=len(data),
        readings=seen.readings,
        lowest_opening_mm=lowest,
        highest_opening_mm=highest,
        largest_effort=strongest,
        effort_unit=lim.effort_unit,
        deepest_squeeze_mm=deepest,
        fastest_speed_mm_s=seen.fastest_speed_mm_s,
        commands_clamped=actuator.clamp_count,
        largest_clamp_mm=actuator.largest_clamp_mm,
        trips=trips,
        exceedances=exceedances,
        events_dropped=actuator.events_dropped,
        violations=[_words(e) for e in trips + exceedances]
        + ([f"{actuator.events_dropped} further events not kept"] if actuator.events_dropped else []),
    )


# --------------------------------------------------------------------------- what a dry run uses


def _own_gripper_line(own: Any) -> str | None:
    """The rig file's gripper range and effort cap in its own units, as far as its driver's config says them."""
    settings = own.actuator.settings
    parts = []
    window = getattr(settings, "opening_window_mm", None)
    if window is not None:
        parts.append(f"opening range {window[0]:g}..{window[1]:g} mm (opening_window_mm)")
    cap = getattr(settings, "effort_cap", None)
    if cap is not None and getattr(cap, "value", None) is not None:
        parts.append(f"effort cap {cap.value:g} {cap.unit} ({cap.key}: {cap.note})" if cap.note
                     else f"effort cap {cap.value:g} {cap.unit} ({cap.key})")
    if not parts:
        return None
    return f"  gripper {own.actuator.driver}: " + "; ".join(parts)


def dry_run_lines(own: Any, simulated: Any, *, source: str) -> list[str]:
    """What a dry run takes from the rig file and what from the mock world, in words with units.

    Parameters
    ----------
    own : RigConfig
        The rig file as loaded (its limits in its own effort unit, e.g. mA).
    simulated : RigConfig
        What the dry run runs (:func:`palpate.policy.cli.cmd_probe.dry_run_config`):
        the mock gripper, camera and clock with the file's limits and motion.
    source : str
        Where the rig file is, for the first line.

    Returns
    -------
    list of str
        Lines for the terminal: the file's limits and gripper settings with
        their units, then the numbers that come from the simulated world
        (the object, the mock's efforts in N and its decision rules when the
        file's efforts are in another unit).
    """
    unit, sim_unit = own.limits.effort_unit, simulated.limits.effort_unit
    scene = simulated.camera.settings
    lines = [
        f"dry run of rig {own.name} ({source}) on the mock rig: a simulated gripper, camera and clock; nothing "
        "real moves",
        f"from your rig file (every command is checked against these, in its units; efforts in {unit}):",
        *(f"  {line}" for line in own.limits.describe()),
    ]
    gripper = _own_gripper_line(own)
    if gripper is not None:
        lines.append(gripper)
    contact, window = own.probe.contact, own.probe.window
    period = f"{window.period_frames:g} frames" if window.period_frames is not None else f"{window.period_s:g} s"
    lines.append(f"  motion: contact search at {contact.close_speed_mm_s:g} mm/s, squeezes "
                 f"{own.probe.ramp.amplitude_start_mm:g}..{own.probe.ramp.amplitude_max_mm:g} mm deep, "
                 f"{window.cycles} cycles of {period} at {own.camera.fps:g} Hz")
    lines.append(f"  efforts: contact when effort rises {contact.effort_threshold:g} {unit}, lifting needs "
                 f"{own.decision.lift_effort:g} {unit}")
    lines.append("from the mock world (simulated, not your rig):")
    obj = getattr(scene, "object", None)
    size = getattr(getattr(scene, "scene", None), "size", None)
    camera = f"synthetic camera {size[0]}x{size[1]} px" if size is not None else "synthetic camera"
    lines.append(f"  object {obj} (a simulated object of the catalogue), {camera}, {simulated.clock} clock")
    if unit == sim_unit:
        lines.append(f"  the mock gripper's efforts are in {sim_unit} like your file's: your effort limits, "
                     "thresholds and decision rules are used as they are")
    else:
        lines.append(
            f"  the mock gripper measures effort in {sim_unit}, not {unit}: during the dry run the effort numbers "
            f"are the mock's: max effort {simulated.limits.max_effort:g} {sim_unit}, contact when effort rises "
            f"{simulated.probe.contact.effort_threshold:g} {sim_unit}, lifting needs "
            f"{simulated.decision.lift_effort:g} {sim_unit}, and its decision rules; the forces, efforts and "
            f"stiffness a dry run reports are the simulated object's, in {sim_unit}")
    return lines

"""Rig setup of a Dynamixel gripper: measure its jaw map and its effort in N, write a calibrated rig file.

:func:`run_calibration` is ``palpate calibrate`` without the terminal.  It
asks its questions through an *operator* (a callable that gets a
:class:`Question` and returns the answer as text: the command line reads
stdin, a test answers from the emulator's truth, :func:`scripted` answers
from a list) and tells what it does through ``say``.  The steps:

1. **Closed stop**, then **open stop**: ``hand`` -- torque off, the
   operator moves the jaws to the stop by hand; ``auto`` -- the jaws close
   (then open) slowly under a low Goal Current (``STOP_CURRENT_FRACTION`` of
   the configured cap) until they stall.  The operator types the opening
   measured there (calipers; 0 when the jaws touch).
2. **Points**: the jaws go to ``points`` positions evenly spaced in ticks
   between the stops; at each the operator types the opening measured with
   calipers.  Stops and points make the monotone ``opening_map``.
3. **Effort** (optional): against a reference -- a spring of known
   stiffness (N/mm, the operator types how much it is squeezed), a known
   weight (kg, hung so that closing lifts it: the Goal Current is raised
   until the jaws lift it), or a force gauge (the operator types its
   reading in N) -- the jaws close on the spring or gauge at each commanded
   current until they stall; the measured current (mA) and the reference
   force (N) give ``effort_n_per_ma`` (least squares through the origin, or
   with ``effort_offset_n`` when asked and two currents or more were measured).

Every command goes through :class:`~palpate.actuators.limits.GuardedActuator`
(the calibration's own limits: the rig's, with the window widened to the
search range of the stops, effort in mA) behind the graded stop's
:class:`~palpate.policy.loop.shutdown.MotionFence`; on every way out -- an
answer that ends the session, a device fault, Ctrl+C -- the jaws open and
torque goes off (:func:`~palpate.policy.loop.rig.release_safely`, once).
Only then is the calibrated copy of the rig file written: the original is
never overwritten unless ``out_path`` names it; the copy carries the date
and every measured point (``actuator.dynamixel.calibration``), its effort
settings (limits, contact threshold, damage tolerance, lifting effort) in N
when effort was calibrated, and it is validated by loading it back.

Units: openings in mm, positions in ticks, current in mA, force in N, time in s.
"""

from __future__ import annotations

import collections
import dataclasses
import datetime
import logging
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from palpate import drivers
from palpate.actuators.base import ActuatorState, Clock, DeviceFaultError
from palpate.actuators.dynamixel_config import CalibrationRecord, DynamixelConfig
from palpate.actuators.jaw_map import JawMap, OpeningMap
from palpate.actuators.limits import GuardedActuator, SafetyLimits
from palpate.atomic import atomic_write_text
from palpate.config import ConfigError, parse_override
from palpate.errors import OperatorStopError, UserError
from palpate.policy.loop.rig import RigConfig, build_clock, load_rig_config, parse_rig_config, release_safely
from palpate.policy.loop.shipped_rigs import rig_path
from palpate.policy.loop.shutdown import AttachedRun, FencedActuator, MotionFence, OnceRelease, StopRequest

__all__ = [
    "Question",
    "Operator",
    "scripted",
    "CalibrationResult",
    "GripperSession",
    "open_gripper",
    "run_calibration",
    "effort_fit",
    "calibrated_document",
    "STANDARD_GRAVITY",
    "RELEASE_INSET_MM",
]

_log = logging.getLogger(__name__)

#: a squeeze that ends this close to the closed stop (ticks) squeezed no reference
STOP_CLEARANCE_TICKS = 10.0
#: the jaws are left this far inside the widest opening of the window, mm: a reading a tick beyond the
#: window would make the next enable refuse to start
RELEASE_INSET_MM = 0.5
#: m/s^2, for a reference weight in kg
STANDARD_GRAVITY = 9.80665
#: Goal Current while seeking the stops and moving to the points, as a fraction of the configured cap:
#: enough to move free jaws, too little to hurt a finger or the linkage at a stall
STOP_CURRENT_FRACTION = 0.25
#: a stall on a stop: the current has risen to this fraction of the Goal Current ...
STALL_CURRENT_FRACTION = 0.5
#: ... and the horn has moved at most STALL_TOLERANCE_TICKS over STALL_WINDOW_S
STALL_WINDOW_S = 0.3
STALL_TOLERANCE_TICKS = 2.0
#: how far past the rig file's stops (fraction of its stroke) the automatic search may go
STOP_SEARCH_MARGIN = 0.15
#: speed of every calibration move in mm/s (of the rig file's own map): slow enough to stall gently
CALIBRATION_SPEED_MM_S = 5.0
#: setpoints per second of the calibration moves
RATE_HZ = 50.0
#: s the jaws rest before a measurement is read
SETTLE_S = 0.3
#: intermediate points of the map, by default
DEFAULT_POINTS = 5
#: times a question is asked again after an answer that does not fit
ASK_ATTEMPTS = 3
#: the weight reference: Goal Current steps (fraction of the cap) and the closing that counts as lifting, mm
LIFT_STEP_FRACTION = 0.02
LIFT_MOVE_MM = 1.0
#: efforts written into the calibrated file are rounded to this many significant digits
EFFORT_DIGITS = 4

Reference = Literal["spring", "weight", "gauge", "skip"]


@dataclass(frozen=True)
class Question:
    """One question to the operator.

    Attributes
    ----------
    key : str
        What is asked, for a script: ``closed_ready``, ``closed_mm``, ``open_ready``,
        ``open_mm``, ``point_mm``, ``reference``, ``spring_n_per_mm``, ``weight_kg``,
        ``effort_currents_ma``, ``reference_ready``, ``spring_compression_mm``, ``gauge_n``.
    text : str
        The prompt as the terminal shows it.
    default : str or None
        The answer an empty line means (None: an answer is needed).
    index : int
        The point or effort measurement this question belongs to (0-based; 0 otherwise).
    """

    key: str
    text: str
    default: str | None = None
    index: int = 0


#: answers a :class:`Question` with text
Operator = Callable[[Question], str]


def scripted(answers: Iterable[str]) -> Operator:
    """An operator that gives ``answers`` in order (an empty string takes the question's default).

    Raises
    ------
    UserError
        When a question comes after the last answer (naming it).
    """
    queue = collections.deque(answers)

    def answer(question: Question) -> str:
        if not queue:
            raise UserError(f"calibration: no answer left for the question {question.key!r} ({question.text})")
        return queue.popleft()

    return answer


@dataclass
class CalibrationResult:
    """What a calibration measured and wrote.

    Attributes
    ----------
    out_path : Path
        The calibrated rig file.
    config : RigConfig
        That file, loaded back.
    points : list of (ticks, mm)
        The measured points of the opening map, stops included, in tick order.
    opening_map : JawMap
        The map through them.
    effort_n_per_ma : float or None
        N per mA of squeezing current (None: effort not calibrated).
    effort_offset_n : float
        N at 0 mA (0 unless the offset was fitted).
    effort_points : list of (mA, N)
        Measured current and reference force of each effort measurement.
    effort_rms_n : float or None
        RMS residual of the effort fit, N.
    safe_state : list of str
        Steps of the release that failed (empty: jaws opened, torque off).
    """

    out_path: Path
    config: RigConfig
    points: list[tuple[float, float]]
    opening_map: JawMap
    effort_n_per_ma: float | None = None
    effort_offset_n: float = 0.0
    effort_points: list[tuple[float, float]] = field(default_factory=list)
    effort_rms_n: float | None = None
    safe_state: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- the session


@dataclass
class GripperSession:
    """A gripper behind its limiter and the graded stop's fence, released once on the way out.

    Attributes
    ----------
    driver : Actuator
        The driver itself (for its own methods, e.g. ``read_ticks``).
    guard : GuardedActuator
        Every command and reading passes it.
    motion : FencedActuator
        The guard behind the :class:`MotionFence` (what the session uses).
    clock : Clock
    stop : StopRequest
    release : OnceRelease
        Opens to ``open_to_mm`` (or wider) and turns torque off, once.
    open_to_mm : float or None
        Where the release opens to, mm (None: the guard's last command).
    """

    driver: Any
    guard: GuardedActuator
    motion: FencedActuator
    clock: Clock
    stop: StopRequest
    release: OnceRelease = field(init=False)
    open_to_mm: float | None = None

    def __post_init__(self) -> None:
        self.release = OnceRelease(lambda: release_safely(self.guard, opening_mm=self.open_to_mm,
                                                          log_as=f"{self.guard.name} session"))

    def attached(self) -> AttachedRun:
        """What the shutdown guard needs to release this session."""
        return AttachedRun(self.motion.fence, self.release)

    def check_stop(self) -> None:
        """Raise OperatorStopError once the operator asked to stop."""
        if self.stop.requested:
            raise OperatorStopError(f"operator stop ({self.stop.describe()})")

    def sleep(self, seconds: float) -> None:
        self.check_stop()
        self.clock.sleep(seconds)


def open_gripper(cfg: RigConfig, *, settings: Any = None, limits: SafetyLimits | None = None,
                 clock: Clock | None = None, stop: StopRequest | None = None) -> GripperSession:
    """Build (not connect) a rig's gripper by its registered driver, behind its limits and a fence.

    Parameters
    ----------
    cfg : RigConfig
    settings : driver config, optional
        Instead of the rig's ``actuator.<driver>`` section.
    limits : SafetyLimits, optional
        Instead of the rig's limits.
    clock : Clock, optional
        Default: the rig's registered clock.
    stop : StopRequest, optional
    """
    clock = build_clock(cfg.clock) if clock is None else clock
    context = drivers.BuildContext(rig=cfg, clock=clock)
    driver = drivers.build("actuator", cfg.actuator.driver,
                           cfg.actuator.settings if settings is None else settings, context)
    guard = GuardedActuator(driver, cfg.limits if limits is None else limits, clock)
    stop = StopRequest() if stop is None else stop
    return GripperSession(driver, guard, FencedActuator(guard, MotionFence(stop)), clock, stop)


def _move(session: GripperSession, target_mm: float, speed_mm_s: float, *,
          until: Callable[[ActuatorState, list[tuple[float, float]]], bool] | None = None,
          timeout_s: float = 2.0, tolerance_mm: float = 0.1) -> tuple[ActuatorState, bool]:
    """Ramp the command to ``target_mm`` (through the limiter) until the jaws are there or ``until`` says so.

    ``until(state, recent)`` gets the newest reading and ``(t, opening_mm)``
    of the last ``STALL_WINDOW_S``.  Returns the last reading and whether
    ``until`` (or, without it, the arrival) ended the move; False after
    ``timeout_s`` past the ramp's end (the caller judges).
    """
    motion, clock = session.motion, session.clock
    state = motion.read_state()
    command = motion.last_command_mm if motion.last_command_mm is not None else state.opening_mm
    # bounded even when the loop runs slower than RATE_HZ (a busy host): the ramp follows the clock
    give_up = clock.now() + 10.0 * abs(target_mm - command) / speed_mm_s + 10.0 * timeout_s
    ramp_done: float | None = None
    last = clock.now()
    recent: collections.deque[tuple[float, float]] = collections.deque()
    while True:
        session.sleep(1.0 / RATE_HZ)
        now = clock.now()
        if command != target_mm:  # within the limiter's reach, so that it never needs to clamp
            step = 0.95 * min(speed_mm_s * min(now - last, 2.0 / RATE_HZ), motion.limits.max_move(now - last))
            remaining = target_mm - command
            command = target_mm if abs(remaining) <= step else command + math.copysign(step, remaining)
            motion.command_opening(command)
            command = motion.last_command_mm  # what the limiter sent
        last = now
        if command == target_mm and ramp_done is None:
            ramp_done = now
        state = motion.read_state()
        recent.append((state.t, state.opening_mm))
        while recent and state.t - recent[0][0] > STALL_WINDOW_S:
            recent.popleft()
        if until is not None and until(state, list(recent)):
            return state, True
        if until is None and command == target_mm and abs(state.opening_mm - target_mm) <= tolerance_mm:
            return state, True
        if (ramp_done is not None and clock.now() > ramp_done + timeout_s) or clock.now() > give_up:
            return state, False


def _hold(session: GripperSession, seconds: float = SETTLE_S) -> list[ActuatorState]:
    readings = [session.motion.read_state()]
    for _ in range(max(1, int(round(seconds * RATE_HZ)))):
        session.sleep(1.0 / RATE_HZ)
        readings.append(session.motion.read_state())
    return readings


def _mean_ticks(session: GripperSession, reads: int = 5) -> float:
    """Mean Present Position over the servos and ``reads`` readings, ticks."""
    values = []
    for _ in range(reads):
        with session.motion.fence.call():
            ticks = session.driver.read_ticks()
        values.extend(ticks.values())
    return float(np.mean(values))


# --------------------------------------------------------------------------- asking


class _Asker:
    def __init__(self, operator: Operator, say: Callable[[str], None]) -> None:
        self.operator = operator
        self.say = say

    def text(self, question: Question) -> str:
        answer = self.operator(question).strip()
        if not answer and question.default is not None:
            answer = question.default
        return answer

    def number(self, question: Question, *, low: float = -math.inf, high: float = math.inf,
               inclusive: bool = True) -> float:
        """A finite number within (low, high) (or [low, high]); asked again up to ASK_ATTEMPTS times."""
        for attempt in range(ASK_ATTEMPTS):
            answer = self.text(question)
            try:
                value = float(answer)
            except ValueError:
                problem = f"{answer!r} is not a number"
            else:
                inside = low <= value <= high if inclusive else low < value < high
                if math.isfinite(value) and inside:
                    return value
                bounds = f"[{low:g}, {high:g}]" if inclusive else f"({low:g}, {high:g})"
                problem = f"{value:g} is outside {bounds}"
            if attempt + 1 < ASK_ATTEMPTS:
                self.say(f"  {problem}; again please")
        raise UserError(f"calibration: {question.key}: {problem} (asked {ASK_ATTEMPTS} times)")

    def numbers(self, question: Question, *, low: float, high: float) -> list[float]:
        for attempt in range(ASK_ATTEMPTS):
            answer = self.text(question)
            try:
                values = [float(v) for v in answer.replace(",", " ").split()]
            except ValueError:
                problem = f"{answer!r} is not a list of numbers"
            else:
                if values and all(math.isfinite(v) and low < v <= high for v in values):
                    return values
                problem = f"{answer!r}: give one or more values in ({low:g}, {high:g}]"
            if attempt + 1 < ASK_ATTEMPTS:
                self.say(f"  {problem}; again please")
        raise UserError(f"calibration: {question.key}: {problem} (asked {ASK_ATTEMPTS} times)")

    def choice(self, question: Question, choices: Sequence[str]) -> str:
        for attempt in range(ASK_ATTEMPTS):
            answer = self.text(question).lower()
            matches = [c for c in choices if c.startswith(answer)] if answer else []
            if len(matches) == 1:
                return matches[0]
            if attempt + 1 < ASK_ATTEMPTS:
                self.say(f"  answer one of {', '.join(choices)}")
        raise UserError(f"calibration: {question.key}: answer one of {', '.join(choices)}")


# --------------------------------------------------------------------------- the procedure


def _stop_guesses(settings: DynamixelConfig) -> tuple[float, float]:
    """(closed, open) opening in mm of the rig file's own calibration, where the search for the stops starts."""
    conversion = settings.conversion()
    if isinstance(conversion, JawMap):
        return conversion.mm_span
    low, high = settings.opening_window_mm
    closed = settings.closed_mm if settings.ticks_closed is not None else min(settings.closed_mm, low)
    opened = settings.open_mm if settings.open_mm is not None else high
    return closed, max(opened, high)


def _position_range(cfg: RigConfig, settings: DynamixelConfig, clock: Clock) -> tuple[str, tuple[int, int]]:
    """Connect once (torque untouched) to learn the model and its Goal Position range."""
    session = open_gripper(cfg, settings=settings, clock=clock)
    try:
        info = session.driver.connect()
        specs = session.driver.specs
        lows = [s.position_range[0] for s in specs.values()]
        highs = [s.position_range[1] for s in specs.values()]
        return f"{info.model} firmware {info.firmware}", (max(lows), min(highs))
    finally:
        session.driver.close()


def _session_shift(settings: DynamixelConfig, position_range: tuple[int, int]) -> float:
    """mm added to the rig file's map in the session, so that the stop search stays at openings >= 0.

    The stops may lie beyond the file's typed-in guesses, which the file's
    map may put below 0 mm; the limits take no negative opening.
    """
    closed, opened = _stop_guesses(settings)
    ends = sorted(settings.conversion().to_mm(t) for t in position_range)
    low = max(closed - STOP_SEARCH_MARGIN * (opened - closed), ends[0])
    return max(0.0, -low)


def _shifted(settings: DynamixelConfig, shift: float) -> DynamixelConfig:
    """The same servo settings with every opening of the map ``shift`` mm larger."""
    if shift == 0.0:
        return settings
    if settings.opening_map is not None:
        return dataclasses.replace(settings, opening_map=tuple((t, mm + shift) for t, mm in settings.opening_map))
    if settings.mm_per_tick is not None:
        return dataclasses.replace(settings, offset_mm=settings.offset_mm + shift)  # type: ignore[operator]
    return dataclasses.replace(settings, closed_mm=settings.closed_mm + shift,
                               open_mm=settings.open_mm + shift)  # type: ignore[operator]


def _calibration_setup(cfg: RigConfig, settings: DynamixelConfig, position_range: tuple[int, int],
                       speed_mm_s: float) -> tuple[DynamixelConfig, SafetyLimits]:
    """The driver settings and limits of the calibration session: window widened to the stop search, mA."""
    source = settings.conversion()
    closed, opened = _stop_guesses(settings)
    margin = STOP_SEARCH_MARGIN * (opened - closed)
    ends = sorted(source.to_mm(t) for t in position_range)
    shift = _session_shift(settings, position_range)
    low = max(closed - margin, ends[0]) + shift
    high = min(opened + margin, ends[1]) + shift
    cap_ma = settings.goal_current_ma or settings.current_limit_ma
    session_settings = dataclasses.replace(
        _shifted(settings, shift), opening_window_mm=(low, high), effort_n_per_ma=None, effort_offset_n=0.0,
        calibration=None, goal_current_ma=cap_ma if settings.operating_mode == 5 else settings.goal_current_ma,
    )
    lim = cfg.limits
    speed_limit = max(speed_mm_s, lim.max_speed_mm_s or speed_mm_s)
    limits = SafetyLimits(min_opening_mm=low, max_opening_mm=high, max_amplitude_mm=None,
                          max_speed_mm_s=speed_limit, max_effort=settings.current_limit_ma, effort_unit="mA",
                          max_step_mm=lim.max_step_mm, fault_margin_mm=lim.fault_margin_mm)
    return session_settings, limits


class _Calibration:
    """One calibration session (see :func:`run_calibration`)."""

    def __init__(self, session: GripperSession, settings: DynamixelConfig, asker: _Asker,
                 speed_mm_s: float) -> None:
        self.session = session
        self.settings = settings
        self.map: OpeningMap = settings.conversion()  # the session's own (the rig file's) map
        self.ask = asker
        self.say = asker.say
        self.speed = speed_mm_s
        self.cap_ma = settings.goal_current_ma or settings.current_limit_ma
        self.search_ma = STOP_CURRENT_FRACTION * self.cap_ma
        self.window = settings.opening_window_mm
        self.closed_ticks: float | None = None  # once measured

    # -- stops ----------------------------------------------------------------------
    def stop_by_hand(self, which: str, default_mm: float) -> tuple[float, float]:
        self.ask.text(Question(f"{which}_ready", f"Torque is off. Move the jaws by hand to the {which} stop "
                               f"({'fully closed' if which == 'closed' else 'fully open'}), then press Enter",
                               default=""))
        self.session.check_stop()
        ticks = _mean_ticks(self.session)
        return ticks, self.measured_stop(which, ticks, default_mm)

    def stop_by_stall(self, which: str, default_mm: float) -> tuple[float, float]:
        motion = self.session.motion
        self.session.check_stop()
        target = self.window[0] if which == "closed" else self.window[1]
        self.say(f"{'Closing' if which == 'closed' else 'Opening'} slowly under {self.search_ma:.0f} mA "
                 f"until the jaws stall at the {which} stop ...")
        threshold = STALL_CURRENT_FRACTION * self.search_ma
        tolerance_mm = abs(self.map.to_mm(STALL_TOLERANCE_TICKS) - self.map.to_mm(0.0))

        def stalled(state: ActuatorState, recent: list[tuple[float, float]]) -> bool:
            if len(recent) < 2 or recent[-1][0] - recent[0][0] < STALL_WINDOW_S * 0.9:
                return False
            openings = [o for _, o in recent]
            if max(openings) - min(openings) > tolerance_mm:
                return False
            at_end = motion.last_command_mm == target and abs(state.opening_mm - target) <= 2 * tolerance_mm
            return abs(state.effort) >= threshold or at_end

        state, found = _move(self.session, target, self.speed, until=stalled, timeout_s=1.0)
        if not found:
            raise UserError(f"calibration: no {which} stop found up to {target:.1f} mm of the rig file's map "
                            f"(the jaws are at {state.opening_mm:.1f} mm): check ticks_{which} in the rig file "
                            "or use --closed-stop hand")
        ticks = _mean_ticks(self.session)
        self.say(f"  {which} stop at {ticks:.1f} ticks")
        measured = self.measured_stop(which, ticks, default_mm)
        # back off the stop: hold where the jaws are (the command may have run ahead of them)
        _move(self.session, self.map.to_mm(ticks), self.speed, timeout_s=0.5)
        return ticks, measured

    def measured_stop(self, which: str, ticks: float, default_mm: float) -> float:
        return self.ask.number(Question(f"{which}_mm", f"Opening at the {which} stop, measured with calipers (mm)",
                                        default=f"{default_mm:g}"), low=0.0, high=1000.0)

    # -- points ---------------------------------------------------------------------
    def points(self, closed: tuple[float, float], opened: tuple[float, float], count: int) -> list[tuple[float, float]]:
        measured = [closed]
        for i in range(count):
            self.session.check_stop()
            fraction = (i + 1) / (count + 1)
            goal = closed[0] + fraction * (opened[0] - closed[0])
            _move(self.session, self.map.to_mm(goal), self.speed)
            _hold(self.session)
            ticks = _mean_ticks(self.session)
            low_mm = measured[-1][1]
            mm = self.ask.number(
                Question("point_mm", f"Point {i + 1} of {count} ({ticks:.0f} ticks): opening measured with calipers "
                         f"(mm, between {min(low_mm, opened[1]):g} and {max(low_mm, opened[1]):g})", index=i),
                low=min(low_mm, opened[1]), high=max(low_mm, opened[1]), inclusive=False)
            measured.append((ticks, mm))
        measured.append(opened)
        return sorted(measured)

    # -- effort ---------------------------------------------------------------------
    def effort(self, reference: str, open_mm: float) -> tuple[str, list[tuple[float, float]]]:
        """Measure (mA, N) pairs against the reference; returns the reference in words and the pairs."""
        ask = self.ask
        if reference == "spring":
            k = ask.number(Question("spring_n_per_mm", "Spring stiffness (N/mm)"), low=0.0, high=1e6, inclusive=False)
            words = f"spring {k:g} N/mm"
        elif reference == "weight":
            kg = ask.number(Question("weight_kg", "Mass of the weight (kg)"), low=0.0, high=1e3, inclusive=False)
            words = f"weight {kg:g} kg"
        else:
            words = "force gauge"
        pairs: list[tuple[float, float]] = []
        if reference == "weight":
            pairs.append(self.lift_point(kg * STANDARD_GRAVITY, open_mm))
            return words, pairs
        default = f"{0.4 * self.cap_ma:.0f}, {0.8 * self.cap_ma:.0f}"
        currents = ask.numbers(Question("effort_currents_ma", f"Goal currents to squeeze at (mA, up to "
                                        f"{self.cap_ma:g})", default=default), low=0.0, high=self.cap_ma)
        for i, current in enumerate(currents):
            self.session.check_stop()
            _move(self.session, open_mm, self.speed)
            ask.text(Question("reference_ready", f"Measurement {i + 1} of {len(currents)}: put the "
                              f"{'spring' if reference == 'spring' else 'force gauge'} between the jaws, "
                              "then press Enter", default="", index=i))
            written = self.set_current(current)
            self.say(f"  squeezing at {written:.0f} mA until the jaws stall ...")
            squeezed = self.squeeze(written)
            if reference == "spring":
                compression = ask.number(Question("spring_compression_mm", "How much is the spring squeezed now "
                                                  "(free length minus present length, mm)", index=i),
                                         low=0.0, high=1000.0, inclusive=False)
                force = k * compression
            else:
                force = ask.number(Question("gauge_n", "Force gauge reading (N)", index=i), low=0.0, high=1e5,
                                   inclusive=False)
            pairs.append((squeezed, force))
            self.say(f"  {squeezed:.1f} mA <-> {force:.3g} N")
            self.set_current(self.search_ma)
            _move(self.session, open_mm, self.speed)
        return words, pairs

    def set_current(self, current_ma: float) -> float:
        with self.session.motion.fence.call():
            return float(self.session.driver.set_goal_current_ma(current_ma))

    def squeeze(self, current_ma: float) -> float:
        """Close on the reference until the jaws stall under ``current_ma``; the mean squeezing current there, mA."""
        tolerance_mm = abs(self.map.to_mm(STALL_TOLERANCE_TICKS) - self.map.to_mm(0.0))

        def stalled(state: ActuatorState, recent: list[tuple[float, float]]) -> bool:
            if len(recent) < 2 or recent[-1][0] - recent[0][0] < STALL_WINDOW_S * 0.9:
                return False
            openings = [o for _, o in recent]
            return max(openings) - min(openings) <= tolerance_mm and state.effort >= STALL_CURRENT_FRACTION * current_ma

        state, found = _move(self.session, self.window[0], self.speed, until=stalled, timeout_s=1.0)
        at_stop = self.closed_ticks is not None and abs(_mean_ticks(self.session) - self.closed_ticks) <= \
            STOP_CLEARANCE_TICKS
        if not found or at_stop:
            raise UserError(f"calibration: the jaws closed to {state.opening_mm:.1f} mm "
                            f"{'onto the closed stop' if at_stop else 'without stalling'}: is the reference "
                            "between the jaws?")
        readings = _hold(self.session)
        return float(np.mean([r.effort for r in readings[len(readings) // 2:]]))

    def lift_point(self, force_n: float, open_mm: float) -> tuple[float, float]:
        """Raise Goal Current step by step until the closing jaws lift the weight; (mA holding it, N).

        The current is read once the jaws have lifted the weight and hold it
        (:data:`LIFT_MOVE_MM` and more closed than where the weight held them).
        """
        _move(self.session, open_mm, self.speed)
        self.ask.text(Question("reference_ready", "Hang the weight so that closing the jaws lifts it (a string over "
                               "a pulley), then press Enter", default=""))
        start = _hold(self.session)[-1].opening_mm
        target = max(self.window[0], start - 2 * LIFT_MOVE_MM)
        step = LIFT_STEP_FRACTION * self.cap_ma
        current = step
        while current <= self.cap_ma + 1e-9:
            self.session.check_stop()
            written = self.set_current(current)
            state, lifted = _move(self.session, target, self.speed, timeout_s=SETTLE_S,
                                  until=lambda s, _r: s.opening_mm < start - LIFT_MOVE_MM)
            if lifted:
                readings = _hold(self.session)
                held = float(np.mean([r.effort for r in readings[len(readings) // 2:]]))
                self.say(f"  lifted at a Goal Current of {written:.0f} mA, holding it at {held:.1f} mA")
                self.set_current(self.search_ma)
                _move(self.session, open_mm, self.speed)
                return held, force_n
            current += step
        raise UserError(f"calibration: the jaws did not lift {force_n:.3g} N at the cap of {self.cap_ma:g} mA")


def effort_fit(pairs: Sequence[tuple[float, float]], *, offset: bool = False) -> tuple[float, float, float]:
    """Fit ``N = offset + slope * mA`` to measured pairs.

    Parameters
    ----------
    pairs : sequence of (mA, N)
    offset : bool
        Fit the offset too (needs two distinct currents); else the line goes through the origin.

    Returns
    -------
    slope : float
        N per mA.
    offset_n : float
    rms_n : float
        Root mean square residual, N.

    Raises
    ------
    UserError
        No pairs, a non-positive slope, or an offset asked for with fewer than two distinct currents.
    """
    if not pairs:
        raise UserError("calibration: no effort measurement to fit")
    ma = np.array([p[0] for p in pairs], dtype=float)
    n = np.array([p[1] for p in pairs], dtype=float)
    if offset:
        if np.unique(ma).size < 2:
            raise UserError("calibration: an effort offset needs measurements at two currents or more")
        slope, intercept = np.polyfit(ma, n, 1)
    else:
        slope, intercept = float(ma @ n / (ma @ ma)), 0.0
    if not slope > 0:
        raise UserError(f"calibration: the effort fit gives {slope:.3g} N/mA: force must grow with current")
    rms = float(np.sqrt(np.mean((intercept + slope * ma - n) ** 2)))
    return float(slope), float(intercept), rms


# --------------------------------------------------------------------------- the calibrated file


def _round(value: float, digits: int = EFFORT_DIGITS) -> float:
    return float(f"{value:.{digits}g}")


_MAP_KEYS = ("ticks_closed", "ticks_open", "closed_mm", "open_mm", "mm_per_tick", "offset_mm", "opening_map",
             "opening_map_interpolation")


def calibrated_document(source_text: str, cfg: RigConfig, *, port: str, record: CalibrationRecord,
                        jaw_map: JawMap, window: tuple[float, float], effort: tuple[float, float] | None,
                        overrides: Iterable[str] = ()) -> str:
    """The calibrated rig file as text: the source's keys with the new map, window and (maybe) effort in N.

    Parameters
    ----------
    source_text : str
        The rig file calibrated.
    cfg : RigConfig
        That file, loaded (with the overrides the session used).
    port : str
        The serial port the servo answered on.
    record : CalibrationRecord
    jaw_map : JawMap
    window : (float, float)
        The opening window, mm, within the measured map.
    effort : (n_per_ma, offset_n) or None
        The new effort calibration; None keeps the source's (and its units).
    overrides : iterable of str
        The ``dotted.key=value`` settings the session ran with: written into the copy.
    """
    raw = yaml.safe_load(source_text)
    for text in overrides:
        keys, value = parse_override(text)
        node = raw
        for key in keys[:-1]:
            node = node.setdefault(key, {})
        node[keys[-1]] = value
    dxl = raw["actuator"]["dynamixel"]
    for key in _MAP_KEYS:
        dxl.pop(key, None)
    dxl["port"] = port
    dxl["opening_map"] = [[round(t, 1), round(mm, 3)] for t, mm in jaw_map.points]
    dxl["opening_map_interpolation"] = jaw_map.interpolation
    dxl["opening_window_mm"] = [round(window[0], 3), round(window[1], 3)]
    limits = raw.setdefault("limits", {})
    if cfg.limits.min_opening_mm is not None:
        limits["min_opening_mm"] = round(max(cfg.limits.min_opening_mm, window[0]), 3)
    if cfg.limits.max_opening_mm is not None:
        limits["max_opening_mm"] = round(min(cfg.limits.max_opening_mm, window[1]), 3)
    if effort is not None:
        settings: DynamixelConfig = cfg.actuator.settings
        slope, offset = effort
        dxl["effort_n_per_ma"] = _round(slope, 6)
        dxl["effort_offset_n"] = _round(offset, 6)
        old_scale = settings.effort_n_per_ma or 1.0

        def level(value: float) -> float:  # an absolute effort of the source file -> N
            return _round(offset + slope * settings.effort_to_ma(value))

        def difference(value: float) -> float:  # an effort difference of the source file -> N
            return _round(slope * value / old_scale)

        limits["effort_unit"] = "N"
        if cfg.limits.max_effort is not None:
            limits["max_effort"] = level(cfg.limits.max_effort)
        probe = raw.setdefault("probe", {})
        probe.setdefault("contact", {})["effort_threshold"] = difference(cfg.probe.contact.effort_threshold)
        probe.setdefault("damage", {})["effort_tolerance"] = difference(cfg.probe.damage.effort_tolerance)
        raw.setdefault("decision", {})["lift_effort"] = level(cfg.decision.lift_effort)
    dxl["calibration"] = {
        "date": record.date, "source": record.source, "servo": record.servo, "closed_stop": record.closed_stop,
        "points": [[round(t, 1), round(mm, 3)] for t, mm in record.points],
        "reference": record.reference,
        "effort_points": [[round(ma, 2), round(n, 4)] for ma, n in record.effort_points],
        "effort_rms_n": None if record.effort_rms_n is None else _round(record.effort_rms_n),
    }
    header = [line for line in _leading_comments(source_text)]
    unit = "N" if effort is not None else cfg.limits.effort_unit
    header += [
        "#",
        f"# Calibrated by `palpate calibrate` on {record.date} from {record.source}:",
        f"# opening_map measured at {len(jaw_map.points)} points ({jaw_map.interpolation}); effort in {unit}"
        + (" (effort_n_per_ma)" if effort is not None else "") + ".",
        "# The measured points are under actuator.dynamixel.calibration.",
    ]
    body = yaml.safe_dump(raw, sort_keys=False, default_flow_style=None, allow_unicode=True, width=110)
    return "\n".join(header) + "\n" + body


def _leading_comments(text: str) -> list[str]:
    lines = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        lines.append(line)
    return lines


def _default_out(name: str) -> Path:
    return Path.cwd() / f"{name}_calibrated.yaml"


def _calibrated_window(cfg: RigConfig, jaw_map: JawMap, say: Callable[[str], None]) -> tuple[float, float]:
    low, high = cfg.actuator.settings.opening_window_mm
    span_low, span_high = jaw_map.mm_span
    new = (max(low, span_low), min(high, span_high))
    if new != (low, high):
        say(f"opening window {low:g}..{high:g} mm narrowed to {new[0]:g}..{new[1]:g} mm: the measured stops are at "
            f"{span_low:g} and {span_high:g} mm")
    if not new[0] < new[1]:
        raise UserError(f"calibration: the opening window {low:g}..{high:g} mm lies outside the measured stroke "
                        f"{span_low:g}..{span_high:g} mm")
    return new


# --------------------------------------------------------------------------- the entry point


def run_calibration(
    rig: str | Path,
    answers: Operator | Iterable[str],
    out_path: str | Path | None = None,
    *,
    closed_stop: Literal["auto", "hand"] = "auto",
    points: int = DEFAULT_POINTS,
    reference: Reference | None = None,
    effort_offset: bool = False,
    speed_mm_s: float = CALIBRATION_SPEED_MM_S,
    overrides: Iterable[str] = (),
    clock: Clock | None = None,
    stop: StopRequest | None = None,
    say: Callable[[str], None] | None = None,
) -> CalibrationResult:
    """Calibrate a Dynamixel rig's jaw map (and effort) and write a calibrated copy of its file.

    Parameters
    ----------
    rig : str or Path
        A shipped rig's name or a rig file with ``actuator.driver: dynamixel``.
    answers : Operator or iterable of str
        Who answers the questions (:class:`Question`): a callable, or the answers in order (:func:`scripted`).
    out_path : str or Path, optional
        The calibrated file (default ``./<rig name>_calibrated.yaml``); it may name the source only on purpose.
    closed_stop : {"auto", "hand"}
        How the stops are found: closing (opening) under a low current until the jaws stall, or by hand.
    points : int
        Intermediate points of the map (>= 1).
    reference : {"spring", "weight", "gauge", "skip"}, optional
        The effort reference; None asks (key ``reference``, default ``skip``).
    effort_offset : bool
        Fit ``effort_offset_n`` too (needs two currents or more).
    speed_mm_s : float
        Speed of every calibration move, mm/s of the rig file's map.
    overrides : iterable of str
        ``dotted.key=value`` settings on top of the rig file (e.g. the port).
    clock : Clock, optional
        Default: the rig's clock.
    stop : StopRequest, optional
        The graded operator stop (the command line routes Ctrl+C to it); the session attaches to it.
    say : callable, optional
        Receives each line meant for the operator (default: logged at INFO).

    Returns
    -------
    CalibrationResult

    Raises
    ------
    UserError
        Not a Dynamixel rig, an answer that does not fit, no stop found, a calibrated file that does not load.
    DeviceError
        The servo failed (the jaws are released first).
    OperatorStopError
        The operator stopped (released first, nothing written).
    """
    say = say or (lambda line: _log.info("%s", line))
    operator = answers if callable(answers) else scripted(answers)
    asker = _Asker(operator, say)
    overrides = list(overrides)
    if points < 1:
        raise UserError(f"calibration: points must be >= 1, got {points}")
    if not speed_mm_s > 0:
        raise UserError(f"calibration: speed must be > 0 mm/s, got {speed_mm_s}")
    source = rig_path(rig)
    cfg = load_rig_config(source, overrides)
    if cfg.actuator.driver != "dynamixel":
        raise ConfigError(f"{source}: calibrate needs actuator.driver dynamixel, this rig has {cfg.actuator.driver}")
    settings: DynamixelConfig = cfg.actuator.settings
    out = Path(out_path) if out_path is not None else _default_out(cfg.name)
    clock = build_clock(cfg.clock) if clock is None else clock
    stop = StopRequest() if stop is None else stop
    if stop.requested:
        raise OperatorStopError(f"operator stop before the start ({stop.describe()})")
    if cfg.limits.max_speed_mm_s is not None and speed_mm_s > cfg.limits.max_speed_mm_s:
        say(f"calibration speed {speed_mm_s:g} mm/s lowered to limits.max_speed_mm_s {cfg.limits.max_speed_mm_s:g}")
        speed_mm_s = cfg.limits.max_speed_mm_s
    servo, position_range = _position_range(cfg, settings, clock)
    session_settings, limits = _calibration_setup(cfg, settings, position_range, speed_mm_s)
    session = open_gripper(cfg, settings=session_settings, limits=limits, clock=clock, stop=stop)
    # the rig file's widest opening (in the session's map), until the new map is known
    session.open_to_mm = settings.opening_window_mm[1] - RELEASE_INSET_MM + _session_shift(settings, position_range)
    cal = _Calibration(session, session_settings, asker, speed_mm_s)
    closed_guess, open_guess = _stop_guesses(settings)
    run = session.attached()
    stop.attach(run)
    effort: tuple[float, float] | None = None
    words: str | None = None
    pairs: list[tuple[float, float]] = []
    rms: float | None = None
    try:
        session.motion.connect()
        say(f"{servo} on {settings.port}: calibrating {cfg.name} ({closed_stop} stops, {points} points)")
        if closed_stop == "hand":
            with session.motion.fence.call():
                session.driver.torque_off()
            closed = cal.stop_by_hand("closed", closed_guess)
            cal.closed_ticks = closed[0]
            opened = cal.stop_by_hand("open", open_guess)
            session.motion.enable()
            cal.set_current(cal.search_ma)
        else:
            session.motion.enable()
            cal.set_current(cal.search_ma)
            closed = cal.stop_by_stall("closed", closed_guess)
            cal.closed_ticks = closed[0]
            opened = cal.stop_by_stall("open", open_guess)
        if closed[1] == opened[1] or closed[0] == opened[0]:
            raise UserError(f"calibration: the closed and open stops coincide ({closed} and {opened} (ticks, mm))")
        measured = cal.points(closed, opened, points)
        jaw_map = JawMap(measured, "pchip")
        open_mm = cal.map.to_mm(jaw_map.to_ticks(_calibrated_window(cfg, jaw_map, say)[1] - RELEASE_INSET_MM))
        session.open_to_mm = open_mm
        choice = reference or asker.choice(Question("reference", "Effort reference: spring, weight, gauge or skip",
                                                    default="skip"), ("spring", "weight", "gauge", "skip"))
        if choice != "skip":
            words, pairs = cal.effort(choice, open_mm)
            slope, offset, rms = effort_fit(pairs, offset=effort_offset)
            effort = (slope, offset)
            say(f"effort: {slope:.5g} N/mA" + (f" {offset:+.3g} N" if effort_offset else "")
                + f" (rms {rms:.3g} N over {len(pairs)} measurement(s))")
        _move(session, open_mm, speed_mm_s)
    finally:
        stop.finishing = True
        problems = session.release("calibration") or []
        stop.detach(run)
    if problems:
        raise DeviceFaultError("calibration: the gripper was not released cleanly: " + "; ".join(problems))
    window = _calibrated_window(cfg, jaw_map, lambda _line: None)
    record = CalibrationRecord(
        date=datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z"),
        source=str(source), servo=servo, closed_stop=closed_stop, points=tuple(measured), reference=words,
        effort_points=tuple(pairs), effort_rms_n=rms)
    text = calibrated_document(source.read_text(encoding="utf-8"), cfg, port=settings.port, record=record,
                               jaw_map=jaw_map, window=window, effort=effort, overrides=overrides)
    try:
        parse_rig_config(text, source=str(out))
    except ConfigError as exc:
        raise UserError(f"calibration: the calibrated file would not load ({exc}); nothing written") from None
    atomic_write_text(out, text)
    loaded = load_rig_config(out)
    say(f"wrote {out}: {jaw_map.describe()}"
        + (f", effort {effort[0]:.5g} N/mA" if effort is not None else ", effort still in "
           f"{loaded.limits.effort_unit}"))
    return CalibrationResult(out_path=out, config=loaded, points=measured, opening_map=jaw_map,
                             effort_n_per_ma=None if effort is None else effort[0],
                             effort_offset_n=0.0 if effort is None else effort[1],
                             effort_points=list(pairs), effort_rms_n=rms, safe_state=problems)

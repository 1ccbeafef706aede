"""The spectroscopy phase: whole-cycle squeezes at a few periods after "enough", one frequency-response point each.

::

    windows: enough ─► close slowly to the preload d0 = preload_fraction x A_window past contact, rest
                    ─► for each period T in probe.spectroscopy.periods_s:
                       │  A_T = min(amplitude_fraction x A_window, the limits' ceiling at T)
                       │  squeeze `cycles` raised-cosine cycles of period T below the preload, film them
                       │  (a window's recorder: one setpoint and one frame per tick, damage and
                       │  operator stop checked at every cycle boundary, a rest at the preload after)
                       │  lock-in of effort and measured compression at 1/T ─► complex stiffness
                       └  (optionally) lock-in of the visible strain ─► strain per mm of squeeze
                    ─► open slowly to contact, rest, check the rest for a permanent set
                    ─► FrequencyResponse (then the grip check)

Why a preload: a damped object recovers more slowly than the jaws open, so
squeezed from the contact opening it leaves the jaws on every release
(the effort is clamped at zero) and its stiffness reads low; from a
preload the effort stays positive.  A step whose effort still fell to the
effort noise (``damage.effort_tolerance``) during its analysed cycles lost
the object: it is left out of the response and its record says so.  The
damage checks are a window's: a crush at every cycle boundary, and at the
end the rest compared with the still reference window's rest effort, read
again after ``damage.recovery_hold_s`` when it fell (a relaxation recovers,
a set does not).

Why it runs before the grip check: the grip check presses deeper than any
window (up to ``proof_factor`` x the lifting effort) and may leave a set or
end the run as fragile; the spectroscopy squeezes are no deeper than the
last accepted window, whose squeeze left no damage, so they measure the
object in the state the windows measured it, and a fragile finding of the
grip check is never followed by more squeezing.  It never runs after a
damage stop: damage raises out of the windows (and out of this phase) at
once.

Every device call goes through the actuator the loop gives (the probe's
:class:`~palpate.policy.loop.shutdown.FencedActuator`: the second operator
stop ends the phase at the next call); the first stop ends it at the next
cycle boundary, as in a window.

Units: periods and times in s, frequencies in Hz, openings and amplitudes
in mm, effort in the device's unit (N when the gripper reports force or is
calibrated), stiffness in effort unit per mm.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from palpate.actuators.base import Clock
from palpate.actuators.limits import GuardedActuator
from palpate.errors import OperatorStopError
from palpate.perception.errors import InputError
from palpate.perception.frequency_response import (
    FrequencyPoint,
    FrequencyResponse,
    mechanical_point,
    visual_strain_ratio,
)
from palpate.actuators.trace import Trace
from palpate.policy.loop.contact import Contact, move_to, settle, settled
from palpate.policy.loop.damage import confirmed_rest_problem
from palpate.policy.loop.errors import DamageError
from palpate.policy.loop.recording import grey_float
from palpate.policy.loop.rig import DamageSettings, SpectroscopySettings, WindowSettings
from palpate.policy.loop.window import WindowRecorder, WindowRecording
from palpate.sensing.base import FrameSource

__all__ = ["SpectroscopyStep", "SpectroscopyPhase", "median_loss_tangent", "SKIP_CYCLES",
           "MIN_STEP_AMPLITUDE_MM"]

_log = logging.getLogger(__name__)

#: cycles left out of each step's lock-in: the first cycle starts from rest, while the mean compression
#: (A/2) is still being taken up by the object's slow (relaxing) part; a transient that is not at the
#: squeeze frequency would bias the complex stiffness
SKIP_CYCLES = 1

#: a step whose amplitude the limits clip below this (mm) is skipped: a lock-in on a squeeze of a few
#: encoder steps measures the encoder, not the object
MIN_STEP_AMPLITUDE_MM = 0.02


@dataclass
class SpectroscopyStep:
    """One period of the phase: what was squeezed and what it gave.

    Attributes
    ----------
    index : int
        Step number from 0, in the order of ``periods_s``.
    period_s : float
        Commanded period, s.
    amplitude_mm : float
        Commanded squeeze amplitude, mm (after the limits' ceiling).
    target_amplitude_mm : float
        ``amplitude_fraction`` x the last window's amplitude, mm (before the ceiling).
    recording : WindowRecording or None
        Frames and trace of the step (None: skipped before moving); its
        frames are released once the step is finished unless the phase keeps them.
    point : FrequencyPoint or None
        The response at ``1 / period_s`` (None: not measured, ``problem`` says why).
    mean_compression_mm : float
        Mean measured compression below contact over the analysed cycles, mm (NaN: none).
    preload_mm : float
        Depth past contact the squeeze started from, mm.
    contact_lost : bool
        Whether the effort fell to the effort noise during the analysed
        cycles (the object left the jaws): the point is then left out of the response.
    frames : int
        Frames filmed during the step.
    problem : str or None
        Why the point or its visual part is missing.
    """

    index: int
    period_s: float
    amplitude_mm: float
    target_amplitude_mm: float
    recording: WindowRecording | None = None
    point: FrequencyPoint | None = None
    mean_compression_mm: float = math.nan
    preload_mm: float = 0.0
    contact_lost: bool = False
    frames: int = 0
    problem: str | None = None

    @property
    def frequency_hz(self) -> float:
        """``1 / period_s``, Hz."""
        return 1.0 / self.period_s

    def note(self, text: str) -> None:
        """Add ``text`` to :attr:`problem` (problems are joined with ``; ``)."""
        self.problem = text if not self.problem else f"{self.problem}; {text}"

    def to_plain(self) -> dict[str, Any]:
        """The step's record payload (without the recording's files, which the writer adds)."""
        rec = self.recording
        return {
            "index": self.index, "period_s": self.period_s, "frequency_hz": self.frequency_hz,
            "amplitude_mm": self.amplitude_mm, "target_amplitude_mm": self.target_amplitude_mm,
            "cycles": None if rec is None else rec.cycles, "complete": rec is not None and rec.complete,
            "frames": self.frames if rec is None or not rec.frames else len(rec.frames),
            "peak_effort": [] if rec is None else list(rec.peak_effort),
            "rest_effort": math.nan if rec is None else rec.rest_effort,
            "rest_opening_mm": math.nan if rec is None else rec.rest_opening_mm,
            "mean_compression_mm": self.mean_compression_mm, "preload_mm": self.preload_mm,
            "contact_lost": self.contact_lost,
            "point": None if self.point is None else self.point.as_dict(),
            "problem": self.problem,
        }


def median_loss_tangent(response: FrequencyResponse | None) -> float | None:
    """Median loss tangent over the response's frequencies (finite values only); None without any."""
    if response is None:
        return None
    values = [p.loss_tangent for p in response.points if math.isfinite(p.loss_tangent)]
    return float(np.median(values)) if values else None


def _in_step(message: str, step: SpectroscopyStep) -> str:
    """A window recorder's message about "window N" reworded for spectroscopy step N."""
    return message.replace(f"window {step.index}", f"spectroscopy step {step.index} (period {step.period_s:g} s)")


def _analysed(t: np.ndarray, t0: float, period_s: float, cycles: int) -> np.ndarray:
    """Mask of the samples of cycles ``SKIP_CYCLES .. cycles``.

    ``t`` are the readings' times and ``t0`` the step's first command, s;
    the end is widened by half a tick so a reading that came a little after
    the last command still closes the last whole cycle.
    """
    dt = np.diff(t[np.isfinite(t)])
    half_tick = 0.5 * float(np.median(dt)) if dt.size else 0.0
    start = t0 + SKIP_CYCLES * period_s
    end = t0 + cycles * period_s
    return (t >= start - 1e-9) & (t <= end + half_tick)


class SpectroscopyPhase:
    """The phase's steps, run in order; a step cut short stays in :attr:`pending`.

    Parameters
    ----------
    actuator : GuardedActuator
        Enabled, resting at contact (the probe's fenced actuator).
    camera : FrameSource
        Opened.
    clock : Clock
    contact : Contact
    settings : SpectroscopySettings
    damage : DamageSettings
        The windows' damage rule, checked at every cycle boundary and after each step.
    window_amplitude_mm : float
        Amplitude of the last accepted window, mm.
    ceiling_mm : callable ``(period_s) -> float``
        Largest amplitude the limits allow at that period, mm (the probe's
        :func:`~palpate.policy.loop.probe.amplitude_ceiling` at the camera's rate).
    stop_requested : callable
        Polled before each step and at each cycle boundary.
    on_step : callable ``(step)``, optional
        Called with each finished (or skipped) step, in order.
    axis_xy : (float, float), optional
        The squeeze axis on screen (x, y) the windows found, for the visible
        strain (default: perception finds it in each step's frames).
    keep_frames : bool
        Keep every step's frames in :attr:`steps`; by default a step's frames
        are released after ``on_step`` has seen them (a 2 s period of a
        640x480 camera at 60 fps is 110 MB), so one step's are held at a time.

    Attributes
    ----------
    steps : list of SpectroscopyStep
        The finished (or skipped) steps, in order.
    pending : SpectroscopyStep or None
        A step cut short by an exception (kept for the records).
    moves : Trace
        The moves to the preload and back, and the rests between (every
        setpoint and reading outside the steps, for the limits report).
    preload_mm : float
        Depth past contact the squeezes start from, mm.
    """

    def __init__(
        self,
        actuator: GuardedActuator,
        camera: FrameSource,
        clock: Clock,
        contact: Contact,
        settings: SpectroscopySettings,
        damage: DamageSettings,
        *,
        window_amplitude_mm: float,
        ceiling_mm: Callable[[float], float],
        stop_requested: Callable[[], bool] = lambda: False,
        on_step: Callable[[SpectroscopyStep], None] | None = None,
        axis_xy: tuple[float, float] | None = None,
        keep_frames: bool = False,
    ) -> None:
        if not (math.isfinite(window_amplitude_mm) and window_amplitude_mm > 0):
            raise ValueError(f"spectroscopy needs the last window's amplitude (> 0 mm), got {window_amplitude_mm}")
        self.actuator, self.camera, self.clock, self.contact = actuator, camera, clock, contact
        self.settings, self.damage = settings, damage
        self.window_amplitude_mm = float(window_amplitude_mm)
        self.ceiling_mm = ceiling_mm
        self.stop_requested = stop_requested
        self.on_step = on_step
        self.axis_xy = axis_xy
        self.keep_frames = keep_frames
        self.steps: list[SpectroscopyStep] = []
        self.pending: SpectroscopyStep | None = None
        self.moves = Trace()
        self.finished = False  # the phase returned its response
        self.preload_mm = float(settings.preload_fraction * self.window_amplitude_mm)

    def plan(self) -> list[SpectroscopyStep]:
        """The steps as they will run: each period with its amplitude (clipped to the limits at that speed)."""
        target = self.settings.amplitude_fraction * self.window_amplitude_mm
        return [SpectroscopyStep(k, float(p), float(min(target, self.ceiling_mm(p))), float(target),
                                 preload_mm=self.preload_mm)
                for k, p in enumerate(self.settings.periods_s)]

    def run(self) -> FrequencyResponse:
        """Squeeze at each period in turn and measure its point.

        Returns
        -------
        FrequencyResponse
            The points measured, in the order of ``periods_s`` (a step whose
            point could not be measured is left out; its record says why).

        Raises
        ------
        DamageError
            Crush or permanent set during or after a step (stopped at once).
        OperatorStopError
            ``stop_requested()`` became true (before a step, or at a cycle boundary).
        ActuatorError, SourceError
            From the device or the camera.
        """
        cfg = self.settings
        fps = float(self.camera.fps)
        centre = dataclasses.replace(self.contact, opening_mm=self.contact.opening_mm - self.preload_mm)
        self._move(centre.opening_mm, fps)
        self._hold(cfg.settle_s)
        for step in self.plan():
            if self.stop_requested():
                raise OperatorStopError(f"operator stop before spectroscopy step {step.index} "
                                        f"(period {step.period_s:g} s)")
            if step.amplitude_mm < MIN_STEP_AMPLITUDE_MM:
                step.problem = (f"skipped: the limits allow only {step.amplitude_mm:.3g} mm at a period of "
                                f"{step.period_s:g} s (below {MIN_STEP_AMPLITUDE_MM:g} mm)")
                self._finished(step)
                continue
            self.pending = step
            # the squeeze about the preload; the recorder's damage checks keep the contact's rest effort
            recorder = WindowRecorder(self.actuator, self.camera, self.clock, centre, self.damage,
                                      stop_requested=self.stop_requested)
            window = WindowSettings(cycles=cfg.cycles, period_frames=None, period_s=step.period_s,
                                    settle_s=cfg.settle_s)
            try:
                step.recording = recorder.record(step.index, step.amplitude_mm, window)
            except DamageError as exc:  # the recorder counts in windows: say which step it was
                step.recording = recorder.recording
                raise DamageError(exc.kind, _in_step(str(exc), step)) from exc
            except OperatorStopError as exc:
                step.recording = recorder.recording
                raise OperatorStopError(_in_step(str(exc), step)) from exc
            except BaseException:
                step.recording = recorder.recording
                raise
            self.pending = None
            self._measure(step)
            self._finished(step)
        if self.stop_requested():
            raise OperatorStopError("operator stop after the spectroscopy steps")
        self._move(self.contact.opening_mm, fps)
        rest_opening, rest_effort = settled(self._hold(cfg.settle_s))
        problem = confirmed_rest_problem(self.actuator, self.clock, self.contact, rest_opening, rest_effort,
                                         self.damage)
        if problem is not None:
            raise DamageError("permanent_set", f"{problem} after the spectroscopy phase")
        self.finished = True
        return self.response()

    def response(self) -> FrequencyResponse:
        """The points of the steps finished so far (a step that lost the object left out)."""
        return FrequencyResponse(tuple(s.point for s in self.steps if s.point is not None and not s.contact_lost))

    def _move(self, opening_mm: float, rate_hz: float) -> None:
        """A slow move (``move_speed_mm_s``) to ``opening_mm``, traced in :attr:`moves`."""
        move_to(self.actuator, self.clock, opening_mm, self.settings.move_speed_mm_s, rate_hz, trace=self.moves)

    def _hold(self, seconds: float) -> list:
        """Hold still, the readings traced in :attr:`moves`; returns them."""
        readings = settle(self.actuator, self.clock, seconds)
        command = self.actuator.last_command_mm
        for state in readings:
            self.moves.append(state.t, math.nan if command is None else command, state.t, state.opening_mm,
                              state.effort)
        return readings

    def _finished(self, step: SpectroscopyStep) -> None:
        self.steps.append(step)
        if step.point is not None:
            p = step.point
            _log.info("spectroscopy %.3g Hz: |K| %.4g %s/mm, storage %.4g, loss tangent %.3g", p.frequency_hz,
                      abs(p.stiffness), p.effort_unit, p.storage, p.loss_tangent)
        if step.recording is not None:
            step.frames = len(step.recording.frames)
        if self.on_step is not None:
            self.on_step(step)
        if step.recording is not None and not self.keep_frames:
            step.recording.frames = []

    def _measure(self, step: SpectroscopyStep) -> None:
        """The step's mechanical point (and visible strain): from the analysed cycles of its recording."""
        rec, contact = step.recording, self.contact.opening_mm
        trace = rec.trace
        t0 = float(trace[0].t_s) if len(trace) else math.nan
        t = trace.state_t_s
        use = _analysed(t, t0, step.period_s, rec.cycles)
        compression = contact - trace.opening_mm[use]
        finite = compression[np.isfinite(compression)]
        step.mean_compression_mm = float(finite.mean()) if finite.size else math.nan
        effort = trace.effort[use]
        try:
            point = mechanical_point(t[use], compression, effort, step.frequency_hz, self.actuator.effort_unit)
        except ValueError as exc:
            step.problem = f"no point: {exc}"
            _log.warning("spectroscopy step %d: %s", step.index, step.problem)
            return
        measured = effort[np.isfinite(effort)]
        if measured.size and float(measured.min()) <= self.damage.effort_tolerance:
            step.contact_lost = True
            step.problem = (f"the object left the jaws (effort fell to {float(measured.min()):.3g} "
                            f"{self.actuator.effort_unit}): the point is left out of the response")
            _log.warning("spectroscopy step %d (%g s): %s", step.index, step.period_s, step.problem)
        if self.settings.visual:
            point = self._with_strain(step, point, t0)
        step.point = point

    def _with_strain(self, step: SpectroscopyStep, point: FrequencyPoint, t0: float) -> FrequencyPoint:
        """``point`` with the visible strain per mm of commanded squeeze from the step's frames, when measurable."""
        rec = step.recording
        fps = rec.measured_fps
        if not rec.frames or not math.isfinite(fps):
            step.note("no visible strain: no frames")
            return point
        frame_t = np.asarray(rec.frame_t, float)
        start = int(np.searchsorted(frame_t, t0 + SKIP_CYCLES * step.period_s - 0.5 / fps))
        cycles = rec.cycles - SKIP_CYCLES
        count = int(math.floor(cycles * step.period_s * fps + 1e-6))
        period_frames = min(step.period_s * fps, count / cycles)  # whole cycles in whole frames (rounding)
        frames = rec.frames[start:start + count]
        if len(frames) < count:
            step.note(f"no visible strain: {len(frames)} frames of the {count} the analysed cycles need")
            return point
        trace = rec.trace
        depth = self.contact.opening_mm - np.interp(frame_t[start:start + count], trace.t_s, trace.commanded_mm)
        try:
            axis = None if self.axis_xy is None else np.asarray(self.axis_xy, float)
            ratio, lag = visual_strain_ratio(grey_float(np.stack(frames)), period_frames, depth, axis_xy=axis)
        except (InputError, ValueError, NotImplementedError) as exc:
            step.note(f"no visible strain: {exc}")
            _log.warning("spectroscopy step %d: no visible strain: %s", step.index, exc)
            return point
        return dataclasses.replace(point, strain_ratio=complex(ratio), strain_lag_rad=float(lag))

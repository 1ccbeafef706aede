"""The closed probing loop: contact, windows with a gentle-first ramp, grip check, decision.

::

    connect, enable ─► contact ─► still reference window (jaws held: the noise floor of E at each G)
                                   ─► window k: squeeze at A_k, film, analyse at G = 1, 4, 16 ...
                                   │  ramp: enough? raise G (free) ... raise A (new window)
                                   │  damage between or during cycles? stop at once: fragile
                                   │  enough and converged (or out of windows)? ─► spectroscopy (optional)
                                   │                                              ─► grip check
                                   └► rigid / saturated: stop
    finally: open to contact or wider, torque off, close the camera, stop record

The windows are :class:`WindowLoop` (the cooperative schemas of
:mod:`palpate.policy.loop.schemas` run the same one); the safe state is
:meth:`palpate.policy.loop.rig.Rig.close`.

How a run ends is a :class:`~palpate.policy.loop.status.Status` (each
with its exit code); an exception becomes one through
:func:`~palpate.policy.loop.status.status_of`, and a bug (an exception no
status stands for) is recorded as ``error`` and raised again.  Results are
typed (:class:`ProbeResult`, :class:`WindowLine`, :class:`LimitsReport`,
:class:`~palpate.policy.loop.decision.GraspDecision`, ...) and become JSON
only where they are written (:func:`palpate.jsonable.to_json`).

Graded operator stops (:mod:`palpate.policy.loop.shutdown`, one path for
SIGINT, SIGTERM and SIGHUP): the first signal finishes the current cycle
and then opens; the second stops at the loop's next device call (every
device call of the loop passes a :class:`~palpate.policy.loop.shutdown.MotionFence`);
a loop that does not honour either in time is released by the shutdown
guard's thread through the same release, which runs once.  Either way the
``finally`` opens the gripper to the contact opening or wider, turns torque
off, closes the camera and writes the stop record (once, with the exit code
the process ends with), each step tried even when another fails.  The
approach (contact search) is traced and saved (``approach.trace.csv``) like a window.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


from palpate.actuators.base import Clock
from palpate.actuators.limits import GuardedActuator, SafetyLimits
from palpate.actuators.trace import Trace
from palpate.errors import OperatorStopError
from palpate.jsonable import to_plain
from palpate.perception.decomposition import COMPONENTS
from palpate.perception.frequency_response import FrequencyResponse
from palpate.perception.pipeline import DetectionCache
from palpate.policy.loop.contact import Contact, find_contact
from palpate.policy.loop.convergence import StatisticsTracker
from palpate.policy.loop.damage import confirmed_rest_problem, effort_fell
from palpate.policy.loop.decision import (
    Findings,
    ForceCurve,
    GraspDecision,
    VisionFindings,
    assemble_findings,
    decide,
)
from palpate.policy.loop.errors import DamageError
from palpate.policy.loop.grip_check import GripCheckResult, grip_check
from palpate.policy.loop.limits_report import LimitsReport, limits_report
from palpate.policy.loop.ramp import Ramp
from palpate.policy.loop.records import RunWriter
from palpate.policy.loop.rig import DecisionSettings, Rig, RigConfig, release_safely
from palpate.policy.loop.spectroscopy import SpectroscopyPhase, SpectroscopyStep, median_loss_tangent
from palpate.policy.loop.shutdown import (
    AttachedRun,
    FencedActuator,
    MotionFence,
    OnceRelease,
    StopRequest,
    graded_stop,
)
from palpate.policy.loop.status import Status, after_safe_state, status_of
from palpate.policy.loop.stiffness import StiffnessFit, fit_stiffness
from palpate.policy.loop.window import (
    WindowRecorder,
    WindowRecording,
    achieved_stimulus,
    analyze_window,
    observation,
    period_of,
    window_clip_meta,
)
from palpate.sensing.base import FrameSource
from palpate.sensing.clip_meta import ClipLabels, ClipMeta

__all__ = ["StopRequest", "graded_stop", "DryRunCheck", "ProbeResult", "WindowLine", "LimitsReport", "run_probe", "WindowLoop",
           "WindowOutcome", "amplitude_ceiling", "press_ceiling"]

_log = logging.getLogger(__name__)

TRACKED = ("nu", *(f"normalized_{c}" for c in COMPONENTS))



@dataclass(frozen=True)
class WindowLine:
    """The summary of one analysed window (its last gain), as the live line and the result show it.

    Attributes
    ----------
    window : int
        Window number from 0.
    amplitude_mm : float
        Commanded squeeze amplitude A, mm.
    gain : float
        Motion gain G of the last analysis.
    energy, snr : float
        Periodic flow energy E (px^2/frame^2) and its SNR at that gain.
    nu : float or None
        Compressibility statistic nu (None: not measured).
    action, reason : str
        What the ramp decided, and why.
    achieved_amplitude_mm : float or None
        Squeeze amplitude measured from the trace, mm.
    period_frames : float
        Stimulus period the analysis used, frames.
    stiffness : StiffnessFit or None
        Effort against compression over the window.
    """

    window: int
    amplitude_mm: float
    gain: float
    energy: float
    snr: float
    nu: float | None
    action: str
    reason: str
    achieved_amplitude_mm: float | None
    period_frames: float
    stiffness: StiffnessFit | None


@dataclass(frozen=True)
class DryRunCheck:
    """A dry run's verdict: ``ok`` when no command was clamped and every measurement kept the limits."""

    ok: bool
    commands_clamped: int | None


@dataclass
class ProbeResult:
    """Everything the probe found; its JSON form (:meth:`to_plain`) adds ``exit_code`` and ``windows_used``.

    ``dry_run`` (a dry run only) holds the verdict that decides the exit code:
    8 when it failed, 0 when the probe concluded or found no contact, else the status's.
    ``frequency_response`` is the spectroscopy phase's (None when it is disabled
    or did not finish); its JSON form is :meth:`FrequencyResponse.as_table`.
    """

    status: Status = Status.DEVICE_FAULT
    reason: str = "not started"
    contact_mm: float | None = None
    windows: list[WindowLine] = field(default_factory=list)
    statistics: dict[str, dict[str, float]] = field(default_factory=dict)
    converged: bool = False
    stiffness: StiffnessFit | None = None
    grip_check: GripCheckResult | None = None
    decision: GraspDecision | None = None
    limits: LimitsReport | None = None
    safe_state: list[str] = field(default_factory=list)
    run_dir: str | None = None
    device: dict[str, Any] | None = None
    dry_run: DryRunCheck | None = None
    frequency_response: FrequencyResponse | None = None

    @property
    def exit_code(self) -> int:
        """Process exit code: the status's, or a dry run's verdict (the stop record holds the same)."""
        if self.dry_run is not None:
            if not self.dry_run.ok:
                return Status.DRY_RUN_BREACH.exit_code
            if self.status.concluded or self.status is Status.NO_CONTACT:
                return 0
        return self.status.exit_code

    def to_plain(self) -> dict[str, Any]:
        """The JSON form: every field (``dry_run`` only for a dry run), plus ``exit_code`` and ``windows_used``."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        if self.dry_run is None:
            del out["dry_run"]
        response = self.frequency_response
        out["frequency_response"] = None if response is None else response.as_table()
        out["exit_code"] = self.exit_code
        out["windows_used"] = len(self.windows)
        return out


def amplitude_ceiling(limits: SafetyLimits, contact_mm: float, period_s: float, fps: float) -> float:
    """Largest squeeze amplitude the limits allow for this contact, period and frame rate, mm.

    The smallest of ``max_amplitude_mm``, the depth to the window's lower
    edge, ``max_speed * T / pi`` (the raised cosine's peak speed is
    ``pi A / T``) and ``max_step * T * fps / pi`` (one command per frame),
    less 1 % so no setpoint needs clamping.
    """
    ceiling = math.inf
    if limits.max_amplitude_mm is not None:
        ceiling = min(ceiling, limits.max_amplitude_mm)
    if limits.min_opening_mm is not None:
        ceiling = min(ceiling, contact_mm - limits.min_opening_mm)
    if limits.max_speed_mm_s is not None:
        ceiling = min(ceiling, limits.max_speed_mm_s * period_s / math.pi)
    if limits.max_step_mm is not None:
        ceiling = min(ceiling, limits.max_step_mm * period_s * fps / math.pi)
    return 0.99 * ceiling


def press_ceiling(limits: SafetyLimits, contact_mm: float, decision: DecisionSettings) -> float:
    """Deepest press past contact a grip check may make, mm.

    The smallest of ``decision.max_closing_fraction`` of the object's width,
    99 % of ``max_amplitude_mm`` and the depth to the limits' lowest opening.
    """
    ceiling = decision.max_closing_fraction * contact_mm
    if limits.max_amplitude_mm is not None:
        ceiling = min(ceiling, 0.99 * limits.max_amplitude_mm)
    if limits.min_opening_mm is not None:
        ceiling = min(ceiling, contact_mm - limits.min_opening_mm)
    return ceiling


@dataclass(frozen=True)
class WindowOutcome:
    """How the windows ended: ``status`` ``enough``, ``rigid`` or ``saturated``, and why in words."""

    status: Status
    reason: str


class WindowLoop:
    """The probing windows: a still reference, then windows of growing amplitude and gain until stable.

    Each window is recorded (:class:`~palpate.policy.loop.window.WindowRecorder`)
    and checked for permanent set at rest, then analysed at the ramp's gain,
    raising the gain on the same recording while the ramp asks for it; a
    window the ramp calls enough is accepted: its nu and normalized
    statistics feed a :class:`~palpate.policy.loop.convergence.StatisticsTracker`,
    and the loop ends once they are stable (``enough``), when the ramp ends
    (``rigid``, ``saturated``) or after ``probe.max_windows`` windows.  The
    first accepted window's centre, axis and ROI are held for the later
    ones; a new amplitude starts the statistics and the geometry afresh.

    Parameters
    ----------
    actuator : GuardedActuator
        Enabled, resting at contact (its contact already set).
    camera : FrameSource
        Opened.
    clock : Clock
    config : RigConfig
        ``probe.*`` and ``analysis`` settings.
    contact : Contact
    stop_requested : callable
        Polled before each window and at each cycle boundary (operator stop).
    on_event : callable ``(event, **payload)``, optional
        Called with each event (``reference_analysis``, ``ramp``, ``geometry``,
        ``statistics_restarted``).
    on_recording : callable ``(recording, **payload)``, optional
        Called with each recorded window (the reference has ``index`` -1),
        with what the loop learnt of it (``trials``, ``stiffness`` or ``damage``).
    on_window : callable ``(line)``, optional
        Called with the :class:`WindowLine` of each analysed window (also kept in :attr:`windows`).

    Attributes
    ----------
    windows : list of WindowLine
        One line per analysed window: A, G, E, SNR, nu, action, reason, stiffness.
    accepted : list of (WindowRecording, dict)
        The windows whose statistics are tracked, with their ``stats`` and ``summary``.
    harmless : list of (float, float)
        Deepest measured squeeze (mm) and peak effort of each window that left no permanent set.
    statistics : dict
        Tracked estimates, name -> ``{"value", "std", "windows"}``.
    stiffness : StiffnessFit or None
        Stiffness fitted on the last accepted window.
    last_snr : float
        SNR of the last accepted window (NaN: none).
    recording : WindowRecording or None
        The window being recorded or recorded last.
    pending : WindowRecording or None
        A window cut short by an exception (kept for the records).
    """

    def __init__(
        self,
        actuator: GuardedActuator,
        camera: FrameSource,
        clock: Clock,
        config: RigConfig,
        contact: Contact,
        *,
        stop_requested: Callable[[], bool] = lambda: False,
        on_event: Callable[..., None] | None = None,
        on_recording: Callable[..., None] | None = None,
        on_window: Callable[[WindowLine], None] | None = None,
    ) -> None:
        self.actuator, self.camera, self.clock = actuator, camera, clock
        self.cfg, self.contact = config, contact
        self.stop_requested = stop_requested
        self._on_event, self._on_recording, self._on_window = on_event, on_recording, on_window
        self.windows: list[WindowLine] = []
        self.accepted: list[tuple[WindowRecording, dict[str, Any]]] = []
        self.harmless: list[tuple[float, float]] = []
        self.statistics: dict[str, dict[str, float]] = {}
        self.stiffness: StiffnessFit | None = None
        self.last_snr = math.nan
        self.recording: WindowRecording | None = None
        self.pending: WindowRecording | None = None
        self.tracker = StatisticsTracker(config.probe.convergence, TRACKED)
        self.reference: WindowRecording | None = None
        self.null_energy: dict[float, float] = {}
        self.reference_detection = DetectionCache()
        self.geometry: dict[str, Any] | None = None

    def _event(self, event: str, **payload: Any) -> None:
        if self._on_event is not None:
            self._on_event(event, **payload)

    def _recorded(self, rec: WindowRecording, **payload: Any) -> None:
        if self._on_recording is not None:
            self._on_recording(rec, **payload)

    def _record(self, index: int, amplitude_mm: float) -> WindowRecording:
        """Record one window; a window cut short is kept in ``pending``."""
        recorder = WindowRecorder(self.actuator, self.camera, self.clock, self.contact, self.cfg.probe.damage,
                                  stop_requested=self.stop_requested)
        try:
            self.recording = recorder.record(index, amplitude_mm, self.cfg.probe.window)
        except BaseException:
            self.recording = self.pending = recorder.recording
            raise
        return self.recording

    def _rest_after_stillness(self, contact: Contact) -> Contact:
        """The contact whose rest effort is the still reference window's (what later rests are compared with).

        An object that relaxes (viscoelastic) holds less effort after a
        whole window at rest than when the jaws first stopped on it; that
        fall is recorded (``relaxation``) and is not damage.
        """
        held = self.reference.rest_effort
        if not effort_fell(contact.rest_effort, held, 0.0, self.cfg.probe.damage.effort_tolerance):
            return contact  # no fall beyond the effort noise (or no effort sensing)
        self._event("relaxation", contact_rest_effort=contact.rest_effort, still_rest_effort=held,
                    seconds=self.reference.frame_t[-1] - self.reference.frame_t[0] if self.reference.frame_t else None)
        self.contact = dataclasses.replace(contact, rest_effort=held)
        return self.contact

    def _null_energy(self, gain: float) -> float:
        """E of the still reference window at ``gain`` (analysed once per gain, E and SNR only).

        Called lazily, by the ramp, only at the gains whose decision needs it
        (so a ``reference_analysis`` event is one analysis that ran).  One
        cache (``reference_detection``) serves the whole run: the reference's
        detection and filter's G-independent parts are taken once.
        """
        if gain not in self.null_energy:
            analysis = analyze_window(self.reference, gain, self.cfg.analysis,
                                      detection_cache=self.reference_detection, energy_only=True)
            self.null_energy[gain] = float(analysis.result.energy)
            self._event("reference_analysis", gain=gain, energy=analysis.result.energy, snr=analysis.result.snr)
        return self.null_energy[gain]

    def run(self) -> WindowOutcome:
        """Record and analyse windows until the statistics are stable or the ramp ends.

        Raises
        ------
        DamageError
            Permanent set or crush in or after a window (stopped at once).
        OperatorStopError
            ``stop_requested()`` became true.
        ActuatorError, SourceError, InputError
            From the device, the camera or perception.
        """
        cfg, contact = self.cfg, self.contact
        period = period_of(cfg.probe.window, self.camera.fps)
        ceiling = amplitude_ceiling(self.actuator.limits, contact.opening_mm, period, self.camera.fps)
        ramp = Ramp(cfg.probe.ramp, amplitude_max_mm=ceiling)
        self.reference = self._record(-1, 0.0)
        self._recorded(self.reference)
        contact = self._rest_after_stillness(contact)
        for index in range(cfg.probe.max_windows):
            if self.stop_requested():
                raise OperatorStopError(f"operator stop before window {index}")
            rec = self._record(index, ramp.amplitude_mm)
            problem = confirmed_rest_problem(self.actuator, self.clock, contact, rec.rest_opening_mm, rec.rest_effort,
                                             cfg.probe.damage)
            if problem is not None:
                self._recorded(rec, damage=problem)
                raise DamageError("permanent_set", f"{problem} after window {index}")
            self.harmless.append((rec.deepest_mm(contact.opening_mm), max(rec.peak_effort, default=math.nan)))
            achieved = achieved_stimulus(rec)
            detection = DetectionCache()  # what G does not change (detection, filter's DFT), once for every gain
            trials = []
            while True:
                analysis = analyze_window(rec, ramp.gain, cfg.analysis, achieved=achieved, geometry=self.geometry,
                                          detection_cache=detection)
                # the reference's E bound to this gain, analysed only if the ramp's decision turns on it
                step = ramp.observe(observation(rec, analysis, functools.partial(self._null_energy, ramp.gain)))
                trials.append({"gain": analysis.result.gain, "action": step.action, "reason": step.reason,
                               "analysis": analysis.summary()})
                self._event("ramp", window=index, amplitude_mm=rec.amplitude_mm, gain=analysis.result.gain,
                            energy=analysis.result.energy, snr=analysis.result.snr, action=step.action,
                            reason=step.reason)
                if step.action != "raise_gain":
                    break
            stiffness = fit_stiffness(rec.trace.opening_mm, rec.trace.effort, contact.opening_mm,
                                      self.actuator.effort_unit)
            line = WindowLine(
                window=index, amplitude_mm=rec.amplitude_mm, gain=analysis.result.gain,
                energy=analysis.result.energy, snr=analysis.result.snr, nu=analysis.result.nu,
                action=step.action, reason=step.reason,
                achieved_amplitude_mm=None if achieved is None else achieved.amplitude_mm,
                period_frames=analysis.period_frames, stiffness=stiffness,
            )
            self.windows.append(line)
            self._recorded(rec, trials=trials, stiffness=stiffness)
            if self._on_window is not None:
                self._on_window(line)
            if step.action == "enough":
                self._accept(rec, analysis, stiffness)
                if self.tracker.converged:
                    return WindowOutcome(
                        Status.ENOUGH, f"E and SNR above threshold and statistics stable after {index + 1} windows")
            elif step.final:
                return WindowOutcome(Status(step.action), step.reason)
        if self.accepted:
            return WindowOutcome(
                Status.ENOUGH,
                f"E and SNR above threshold; statistics not yet stable after {cfg.probe.max_windows} windows")
        return WindowOutcome(
            Status.RIGID, f"{cfg.probe.max_windows} windows used without enough periodic flow: rigid or not visible")

    def _restart_statistics(self, index: int) -> None:
        """Statistics belong to one stimulus: a new amplitude starts them (and the geometry) afresh."""
        self._event("statistics_restarted", window=index, discarded=len(self.accepted))
        self.accepted.clear()
        self.geometry = None
        self.tracker = StatisticsTracker(self.cfg.probe.convergence, TRACKED)
        self.statistics = {}

    def _accept(self, rec: WindowRecording, analysis: Any, stiffness: Any) -> None:
        r = analysis.result
        if self.accepted and not math.isclose(self.accepted[-1][0].amplitude_mm, rec.amplitude_mm):
            self._restart_statistics(rec.index)
        if self.geometry is None:
            self.geometry = {"center_xy": r.center_xy, "axis_xy": r.axis_xy, "roi": r.roi}
            self._event("geometry", center_xy=r.center_xy, axis_xy=r.axis_xy, roi=r.roi, window=rec.index)
        stats = {"nu": r.nu if r.nu is not None else math.nan}
        stats.update({f"normalized_{k}": v for k, v in r.normalized_cycle.items()})
        self.tracker.add(stats)
        self.last_snr = float(r.snr)
        self.accepted.append((rec, {"stats": stats, "summary": analysis.summary()}))
        self.statistics = {
            name: {"value": e.value, "std": e.std, "windows": e.windows} for name, e in self.tracker.estimates().items()
        }
        if stiffness is not None:
            self.stiffness = stiffness

    @property
    def converged(self) -> bool:
        """Whether the tracked statistics are stable."""
        return bool(self.accepted) and self.tracker.converged

    @property
    def probed_amplitude_mm(self) -> float:
        """Squeeze amplitude of the accepted windows, mm (NaN: none)."""
        return self.accepted[-1][0].amplitude_mm if self.accepted else math.nan

    @property
    def summary(self) -> dict[str, Any] | None:
        """Perception's summary of the last accepted window (None: none)."""
        return self.accepted[-1][1]["summary"] if self.accepted else None

    def vision_findings(self) -> VisionFindings:
        """What the windows measured, for the decision."""
        return VisionFindings(
            statistics={name: v["value"] for name, v in self.statistics.items()},
            converged=self.converged,
            snr=self.last_snr,
            probed_amplitude_mm=self.probed_amplitude_mm,
            summary=self.summary,
        )


class _Probe:
    """One run of the loop; keeps what it gathered so the ``finally`` (or the shutdown guard) can report it.

    The loop's phases reach the gripper through :attr:`motion` (every call
    passes the stop's :class:`~palpate.policy.loop.shutdown.MotionFence`);
    the release goes to the guarded actuator itself, once (:attr:`release`).
    """

    def __init__(self, rig: Rig, writer: RunWriter | None, stop: StopRequest,
                 on_window: Callable[[WindowLine], None] | None, model: Any) -> None:
        self.rig = rig
        self.cfg = rig.config
        self.writer = writer
        self.stop = stop
        self.on_window = on_window
        self.model = model
        self.result = ProbeResult()
        self.contact: Contact | None = None
        self.approach = Trace()  # the contact search, filled as it happens
        self.traces: list[Trace] = []  # every phase's trace, for the limits report
        self.loop: WindowLoop | None = None
        self.grip: GripCheckResult | None = None
        self.spectroscopy: SpectroscopyPhase | None = None
        self.spectroscopy_saved = False  # its moves and ``spectroscopy`` event are recorded
        self.started = False
        self.forced_reason: str | None = None  # set when the shutdown guard released the rig
        self._records = threading.RLock()
        self.fence = MotionFence(stop)
        self.motion = FencedActuator(rig.actuator, self.fence)
        self.release = OnceRelease(self._release_gripper)
        self.attached = AttachedRun(self.fence, self.release, record=self.forced_stop)

    # -- records ---------------------------------------------------------------------
    def write_start(self) -> None:
        """The start record (once); ``device`` is None when the device never connected."""
        with self._records:
            if self.writer is None or self.started:
                return
            cfg = self.cfg
            self.writer.start(config=to_plain(cfg), seed=cfg.camera.seed, device=self.result.device,
                              limits=cfg.limits.describe())
            self.started = True

    def _event(self, event: str, **payload: Any) -> None:
        if self.writer is not None:
            self.writer.event(event, **payload)

    def _save_window(self, rec: WindowRecording, **payload: Any) -> None:
        self.traces.append(rec.trace)
        label = "reference" if rec.index < 0 else f"window_{rec.index:03d}"
        name = files = None
        if self.writer is not None:
            scene = self.cfg.camera.settings  # a simulated scene names what it films: the truth's labels
            labels = ClipLabels(object=getattr(scene, "object", None), fill_index=getattr(scene, "fill", None))
            meta = window_clip_meta(rec, payload.get("trials"), extra={"phase": label}, labels=labels)
            files = self.writer.save_recording(label, trace=rec.trace, effort_unit=self.rig.actuator.effort_unit,
                                               meta=meta, frames=rec.frames, frame_t=rec.frame_t,
                                               frame_index=rec.frame_index, fps=meta.fps or self.rig.camera.fps)
            name = files["meta"]
        self._event(
            "reference" if rec.index < 0 else "window", index=rec.index, file=name, files=files,
            complete=rec.complete,
            amplitude_mm=rec.amplitude_mm, period_s=rec.period_s, cycles=rec.cycles, frames=len(rec.frames),
            peak_effort=rec.peak_effort, rest_effort=rec.rest_effort, rest_opening_mm=rec.rest_opening_mm, **payload,
        )

    def _save_approach(self, ended: str) -> None:
        """``approach.trace.csv`` (the named Trace columns) and an ``approach`` event saying how the search ended."""
        self.traces.append(self.approach)
        name = files = None
        if self.writer is not None:
            files = self.writer.save_recording("approach", trace=self.approach,
                                               effort_unit=self.rig.actuator.effort_unit,
                                               meta=ClipMeta(source="probe", extra={"phase": "approach",
                                                                                    "ended": ended}))
            name = files["meta"]
        last = self.approach[-1] if len(self.approach) else None
        self._event("approach", file=name, files=files, setpoints=len(self.approach), ended=ended,
                    last_opening_mm=None if last is None else last.opening_mm,
                    last_effort=None if last is None else last.effort)

    # -- phases ----------------------------------------------------------------------
    def run(self) -> None:
        rig, cfg, res, motion = self.rig, self.cfg, self.result, self.motion
        if self.stop.requested:
            raise OperatorStopError(f"operator stop before the start ({self.stop.describe()})")
        info = motion.connect()
        res.device = to_plain(info)
        rig.camera.open()  # before the start record, which holds what the camera reported back
        res.device["camera"] = rig.camera_info()
        self.write_start()
        for line in cfg.limits.describe():
            _log.info(line)
        motion.enable()
        ended = "interrupted"
        try:
            self.contact = contact = find_contact(
                motion, rig.clock, cfg.probe.contact, should_stop=lambda: self.stop.requested, trace=self.approach
            )
            ended = f"contact by {contact.detected_by}"
        except Exception as exc:
            ended = status_of(exc)[1]
            raise
        finally:
            self._save_approach(ended)
        res.contact_mm = contact.opening_mm
        motion.set_contact(contact.opening_mm)
        self._event("contact", opening_mm=contact.opening_mm, rest_effort=contact.rest_effort,
                    free_effort=contact.free_effort, detected_by=contact.detected_by)
        self.loop = WindowLoop(
            motion, rig.camera, rig.clock, cfg, contact, stop_requested=lambda: self.stop.requested,
            on_event=self._event, on_recording=self._save_window, on_window=self.on_window,
        )
        res.windows = self.loop.windows
        outcome = self.loop.run()
        status, res.reason = outcome.status, outcome.reason
        rested = self.loop.contact  # its rest effort the still window's (an object that relaxes holds less)
        if status is Status.ENOUGH and cfg.probe.spectroscopy.enabled:
            self._spectroscopy(rested)  # before the grip check: see palpate.policy.loop.spectroscopy
        if status in (Status.ENOUGH, Status.RIGID) and cfg.probe.grip_check.enabled:
            status = self._grip_check(rested) or status
        res.status = status

    def _spectroscopy(self, contact: Contact) -> None:
        """The spectroscopy phase at the accepted windows' amplitude; its ``spectroscopy`` event holds the response."""
        cfg, fps = self.cfg, float(self.rig.camera.fps)
        limits = self.rig.actuator.limits
        settings = cfg.probe.spectroscopy
        self.spectroscopy = phase = SpectroscopyPhase(
            self.motion, self.rig.camera, self.rig.clock, contact, settings, cfg.probe.damage,
            window_amplitude_mm=self.loop.probed_amplitude_mm,
            ceiling_mm=lambda period_s: amplitude_ceiling(limits, contact.opening_mm, period_s, fps),
            stop_requested=lambda: self.stop.requested, on_step=self._save_spectroscopy_step,
            axis_xy=None if self.loop.geometry is None else self.loop.geometry["axis_xy"],
        )
        response = phase.run()
        self.result.frequency_response = response
        self._save_spectroscopy(response)

    def _save_spectroscopy(self, response: FrequencyResponse | None, **payload: Any) -> None:
        """The phase's moves (``spectroscopy_moves.*``) and its ``spectroscopy`` event.

        ``response`` None: the phase was cut short; the record then holds the
        points of the steps that finished, with ``complete`` false.
        """
        phase, settings = self.spectroscopy, self.cfg.probe.spectroscopy
        self.traces.append(phase.moves)
        name = files = None
        if self.writer is not None:
            files = self.writer.save_recording("spectroscopy_moves", trace=phase.moves,
                                               effort_unit=self.rig.actuator.effort_unit,
                                               meta=ClipMeta(source="probe", extra={"phase": "spectroscopy moves"}))
            name = files["meta"]
        complete = response is not None
        response = phase.response() if response is None else response  # cut short: the steps finished
        self._event("spectroscopy", file=name, files=files, complete=complete, points=response.as_table(),
                    loss_tangent=median_loss_tangent(response), effort_unit=self.rig.actuator.effort_unit,
                    window_amplitude_mm=phase.window_amplitude_mm, preload_mm=phase.preload_mm,
                    amplitude_fraction=settings.amplitude_fraction, preload_fraction=settings.preload_fraction,
                    cycles=settings.cycles, periods_s=list(settings.periods_s),
                    steps=[{"index": s.index, "period_s": s.period_s, "amplitude_mm": s.amplitude_mm,
                            "mean_compression_mm": s.mean_compression_mm, "measured": s.point is not None,
                            "contact_lost": s.contact_lost, "problem": s.problem} for s in phase.steps],
                    **payload)
        self.spectroscopy_saved = True

    def _save_spectroscopy_step(self, step: SpectroscopyStep, **payload: Any) -> None:
        """A step's files (as a window's: ``spectroscopy_NN.*``) and its ``spectroscopy_step`` event."""
        rec = step.recording
        name = files = None
        if rec is not None:
            self.traces.append(rec.trace)
            if self.writer is not None:
                scene = self.cfg.camera.settings
                labels = ClipLabels(object=getattr(scene, "object", None), fill_index=getattr(scene, "fill", None))
                # the commanded period in whole frames: the step's frames hold exactly its cycles
                period = [{"analysis": {"period_frames": (len(rec.frames) - 1) / rec.cycles}}] if rec.complete \
                    else None
                meta = window_clip_meta(rec, period, extra={"phase": "spectroscopy", "step": step.index},
                                        labels=labels)
                files = self.writer.save_recording(f"spectroscopy_{step.index:02d}", trace=rec.trace,
                                                   effort_unit=self.rig.actuator.effort_unit, meta=meta,
                                                   frames=rec.frames, frame_t=rec.frame_t,
                                                   frame_index=rec.frame_index, fps=meta.fps or self.rig.camera.fps)
                name = files["meta"]
        self._event("spectroscopy_step", file=name, files=files, **step.to_plain(), **payload)

    def _grip_check(self, contact: Contact) -> Status | None:
        cfg = self.cfg
        max_closing = press_ceiling(self.rig.actuator.limits, contact.opening_mm, cfg.decision)
        self.grip = GripCheckResult(proof_effort=cfg.probe.grip_check.proof_factor * cfg.decision.lift_effort)
        try:
            grip_check(
                self.motion, self.rig.clock, contact, cfg.probe.grip_check, cfg.probe.damage,
                lift_effort=cfg.decision.lift_effort, max_closing_mm=max_closing,
                rate_hz=cfg.probe.contact.rate_hz, stop_requested=lambda: self.stop.requested, result=self.grip,
            )
        finally:
            self.traces.append(self.grip.trace)
            if self.writer is not None:
                files = self.writer.save_recording("grip_check", trace=self.grip.trace,
                                                   effort_unit=self.rig.actuator.effort_unit,
                                                   meta=ClipMeta(source="probe", extra={"phase": "grip_check"}))
                self._event("grip_check", file=files["meta"], files=files, **self.grip.to_plain())
        self.result.grip_check = self.grip
        if self.grip.damage_kind is not None:
            self.result.reason = self.grip.damage_reason
            return Status.FRAGILE
        return None

    # -- the safe state ------------------------------------------------------------------
    def release_opening(self) -> float | None:
        """Where the gripper opens to: contact plus the release clearance, mm (None: contact unknown)."""
        contact = self.contact
        return None if contact is None else contact.opening_mm + self.cfg.probe.release_clearance_mm

    def _release_gripper(self) -> list[str]:
        """The gripper's safe state (open to contact or wider, torque off): the release path of :meth:`Rig.close`."""
        return release_safely(self.rig.actuator, (), opening_mm=self.release_opening(),
                              log_as=f"rig {self.cfg.name}")

    def _close_camera(self) -> list[str]:
        try:
            self.rig.camera.close()
        except Exception as exc:  # noqa: BLE001 - reported in the safe state, as release_safely does
            _log.error("rig %s: camera: close failed: %s", self.cfg.name, exc)
            return [f"camera: close failed: {exc}"]
        return []

    def forced_stop(self, reason: str, problems: list[str]) -> int | None:
        """The stop record of a run the shutdown guard released (guard thread); returns the exit code recorded.

        None when the run has no records.  When the loop wrote its own stop
        record first, that one stands and its exit code is returned.
        """
        self.forced_reason = reason
        if self.writer is None:
            return None
        with self._records:
            if not self.writer.stopped:
                res = self.result
                res.status, res.reason = after_safe_state(Status.OPERATOR_STOP, f"operator stop: {reason}", problems)
                res.safe_state = list(problems)
                try:
                    res.limits = limits_report(self.rig.actuator, res.contact_mm, list(self.traces))
                except Exception:  # noqa: BLE001 - the stop record must still be written
                    _log.exception("probe: the limits report failed")
                self.write_start()
                res.run_dir = str(self.writer.path)
                self.writer.stop(status=res.status, exit_code=res.exit_code, reason=res.reason, result=res)
            return self.writer.exit_code

    # -- the end -----------------------------------------------------------------------
    def collect(self) -> None:
        """Copy what the windows found into the result (also after an exception)."""
        loop, res = self.loop, self.result
        if loop is not None:
            res.statistics, res.stiffness, res.converged = loop.statistics, loop.stiffness, loop.converged

    def force_curve(self) -> ForceCurve:
        """The harmless windows' deepest squeezes and peaks, then the grip check's presses.

        Safe: the largest closing any of them left without damage; damage: the
        grip check's damaging press, else the deepest squeeze of the window
        (or spectroscopy step) cut short by damage.
        """
        loop, contact = self.loop, self.contact
        harmless = [] if loop is None else loop.harmless
        closing = [c for c, _ in harmless]
        effort = [e for _, e in harmless]
        safe = max(closing, default=0.0)
        damage_at = None
        if self.grip is not None:
            closing += list(self.grip.closing_mm)
            effort += list(self.grip.peak_effort)
            safe, damage_at = max(safe, self.grip.safe_closing_mm), self.grip.damage_closing_mm
        elif self.result.status is Status.FRAGILE and loop is not None and loop.pending is not None \
                and contact is not None:
            damage_at = loop.pending.deepest_mm(contact.opening_mm)
        elif self.result.status is Status.FRAGILE and contact is not None and self.spectroscopy is not None \
                and self.spectroscopy.pending is not None and self.spectroscopy.pending.recording is not None:
            damage_at = self.spectroscopy.pending.recording.deepest_mm(contact.opening_mm)
        return ForceCurve(closing, effort, self.rig.actuator.effort_unit, "windows and grip check",
                          safe_closing_mm=safe, damage_closing_mm=damage_at)

    def findings(self) -> Findings:
        res = self.result
        return assemble_findings(
            res.status, res.reason, contact_mm=None if self.contact is None else self.contact.opening_mm,
            curve=self.force_curve(), vision=None if self.loop is None else self.loop.vision_findings(),
            snr_threshold=self.cfg.probe.ramp.snr_threshold,
            loss_tangent=median_loss_tangent(res.frequency_response),
        )


def run_probe(
    rig: Rig,
    *,
    writer: RunWriter | None = None,
    stop: StopRequest | None = None,
    on_window: Callable[[WindowLine], None] | None = None,
    model: Any = None,
    dry_run: bool = False,
) -> ProbeResult:
    """Run the probing loop on a built rig; never raises for device, camera or operator stops.

    An exception no status stands for (a bug) is recorded as status ``error``
    in the stop record, after the safe state, and raised again.

    Parameters
    ----------
    rig : Rig
        Built, not yet connected; it is closed (safe state) on return.
    writer : RunWriter, optional
        Where the records go (start, events, stop).
    stop : StopRequest, optional
        Graded operator stop (see :func:`~palpate.policy.loop.shutdown.graded_stop`);
        the run attaches itself to it, so its shutdown guard can release the rig.
    on_window : callable, optional
        Called with one :class:`WindowLine` per window (A, G, E, SNR, nu, action) as it ends.
    model : LinearModel, optional
        A trained classifier for the decision.
    dry_run : bool
        Judge the run as a dry run (:class:`DryRunCheck`; it decides the exit code).

    Returns
    -------
    ProbeResult
        ``status`` says how it ended; the stop record holds the same status,
        reason and ``exit_code``.
    """
    stop = stop or StopRequest()
    probe = _Probe(rig, writer, stop, on_window, model)
    res = probe.result
    stop.attach(probe.attached)
    try:
        probe.run()
    except (Exception, KeyboardInterrupt) as exc:
        res.status, res.reason = status_of(exc)
        if res.status is Status.OPERATOR_STOP and stop.sources and stop.describe() not in res.reason:
            res.reason = f"{res.reason} (asked by {stop.describe()})"
        if res.status is Status.ERROR:
            _log.error("probe: %s", res.reason)
            raise
    finally:
        try:
            _finish(probe, dry_run=dry_run)
        finally:
            stop.detach(probe.attached)
    return res


def _finish(probe: _Probe, *, dry_run: bool = False) -> None:
    """Safe state first, then the decision and the stop record; each step survives the others."""
    res, rig, cfg = probe.result, probe.rig, probe.cfg
    probe.stop.finishing = True
    res.safe_state = (probe.release("loop") or []) + probe._close_camera()
    if probe.forced_reason is not None:  # the guard released the rig (and may have written the record)
        res.status, res.reason = Status.OPERATOR_STOP, f"operator stop: {probe.forced_reason}"
    res.status, res.reason = after_safe_state(res.status, res.reason, res.safe_state)
    try:
        probe.collect()
        if probe.loop is not None and probe.loop.pending is not None:
            probe._save_window(probe.loop.pending, cut_short=res.reason)
        phase = probe.spectroscopy
        if phase is not None and not probe.spectroscopy_saved:  # cut short: what it did so far
            if phase.pending is not None:
                probe._save_spectroscopy_step(phase.pending, cut_short=res.reason)
            probe._save_spectroscopy(None, cut_short=res.reason)
        res.limits = limits_report(rig.actuator, res.contact_mm, probe.traces)
        res.decision = decide(probe.findings(), cfg.decision, model=probe.model)
    except Exception as exc:  # noqa: BLE001 - the stop record must still be written
        _log.exception("probe: summarising failed")
        res.reason = f"{res.reason}; summarising failed: {exc}"
    finally:
        if dry_run:
            limits = res.limits
            res.dry_run = DryRunCheck(ok=limits is not None and limits.respected and limits.commands_clamped == 0,
                                      commands_clamped=None if limits is None else limits.commands_clamped)
        if probe.writer is not None:
            with probe._records:
                probe.write_start()
                res.run_dir = str(probe.writer.path)
                probe.writer.stop(status=res.status, exit_code=res.exit_code, reason=res.reason, result=res)
                probe.writer.close()

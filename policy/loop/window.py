"""One probing window: whole cycles of the squeeze, filmed frame by frame, then analysed.

Recording (:class:`WindowRecorder`): the
:class:`~palpate.actuators.stimulus.StimulusStreamer` commands
``d(t) = A (1 - cos 2 pi t/T) / 2`` below the contact opening for a whole
number of cycles at the camera's frame rate, and one frame is grabbed per
tick with its timestamp.  Every command and reading is kept as it happens,
so a window cut short by a fault still has its trace.  At each cycle
boundary the recorder checks for a crush: the peak effort of a cycle fell by
more than ``damage.peak_effort_drop`` from the previous cycle's peak, which
raises :class:`~palpate.policy.loop.errors.DamageError` at once (the rule is
:mod:`palpate.policy.loop.damage`).  After the last cycle the jaws rest at
contact for ``window.settle_s`` and the rest opening and effort are
measured; the loop compares them with the still reference window's
(:func:`~palpate.policy.loop.damage.confirmed_rest_problem`, which reads a
fall again after a recovery hold).  A permanent set is not looked for at
the cycles' rest points: there a viscoelastic object's relaxed part still
pulls, its effort falling cycle after cycle with nothing damaged, and only
time (a relaxation recovers, a set does not) tells the two apart.

Analysis (:func:`analyze_window`): the achieved stimulus is estimated from
the measured openings (never from the commands), and its period in frames
(achieved period in s times the measured frame rate) is the period the
matched filter and the harmonic statistics use.

A coded stimulus (``window.stimulus.kind`` ``multisine`` or ``prbs``,
:mod:`palpate.policy.loop.coded_window`) replaces the raised cosine: it
repeats at the speed-matched repetition of the sine's period (so every
limit and the ramp's ceiling hold), ``cycles`` counts repetitions, the
cycle-boundary checks fall at the repetitions' ends (where the code is
back at contact with zero speed), and the window is analysed by the coded
matched filter against the achieved depth.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from palpate.actuators.base import ActuatorState, Clock
from palpate.actuators.limits import GuardedActuator
from palpate.actuators.stimulus import SqueezeWaveform, StimulusEstimate, StimulusStreamer, estimate_stimulus
from palpate.actuators.stimulus_codes import waveform_from_settings
from palpate.actuators.trace import Trace
from palpate.errors import OperatorStopError, UserError
from palpate.perception.pipeline import AnalysisResult, AnalysisSettings, DetectionCache, analyze_video
from palpate.policy.loop.contact import Contact, settle, settled
from palpate.policy.loop.damage import crushed
from palpate.policy.loop.errors import DamageError
from palpate.policy.loop.ramp import Observation
from palpate.policy.loop.recording import WindowRecording as StoredPhase
from palpate.policy.loop.recording import grey_float
from palpate.policy.loop.coded_window import achieved_code, analyze_coded, code_params, is_coded, window_waveform
from palpate.policy.loop.rig import DamageSettings, StimulusSettings, WindowSettings
from palpate.sensing.base import FrameSource
from palpate.sensing.clip_meta import CODED_WAVEFORMS, ClipGeometry, ClipLabels, ClipMeta, ClipStimulus
from palpate.sensing.video_writer import to_uint8

__all__ = [
    "WindowRecording",
    "WindowRecorder",
    "achieved_stimulus",
    "WindowAnalysis",
    "analyze_window",
    "observation",
    "period_of",
    "analysis_period",
    "video_phase",
    "window_clip_meta",
    "code_description",
    "stimulus_fields",
    "recording_of_phase",
]

_log = logging.getLogger(__name__)

#: grey levels outside this range in the amplified video count as clipped (the ramp's saturation test)
GREY_RANGE = (0.0, 255.0)


@dataclass
class WindowRecording:
    """What one window recorded (possibly cut short).

    Attributes
    ----------
    index : int
        Window number from 0.
    amplitude_mm, period_s : float
        Commanded squeeze amplitude (mm) and period (s; for a code, one repetition).
    cycles : int
        Commanded number of cycles (repetitions of a code).
    frames : list of ndarray, each (rows, cols) uint8, or (rows, cols, 3) uint8 BGR
        One frame per tick, as the camera gave it rounded to 8-bit levels (the
        form it is stored in, so a replay analyses the same frames).
    frame_t : list of float
        Capture times, s on the rig clock.
    frame_index : list of int
        The source's frame counters (gaps are dropped frames).
    trace : Trace
        One row per tick (``t_s`` when the command was sent), times in s on the rig clock.
    peak_effort : list of float
        Peak effort of each finished cycle, device unit.
    rest_effort : float
        Effort at contact after the window (NaN until measured).
    rest_opening_mm : float
        Measured opening at contact after the window, mm.
    complete : bool
        Whether every cycle was recorded.
    clipped_pixels : int
        Pixels of float frames outside 0..255 that the rounding to 8 bits clipped.
    camera_dtype : str
        The dtype the camera delivered (``uint8``: stored exactly).
    stimulus : StimulusSettings
        The waveform played (default the raised cosine).
    sine_period_s : float
        The sine period the code's repetition was matched to, s (``period_s`` for the sine; NaN: unknown).
    """

    index: int
    amplitude_mm: float
    period_s: float
    cycles: int
    frames: list[np.ndarray] = field(default_factory=list)
    frame_t: list[float] = field(default_factory=list)
    frame_index: list[int] = field(default_factory=list)
    trace: Trace = field(default_factory=Trace)
    peak_effort: list[float] = field(default_factory=list)
    rest_effort: float = math.nan
    rest_opening_mm: float = math.nan
    complete: bool = False
    clipped_pixels: int = 0
    camera_dtype: str = ""
    stimulus: StimulusSettings = field(default_factory=StimulusSettings)
    sine_period_s: float = math.nan

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything as arrays: the old ``window_NNN.npz`` form (runs now store the files of
        :mod:`palpate.policy.loop.recording`; grey float32 frames here).

        ``frames (n, rows, cols) float32``, ``frame_t (n,)`` s,
        ``frame_index (n,)``, ``trace.<column> (m,)`` (one array per
        :class:`~palpate.actuators.trace.Trace` column), ``peak_effort (cycles,)``.
        """
        frames = grey_float(np.stack(self.frames)) if self.frames else np.zeros((0, 0, 0), np.float32)
        return {
            "frames": frames,
            "frame_t": np.asarray(self.frame_t, dtype=float),
            "frame_index": np.asarray(self.frame_index, dtype=np.int64),
            **self.trace.to_arrays("trace"),
            "peak_effort": np.asarray(self.peak_effort, dtype=float),
        }

    @property
    def measured_fps(self) -> float:
        """Frame rate from the frame timestamps (median interval), Hz; NaN with < 2 frames."""
        if len(self.frame_t) < 2:
            return math.nan
        dt = float(np.median(np.diff(self.frame_t)))
        return 1.0 / dt if dt > 0 else math.nan

    def deepest_mm(self, contact_mm: float) -> float:
        """Deepest measured squeeze below contact, mm (0 when nothing was measured)."""
        measured = self.trace.opening_mm
        measured = measured[np.isfinite(measured)]
        return float(max(0.0, contact_mm - measured.min())) if measured.size else 0.0


def period_of(settings: WindowSettings, fps: float) -> float:
    """Commanded period in s (``period_s``, or ``period_frames`` at ``fps``)."""
    return settings.period_s if settings.period_s is not None else settings.period_frames / fps


class _Watch:
    """The actuator as the streamer sees it (a :class:`~palpate.actuators.base.CommandChannel`).

    Commands and readings pass through to the guard; every tick is kept and checked.
    """

    def __init__(self, recorder: WindowRecorder) -> None:
        self._r = recorder
        self.name = recorder.actuator.name
        self.effort_unit = recorder.actuator.effort_unit
        self._t_command = math.nan
        self._command = math.nan

    def command_opening(self, opening_mm: float) -> None:
        self._t_command = self._r.clock.now()
        self._command = float(opening_mm)
        self._r.actuator.command_opening(opening_mm)

    def read_state(self) -> ActuatorState:
        state = self._r.actuator.read_state()
        self._r._on_state(self._t_command, self._command, state)
        return state


class WindowRecorder:
    """Record one window; the partial recording stays in :attr:`recording` whatever happens.

    Parameters
    ----------
    actuator : GuardedActuator
        Enabled, resting at contact.
    camera : FrameSource
        Opened.
    clock : Clock
    contact : Contact
    damage : DamageSettings
    stop_requested : callable
        Polled at each cycle boundary; True finishes the window there with
        :class:`~palpate.errors.OperatorStopError`.
    """

    def __init__(
        self,
        actuator: GuardedActuator,
        camera: FrameSource,
        clock: Clock,
        contact: Contact,
        damage: DamageSettings,
        *,
        stop_requested: Callable[[], bool] = lambda: False,
    ) -> None:
        self.actuator = actuator
        self.camera = camera
        self.clock = clock
        self.contact = contact
        self.damage = damage
        self.stop_requested = stop_requested
        self.recording: WindowRecording | None = None
        self._t0 = math.nan
        self._cycle = 0
        self._cycle_peak = -math.inf
        self._cycle_span = (math.inf, -math.inf)  # narrowest and widest measured opening of the cycle, mm
        self._strokes: list[float] = []  # each ended cycle's measured stroke, mm

    def record(self, index: int, amplitude_mm: float, settings: WindowSettings) -> WindowRecording:
        """Squeeze ``settings.cycles`` cycles at ``amplitude_mm`` and film them.

        Raises
        ------
        DamageError, OperatorStopError
            At a cycle boundary (the recording so far stays in :attr:`recording`).
        ActuatorError, SourceError
            From the device or the camera, as they happen.
        """
        fps = float(self.camera.fps)
        period = period_of(settings, fps)
        stimulus = settings.stimulus
        if is_coded(stimulus):  # the code's repetition is speed-matched to the sine of ``period``
            waveform = window_waveform(stimulus, self.contact.opening_mm, float(amplitude_mm), period, fps)
        else:
            waveform = SqueezeWaveform(self.contact.opening_mm, float(amplitude_mm), period)
        self.recording = rec = WindowRecording(index, float(amplitude_mm), float(waveform.period_s), settings.cycles,
                                               stimulus=stimulus, sine_period_s=period)
        limits = self.actuator.limits
        waveform.check(max_amplitude_mm=limits.max_amplitude_mm, max_speed_mm_s=limits.max_speed_mm_s)
        self._t0 = self.clock.now()
        self._cycle, self._cycle_peak = 0, -math.inf
        self._cycle_span, self._strokes = (math.inf, -math.inf), []
        streamer = StimulusStreamer(_Watch(self), self.clock, fps, on_tick=self._grab)
        streamer.run(waveform, settings.cycles)
        rec.rest_opening_mm, rec.rest_effort = settled(settle(self.actuator, self.clock, settings.settle_s))
        rec.complete = True
        return rec

    def _grab(self, _t: float) -> None:
        frame = self.camera.read()
        rec = self.recording
        image = np.asarray(frame.image)
        if image.dtype != np.uint8:
            rec.clipped_pixels += int(np.count_nonzero((image < -0.5) | (image > 255.5)))
        rec.camera_dtype = str(image.dtype)
        rec.frames.append(to_uint8(image))
        rec.frame_t.append(float(frame.t))
        rec.frame_index.append(int(frame.index))

    def _on_state(self, t_command: float, command: float, state: ActuatorState) -> None:
        rec = self.recording
        rec.trace.append(t_command, command, state.t, state.opening_mm, state.effort)
        cycle = int(math.floor((t_command - self._t0) / rec.period_s + 1e-6))
        if cycle > self._cycle:
            self._end_cycle(state)
            self._cycle = cycle
            self._cycle_peak = -math.inf
            self._cycle_span = (math.inf, -math.inf)
        if math.isfinite(state.effort):
            self._cycle_peak = max(self._cycle_peak, state.effort)
        if math.isfinite(state.opening_mm):
            narrowest, widest = self._cycle_span
            self._cycle_span = (min(narrowest, state.opening_mm), max(widest, state.opening_mm))

    def _end_cycle(self, rest_state: ActuatorState) -> None:
        """Checks at the rest point that ends a cycle (``rest_state`` is its reading)."""
        rec, dmg = self.recording, self.damage
        narrowest, widest = self._cycle_span
        stroke = widest - narrowest if widest >= narrowest else math.nan
        if math.isfinite(self._cycle_peak):
            previous = rec.peak_effort[-1] if rec.peak_effort else math.nan
            previous_stroke = self._strokes[-1] if self._strokes else math.nan
            rec.peak_effort.append(self._cycle_peak)
            self._strokes.append(stroke)
            # the still reference (no squeeze) has no peaks to compare: its effort falling while the jaws
            # hold still is the object relaxing under the contact's preload (recorded by the loop)
            if rec.amplitude_mm > 0 and crushed(previous, self._cycle_peak, dmg, previous_stroke_mm=previous_stroke,
                                                stroke_mm=stroke):
                raise DamageError(
                    "crushed",
                    f"peak effort fell from {previous:.3g} to {self._cycle_peak:.3g} {rest_state.effort_unit} "
                    f"in cycle {len(rec.peak_effort) - 1} of window {rec.index}: crushed",
                )
        # no rest-effort check here: at a cycle's rest point a viscoelastic object's relaxed part still pulls,
        # so its effort falls cycle after cycle although nothing is damaged; a set is told from that only by
        # time (a relaxation recovers), which the loop's check after the window's settle gives it
        if self.stop_requested():
            raise OperatorStopError(f"operator stop: window {rec.index} ended after cycle {self._cycle}")


def achieved_stimulus(rec: WindowRecording) -> StimulusEstimate | None:
    """The squeeze as measured in the window's trace; None when it cannot be estimated.

    For a code: its measured depth range and lag (:func:`~palpate.policy.loop.coded_window.achieved_code`).
    """
    trace = rec.trace
    if len(trace) < 8:
        return None
    if is_coded(rec.stimulus):
        return achieved_code(trace, rec.period_s, rec.cycles)
    t0 = trace[0].t_s
    try:
        return estimate_stimulus(trace.state_t_s - t0, trace.opening_mm, rec.period_s)
    except ValueError as exc:
        _log.warning("window %d: achieved stimulus not estimated (%s)", rec.index, exc)
        return None


@dataclass(frozen=True)
class WindowAnalysis:
    """Perception's answer for one window at one gain, with the stimulus it used."""

    result: AnalysisResult  # or, for a code, a CodedWindowResult (the same members the loop reads)
    achieved: StimulusEstimate | None
    period_frames: float
    period_source: str
    clip_fraction: float

    def summary(self) -> dict[str, object]:
        """JSON-ready: perception's summary plus the stimulus and clipping."""
        out = dict(self.result.summary())
        out["clip_fraction"] = self.clip_fraction
        out["period_source"] = self.period_source
        if self.achieved is not None:
            a = self.achieved
            out["achieved"] = {
                "amplitude_mm": a.amplitude_mm, "amplitude_sd_mm": a.amplitude_sd_mm,
                "period_s": a.period_s, "period_sd_s": a.period_sd_s, "lag_s": a.lag_s,
            }
        return out


def video_phase(rec: WindowRecording, achieved: StimulusEstimate) -> float | None:
    """The achieved squeeze's phase referred to the window's first video frame, rad.

    The estimate's model is ``offset + r cos(2 pi (t - t0) / T - phase)`` with
    ``t0`` the first command's time; perception's convention is the opening
    at frame k as ``offset + r cos(2 pi k / T_frames - phase_video)``, so
    ``phase_video = phase - 2 pi (t_frame0 - t0) / T``.  It tells
    perception which half-cycle closes the jaws, so the axis of compression
    is found even where the bulge is as large as the compression.
    """
    if not rec.frame_t or not rec.trace:
        return None
    t0 = rec.trace[0].t_s
    return achieved.phase_rad - 2.0 * math.pi * (float(rec.frame_t[0]) - t0) / achieved.period_s


def analysis_period(rec: WindowRecording, achieved: StimulusEstimate | None) -> tuple[float, str]:
    """The period the analysis uses, frames, and where it came from.

    The achieved period (measured openings) when it is within 25 % of the
    commanded one, else the commanded; times the measured frame rate.
    """
    fps = rec.measured_fps
    if not math.isfinite(fps):
        fps = 1.0 / rec.period_s  # degenerate; perception will refuse the clip
    if achieved is not None and abs(achieved.period_s - rec.period_s) < 0.25 * rec.period_s:
        return achieved.period_s * fps, "achieved (measured openings)"
    return rec.period_s * fps, "commanded (achieved stimulus not measurable)"


def whole_cycle_frames(rec: WindowRecording, period_frames: float) -> int:
    """Frames of the window's whole cycles at ``period_frames`` (at least 1)."""
    return max(int(math.floor(rec.cycles * period_frames + 1e-6)), 1)


def code_description(rec: WindowRecording) -> dict[str, object]:
    """A coded window's stimulus for its clip metadata: the family's settings, repetition and lines."""
    stimulus = rec.stimulus
    waveform = waveform_from_settings(stimulus.kind, 1.0, 0.0, rec.period_s, **code_params(stimulus))
    out: dict[str, object] = {"seed": stimulus.seed}
    if stimulus.kind == "multisine":
        out["harmonics"] = list(waveform.harmonics)
    if stimulus.kind == "prbs":
        out["order"] = int(waveform.order)
    out["repetition_s"] = rec.period_s
    out["sine_period_s"] = rec.sine_period_s if math.isfinite(rec.sine_period_s) else None
    out["frequencies_hz"] = [float(f) for f in waveform.frequencies_hz]
    out["reference"] = "achieved depth (contact minus the measured openings of the trace) at the frames' times"
    return out


def stimulus_fields(clip: ClipMeta | None) -> dict[str, object]:
    """The :class:`WindowRecording` fields naming the stimulus a recorded window's clip metadata describes.

    ``{"stimulus": StimulusSettings, "sine_period_s": float}``: the raised
    cosine for a clip without a code (or without metadata), else the code's
    family and settings, so a replay analyses the window as the loop did::

        WindowRecording(..., **stimulus_fields(read_window(run, name).clip))
    """
    stimulus = None if clip is None else clip.stimulus
    if stimulus is None or stimulus.waveform not in CODED_WAVEFORMS:
        return {"stimulus": StimulusSettings(), "sine_period_s": math.nan}
    code = stimulus.code or {}
    harmonics = code.get("harmonics") if stimulus.waveform == "multisine" else None
    order = code.get("order") if stimulus.waveform == "prbs" else None
    settings = StimulusSettings(kind=stimulus.waveform, harmonics=None if harmonics is None else tuple(harmonics),
                                order=None if order is None else int(order), seed=int(code.get("seed", 0)))
    sine = code.get("sine_period_s")
    return {"stimulus": settings, "sine_period_s": float(sine) if sine is not None else math.nan}


def recording_of_phase(phase: StoredPhase, index: int | None = None) -> WindowRecording:
    """A stored window (:func:`palpate.policy.loop.recording.read_window`) as the loop recorded it.

    Amplitude, period (one repetition), cycles and the stimulus come from its
    clip metadata (``stimulus``, ``period_s``, ``extra.window``), so
    ``analyze_window(recording_of_phase(read_window(run, "window_002.yaml")), G, settings)``
    analyses a coded window with the coded filter as the loop did.

    Raises
    ------
    UserError
        A phase without clip metadata or without its period.
    """
    clip = phase.clip
    if clip is None or clip.completed().period_s is None:
        raise UserError("the recording has no clip metadata with its stimulus period (an old run's window: "
                        "use its record's period_s)")
    meta = clip.completed()
    extra = meta.extra or {}
    return WindowRecording(
        index=int(extra.get("window", 0) if index is None else index),
        amplitude_mm=float(meta.stimulus.amplitude_mm or 0.0),
        period_s=float(extra.get("commanded_period_s") or meta.period_s),
        cycles=int(meta.stimulus.cycles or 0),
        frames=list(phase.frames), frame_t=[float(t) for t in phase.frame_t],
        frame_index=[int(i) for i in phase.frame_index], trace=phase.trace,
        peak_effort=[float(p) for p in phase.peak_effort], complete=bool(extra.get("complete", True)),
        **stimulus_fields(clip),
    )


def window_clip_meta(rec: WindowRecording, trials: list[dict] | None = None, *,
                     extra: dict[str, object] | None = None, labels: ClipLabels | None = None) -> ClipMeta:
    """The clip metadata of a recorded window (``palpate analyze RUN/window_NNN.mkv`` reads it).

    Parameters
    ----------
    rec : WindowRecording
    trials : list of dict, optional
        The loop's analyses of the window (``gain``, ``analysis`` summary), last one used:
        its gain, period and geometry are the clip's.
    extra : dict, optional
        Added to the metadata's ``extra`` (the loop's verdicts on the window).
    labels : ClipLabels, optional
        What is filmed, where known (a simulated scene's object and fill level).
    """
    moving = rec.index >= 0 and rec.amplitude_mm > 0 and len(rec.trace) >= 8 and bool(rec.frames)
    achieved = achieved_stimulus(rec) if moving else None
    last = (trials or [{}])[-1]
    analysis = last.get("analysis") or {}
    if analysis.get("period_frames"):
        period_frames = float(analysis["period_frames"])
    elif rec.frames:
        period_frames = analysis_period(rec, achieved)[0]
    else:
        period_frames = None
    fps = rec.measured_fps
    geometry = ClipGeometry(
        center_xy=tuple(analysis["center_xy"]) if analysis.get("center_xy") else None,
        axis_xy=tuple(analysis["axis_xy"]) if analysis.get("axis_xy") else None,
        roi_xywh=tuple(int(v) for v in analysis["roi_xywh"]) if analysis.get("roi_xywh") else None,
    )
    coded = is_coded(rec.stimulus)
    phase = video_phase(rec, achieved) if achieved is not None and not coded else None
    if rec.clipped_pixels:
        total = sum(f.size for f in rec.frames) or 1
        _log.warning("window %d: %d of %d pixel values were outside 0..255 and clipped when stored as 8 bits",
                     rec.index, rec.clipped_pixels, total)
    whole = whole_cycle_frames(rec, period_frames) if period_frames and rec.index >= 0 else None
    return ClipMeta(
        source="probe",
        fps=fps if math.isfinite(fps) else None,
        analysis_frames=min(whole, len(rec.frames)) if whole else None,
        period_frames=period_frames if period_frames and math.isfinite(fps) else None,
        period_s=None if period_frames and math.isfinite(fps) else rec.period_s,
        gain=float(last["gain"]) if last.get("gain") is not None else None,
        stimulus=ClipStimulus(
            waveform=rec.stimulus.kind if coded else "raised_cosine",
            amplitude_mm=rec.amplitude_mm, amplitude_is="commanded", cycles=rec.cycles,
            achieved_amplitude_mm=None if achieved is None else float(achieved.amplitude_mm),
            phase_rad=None if phase is None or not math.isfinite(phase) else float(phase),
            code=code_description(rec) if coded else {},
        ),
        geometry=geometry,
        labels=labels if labels is not None else ClipLabels(),
        extra={
            "window": rec.index, "commanded_period_s": rec.period_s, "complete": rec.complete,
            "peak_effort": [float(v) for v in rec.peak_effort], "rest_effort": rec.rest_effort,
            "rest_opening_mm": rec.rest_opening_mm,
            "quantisation": {"camera_dtype": rec.camera_dtype or None, "stored": "uint8, rounded to nearest",
                             "clipped_pixels": rec.clipped_pixels},
            **(extra or {}),
        },
    )


def analyze_window(
    rec: WindowRecording,
    gain: float,
    settings: AnalysisSettings,
    *,
    achieved: StimulusEstimate | None = None,
    geometry: dict[str, object] | None = None,
    detection_cache: DetectionCache | None = None,
    energy_only: bool = False,
) -> WindowAnalysis:
    """Run perception on a recorded window with gain ``gain`` at the ACHIEVED period.

    Parameters
    ----------
    rec : WindowRecording
        A complete recording.
    gain : float
        Motion gain G.
    settings : AnalysisSettings
    achieved : StimulusEstimate, optional
        Reuse an estimate (the same window analysed at several gains).
    geometry : dict, optional
        ``center_xy``, ``axis_xy``, ``roi`` to hold fixed (from an earlier
        window), so statistics of successive windows are comparable.
    detection_cache : DetectionCache, optional
        One per window, reused at each gain the ramp tries (the detection of
        the unfiltered frames, the matched filter's temporal DFT and the
        structure metric do not depend on G).
    energy_only : bool, optional
        Only E, SNR and ``periodic`` are wanted (the still reference's noise
        floor): perception skips the fit of p and a and the statistics of nu
        (:func:`~palpate.perception.pipeline.analyze_video`'s ``energy_only``;
        the same E and SNR).  A coded window is analysed in full.

    Raises
    ------
    InputError
        When the window is too short for perception.

    A coded window (``rec.stimulus``) is analysed by the coded matched filter
    (:func:`~palpate.policy.loop.coded_window.analyze_coded`): ``geometry`` is
    not used there (the filter finds p and a from the consensus of the code's
    lines) and ``detection_cache`` keeps its G-independent analysis.
    """
    achieved = achieved_stimulus(rec) if achieved is None else achieved
    if is_coded(rec.stimulus):
        coded, period_frames, source = analyze_coded(rec, gain, settings, rec.stimulus,
                                                     detection_cache=detection_cache)
        clip = _clip_fraction(coded.filtered)
        return WindowAnalysis(coded, achieved, period_frames, source, clip)  # type: ignore[arg-type]
    period_frames, source = analysis_period(rec, achieved)
    video = grey_float(np.stack(rec.frames))
    video = video[: whole_cycle_frames(rec, period_frames)]
    phase = video_phase(rec, achieved) if achieved is not None else None
    result = analyze_video(video, period_frames, settings, gain=gain, stimulus_phase_rad=phase,
                           detection_cache=detection_cache, energy_only=energy_only, **(geometry or {}))
    # clipping is measured where the flow reads the amplified video (its crop): a saturated grey level there
    # corrupts the flow every statistic comes from, one outside it reaches no output
    clip = _clip_fraction(result.filtered_in_flow_region())
    return WindowAnalysis(result, achieved, float(period_frames), source, clip)


def _clip_fraction(filtered: np.ndarray) -> float:
    """Share of the amplified video's grey levels outside ``GREY_RANGE`` (over the frames and pixels given)."""
    low, high = GREY_RANGE
    if not filtered.size or (float(filtered.min()) >= low and float(filtered.max()) <= high):
        return 0.0  # two reductions instead of two comparisons' masks: most windows clip nothing
    return float(np.mean((filtered < low) | (filtered > high)))


def observation(rec: WindowRecording, analysis: WindowAnalysis,
                null_energy: float | Callable[[], float] = 0.0) -> Observation:
    """The ramp's view of an analysis (``null_energy``: E of the still reference at the same gain, or a callable
    giving it that the ramp calls only if it needs it)."""
    r = analysis.result
    return Observation(
        amplitude_mm=rec.amplitude_mm,
        gain=r.gain,
        energy=float(r.energy),
        snr=float(r.snr),
        flow_abs=float(r.abs_flow),
        clip_fraction=analysis.clip_fraction,
        null_energy=null_energy if callable(null_energy) else float(null_energy),
        periodic=bool(r.periodic),
    )

"""A probing window with a coded stimulus (multisine or m-sequence): its waveform, reference and analysis.

Selected by ``probe.window.stimulus.kind`` (:class:`~palpate.policy.loop.rig.StimulusSettings`);
the default ``sine`` never reaches this module.

Waveform (:func:`window_waveform`): the code repeats every
``speed_matched_period_s(kind, T)`` s, ``T`` the window's sine period
(``period_s``, or ``period_frames`` at the camera's rate), so at every
amplitude its peak speed equals the raised cosine's: the ramp's amplitude
ceiling (computed for the sine) and every limit hold unchanged, and
:class:`~palpate.policy.loop.window.WindowRecorder` checks the code against
the limits as it checks the sine.  The repetition is rounded up to whole
frames (ticks of the streamer), which only slows it.  ``window.cycles``
counts repetitions; a window then lasts ``cycles`` repetitions, e.g.
4 x 78 = 312 frames for the default multisine at T = 15 frames (5.14 T
per repetition) or 4 x 113 = 452 frames for the order-4 m-sequence
(7.5 T), against 60 frames for the sine: at 60 fps 5.2 s and 7.5 s, and
the coded filter needs at least 3 repetitions (``cycles >= 3`` holds).

Reference (:func:`coded_reference`): the ACHIEVED squeeze depth at each
frame's time stamp, from the measured openings of the window's trace
(:func:`~palpate.actuators.stimulus_codes.achieved_depth`), never the
commands.  A still window (amplitude 0: the loop's reference window) has
no achieved code, so it is analysed against the code's nominal shape at
the same times: the coded filter's E of a still scene, the null energy the
ramp compares with, is then measured at the same lines as every window's.

Analysis (:func:`analyze_coded`): :func:`~palpate.perception.coded_filter.coded_analysis`
on the window's whole repetitions gives nu, p, a, E and SNR of the motion
that follows the code only.  It does not depend on the motion gain G, so
G works as the lock-in estimator's does: E is ``G^2`` times the coded
energy (the energy of the amplified motion) and the flow magnitude
``G`` times the code's r.m.s. flow, so the ramp's energy threshold and its
amplitude steps keep their meaning (raising G reaches the threshold for
motion that is seen, i.e. periodic with SNR above threshold, which G does
not change), and the amplified video the ramp tests for clipping is the
matched filter's at the repetition's harmonics up to the code's highest
line, with gain G.  The coded analysis itself runs once per window (kept
with the window's :class:`~palpate.perception.pipeline.DetectionCache`).

The result (:class:`CodedWindowResult`) offers what the loop reads from a
:class:`~palpate.perception.pipeline.AnalysisResult` (``energy``, ``snr``,
``periodic``, ``gain``, ``abs_flow``, ``filtered``, ``nu``, ``center_xy``,
``axis_xy``, ``roi``, ``normalized_cycle``, ``summary()``).  The four
normalized components (``normalized_cycle``) are those of the lock-in
displacement at the accepted code lines (harmonics of the repetition),
about the coded p and a over the coded object mask; ``par_a`` is replaced
by the coded nu.

Units: mm, s, frames; px and px/frame for the video; E px^2/frame^2.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from palpate.actuators.stimulus import StimulusEstimate, Waveform
from palpate.actuators.stimulus_codes import achieved_depth, speed_matched_period_s, waveform_from_settings
from palpate.actuators.trace import Trace
from palpate.perception.coded_filter import CodedAnalysis, CodedSettings, coded_analysis
from palpate.perception.decomposition import COMPONENTS, unit_fields
from palpate.perception.errors import InputError
from palpate.perception.lockin import lockin_displacement
from palpate.perception.matched_filter import matched_filter
from palpate.perception.pipeline import AnalysisSettings, DetectionCache, motion_summary
from palpate.policy.loop.recording import grey_float
from palpate.policy.loop.rig import StimulusSettings

__all__ = [
    "is_coded",
    "code_params",
    "repetition_s",
    "window_waveform",
    "trace_readings",
    "coded_reference",
    "achieved_code",
    "coded_settings",
    "CodedWindowResult",
    "analyze_coded",
]

#: a window squeezed less than this (mm, peak-to-peak achieved depth) is "still": analysed against the code's
#: nominal shape (the reference window's amplitude is 0; a measured depth of a few microns is sensor noise)
STILL_DEPTH_MM = 1e-3
#: a speed-matched repetition within this many ticks above a whole number is that number (float rounding)
WHOLE_TICK_TOLERANCE = 1e-6
#: the lock-in solve of the four normalized components uses the coded filter's LK window and pyramid
#: (the same motion, measured the same way); this many noise frequencies set its floor (lock-in's default)
COMPONENT_NOISE_FREQUENCIES = 12


class _Readings:
    """A window trace's measured openings in the form :func:`achieved_depth` reads (``measured_t``, ``measured_mm``)."""

    def __init__(self, trace: Trace) -> None:
        self.measured_t = trace.state_t_s
        self.measured_mm = trace.opening_mm


def trace_readings(trace: Trace) -> _Readings:
    """Adapter: a :class:`~palpate.actuators.trace.Trace` read as a stream trace by ``achieved_depth``.

    Times stay on the rig clock (the frames' time base).
    """
    return _Readings(trace)


def is_coded(stimulus: StimulusSettings) -> bool:
    """Whether the window plays a code (anything but the raised cosine)."""
    return stimulus.kind != "sine"


def code_params(stimulus: StimulusSettings) -> dict[str, Any]:
    """The family's own settings for :func:`waveform_from_settings` (only those given, plus the seed)."""
    if stimulus.kind == "multisine":
        params: dict[str, Any] = {"seed": stimulus.seed}
        if stimulus.harmonics is not None:
            params["harmonics"] = tuple(stimulus.harmonics)
        return params
    if stimulus.kind == "prbs":
        params = {"seed": stimulus.seed}
        if stimulus.order is not None:
            params["order"] = stimulus.order
        return params
    return {}


def repetition_s(stimulus: StimulusSettings, sine_period_s: float, rate_hz: float | None = None) -> float:
    """Duration of one repetition of the window's stimulus, s: the sine's period, or the speed-matched code's.

    With ``rate_hz`` (the streamer's tick and frame rate) a code's repetition is
    rounded UP to a whole number of ticks: the last tick of the window then
    falls on the end of the last repetition (back at contact, where its
    damage check runs), the code's lines fall on DFT bins of the window's
    whole repetitions, and a longer repetition is only slower than the sine.
    """
    if not is_coded(stimulus):
        return float(sine_period_s)
    matched = float(speed_matched_period_s(stimulus.kind, sine_period_s, **code_params(stimulus)))
    if rate_hz is None:
        return matched
    return math.ceil(matched * rate_hz - WHOLE_TICK_TOLERANCE) / rate_hz


def window_waveform(stimulus: StimulusSettings, contact_mm: float, amplitude_mm: float,
                    sine_period_s: float, rate_hz: float | None = None) -> Waveform:
    """The window's waveform at ``amplitude_mm``: no faster than the raised cosine of period ``sine_period_s``.

    ``rate_hz``: see :func:`repetition_s`.
    """
    return waveform_from_settings(stimulus.kind, contact_mm, amplitude_mm,
                                  repetition_s(stimulus, sine_period_s, rate_hz), **code_params(stimulus))


def _fill_edges(values: np.ndarray) -> np.ndarray:
    """NaN before the first (after the last) finite value takes that value; all-NaN stays NaN."""
    finite = np.flatnonzero(np.isfinite(values))
    if finite.size == 0:
        return values
    out = values.copy()
    out[: finite[0]] = values[finite[0]]
    out[finite[-1] + 1:] = values[finite[-1]]
    return out


def coded_reference(trace: Trace, frame_t: np.ndarray, stimulus: StimulusSettings, period_s: float,
                    amplitude_mm: float) -> tuple[np.ndarray, str]:
    """The reference the coded filter correlates with, one value per frame, and what it is.

    Parameters
    ----------
    trace : Trace
        The window's trace (rig clock); row 0 is the first command, at the code's time zero.
    frame_t : ndarray, shape (n,)
        The frames' capture times, s on the rig clock.
    stimulus : StimulusSettings
    period_s : float
        One repetition of the code, s.
    amplitude_mm : float
        Commanded amplitude, mm.

    Returns
    -------
    reference : ndarray, shape (n,)
        Achieved depth (mm, contact minus the measured opening; a frame before the first reading or after
        the last takes that reading's depth), or for a still window the code's nominal depth at unit amplitude.
    source : str
        ``achieved (measured openings)`` or ``nominal code (still window)``.
    """
    times = np.asarray(frame_t, dtype=float)
    if len(trace) and amplitude_mm > 0:
        contact = float(trace[0].commanded_mm) if math.isfinite(trace[0].commanded_mm) else float(
            np.nanmax(trace.opening_mm))
        depth = _fill_edges(achieved_depth(trace_readings(trace), contact, times))
        finite = depth[np.isfinite(depth)]
        if finite.size and float(finite.max() - finite.min()) >= STILL_DEPTH_MM:
            return depth, "achieved (measured openings)"
    t0 = trace[0].t_s if len(trace) else (float(times[0]) if times.size else 0.0)
    # the nominal shape: the code at unit amplitude (any contact; only the shape matters), its time zero at t0
    code = waveform_from_settings(stimulus.kind, 2.0, 1.0, period_s, **code_params(stimulus))
    return np.asarray(code.depth_at(times - t0), dtype=float), "nominal code (still window)"


def achieved_code(trace: Trace, period_s: float, cycles: int) -> StimulusEstimate | None:
    """The achieved code from the measured openings: its depth range and the jaws' lag behind the command.

    ``amplitude_mm`` is the peak-to-peak measured opening over the window's
    repetitions (the achieved depth range ``0..A``); ``phase_rad`` is the
    lag that best aligns the measured openings with the commanded ones
    (circular cross-correlation over whole repetitions, refined by a
    parabola), as ``2 pi lag / period_s``; ``offset_mm`` the mean opening.
    The standard deviations are NaN (no model is fitted).  None with fewer
    than 8 finite readings or no tick interval.
    """
    t = trace.state_t_s
    measured, commanded = trace.opening_mm, trace.commanded_mm
    keep = np.isfinite(t) & np.isfinite(measured) & np.isfinite(commanded)
    if np.count_nonzero(keep) < 8:
        return None
    t, measured, commanded = t[keep], measured[keep], commanded[keep]
    dt = float(np.median(np.diff(t))) if t.size > 1 else math.nan
    if not (math.isfinite(dt) and dt > 0):
        return None
    whole = min(t.size, max(8, int(round(cycles * period_s / dt))))
    m, c = measured[:whole] - measured[:whole].mean(), commanded[:whole] - commanded[:whole].mean()
    correlation = np.fft.irfft(np.fft.rfft(m) * np.conj(np.fft.rfft(c)), n=whole)
    shift = int(np.argmax(correlation[: whole // 2]))  # the jaws follow the command: a lag >= 0
    left, centre, right = correlation[shift - 1] if shift > 0 else correlation[-1], correlation[shift], \
        correlation[(shift + 1) % whole]
    curvature = left - 2.0 * centre + right
    fine = shift + (0.5 * (left - right) / curvature if curvature < 0 else 0.0)
    lag_s = fine * dt
    return StimulusEstimate(
        amplitude_mm=float(measured[:whole].max() - measured[:whole].min()), amplitude_sd_mm=math.nan,
        period_s=float(period_s), period_sd_s=0.0, phase_rad=float(2.0 * math.pi * lag_s / period_s),
        phase_sd_rad=math.nan, offset_mm=float(measured[:whole].mean()), offset_sd_mm=math.nan,
        residual_sd_mm=math.nan, n_samples=int(whole),
    )


def coded_settings(analysis: AnalysisSettings) -> CodedSettings:
    """The coded filter's settings from the loop's analysis settings (the lock-in's LK window, mask and model)."""
    return CodedSettings(sigma_px=analysis.lockin_sigma_px, levels=analysis.lockin_levels,
                         mask_min_snr=analysis.mask_min_snr, model_degree=analysis.model_degree,
                         model_erode_px=analysis.model_erode_px, min_snr=analysis.min_snr_over_floor)


@dataclass(frozen=True)
class CodedWindowResult:
    """A coded window's analysis at gain G, with the members the loop reads from an ``AnalysisResult``.

    Attributes
    ----------
    coded : CodedAnalysis
        The coded filter's answer (at the analysis resolution; G-independent).
    gain : float
        Motion gain G.
    energy : float
        ``G^2`` times the coded E: the energy of the amplified motion that follows the code, px^2/frame^2.
    energy_per_gain2 : float
        The coded E, px^2/frame^2.
    snr : float
        The coded SNR (noise ~ 1; G does not change it).
    abs_flow, abs_flow_per_gain : float
        ``G`` times (and 1 times) the r.m.s. flow of the code's motion over the object, ``sqrt(E)``, px/frame.
    periodic : bool
    nu : float or None
    center_xy, axis_xy : ndarray, shape (2,)
        p (px of the given frames) and a.
    roi : tuple of int
        ``(x, y, w, h)`` px: the coded object mask's bounding box (the whole frame when empty).
    normalized_cycle : dict of str -> float
        The four normalized components (``par_a`` is nu; NaN when not measured).
    period_frames : float
        One repetition, frames.
    frames_used : int
    mask : ndarray, shape (rows, cols), bool
        At the analysis resolution.
    filtered : ndarray, shape (n, rows, cols), float32
        The amplified video (matched filter at the repetition's harmonics up to the code's highest line).
    reference_source : str
    analysis_scale : float
    note : str
    """

    coded: CodedAnalysis
    gain: float
    energy: float
    energy_per_gain2: float
    snr: float
    abs_flow: float
    abs_flow_per_gain: float
    periodic: bool
    nu: float | None
    center_xy: np.ndarray
    axis_xy: np.ndarray
    roi: tuple[int, int, int, int]
    normalized_cycle: dict[str, float]
    period_frames: float
    frames_used: int
    mask: np.ndarray = field(repr=False)
    filtered: np.ndarray = field(repr=False)
    reference_source: str = ""
    analysis_scale: float = 1.0
    note: str = ""
    estimator: str = "coded"
    axis_source: str = "coded (consensus of the code's lines)"

    @property
    def normalized(self) -> dict[str, float]:
        """The per-frame components: the coded path has only the cycle-averaged ones."""
        return self.normalized_cycle

    def summary(self) -> dict[str, Any]:
        """JSON-ready scalars (no arrays): the keys of ``AnalysisResult.summary`` that apply, plus ``coded``."""
        out = motion_summary(self)
        out.update({
            "nu_form": "coded matched filter: eq. 7 of the modelled motion at the code's accepted lines",
            "reference": self.reference_source,
            "coded": self.coded.summary(),
        })
        return out


#: the coded analysis of each window, kept with the DetectionCache the loop passes per window (one per clip)
_ANALYSES: weakref.WeakKeyDictionary[DetectionCache, tuple[tuple[Any, ...], Any]] = weakref.WeakKeyDictionary()


def _resized(video: np.ndarray, scale: float) -> np.ndarray:
    if scale >= 1.0:
        return video
    rows, cols = video.shape[1:]
    size = (max(8, int(round(cols * scale))), max(8, int(round(rows * scale))))
    return np.stack([cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in video]).astype(np.float32)


def _roi_of(mask: np.ndarray, scale: float, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return 0, 0, int(shape[1]), int(shape[0])
    x0, y0 = int(math.floor(cols.min() / scale)), int(math.floor(rows.min() / scale))
    x1, y1 = int(math.ceil((cols.max() + 1) / scale)), int(math.ceil((rows.max() + 1) / scale))
    return x0, y0, min(x1, shape[1]) - x0, min(y1, shape[0]) - y0


def _components(video: np.ndarray, found: CodedAnalysis, period_frames: float,
                settings: CodedSettings) -> dict[str, float]:
    """The four normalized components of the lock-in displacement at the accepted code lines.

    The code's lines are harmonics of the repetition; each line's flow is
    its displacement times the frame difference's gain there, and each
    component is ``sum_x rms(V_c) / sum_x rms(|V|)`` over the coded mask,
    about the coded p and a (as :func:`palpate.perception.statistics.cycle_averaged_statistics`).
    """
    nan = {k: math.nan for k in COMPONENTS}
    accepted = [f for f, bad in zip(found.frequencies_cpf, found.rejected) if not bad]
    if not found.periodic or not accepted or not found.mask.any():
        return nan
    harmonics = sorted({int(round(f * period_frames)) for f in accepted})
    if harmonics[0] < 1:
        return nan
    lock = lockin_displacement(video, period_frames, harmonics[-1], sigma_px=settings.sigma_px,
                               levels=settings.levels, noise_count=COMPONENT_NOISE_FREQUENCIES)
    k = np.asarray(harmonics)
    gain = np.abs(np.exp(2j * np.pi * k / period_frames) - 1.0)
    d = lock.amplitude[k - 1][:, found.mask, :] * gain[:, None, None]  # (K, m, 2) flow per line
    total = np.sqrt((np.abs(d) ** 2).sum(axis=(0, 2))).sum()
    if not total > 0:
        return nan
    fields = unit_fields(found.mask.shape, found.center_xy, found.axis_xy)
    out = {}
    for name, f in fields.as_dict().items():
        fm = f[found.mask]
        comp = d[..., 0] * fm[None, :, 0] + d[..., 1] * fm[None, :, 1]
        out[name] = float(np.sqrt((np.abs(comp) ** 2).sum(axis=0)).sum() / total)
    return out


def analyze_coded(rec: Any, gain: float, settings: AnalysisSettings, stimulus: StimulusSettings, *,
                  detection_cache: DetectionCache | None = None) -> tuple[CodedWindowResult, float, str]:
    """The coded analysis of a recorded window at gain ``gain``.

    Parameters
    ----------
    rec : WindowRecording
        ``period_s`` is one repetition; ``cycles`` repetitions were played.
    gain : float
        Motion gain G (> 0).
    settings : AnalysisSettings
        ``analysis_scale``, the matched filter (for the amplified video) and the lock-in's LK
        window, mask and model settings (:func:`coded_settings`).
    stimulus : StimulusSettings
    detection_cache : DetectionCache, optional
        One per window: the G-independent coded analysis is kept with it and reused at each gain.

    Returns
    -------
    result : CodedWindowResult
    period_frames : float
        One repetition in frames (commanded repetition times the measured frame rate).
    period_source : str

    Raises
    ------
    InputError
        A window too short (fewer than 3 repetitions of frames), or a reference the filter refuses.
    """
    g = float(gain)
    if not math.isfinite(g) or g <= 0:
        raise InputError(f"gain must be a finite number > 0, got {gain}")
    fps = rec.measured_fps
    if not math.isfinite(fps):
        raise InputError(f"window {rec.index}: fewer than 2 frames, no frame rate")
    period_frames = rec.period_s * fps
    n = min(max(int(math.floor(rec.cycles * period_frames + 1e-6)), 1), len(rec.frames))
    if n < 3 * period_frames - 1e-6:
        raise InputError(f"window {rec.index}: {n} frames hold {n / period_frames:.2f} repetitions of the "
                         f"{stimulus.kind} code ({period_frames:.1f} frames); at least 3 are needed")
    key = (id(rec), n, len(rec.trace), repr(settings), stimulus)
    kept = _ANALYSES.get(detection_cache) if detection_cache is not None else None
    if kept is not None and kept[0] == key:
        found, video, reference_source, components = kept[1]
    else:
        given = grey_float(np.stack(rec.frames[:n]))
        scale = float(settings.analysis_scale)
        video = _resized(given, scale)
        reference, reference_source = coded_reference(rec.trace, np.asarray(rec.frame_t[:n]), stimulus,
                                                      rec.period_s, rec.amplitude_mm)
        coded = coded_settings(settings)
        found = coded_analysis(video, reference, coded)
        components = _components(video, found, period_frames, coded)
        if detection_cache is not None:
            _ANALYSES[detection_cache] = (key, (found, video, reference_source, components))
    scale = float(settings.analysis_scale)
    shape = (rec.frames[0].shape[0], rec.frames[0].shape[1])
    accepted = [f for f, bad in zip(found.frequencies_cpf, found.rejected) if not bad] or list(found.frequencies_cpf)
    top = max(1, int(round(max(accepted) * period_frames))) if accepted else 1
    filtered = matched_filter(video, period_frames, replace(settings.filter, max_harmonic=top), gain=g)
    energy0 = float(found.energy) / scale**2  # px of the given frames
    flow0 = math.sqrt(max(energy0, 0.0))
    normalized = dict(components)
    normalized["par_a"] = math.nan if found.nu is None else float(found.nu)
    result = CodedWindowResult(
        coded=found, gain=g, energy=g * g * energy0, energy_per_gain2=energy0, snr=float(found.snr),
        abs_flow=g * flow0, abs_flow_per_gain=flow0, periodic=bool(found.periodic),
        nu=None if found.nu is None else float(found.nu),
        center_xy=np.asarray(found.center_xy, np.float64) / scale, axis_xy=np.asarray(found.axis_xy, np.float64),
        roi=_roi_of(found.mask, scale, shape), normalized_cycle=normalized, period_frames=float(period_frames),
        frames_used=int(n), mask=found.mask, filtered=filtered, reference_source=reference_source,
        analysis_scale=scale, note=found.note,
    )
    return result, float(period_frames), f"commanded {stimulus.kind} repetition x measured frame rate"

"""One video in, the paper's statistics out: ``analyze_video``.

Steps (seed 000, Sects. IV-V): optional trimming to whole cycles, optional
temporal taper and CLAHE, then one of two estimators of the periodic motion
(``AnalysisSettings.estimator``):

- ``lockin`` (opt-in; more accurate on independent video, see the README).  The video's temporal spectrum at the stimulus
  harmonics is taken first, and one Lucas-Kanade solve per harmonic turns
  it into the complex displacement of every pixel
  (:mod:`palpate.perception.lockin`): every frame contributes before any
  magnitude is taken, so small low-contrast motion keeps its nu.  The object
  is the phase-locked, non-rigid region (:mod:`.object_mask`: the jaws are
  left out), "periodic" is decided by its precision-weighted SNR over the
  noise floor measured at frequencies between the harmonics, and nu, p and
  a come from a smooth polynomial model of the displacement over the
  object (:mod:`.squeeze_model`).  E is ``G^2`` times the periodic motion
  energy above the noise floor (the energy of the amplified motion, so
  the loop's ramp of G and its threshold keep their meaning); SNR is that
  energy over the floor (noise ~ 1).
- ``flow`` (the default): the paper's path.  Detection first, from the
  unfiltered video's own temporal spectrum: each pixel's brightness at the
  stimulus harmonics against what noise puts there (the median of its
  power at frequencies between the harmonics) and against the energy at
  every other frequency (:func:`palpate.perception.lockin.harmonic_images`);
  where that is locally phase-locked is the periodic region, and it decides
  ``periodic``.  Then the matched filter with gain G, dense flow of the
  filtered video on that region plus a margin only (the whole frame when
  nothing is periodic), its projection on the stimulus harmonics, the ROI
  (where the first harmonic is coherent), p and a from the in-phase flow
  (:mod:`palpate.perception.geometry`), nu cycle-averaged.

Both report the paper's per-frame statistics beside their nu: the flow of the
matched-filtered video, decomposed about p and a over the object (the four
fields of Fig. 4, their per-frame means of Fig. 8, ``nu_per_frame`` by
eq. 7), which also feed Figs 5-9.  With the flow estimator E and SNR are
reported twice: ``energy``/``snr`` of the filtered flow (what grows with G),
and ``detection_snr``, the unfiltered brightness's phase-locked SNR over the
region (noise ~ 1, ``snr_noise_floor`` 1), which decides ``periodic`` (the
filter makes even noise look periodic), with ``detection_energy`` = E / G^2;
with the lock-in both pairs are the lock-in's.

Flow is estimated where the object is: the result's flow and confidence
keep the full frame size, with flow 0 and confidence 0 outside the crop
(``flow_region``), so every pixel there is "not confident" and no statistic
counts it.

When the motion is not periodic at the given period, ``periodic`` is False
and nu is None: no ratio is invented from noise.

Video ``(n, rows, cols)``; flow ``(n-1, rows, cols, 2)`` px/frame, u = +x,
v = +y; points ``(x, y)`` px; ROI ``(x, y, w, h)`` px; periods in frames.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from scipy import ndimage

from palpate.config import Validated
from palpate.perception import geometry
from palpate.perception.decomposition import unit_fields
from palpate.perception.errors import InputError
from palpate.perception.flow import FLOW_BACKENDS, FlowField, estimate_flow
from palpate.perception.lockin import (
    QUANTIZATION_VARIANCE,
    LockinDisplacement,
    harmonic_images,
    lockin_displacement,
    median_first_axis,
)
from palpate.perception.matched_filter import FilteredVideo, FilterSettings, filtered_video, gain_separated_filter
from palpate.perception.object_mask import fitted_pixels, mean_position_mask, object_mask
from palpate.perception.preprocess import clahe, temporal_taper, whole_cycle_length
from palpate.perception.statistics import (
    FrameStatistics,
    HarmonicFit,
    cycle_averaged_statistics,
    default_harmonics,
    fit_harmonics,
    frame_statistics,
    normalized_statistics,
    periodic_energy,
)
from palpate.perception.squeeze_model import DisplacementModel, fit_displacement_model

__all__ = ["AnalysisSettings", "AnalysisResult", "DEFAULT_ANALYSIS", "DetectionCache", "analyze_video", "validate_clip",
           "motion_summary", "finite_or_none"]

log = logging.getLogger(__name__)

MIN_PERIODS = 3

#: the lock-in refuses a video whose mean image has no texture: the windowed squared gradient (grey^2/px^2)
#: at its 99th percentile must reach 0.1, i.e. ~0.3 grey/px (sensor noise left in a 243-frame mean gives
#: ~0.03; a photograph's texture of std 3 grey levels gives ~1)
MIN_TEXTURE = 0.1
TOP_TEXTURE_PERCENTILE = 99.0

#: the squeeze model is fitted on every other row and column of objects larger than this (px): a quarter of
#: 20,000 pixels still holds hundreds per unknown, and the fit costs a quarter
MODEL_STRIDE_ABOVE_PX = 20_000

#: the displacement estimators: ``lockin`` (harmonic images first, then one solve) and ``flow`` (per-frame
#: flow of the filtered video, then its harmonics: the paper's)
ESTIMATORS = ("lockin", "flow")

#: fewest pixels a detected region (periodic or coherent) must hold to be the ROI: 16 px is a 4x4 patch,
#: about one flow window; anything smaller is a few noisy pixels, and the whole frame is used instead
MIN_REGION_PX = 16

#: detection (paper's path): ``periodic`` also needs the stimulus harmonics to hold more brightness energy
#: per degree of freedom than the rest of the temporal spectrum (1: as much).  Motion at another period puts
#: its energy beside the harmonics, where the median noise floor ignores it by design (and where a line
#: close to a harmonic leaks into it); this share counts it.  Pure noise gives ~1, and is refused by the
#: phase-locked SNR over the noise floor (``min_snr_over_floor``) instead; measured: 0.17-0.52 for squeezes
#: and breathing analysed at another period, 1.8-640 for the periodic test clips (README)
MIN_LOCKED_SHARE = 1.0

#: the crop the filtered video's flow is estimated on: the detected ROI grown by this many flow windows
#: (Gaussian sigma of LK, or the patch/window of the other backends) on each side, plus
#: ``CROP_EXTRA_PX``.  The flow of a pixel depends on the frames within ~3 windows around it (a Gaussian
#: window keeps 0.1 % of its weight beyond 3 sigma), so the ROI's flow does not see the crop's edge; the
#: coherent region the ROI is refined to spreads by about one window beyond the moving texture, and stays
#: inside.  Motion itself needs no extra margin: the detected region is where the brightness changes,
#: which already spans the whole path of the moving texture.
CROP_MARGIN_WINDOWS = 3.0
#: ...plus the detection map's smoothing (2 px) and the hull joining its parts, rounded up
CROP_EXTRA_PX = 8
#: the flow window of backends without a ``sigma`` (DIS patch 8 px, Farneback ``winsize`` 15 px / 2), px
OTHER_FLOW_WINDOW_PX = 8.0

#: the DIS and Farneback backends quantise frames to 8 bits: the grey range mapped onto 0..255 runs between
#: these percentiles of the video (0.1 and 99.9: a few saturated or dead pixels do not squeeze the range)...
GREY_RANGE_PERCENTILES = (0.1, 99.9)
#: ...estimated on about this many samples (every frame at evenly spaced pixels: the percentiles of such a
#: sample are as good as those of the whole video, cost a fraction of its time, and of a filtered video need
#: those pixels synthesised only)
GREY_RANGE_SAMPLES = 1_000_000


@dataclass(frozen=True)
class AnalysisSettings(Validated):
    """Everything ``analyze_video`` needs besides the video and its period.

    Attributes
    ----------
    filter : FilterSettings
        The matched filter (gain G included; ``analyze_video(gain=...)`` overrides it).
    estimator : str
        ``flow`` (default): everything from the flow of the filtered video,
        as in seed 000.  ``lockin``: nu, p, a, the object mask, E and SNR from the
        lock-in displacement of the unfiltered video
        (:mod:`palpate.perception.lockin`, :mod:`.object_mask`,
        :mod:`.squeeze_model`); the paper's per-frame path (flow of the
        filtered video) is still computed for ``nu_per_frame``, ``abs_flow``
        and the figures, on that mask and geometry.
    apply_filter : bool
        False analyses the raw video (for comparisons).
    crop_flow : bool
        Estimate the filtered video's flow (and everything after it) on the
        periodic region (or the given ROI) plus a margin only
        (:data:`CROP_MARGIN_WINDOWS`); False: on the whole frame (for
        comparisons; the results agree within the tests' stated tolerances).
    flow : str
        Flow backend name (see :data:`palpate.perception.flow.FLOW_BACKENDS`).
    flow_params : dict
        Keyword arguments of the backend.
    informed_init : bool
        Start each pair's flow from the previous pair's (off by default: an
        error in a flat region would then be carried from frame to frame).
    clahe : bool
        Adaptive equalisation before filtering.
    clahe_clip_limit : float
        OpenCV CLAHE clip limit.
    clahe_tiles : int
        CLAHE tiles per side.
    trim_to_cycles : bool
        Use only the longest prefix holding a whole number of cycles.
    taper_fraction : float
        Tukey taper of the temporal variation (0 = none).
    min_confidence : float
        Pixels whose mean flow confidence is below this are left out, backend units.
    n_harmonics : int or None
        Harmonics K of the statistics (E, SNR, cycle-averaged form);
        None: all below Nyquist.  Default 3: the stimulus is a sinusoid and
        every extra harmonic adds noise (and picks up codec artefacts).
    detection_scale : float
        Paper's path: resolution (relative) of the unfiltered video's flow
        asked when the brightness alone is not phase-locked enough to call
        the motion periodic (small, low-contrast motion, short clips).
    min_snr : float
        ...and that flow is periodic when its detection SNR reaches this and
    min_snr_over_floor : float
        this many times its white-noise floor (``2K / (n - 1 - 2K)``).
        Paper's path: first, periodic when the unfiltered brightness's
        phase-locked SNR over its noise floor (noise ~ 1), over the periodic
        region (or the given ROI and the flow's reach around it), reaches
        this and the harmonics hold at least :data:`MIN_LOCKED_SHARE` of the
        rest of the spectrum per degree of freedom; when not, the unfiltered
        flow decides (``detection_scale``, ``min_snr``); and in both cases...
        (lock-in: periodic when its SNR over the floor reaches this)
    min_energy_per_gain2 : float
        ...and E / G^2 reaches this, px^2/frame^2.
    roi_min_snr : float
        Automatic ROI when no motion is coherent (see ``roi_coherent_snr``):
        per-pixel (smoothed) phase-locked brightness SNR over its noise floor.
    roi_min_fraction : float
        Automatic ROI: share of the 99th percentile of harmonic energy.
    roi_coherent_snr : float
        Automatic ROI: in-phase over quadrature energy of the first
        harmonic of the flow (see :func:`palpate.perception.geometry.coherent_region`).
    geometry_window_px : float or None
        Window of the structure tensor that weights the flow when p and a
        are fitted, px; None: LK's ``sigma`` (default 8) for ``lk``, 4 otherwise.
    lockin_sigma_px : float
        Lock-in estimator: Lucas-Kanade window of the harmonic solve, px.
    lockin_levels : int or None
        Lock-in estimator: pyramid levels (None: automatic, see
        :func:`palpate.perception.lockin.lockin_displacement`).
    mask_min_snr : float
        Lock-in estimator: smoothed phase-locked SNR a pixel needs to be
        part of the object (noise ~ 1; see :func:`palpate.perception.object_mask.object_mask`).
    model_degree : int
        Lock-in estimator: degree of the polynomial displacement model nu is taken from.
    model_erode_px : int
        Lock-in estimator: the model is fitted on the mask eroded by this many
        px (the LK window blends the object's edge with what is beside it).
    analysis_scale : float
        Analyse frames resized by this factor (area average), 1 = as given.
        The squeeze's flow is smooth over the window of the flow backend,
        so large frames (640x480) lose little at 0.5 and cost a quarter.
        Flow parameters (e.g. LK's ``sigma``) are then in px of the resized
        frames; every reported scalar (p, ROI, ``abs_flow``, E) is converted
        back to px of the given frames, while the arrays of the result stay
        at the analysis resolution.  This is palpate's one rescaling
        convention (``palpate analyze --analysis-scale``, the rigs'
        ``analysis.analysis_scale``): inputs (p, ROI) and outputs are in px of
        the given frames.
    """

    filter: FilterSettings = field(default_factory=FilterSettings)
    estimator: str = field(default="flow", metadata={"choices": ESTIMATORS})
    apply_filter: bool = True
    crop_flow: bool = True
    flow: str = field(default="lk", metadata={"choices": tuple(FLOW_BACKENDS)})
    flow_params: dict[str, Any] = field(default_factory=dict)
    informed_init: bool = False
    clahe: bool = False
    clahe_clip_limit: float = field(default=2.0, metadata={"gt": 0.0, "le": 100.0})
    clahe_tiles: int = field(default=8, metadata={"ge": 1, "le": 64})
    trim_to_cycles: bool = True
    taper_fraction: float = field(default=0.0, metadata={"ge": 0.0, "le": 1.0})
    min_confidence: float = field(default=1e-3, metadata={"ge": 0.0})
    n_harmonics: int | None = field(default=3, metadata={"ge": 1, "le": 1000})
    detection_scale: float = field(default=0.5, metadata={"gt": 0.0, "le": 1.0})
    min_snr: float = field(default=0.05, metadata={"ge": 0.0})
    min_snr_over_floor: float = field(default=3.0, metadata={"ge": 0.0})
    min_energy_per_gain2: float = field(default=1e-6, metadata={"ge": 0.0})
    roi_min_snr: float = field(default=4.0, metadata={"gt": 0.0})
    roi_min_fraction: float = field(default=0.05, metadata={"ge": 0.0, "lt": 1.0})
    roi_coherent_snr: float = field(default=10.0, metadata={"gt": 0.0})
    geometry_window_px: float | None = field(default=None, metadata={"gt": 0.0})
    analysis_scale: float = field(default=1.0, metadata={"gt": 0.0, "le": 1.0})
    lockin_sigma_px: float = field(default=2.0, metadata={"gt": 0.0, "le": 64.0})
    lockin_levels: int | None = field(default=None, metadata={"ge": 0, "le": 6})
    mask_min_snr: float = field(default=8.0, metadata={"gt": 0.0})
    model_degree: int = field(default=3, metadata={"ge": 1, "le": 5})
    model_erode_px: int = field(default=3, metadata={"ge": 0, "le": 64})


#: The shared preset: what ``analyze_video`` uses without settings, and the default of the probing loop
#: (``RigConfig.analysis``), ``palpate analyze``, ``classify`` and ``batch``.  The squeeze is a raised cosine,
#: whose motion lives at the fundamental (and a little at 2/T), so only two harmonics are amplified
#: (``filter.max_harmonic``) and measured (``n_harmonics``); mains flicker aliased onto a higher harmonic of
#: the stimulus (100 Hz at 60 fps lands on 5/T for a 15-frame period) is then neither amplified nor counted.
#: ``AnalysisSettings()`` itself keeps every harmonic of the filter (Table I of seed 000) and three of the
#: statistics; a YAML file of AnalysisSettings starts from those class defaults, not from this preset.
DEFAULT_ANALYSIS = AnalysisSettings(n_harmonics=2, filter=FilterSettings(max_harmonic=2))


def finite_or_none(x: float | None) -> float | None:
    """``x`` as a float, or None when it is missing or not finite (JSON has no NaN)."""
    return None if x is None or not math.isfinite(x) else float(x)


def motion_summary(result: Any) -> dict[str, Any]:
    """The JSON-ready keys every estimator's result shares (an :class:`AnalysisResult` or the coded window's).

    ``result`` offers ``periodic``, ``nu``, ``normalized_cycle``, ``abs_flow``,
    ``abs_flow_per_gain``, ``energy``, ``energy_per_gain2``, ``snr``,
    ``center_xy``, ``axis_xy``, ``axis_source``, ``roi``, ``period_frames``,
    ``gain``, ``frames_used``, ``estimator``, ``analysis_scale`` and ``note``.
    """
    num = finite_or_none
    return {
        "periodic": bool(result.periodic),
        "nu": num(result.nu),
        "normalized_cycle_averaged": {k: num(v) for k, v in result.normalized_cycle.items()},
        "abs_flow_px_per_frame": num(result.abs_flow),
        "abs_flow_per_unit_gain_px_per_frame": num(result.abs_flow_per_gain),
        "energy_px2_per_frame2": num(result.energy),
        "energy_per_unit_gain2": num(result.energy_per_gain2),
        "snr": num(result.snr),
        "center_xy": [float(v) for v in result.center_xy],
        "axis_xy": [float(v) for v in result.axis_xy],
        "axis_source": result.axis_source,
        "roi_xywh": [int(v) for v in result.roi],
        "period_frames": float(result.period_frames),
        "gain": float(result.gain),
        "frames_used": int(result.frames_used),
        "estimator": result.estimator,
        "analysis_scale": float(result.analysis_scale),
        "note": result.note,
    }


@dataclass
class AnalysisResult:
    """What ``analyze_video`` found (arrays kept for figures).

    Scalars: ``nu`` (cycle-averaged; None when not periodic),
    ``nu_per_frame`` (paper's form), ``normalized`` / ``normalized_cycle``
    (the four components over the total, per-frame and cycle-averaged),
    ``abs_flow`` (mean ``|V|`` over ROI and frames, px/frame, amplified) and
    ``abs_flow_per_gain`` (divided by G), ``energy`` (E, px^2/frame^2) and
    ``energy_per_gain2``, ``snr``, ``center_xy``, ``axis_xy``,
    ``axis_confident`` (False when the automatic a could not tell the
    compression from the bulge), ``axis_source`` (``given``, ``stimulus
    phase``, ``video (larger strain)`` or ``default (vertical)``), ``roi``,
    ``period_frames``, ``gain``, ``frames_used``, ``periodic``, ``note``;
    ``timings`` gives the seconds spent per stage.  Points, ROI, flow
    magnitudes and energies are in px of the given frames; the arrays
    (``mask``, ``frame_stats``, ``video`` ... ``harmonics``) are at the
    analysis resolution, ``analysis_scale`` times the given one.
    ``flow_region`` ``(x, y, w, h)`` (px of the analysed frames) is the crop
    the filtered video's flow was estimated on (None: the whole frame);
    ``flow`` and ``harmonics`` keep the full frame size, 0 outside it
    (confidence 0: no information), so the mask never leaves it.  The
    matched filter's frames are synthesised only where they are used
    (``filtered_video``, a :class:`~palpate.perception.matched_filter.FilteredVideo`):
    the analysis needs the rows of ``flow_region``; ``filtered`` (the
    whole video) is synthesised on first use and kept,
    :meth:`filtered_in_flow_region` is what the flow saw.
    ``nu_std``, ``center_std_px`` (RMS distance, px of the given frames) and
    ``axis_std_deg`` are the standard uncertainties the clip's noise puts on
    the lock-in's nu, p and a (the smooth model perturbed by each noise
    frequency's refit); None for the paper's path, when not periodic, for a
    given p or a, and when the lock-in found no smooth model.  They hold the
    object mask fixed and do not cover the model's own bias.
    """

    periodic: bool
    nu: float | None
    nu_per_frame: float
    normalized: dict[str, float]
    normalized_cycle: dict[str, float]
    abs_flow: float
    abs_flow_per_gain: float
    energy: float
    energy_per_gain2: float
    snr: float
    detection_energy: float
    detection_snr: float
    snr_noise_floor: float
    center_xy: np.ndarray
    axis_xy: np.ndarray
    axis_confident: bool
    axis_source: str
    roi: tuple[int, int, int, int]
    period_frames: float
    gain: float
    frames_used: int
    flow_method: str
    note: str
    timings: dict[str, float]
    mask: np.ndarray
    frame_stats: FrameStatistics | None  # None for an ``energy_only`` analysis
    video: np.ndarray = field(repr=False)
    prepared: np.ndarray = field(repr=False)
    filtered_video: FilteredVideo = field(repr=False)
    flow: FlowField = field(repr=False)
    harmonics: HarmonicFit = field(repr=False)
    analysis_scale: float = 1.0
    estimator: str = "flow"
    flow_region: tuple[int, int, int, int] | None = None
    nu_std: float | None = None
    center_std_px: float | None = None
    axis_std_deg: float | None = None

    @property
    def filtered(self) -> np.ndarray:
        """The whole matched-filtered video, (n, rows, cols) float32 (synthesised on first use, then kept)."""
        return self.filtered_video.full()

    def filtered_in_flow_region(self) -> np.ndarray:
        """The matched-filtered video on ``flow_region`` (the whole frame when None): what the flow saw.

        Shape (n, h, w) float32, a view (no frame outside the region is synthesised).
        """
        return self.filtered_video.region(_box(self.flow_region, self.filtered_video.shape[1:]))

    def summary(self) -> dict[str, Any]:
        """JSON-ready scalars (no arrays)."""
        num = finite_or_none
        out = motion_summary(self)
        out.update({
            "nu_per_frame": num(self.nu_per_frame),
            "normalized": {k: num(v) for k, v in self.normalized.items()},
            "detection_energy_px2_per_frame2": num(self.detection_energy),
            "detection_snr": num(self.detection_snr),
            "snr_noise_floor": num(self.snr_noise_floor),
            "axis_confident": bool(self.axis_confident),
            "nu_std": num(self.nu_std),
            "center_std_px": num(self.center_std_px),
            "axis_std_deg": num(self.axis_std_deg),
            "flow_method": self.flow_method,
            "nu_form": (
                "lock-in displacement, smooth squeeze model (harmonic images first); nu_per_frame is the paper's eq. 7"
                if self.estimator == "lockin"
                else "cycle-averaged (harmonic projection first); nu_per_frame is the paper's eq. 7"
            ),
        })
        return out


def validate_clip(video: np.ndarray, period_frames: float) -> np.ndarray:
    """Check a clip and its period; return it as float32 ``(n, rows, cols)``.

    Raises
    ------
    InputError
        Empty or non-3-D video, non-finite values, a period under 2 frames or
        beyond half the clip, fewer than three periods of frames.
    """
    x = np.asarray(video)
    if x.size == 0:
        raise InputError("the video is empty (no frames)")
    if x.ndim != 3:
        raise InputError(f"the video must be (n, rows, cols) grey frames, got shape {x.shape}")
    n, rows, cols = x.shape
    if rows < 8 or cols < 8:
        raise InputError(f"frames of {cols}x{rows} px are too small (need at least 8x8)")
    period = float(period_frames)
    if not math.isfinite(period) or period < 2.0:
        raise InputError(f"period {period_frames} frames is under 2 frames (the Nyquist limit)")
    if period > n / 2.0:
        raise InputError(f"period {period:.3f} frames is beyond half the clip ({n} frames)")
    if n < MIN_PERIODS * period:
        raise InputError(
            f"{n} frames hold {n / period:.2f} periods of {period:.3f} frames; at least {MIN_PERIODS} are needed"
        )
    x = x.astype(np.float32, copy=False)
    if not math.isfinite(float(x.sum(dtype=np.float64))):  # a float64 sum of float32 values overflows only with inf/NaN
        raise InputError("the video holds NaN or infinite grey levels")
    return x


def analyze_video(
    video: np.ndarray,
    period_frames: float,
    settings: AnalysisSettings | None = None,
    *,
    gain: float | None = None,
    center_xy: np.ndarray | None = None,
    axis_xy: np.ndarray | None = None,
    roi: tuple[int, int, int, int] | None = None,
    stimulus_phase_rad: float | None = None,
    detection_cache: DetectionCache | None = None,
    energy_only: bool = False,
) -> AnalysisResult:
    """Analyse a video of an object squeezed with period ``period_frames``.

    Parameters
    ----------
    video : ndarray, shape (n, rows, cols)
        Grey levels (float32 or float64; converted to float32).
    period_frames : float
        Stimulus period T in frames (non-integer allowed).
    settings : AnalysisSettings, optional
        Default: :data:`DEFAULT_ANALYSIS`, the preset the probing loop uses.
    gain : float, optional
        Motion gain G (overrides ``settings.filter.gain``).
    center_xy, axis_xy : array_like, shape (2,), optional
        p (px) and a; automatic when None.
    roi : (x, y, w, h), optional
        Region in px; automatic when None.
    stimulus_phase_rad : float, optional
        Phase of the stimulus relative to the first frame: the jaw opening
        at video frame k is ``offset + r cos(2 pi k / T - phase)`` (0 for
        ``contact - A (1 - cos 2 pi k / T) / 2`` starting at frame 0; the
        convention of the achieved-stimulus estimator).  It tells which
        half-cycle closes the jaws, which fixes the automatic axis a even
        when compression and bulge are equally strong; without it a is
        taken from the video alone and ``axis_confident`` says whether that
        was decidable.
    detection_cache : DetectionCache, optional
        One per clip when the same clip is analysed at several gains (the
        loop's ramp): the paper's path then computes what G does not change
        once (the detection, the matched filter's temporal DFT, the structure
        metric of p and a) and reuses it at every gain.
    energy_only : bool, optional
        Only E, SNR, ``periodic`` and the ROI are wanted (the loop's still
        reference, whose E at each gain is the ramp's noise floor): the
        same stages find them, the same numbers, but the paper's path does
        not fit p and a (the ROI centre and a vertical a are reported, as
        for a clip without periodic motion) and the statistics of nu are
        not taken (``nu`` None, ``nu_per_frame`` and ``abs_flow`` NaN,
        ``normalized`` and ``normalized_cycle`` empty, ``frame_stats`` None).

    Returns
    -------
    AnalysisResult
    """
    settings = DEFAULT_ANALYSIS if settings is None else settings
    if settings.analysis_scale < 1.0:
        return _analyze_resized(video, period_frames, settings, gain, center_xy, axis_xy, roi, stimulus_phase_rad,
                                detection_cache, energy_only)
    clock = time.perf_counter
    timings: dict[str, float] = {}
    start = clock()
    clip = validate_clip(video, period_frames)
    period = float(period_frames)
    g = settings.filter.gain if gain is None else float(gain)
    if not math.isfinite(g) or g <= 0:
        raise InputError(f"gain must be a finite number > 0, got {gain}")
    if settings.trim_to_cycles:
        keep = whole_cycle_length(clip.shape[0], period, min_cycles=MIN_PERIODS)
        if keep < clip.shape[0]:
            log.info("using %d of %d frames (%.2f whole cycles)", keep, clip.shape[0], keep / period)
        clip = clip[:keep]
    prepared = clip
    if settings.clahe:
        prepared = clahe(prepared, clip_limit=settings.clahe_clip_limit, tile_grid=settings.clahe_tiles)
    if settings.taper_fraction > 0:
        prepared = temporal_taper(prepared, settings.taper_fraction)
    timings["prepare"] = clock() - start
    start = clock()
    filtered = _filtered(prepared, period, settings, g, detection_cache)  # its frames where the flow needs them
    timings["filter"] = clock() - start
    shape = clip.shape[1:]
    closing = None if stimulus_phase_rad is None else geometry.closing_phase(stimulus_phase_rad, period)
    if settings.estimator == "lockin":
        found = _lockin_findings(prepared, period, settings, roi, closing, timings)
        # the paper's per-frame flow, on the object (or the given ROI) only
        flow_region = _crop(found.roi, shape, settings) if found.periodic or roi is not None else None
        flow = _filtered_flow(filtered, settings, flow_region, timings)
    else:
        found, flow, flow_region = _flow_findings(prepared, filtered, period, g, settings, roi, closing, timings,
                                                  detection_cache, geometry_given=energy_only or (
                                                      center_xy is not None and axis_xy is not None))
    start = clock()
    notes = found.notes
    mask, roi = found.mask, found.roi
    center = found.center_xy if center_xy is None else np.asarray(center_xy, np.float64).reshape(2)
    axis_confident, axis_source = found.axis_confident, found.axis_source
    if axis_xy is not None:
        axis = np.asarray(axis_xy, np.float64).reshape(2)
        axis = axis / max(float(np.hypot(*axis)), 1e-300)
        axis_confident, axis_source = True, "given"
    else:
        axis = found.axis_xy
    rx, ry, rw, rh = roi
    if energy_only:  # nothing below is E or SNR: the statistics of nu only
        frames, normalized, normalized_cycle, abs_flow = None, {}, {}, math.nan
    else:
        if not (rx <= center[0] <= rx + rw and ry <= center[1] <= ry + rh):
            notes.append("p lies outside the ROI: the periodic motion does not converge to a point inside it")
        fields = unit_fields(shape, center, axis)
        frames = frame_statistics(flow.flow, fields, mask)
        normalized = normalized_statistics(frames)
        normalized_cycle = cycle_averaged_statistics(found.model_fit, fields, mask)
        abs_flow = float(frames.total_abs.mean())
    energy = found.energy * (g**2 if found.energy_is_unamplified else 1.0)
    timings["statistics"] = clock() - start
    spread = _Spread(None, None, None)
    if found.periodic and not energy_only and found.model is not None:
        start = clock()
        spread = _lockin_spread(found, mask, center, axis, closing, center_given=center_xy is not None,
                                axis_given=axis_xy is not None)
        timings["uncertainty"] = clock() - start
    if not found.periodic:
        notes.append(
            f"no periodic motion at T={period:.3f} frames (E/G^2={energy / g**2:.3g} px^2/frame^2, "
            f"detection SNR={found.detection_snr:.3g}, noise floor {found.dof_ratio:.3g}): nu not reported"
        )
        log.warning(notes[-1])
    return AnalysisResult(
        periodic=found.periodic,
        nu=normalized_cycle["par_a"] if found.periodic and not energy_only else None,
        nu_per_frame=normalized.get("par_a", math.nan),
        normalized=normalized,
        normalized_cycle=normalized_cycle,
        abs_flow=abs_flow,
        abs_flow_per_gain=abs_flow / g,
        energy=energy,
        energy_per_gain2=energy / g**2,
        snr=found.snr,
        detection_energy=found.detection_energy,
        detection_snr=found.detection_snr,
        snr_noise_floor=found.dof_ratio,
        center_xy=center,
        axis_xy=axis,
        axis_confident=bool(axis_confident),
        axis_source=axis_source,
        roi=tuple(int(v) for v in roi),
        period_frames=period,
        gain=g,
        frames_used=int(clip.shape[0]),
        flow_method=settings.flow,
        note="; ".join(notes),
        timings=timings,
        mask=mask,
        frame_stats=frames,
        video=clip,
        prepared=prepared,
        filtered_video=filtered,
        flow=flow,
        harmonics=found.fit,
        estimator=settings.estimator,
        flow_region=flow_region,
        nu_std=spread.nu_std,
        center_std_px=spread.center_std_px,
        axis_std_deg=spread.axis_std_deg,
    )


@dataclass
class _Findings:
    """What an estimator found: where the object is, whether it moves periodically, p, a, E, SNR.

    ``fit`` is the harmonic fit of the flow the estimator measured; ``model_fit``
    the one nu is taken from (the same for the flow path; the smooth
    displacement model's for the lock-in).  ``energy`` is in px^2/frame^2,
    of the unfiltered motion when ``energy_is_unamplified`` (E then is
    ``G^2`` times it: the energy of the amplified motion).
    """

    mask: np.ndarray
    roi: tuple[int, int, int, int]
    periodic: bool
    energy: float
    energy_is_unamplified: bool
    snr: float
    detection_energy: float
    detection_snr: float
    dof_ratio: float
    center_xy: np.ndarray
    axis_xy: np.ndarray
    axis_confident: bool
    axis_source: str
    fit: HarmonicFit
    model_fit: HarmonicFit
    notes: list[str]
    model: DisplacementModel | None = None  # the lock-in's smooth squeeze model nu is taken from
    lockin: LockinDisplacement | None = None


def _squeeze_geometry(
    amplitude: np.ndarray, mask: np.ndarray, metric: np.ndarray | None, closing: float | None,
    roi: tuple[int, int, int, int], notes: list[str], *, min_singular_share: float | None = None,
) -> tuple[np.ndarray, np.ndarray, bool, str]:
    """p, a, whether a is confident and where it came from; the ROI centre and a vertical a when not estimable.

    ``min_singular_share``: :func:`geometry.squeeze_geometry`'s (its default when None).
    """
    options = {} if min_singular_share is None else {"min_singular_share": min_singular_share}
    try:
        found = geometry.squeeze_geometry(amplitude, mask, metric=metric, closing_phase_rad=closing, **options)
    except InputError as exc:
        notes.append(f"p and a not estimated ({exc}); ROI centre and vertical axis used")
        return _roi_center(roi), np.array([0.0, 1.0]), False, "default (vertical)"
    if not found.axis_confident:
        notes.append(
            f"axis a ambiguous: strain {found.strain_along:.3g} along vs {found.strain_across:.3g} across "
            f"per frame ({found.axis_source}); give --axis or the stimulus phase"
        )
    return found.center_xy, found.axis_xy, found.axis_confident, found.axis_source


#: p is the stagnation point of the model's strain in the directions whose strain is at least sqrt(0.02) = 14 %
#: of the largest (squeeze_geometry's ``min_singular_share``); across a weaker bulge p is the motion lines'
#: focus.  The model's 0.0005 strain across a stiff foam is too uncertain to place p by: the mock rig's F2 at
#: 128x96 (bulge 0.12) had p 14 px off across a at tilt 0 with the default share, 1.7 px with this one
LOCKIN_MIN_SINGULAR_SHARE = 0.02

#: the second cut of the object (in the model's p and a) is taken when it overlaps the first by this much
#: (intersection over union): it straightens the ends and sides of a squeezed block (tune cells: 0.85-0.97),
#: while for an object without a squeeze axis (a vibrating string: a is arbitrary) it cuts most of it away
MIN_RECUT_OVERLAP = 0.6


def _lockin_findings(
    prepared: np.ndarray,
    period: float,
    settings: AnalysisSettings,
    roi: tuple[int, int, int, int] | None,
    closing: float | None,
    timings: dict[str, float],
) -> _Findings:
    """The lock-in estimator: displacement per harmonic, the object mask, p and a, E, SNR, nu's model."""
    start = time.perf_counter()
    k = min(settings.n_harmonics or default_harmonics(period), default_harmonics(period))  # below Nyquist only
    lockin = lockin_displacement(prepared, period, k, sigma_px=settings.lockin_sigma_px, levels=settings.lockin_levels)
    timings["lockin"] = time.perf_counter() - start
    start = time.perf_counter()
    precision = lockin.structure[..., 0, 0] + lockin.structure[..., 1, 1]  # the structure tensor's trace
    texture = float(np.percentile(precision, TOP_TEXTURE_PERCENTILE))
    if texture < MIN_TEXTURE:
        raise InputError(
            f"the video has no texture to measure motion on (grey-level gradients of {math.sqrt(texture):.3g} "
            f"grey/px at most, need {math.sqrt(MIN_TEXTURE):.3g}): light the object, focus, or add a pattern"
        )
    shape = prepared.shape[1:]
    notes: list[str] = []
    fit = lockin.flow_fit()
    found = object_mask(lockin, min_snr=settings.mask_min_snr)
    trusted = found.modulated
    given_roi = roi is not None
    if roi is not None:  # the ROI says where to look; the object is what moves in it
        mask = geometry.roi_mask(shape, roi)
        if np.count_nonzero(mask & found.mask) >= MIN_REGION_PX:
            mask &= found.mask
    else:
        mask = found.mask
        if mask.sum() < MIN_REGION_PX:
            notes.append("no phase-locked motion found: ROI is the whole frame")
            mask = np.ones(shape, bool)
        roi = geometry.mask_bounding_box(mask)
    energy, snr = _weighted_energy(fit, mask, precision)
    periodic = snr >= settings.min_snr_over_floor and energy >= settings.min_energy_per_gain2 and not notes
    center, axis, confident, source = np.asarray(_roi_center(roi)), np.array([0.0, 1.0]), False, "default (vertical)"
    model_fit = fit
    model = None
    if periodic:
        # p and a from the smooth model of the displacement (precision-weighted, robust), nu from it too
        metric = None
        try:
            model = _lockin_model(lockin, mask, trusted, settings)
            model_fit = lockin.flow_fit(model.evaluate(shape, mask))
        except InputError as exc:
            model = None
            notes.append(f"no smooth squeeze model ({exc}): nu from the per-pixel displacement")
            metric = geometry.structure_metric(lockin.mean, settings.lockin_sigma_px)
        kept_notes = len(notes)
        center, axis, confident, source = _squeeze_geometry(model_fit.amplitude(1), mask, metric, closing, roi, notes,
                                                            min_singular_share=LOCKIN_MIN_SINGULAR_SHARE)
        if model is not None and not given_roi:
            # the object cut again in the model's p and a: the raw displacement's a can be a few degrees off,
            # and the cut across a then leaves a jaw's overhang in (bench/bench_accuracy.py --set tune, cell 155)
            recut = _recut_in_model_frame(lockin, mask, trusted, settings, center, axis, closing)
            if recut is not None:
                model, mask, (center, axis, confident, source), notes[kept_notes:] = recut
            # nu over the object at its mean position, not over the envelope of its motion
            mask = mean_position_mask(mask, model.evaluate(shape)[0], axis)
            model_fit = lockin.flow_fit(model.evaluate(shape, mask))
            roi = geometry.mask_bounding_box(mask)
    timings["geometry"] = time.perf_counter() - start
    return _Findings(mask, tuple(int(v) for v in roi), periodic, energy, True, snr, energy, snr, 1.0,
                     center, axis, confident, source, fit, model_fit, notes, model=model, lockin=lockin)


def _recut_in_model_frame(
    lockin: LockinDisplacement, mask: np.ndarray, trusted: np.ndarray, settings: AnalysisSettings,
    center: np.ndarray, axis: np.ndarray, closing: float | None,
) -> tuple[DisplacementModel, np.ndarray, tuple[np.ndarray, np.ndarray, bool, str], list[str]] | None:
    """The object cut again in the model's p and a, its model, p and a from it, and their notes.

    None when the second cut overlaps the first by less than
    :data:`MIN_RECUT_OVERLAP` or holds too little texture for a model.
    """
    recut = object_mask(lockin, min_snr=settings.mask_min_snr, center_xy=center, axis_xy=axis).mask
    if _overlap(recut, mask) < MIN_RECUT_OVERLAP:
        return None
    try:
        model = _lockin_model(lockin, recut, trusted, settings)
    except InputError:
        return None
    notes: list[str] = []
    found = _squeeze_geometry(lockin.flow_fit(model.evaluate(recut.shape, recut)).amplitude(1), recut, None, closing,
                              geometry.mask_bounding_box(recut), notes, min_singular_share=LOCKIN_MIN_SINGULAR_SHARE)
    return model, recut, found, notes


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (rows, cols) bool masks (0 when both are empty)."""
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 0.0


def _lockin_model(lockin: LockinDisplacement, mask: np.ndarray, trusted: np.ndarray,
                  settings: AnalysisSettings) -> DisplacementModel:
    """The squeeze model (a ``DisplacementModel``) of a ``LockinDisplacement``, fitted in the eroded mask.

    Raises InputError when the mask holds too few textured pixels.
    """
    inner = ndimage.binary_erosion(mask, iterations=settings.model_erode_px) if settings.model_erode_px else mask
    inner = inner if inner.any() else mask
    inner = fitted_pixels(inner, trusted)
    model = fit_displacement_model(lockin.amplitude, lockin.structure, inner, degree=settings.model_degree,
                                   stride=2 if inner.sum() > MODEL_STRIDE_ABOVE_PX else 1, noise=lockin.noise,
                                   regularization=lockin.regularization, prior=lockin.prior)
    return model.shrunk(mask)  # a harmonic's fitted noise taken out (it would lower nu)


@dataclass(frozen=True)
class _Spread:
    """Standard uncertainties of the lock-in's nu, p (px, radial) and a (deg); None where not estimated."""

    nu_std: float | None
    center_std_px: float | None
    axis_std_deg: float | None


def _lockin_spread(
    found: _Findings, mask: np.ndarray, center_xy: np.ndarray, axis_xy: np.ndarray, closing: float | None,
    *, center_given: bool, axis_given: bool,
) -> _Spread:
    """Standard uncertainties of the lock-in's nu, p and a: the clip's noise, and where the object's edge lies.

    Noise: each draw of :meth:`DisplacementModel.noise_draws` (one per noise
    frequency, what noise alone makes of the model) is added to the model,
    and nu, p and a are taken from the perturbed model as from the model
    itself (p and a by :func:`geometry.squeeze_geometry` unless given, nu by
    :func:`cycle_averaged_statistics` over ``mask``); the RMS of the draws'
    deviation from the unperturbed values is the noise's scatter through
    every nonlinear step (magnitudes, the phase, p's stagnation point), and
    the downward pull noise puts on nu shows in it too.

    The object's edge: the same quantities over the mask grown and shrunk by
    :data:`MASK_EDGE_PX`; half their difference is added in quadrature (the
    noise draws hold the mask fixed, and nu is a ratio over the object's
    pixels, so where its edge lies moves nu).

    The estimator's own bias, which no noise shows: :data:`NU_SYSTEMATIC_STD`,
    :data:`CENTER_SYSTEMATIC_PX` and :data:`AXIS_SYSTEMATIC_DEG`, added in
    quadrature (a standard uncertainty of the second kind, measured on the
    tune set of ``bench/bench_lockin_uncertainty.py``).

    Everything runs on every :data:`SPREAD_STRIDE`-th row and column of the
    grown mask's bounding box (a polynomial's change is as smooth as the
    polynomial).  ``center_std_px`` is the RMS distance (both coordinates),
    px of the analysed frames; ``axis_std_deg`` the RMS angle.  None for a
    quantity that was given, or when the clip has too few noise frequencies.
    """
    model, lockin = found.model, found.lockin
    draws = model.noise_draws() if model is not None and lockin is not None else np.zeros((0,))
    if draws.shape[0] < MIN_SPREAD_DRAWS or not mask.any():
        return _Spread(None, None, None)
    grown = ndimage.binary_dilation(mask, iterations=MASK_EDGE_PX)
    shrunk = ndimage.binary_erosion(mask, iterations=MASK_EDGE_PX)
    rows, cols = np.nonzero(grown)
    y0, x0 = int(rows.min()), int(cols.min())
    window = (slice(y0, rows.max() + 1, SPREAD_STRIDE), slice(x0, cols.max() + 1, SPREAD_STRIDE))  # px grid
    box, box_grown, box_shrunk = mask[window], grown[window], shrunk[window]
    offset = np.array([x0, y0], np.float64)
    # the model on the box's grid: grid point (i, j) is the frame's (x0 + stride i, y0 + stride j)
    local = replace(model, origin=(model.origin - offset) / SPREAD_STRIDE, scale=model.scale / SPREAD_STRIDE)
    y, x = np.nonzero(box_grown)
    phi = local.basis(x, y)  # (m, J)
    bare = replace(lockin, noise=lockin.noise[:0])  # the flow of a displacement only (its floor is not used)

    def measure(coefficients: np.ndarray, where: np.ndarray) -> tuple[float, np.ndarray, np.ndarray] | None:
        displacement = np.zeros((coefficients.shape[0], *box.shape, 2), np.complex64)
        displacement[:, y, x, :] = np.einsum("mj,kjc->kmc", phi, coefficients)
        fit = bare.flow_fit(displacement)
        center, axis = (center_xy - offset) / SPREAD_STRIDE, axis_xy
        if not (center_given and axis_given):
            try:
                shape = geometry.squeeze_geometry(fit.amplitude(1), where, closing_phase_rad=closing,
                                                  min_singular_share=LOCKIN_MIN_SINGULAR_SHARE)
            except InputError:
                return None
            center = center if center_given else shape.center_xy
            axis = axis if axis_given else shape.axis_xy
        nu = cycle_averaged_statistics(fit, unit_fields(box.shape, center, axis), where)["par_a"]
        return (nu, center, axis) if math.isfinite(nu) else None

    central = measure(model.coefficients, box)
    perturbed = [m for m in (measure(model.coefficients + d, box) for d in draws) if m is not None]
    if central is None or len(perturbed) < MIN_SPREAD_DRAWS:
        return _Spread(None, None, None)
    edges = [measure(model.coefficients, where) for where in (box_grown, box_shrunk) if where.any()]
    edges = [m for m in edges if m is not None]
    nu_std, p_std, a_std = _rms_deviation(central, perturbed)
    if len(edges) == 2:  # half the change from the shrunk to the grown edge, added in quadrature
        nu_edge, p_edge, a_edge = _rms_deviation(edges[0], edges[1:])
        nu_std, p_std, a_std = (math.hypot(s, e / 2.0)
                                for s, e in ((nu_std, nu_edge), (p_std, p_edge), (a_std, a_edge)))
    p_std *= SPREAD_STRIDE  # grid px to px
    nu_std = math.hypot(nu_std, NU_SYSTEMATIC_STD)
    p_std, a_std = math.hypot(p_std, CENTER_SYSTEMATIC_PX), math.hypot(a_std, AXIS_SYSTEMATIC_DEG)
    return _Spread(nu_std, None if center_given else p_std, None if axis_given else a_std)


def _rms_deviation(reference: tuple[float, np.ndarray, np.ndarray],
                   others: list[tuple[float, np.ndarray, np.ndarray]]) -> tuple[float, float, float]:
    """RMS deviation of ``(nu, p, a)`` triples from a reference: nu, the distance of p, the angle of a (deg)."""
    nu0, p0, a0 = reference
    nu = math.sqrt(float(np.mean([(nu - nu0) ** 2 for nu, _, _ in others])))
    p = math.sqrt(float(np.mean([np.sum((p - p0) ** 2) for _, p, _ in others])))
    # a is a line, not a direction: the angle between two axes lies in [0, 90] deg
    angles = [math.degrees(math.acos(min(1.0, abs(float(a @ a0))))) for _, _, a in others]
    return nu, p, math.sqrt(float(np.mean(np.square(angles))))


#: the fewest noise-frequency draws an uncertainty is given from: the RMS of m draws is within about
#: 1 / sqrt(2 m) of the truth (25 % for 8; the lock-in takes up to 12), fewer are not worth reporting
MIN_SPREAD_DRAWS = 8

#: the uncertainties are taken on every second row and column of the object: a quarter of the cost, and the
#: noise draws' change of the model is a polynomial, as smooth as the model
SPREAD_STRIDE = 2

#: how far the object's found edge may lie from its true one, px: the sensitivity of nu, p and a to the edge
#: is taken by growing and shrinking the mask this much.  On the tune cells of
#: bench/bench_lockin_uncertainty.py the found edge lies 1.3-4.4 px from the true one (median 3) where the
#: mask is right (IoU >= 0.9); 2 px is one standard deviation of a spread of that size
MASK_EDGE_PX = 2

#: the lock-in's own bias, as standard uncertainties added to what noise and the edge do: the RMS over the
#: tune cells of bench/bench_lockin_uncertainty.py (8 cells x 4 noise seeds, the one whose mask failed left
#: out) of each cell's mean nu error (0.0041: a jaw's edge or a flat corner left in or out of the object
#: moves nu by up to 0.008 with any noise), RMS p error (2.1 px: with little bulge, p across a is weakly
#: fixed) and RMS a error (0.19 deg)
NU_SYSTEMATIC_STD = 0.004
CENTER_SYSTEMATIC_PX = 2.0
AXIS_SYSTEMATIC_DEG = 0.2


def _weighted_energy(fit: HarmonicFit, mask: np.ndarray, precision: np.ndarray) -> tuple[float, float]:
    """E above the noise floor, and the SNR over that floor (noise ~ 1), each pixel weighted by its precision.

    The weight is the structure tensor's trace; the floor is what noise puts
    at the harmonics (``dof_ratio`` times the non-harmonic energy).
    A lock-in displacement is as certain as the texture under it: in a flat
    part of the object its noise is large and its motion unknown, so an
    unweighted mean would let the flat parts set both E and the noise floor.
    """
    w = np.asarray(precision)[mask].astype(np.float64)  # the object's pixels first, then the conversion
    if not w.sum() > 0:
        return periodic_energy(fit, mask)
    harmonic = fit.harmonic_energy()[mask].sum(axis=-1)
    residual = fit.residual_energy[mask].sum(axis=-1)
    energy = float((w * harmonic).sum() / w.sum())
    noise = float((w * residual).sum() / w.sum())
    floor = noise * fit.dof_ratio  # what noise alone puts at the harmonics
    snr = energy / floor if floor > 0 else (math.inf if energy > 0 else 0.0)
    # E counts the motion above that floor, so a still scene's E is ~0 and E / E(still) compares motion, not
    # two noise levels
    return max(energy - floor, 0.0), snr


def _flow_findings(
    prepared: np.ndarray,
    filtered: FilteredVideo,
    period: float,
    g: float,
    settings: AnalysisSettings,
    roi: tuple[int, int, int, int] | None,
    closing: float | None,
    timings: dict[str, float],
    detection_cache: DetectionCache | None = None,
    *,
    geometry_given: bool = False,
) -> tuple[_Findings, FlowField, tuple[int, int, int, int] | None]:
    """The paper's path: detection from the video's spectrum, then the filtered video's flow on the object.

    Returns the findings, the flow (full frame size, 0 outside the crop) and
    the crop ``(x, y, w, h)`` it was estimated on (None: the whole frame).
    ``geometry_given``: p and a are given (the caller's replace the
    findings'), so they are not fitted.
    """
    start = time.perf_counter()
    shape = prepared.shape[1:]
    notes: list[str] = []
    if detection_cache is not None:
        detection = detection_cache.maps_for(prepared, period, settings)
    else:
        detection = _detect(prepared, period, settings)
    given_roi = roi is not None
    region = detection.region
    if given_roi:
        # periodic is decided where the brightness the ROI's flow sees is phase-locked: the flow of a pixel
        # depends on the frames within the flow's margin around it, so a textureless inside (a cup's liquid)
        # moved by its edges is judged by those edges, as its flow is
        look = geometry.roi_mask(shape, _grown(roi, shape, settings))
        inside = region & look
        judged = inside if np.count_nonzero(inside) >= MIN_REGION_PX else look
        found_region = True
    else:
        found_region = np.count_nonzero(region) >= MIN_REGION_PX
        judged = region if found_region else np.ones(shape, bool)
    detection_snr, locked_share = detection.snr_over(judged)
    locked = found_region and detection_snr >= settings.min_snr_over_floor and locked_share >= MIN_LOCKED_SHARE
    snr_floor = 1.0
    if not locked:  # the brightness alone does not show it: the unfiltered flow's second opinion
        opinion = _flow_opinion(prepared, period, settings, detection, roi, detection_cache)
        if opinion is not None:
            locked, (region, detection_snr, snr_floor) = True, opinion
    timings["detection"] = time.perf_counter() - start
    crop = None
    if given_roi:
        crop = _crop(roi, shape, settings)
    elif locked:
        crop = _crop(geometry.mask_bounding_box(region), shape, settings)
    flow = _filtered_flow(filtered, settings, crop, timings)
    start = time.perf_counter()
    fit = fit_harmonics(flow.flow, period, settings.n_harmonics, region=crop)
    box = _box(crop, shape)
    confident = np.zeros(shape, bool)
    confident[box] = flow.confidence[(slice(None), *box)].mean(axis=0) >= settings.min_confidence
    timings["harmonics"] = time.perf_counter() - start
    start = time.perf_counter()
    if not given_roi:  # first where the unfiltered video is phase-locked
        region = region & confident
        if region.sum() < MIN_REGION_PX:
            notes.append("no periodic region found: ROI is the whole frame")
            roi = (0, 0, shape[1], shape[0])
            mask = confident.copy()
        else:
            roi = geometry.mask_bounding_box(region)
            mask = region
    else:
        mask = geometry.roi_mask(shape, roi) & confident
    if not np.any(mask):
        raise InputError(f"no pixel of the ROI {roi} has flow confidence >= {settings.min_confidence}")
    energy, snr = periodic_energy(fit, mask)
    amplified = g**2 if settings.apply_filter else 1.0  # without the filter G amplifies nothing
    periodic = locked and energy / amplified >= settings.min_energy_per_gain2
    amplitude = fit.amplitude(1)[box]  # the crop's first harmonic, (h, w, 2) complex
    if periodic and not given_roi:  # then the ROI is where that motion is coherent (the whole object and jaws)
        coherent = np.zeros(shape, bool)
        coherent[box] = geometry.coherent_region(
            amplitude, min_snr=settings.roi_coherent_snr, min_fraction=settings.roi_min_fraction
        ) & confident[box]
        if coherent.sum() >= MIN_REGION_PX:
            mask = coherent
            roi = geometry.mask_bounding_box(coherent)
            notes = [n for n in notes if not n.startswith("no periodic region found")]
            energy, snr = periodic_energy(fit, mask)  # over the new mask (else the first one's stand)
    center, axis, axis_confident, axis_source = _roi_center(roi), np.array([0.0, 1.0]), False, "default (vertical)"
    if periodic and not geometry_given:  # p and a on the crop, back in the frame's px
        x0, y0 = box[1].start, box[0].start
        rx, ry, rw, rh = roi
        metric = (detection_cache.metric_for(prepared, period, settings, box) if detection_cache is not None
                  else _structure_metric(prepared[(slice(None), *box)], settings))
        center, axis, axis_confident, axis_source = _squeeze_geometry(
            amplitude, mask[box], metric, closing, (rx - x0, ry - y0, rw, rh), notes
        )
        center = np.asarray(center, np.float64) + (x0, y0)
    timings["geometry"] = time.perf_counter() - start
    found = _Findings(mask, tuple(int(v) for v in roi), periodic, energy, False, snr, energy / amplified, detection_snr,
                      snr_floor, center, axis, axis_confident, axis_source, fit, fit, notes)
    return found, flow, crop


def _flow_opinion(
    prepared: np.ndarray, period: float, settings: AnalysisSettings, detection: _Detection,
    roi: tuple[int, int, int, int] | None, cache: DetectionCache | None,
) -> tuple[np.ndarray, float, float] | None:
    """Where the unfiltered flow is periodic, its detection SNR and floor; None when it does not call it periodic.

    A flow estimate pools a window of pixels, so it finds small or
    low-contrast motion, and motion in short clips (where few frequencies
    estimate the brightness's floor), that the per-pixel brightness misses.
    Over the flow's region (or the given ROI) the brightness's locked share
    must still hold: the flow's harmonics also take in leakage from strong
    motion at another period.
    """
    maps = cache.flow_maps_for(prepared, period, settings) if cache is not None else \
        _flow_detection(prepared, period, settings)
    region = geometry.periodic_region(maps.harmonic, maps.residual, dof_ratio=maps.dof_ratio,
                                      min_snr=settings.roi_min_snr, min_fraction=settings.roi_min_fraction)
    judged = region if roi is None else geometry.roi_mask(prepared.shape[1:], roi)
    if np.count_nonzero(judged) < MIN_REGION_PX:
        return None
    noise = float(maps.residual[judged].mean())
    snr = float(maps.harmonic[judged].mean()) / noise if noise > 0 else math.inf
    if snr < max(settings.min_snr, settings.min_snr_over_floor * maps.dof_ratio):
        return None
    return (region, snr, maps.dof_ratio) if detection.snr_over(judged)[1] >= MIN_LOCKED_SHARE else None


def _box(crop: tuple[int, int, int, int] | None, shape: tuple[int, int]) -> tuple[slice, slice]:
    """(rows, cols) slices of a crop ``(x, y, w, h)``; the whole frame for None."""
    if crop is None:
        return slice(0, shape[0]), slice(0, shape[1])
    x, y, w, h = crop
    return slice(y, y + h), slice(x, x + w)


def _grown(roi: tuple[int, int, int, int], shape: tuple[int, int],
           settings: AnalysisSettings) -> tuple[int, int, int, int]:
    """The ROI grown by the flow's margin (:data:`CROP_MARGIN_WINDOWS`), clipped to the frame; ``(x, y, w, h)``."""
    window = float(settings.flow_params.get("sigma", 8.0)) if settings.flow == "lk" else OTHER_FLOW_WINDOW_PX
    margin = int(math.ceil(CROP_MARGIN_WINDOWS * window)) + CROP_EXTRA_PX
    rows, cols = shape
    x, y, w, h = (int(v) for v in roi)
    x0, y0 = max(0, x - margin), max(0, y - margin)
    x1, y1 = min(cols, x + w + margin), min(rows, y + h + margin)
    return x0, y0, x1 - x0, y1 - y0


def _crop(roi: tuple[int, int, int, int], shape: tuple[int, int],
          settings: AnalysisSettings) -> tuple[int, int, int, int] | None:
    """The crop the flow is estimated on: the ROI :func:`_grown` by the flow's margin.

    None for the whole frame (``settings.crop_flow`` off, or a margin that reaches every edge).
    """
    if not settings.crop_flow:
        return None
    grown = _grown(roi, shape, settings)
    return None if grown == (0, 0, shape[1], shape[0]) else grown


def _filtered_flow(filtered: FilteredVideo, settings: AnalysisSettings, crop: tuple[int, int, int, int] | None,
                   timings: dict[str, float]) -> FlowField:
    """The filtered video's flow on ``crop`` (None: the whole frame), full frame size, 0 outside.

    Only the crop's rows of the filtered video are synthesised (added to
    ``timings["filter"]``; the flow's own time is ``timings["flow"]``).
    """
    start = time.perf_counter()
    rows = _box(crop, filtered.shape[1:])[0]
    frames = filtered.rows(rows.start, rows.stop)  # the crop's rows; the flow reads the crop of them only
    params = _flow_params(filtered, settings)
    timings["filter"] = timings.get("filter", 0.0) + time.perf_counter() - start
    start = time.perf_counter()
    flow = estimate_flow(frames, settings.flow, informed_init=settings.informed_init, region=crop, **params)
    timings["flow"] = time.perf_counter() - start
    return flow


def _resize_frames(video: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Every frame resized (area average) to ``size`` = (cols, rows); shape (n, rows, cols) float32."""
    out = np.empty((video.shape[0], size[1], size[0]), np.float32)
    for frame, dst in zip(video, out):
        cv2.resize(frame, size, dst=dst, interpolation=cv2.INTER_AREA)
    return out


def _analyze_resized(
    video: np.ndarray,
    period_frames: float,
    settings: AnalysisSettings,
    gain: float | None,
    center_xy: np.ndarray | None,
    axis_xy: np.ndarray | None,
    roi: tuple[int, int, int, int] | None,
    stimulus_phase_rad: float | None = None,
    detection_cache: DetectionCache | None = None,
    energy_only: bool = False,
) -> AnalysisResult:
    """``analyze_video`` on frames resized by ``settings.analysis_scale``, scalars back in given px.

    Pixel centres map as ``x_small = (x + 0.5) s - 0.5`` (``cv2.resize``);
    ROI edges as ``x_small = x s``.
    """
    start = time.perf_counter()
    clip = validate_clip(video, period_frames)
    n, rows, cols = clip.shape
    size = (max(8, round(cols * settings.analysis_scale)), max(8, round(rows * settings.analysis_scale)))
    sx, sy = size[0] / cols, size[1] / rows
    small = _resize_frames(clip, size)
    resize_s = time.perf_counter() - start
    center = None
    if center_xy is not None:
        cx, cy = np.asarray(center_xy, np.float64).reshape(2)
        center = np.array([(cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5])
    region = None
    if roi is not None:
        geometry.roi_mask((rows, cols), roi)  # the given ROI must fit the given frames
        x, y, w, h = roi
        x0, y0 = min(round(x * sx), size[0] - 1), min(round(y * sy), size[1] - 1)
        x1, y1 = min(round((x + w) * sx), size[0]), min(round((y + h) * sy), size[1])
        region = (x0, y0, max(1, x1 - x0), max(1, y1 - y0))
    axis = None if axis_xy is None else np.asarray(axis_xy, np.float64).reshape(2) * (sx, sy)
    result = analyze_video(
        small, period_frames, replace(settings, analysis_scale=1.0), gain=gain, center_xy=center, axis_xy=axis,
        roi=region, stimulus_phase_rad=stimulus_phase_rad, detection_cache=detection_cache, energy_only=energy_only,
    )
    axis = result.axis_xy / (sx, sy)  # a direction on the resized grid, back to the given one
    result.axis_xy = axis / max(float(np.hypot(*axis)), 1e-300)
    result.center_xy = np.array([(result.center_xy[0] + 0.5) / sx - 0.5, (result.center_xy[1] + 0.5) / sy - 0.5])
    if roi is not None:
        result.roi = tuple(int(v) for v in roi)
    else:
        x, y, w, h = result.roi
        result.roi = (round(x / sx), round(y / sy), round(w / sx), round(h / sy))
    length = math.sqrt(sx * sy)  # px of the resized frames per px of the given ones
    result.abs_flow /= length
    result.abs_flow_per_gain /= length
    result.energy /= length**2
    result.energy_per_gain2 /= length**2
    result.detection_energy /= length**2
    if result.center_std_px is not None:
        result.center_std_px /= length
    result.analysis_scale = length
    result.timings = {"resize": resize_s, **result.timings}
    return result


@dataclass
class _Detection:
    """The unfiltered video's brightness at the stimulus harmonics, per pixel, and where it is phase-locked.

    ``harmonic``: mean square of each pixel's periodic part (K harmonics),
    ``floor``: what noise alone puts at K harmonics (the median power of
    the noise frequencies, :func:`palpate.perception.lockin.noise_frequencies`),
    ``residual``: mean square of everything else that varies; grey^2,
    shape (rows, cols).  ``dof_ratio`` = 2K / (n - 1 - 2K);
    ``region`` (rows, cols) bool: the locally phase-locked pixels.
    """

    harmonic: np.ndarray
    floor: np.ndarray
    residual: np.ndarray
    dof_ratio: float
    region: np.ndarray

    def snr_over(self, mask: np.ndarray) -> tuple[float, float]:
        """Over ``mask``: the phase-locked SNR (noise ~ 1) and the locked share (:data:`MIN_LOCKED_SHARE`)."""
        harmonic = float(self.harmonic[mask].sum(dtype=np.float64))
        floor = float(self.floor[mask].sum(dtype=np.float64))
        rest = float(self.residual[mask].sum(dtype=np.float64)) * self.dof_ratio
        snr = harmonic / floor if floor > 0 else (math.inf if harmonic > 0 else 0.0)
        share = harmonic / rest if rest > 0 else (math.inf if harmonic > 0 else 0.0)
        return snr, share


class DetectionCache:
    """What the paper's path computes of one clip that G does not change, kept while it is analysed at several gains.

    Detection (the ROI and ``periodic``) uses the temporal spectrum of the
    *unfiltered* video, which G does not change; the loop analyses each
    window at every gain its ramp tries, so it passes one cache per window
    and the spectrum is taken once (and the unfiltered flow, when its second
    opinion is asked).  The matched filter is linear in G
    (``H = H_low + G H_band``): its temporal DFT and the spatial DFTs of the
    planes near ``w_n = 0`` are kept too
    (:class:`~palpate.perception.matched_filter.GainSeparatedFilter`), and so
    is the structure metric p and a are fitted in (it is the mean frame's,
    which the filter passes unchanged: H = 1 at ``w_n = 0``).  Everything is
    reused only for the same frames (shape and a sample of grey levels),
    period and settings apart from the gain; anything else recomputes it.
    """

    def __init__(self) -> None:
        self._kept: dict[str, tuple[tuple[Any, ...], Any]] = {}  # what -> (the clip's key, its maps)
        self.counts: dict[str, int] = {}  # how many times each part was computed (a check on the reuse)

    @property
    def computed(self) -> int:
        """How many times the detection ran."""
        return self.counts.get("detection", 0)

    @staticmethod
    def _key_of(prepared: np.ndarray, period: float, settings: AnalysisSettings) -> tuple[Any, ...]:
        sample = prepared[:: max(1, prepared.shape[0] // 8), ::7, ::7]
        ungained = replace(settings, filter=replace(settings.filter, gain=1.0))
        return prepared.shape, float(np.float64(sample.sum())), float(period), repr(ungained)

    def _kept_or_computed(self, what: str, compute: Callable[[np.ndarray, float, AnalysisSettings], Any],
                          prepared: np.ndarray, period: float, settings: AnalysisSettings,
                          extra: tuple[Any, ...] = ()) -> Any:
        key = self._key_of(prepared, period, settings) + extra
        kept = self._kept.get(what)
        if kept is None or kept[0] != key:
            kept = self._kept[what] = (key, compute(prepared, period, settings))
            self.counts[what] = self.counts.get(what, 0) + 1
        return kept[1]

    def maps_for(self, prepared: np.ndarray, period: float, settings: AnalysisSettings) -> _Detection:
        """The detection of ``prepared`` (computed now unless this clip's is kept)."""
        return self._kept_or_computed("detection", _detect, prepared, period, settings)

    def flow_maps_for(self, prepared: np.ndarray, period: float, settings: AnalysisSettings) -> _FlowEnergy:
        """The unfiltered flow's energy maps of ``prepared`` (:func:`_flow_detection`), kept likewise."""
        return self._kept_or_computed("flow", _flow_detection, prepared, period, settings)

    def filtered_for(self, prepared: np.ndarray, period: float, settings: AnalysisSettings,
                     gain: float) -> FilteredVideo:
        """``prepared`` matched-filtered at ``gain`` (:func:`_filtered`), the filter's G-independent parts kept."""
        parts = self._kept_or_computed(
            "filter", lambda v, t, s: gain_separated_filter(v, t, s.filter), prepared, period, settings)
        if parts is None:
            return filtered_video(prepared, period, settings.filter, gain=gain)
        return parts.video_at_gain(gain)

    def metric_for(self, prepared: np.ndarray, period: float, settings: AnalysisSettings,
                   box: tuple[slice, slice]) -> np.ndarray:
        """The structure metric of the crop ``box`` (:func:`_structure_metric`), kept likewise."""
        extra = (box[0].start, box[0].stop, box[1].start, box[1].stop)
        return self._kept_or_computed("metric", lambda v, t, s: _structure_metric(v[(slice(None), *box)], s),
                                      prepared, period, settings, extra)


@dataclass
class _FlowEnergy:
    """Per-pixel harmonic and residual energy of the unfiltered flow (px^2/frame^2, (rows, cols)), noise share."""

    harmonic: np.ndarray
    residual: np.ndarray
    dof_ratio: float


def _flow_detection(prepared: np.ndarray, period: float, settings: AnalysisSettings) -> _FlowEnergy:
    """Energy maps of the *unfiltered* video's flow at ``detection_scale``, resized to full frames.

    The second opinion of :func:`_flow_opinion`; the unfiltered video, as
    the filter would make noise periodic.
    """
    n, rows, cols = prepared.shape
    scale = settings.detection_scale
    small = prepared
    if scale < 1.0:
        small = _resize_frames(prepared, (max(8, round(cols * scale)), max(8, round(rows * scale))))
    flow = estimate_flow(small, settings.flow, **_flow_params(small, settings))
    fit = fit_harmonics(flow.flow, period, settings.n_harmonics)
    harmonic, residual = fit.harmonic_energy().sum(axis=-1), fit.residual_energy.sum(axis=-1)
    if scale < 1.0:
        # flow scales with the image: energies by (1/scale)^2 in px^2/frame^2 of the full frame
        factor = (cols / small.shape[2]) * (rows / small.shape[1])
        harmonic = cv2.resize(harmonic.astype(np.float32), (cols, rows), interpolation=cv2.INTER_LINEAR) * factor
        residual = cv2.resize(residual.astype(np.float32), (cols, rows), interpolation=cv2.INTER_LINEAR) * factor
    return _FlowEnergy(harmonic, residual, fit.dof_ratio)


def _detect(prepared: np.ndarray, period: float, settings: AnalysisSettings) -> _Detection:
    """Where the *unfiltered* video's brightness is phase-locked to the stimulus, from its temporal spectrum.

    The matched filter removes the non-harmonic frequencies a SNR compares
    against, so the filtered video looks periodic even for pure noise;
    detection (ROI, ``periodic``) uses the unfiltered frames' spectrum
    instead: :func:`~palpate.perception.lockin.harmonic_images` (one
    projection of every pixel's time series on the harmonics and on noise
    frequencies) and each pixel's variance.  The region is where the
    smoothed harmonic power exceeds ``roi_min_snr`` times the noise floor
    (:func:`~palpate.perception.geometry.periodic_region`).
    """
    n = prepared.shape[0]
    k = min(settings.n_harmonics or default_harmonics(period), default_harmonics(period))  # below Nyquist only
    images = harmonic_images(prepared, period, k)
    harmonic = 0.5 * (np.abs(images.coefficients) ** 2).sum(axis=0)  # mean square of the periodic part
    if images.noise.shape[0]:
        per_frequency = median_first_axis(np.abs(images.noise) ** 2) / math.log(2.0)  # median of an exponential
    else:
        per_frequency = np.zeros(harmonic.shape, np.float32)
    # |C|^2 of white noise is 4 var / n: quantization is the least noise there is (a noise-free still pixel)
    floor = 0.5 * k * np.maximum(per_frequency, QUANTIZATION_VARIANCE * 4.0 / n)
    residual = np.maximum(_variance(prepared) - harmonic, QUANTIZATION_VARIANCE)
    dof_ratio = 2 * k / max(n - 1 - 2 * k, 1)
    region = geometry.periodic_region(harmonic, floor, dof_ratio=1.0, min_snr=settings.roi_min_snr,
                                      min_fraction=settings.roi_min_fraction)
    return _Detection(harmonic.astype(np.float32), floor.astype(np.float32), residual.astype(np.float32),
                      dof_ratio, region)


#: frames per block of the variance pass (one bounded float32 temporary per block)
VARIANCE_CHUNK_FRAMES = 32


def _variance(video: np.ndarray) -> np.ndarray:
    """Each pixel's variance over time, (rows, cols) float64, in one pass (about the first frame: no cancellation)."""
    n = video.shape[0]
    reference = np.asarray(video[0], np.float32).reshape(-1)
    total = np.zeros(reference.size, np.float64)
    squares = np.zeros(reference.size, np.float64)
    for start in range(0, n, VARIANCE_CHUNK_FRAMES):
        chunk = np.asarray(video[start : start + VARIANCE_CHUNK_FRAMES], np.float32).reshape(-1, reference.size)
        chunk = chunk - reference
        total += chunk.sum(axis=0, dtype=np.float64)
        squares += np.einsum("ij,ij->j", chunk, chunk)
    mean = total / n
    return np.maximum(squares / n - mean * mean, 0.0).reshape(video.shape[1:])


def _flow_params(video: np.ndarray | FilteredVideo, settings: AnalysisSettings) -> dict[str, Any]:
    """The backend's keyword arguments; for the 8-bit backends the grey range of ``video`` unless given.

    The range is the whole video's, from every frame's grey levels at evenly
    spaced pixels (:func:`_pixel_step`): of a filtered video only those
    pixels are synthesised, so the flow of a crop sees the grey levels the
    whole frame's would.
    """
    params = dict(settings.flow_params)
    if settings.flow in ("dis", "farneback"):
        n, rows, cols = video.shape
        step = _pixel_step(n, rows, cols)
        sample = video.pixels(step) if isinstance(video, FilteredVideo) else video.reshape(n, -1)[:, ::step]
        low, high = np.percentile(sample, GREY_RANGE_PERCENTILES)
        params.setdefault("low", float(low))
        params.setdefault("high", float(high))
    return params


def _pixel_step(n: int, rows: int, cols: int) -> int:
    """Stride over a frame's ``rows * cols`` pixels for about :data:`GREY_RANGE_SAMPLES` grey levels in n frames.

    Coprime to ``cols``, so the sampled pixels do not line up in a few
    columns but move along each row from one row to the next.
    """
    step = max(1, (n * rows * cols) // GREY_RANGE_SAMPLES)
    while step > 1 and math.gcd(step, cols) > 1:
        step += 1
    return step


def _filtered(prepared: np.ndarray, period: float, settings: AnalysisSettings, gain: float,
              cache: DetectionCache | None) -> FilteredVideo:
    """The matched-filtered video at ``gain`` ((n, rows, cols) float32, synthesised where it is asked for);
    ``prepared`` itself without the filter."""
    if not settings.apply_filter:
        return FilteredVideo.of(prepared)
    if cache is not None:
        return cache.filtered_for(prepared, period, settings, gain)
    return filtered_video(prepared, period, settings.filter, gain=gain)


def _structure_metric(video: np.ndarray, settings: AnalysisSettings) -> np.ndarray:
    """Structure-tensor metric of the mean frame of ``video``, in the flow backend's window.

    The mean frame of the unfiltered and of the filtered video are the same
    (the filter's H is 1 at ``w_n = 0``, at every gain), so it is taken of
    the unfiltered frames, and p and a of every gain see one metric.
    """
    window = settings.geometry_window_px
    if window is None:
        window = float(settings.flow_params.get("sigma", 8.0)) if settings.flow == "lk" else 4.0
    return geometry.structure_metric(video.mean(axis=0, dtype=np.float64), window)


def _roi_center(roi: tuple[int, int, int, int]) -> np.ndarray:
    x, y, w, h = roi
    return np.array([x + (w - 1) / 2.0, y + (h - 1) / 2.0])


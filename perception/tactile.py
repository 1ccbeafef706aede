"""Tactile patterns on a forcel array: calibration, bad forcels, the hole finder, tracking.

Implements the tactile part of seed 001 (Arbib, "Perceptual systems for
robots"):

* per-forcel calibration from known loads: each forcel's response is
  monotone but nonlinear; it is fitted per forcel by a monotone
  interpolant through the (reading, load) pairs and inverted to loads;
* dead or stuck forcels found automatically (a forcel whose readings hardly
  vary while the others do) and masked: they are filled from their valid
  4-neighbours so that they cast no vote for a "hole";
* the multi-threshold hole finder: scale the force image to [0, 1],
  threshold it at several levels, label the 4-connected regions of both
  values, fit a circle of the known radius at each region's centroid,
  score by the two discrepant areas (circle not covered by the region plus
  region outside the circle), keep the best region per level and combine
  the saved centres weighted by their confidence;
* tracking of the hole as the plate slides: a weighted sum of the
  extrapolation of the last estimates and a neighbourhood search around it;
* statistics of a squeeze by a tactile hand (joint positions, finger
  pressures) for classifying what was grasped.

Images are ``(rows, cols)``; forcel ``(row, col)`` has its centre at the
point ``(x, y) = (col, row)`` in forcel units.  Loads are in the unit of the
calibration loads (N in palpate's simulations).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.interpolate import PchipInterpolator

from palpate.perception.errors import InputError

__all__ = [
    "ForcelCalibration",
    "fit_calibration",
    "find_bad_forcels",
    "fill_bad_forcels",
    "HoleCandidate",
    "HoleEstimate",
    "scale_image",
    "find_hole",
    "TrackPoint",
    "HoleTracker",
    "FINGER_NAMES",
    "grasp_feature_names",
    "grasp_features",
]

logger = logging.getLogger(__name__)

#: 4-connectivity (vertical and horizontal neighbours, not diagonal)
FOUR_CONNECTED = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=bool)

#: default threshold levels of the scaled image
DEFAULT_LEVELS = tuple(np.round(np.linspace(0.1, 0.9, 9), 3))


def _as_image(image: np.ndarray, name: str) -> np.ndarray:
    image = np.asarray(image, dtype=np.float64)
    if image.ndim != 2 or min(image.shape) < 2:
        raise InputError(f"{name}: expected a force image (rows, cols) with rows, cols >= 2, got {image.shape}")
    return image


# --------------------------------------------------------------------------- bad forcels


def find_bad_forcels(readings: np.ndarray, *, min_range_fraction: float = 0.1) -> np.ndarray:
    """Dead or stuck forcels: readings that hardly vary while the others' do.

    Parameters
    ----------
    readings : ndarray, shape (n, rows, cols)
        Readings of the pad under n different stimuli (a calibration sweep,
        or a recording in which every forcel was pressed at some time).
    min_range_fraction : float
        A forcel is bad when its range (maximum minus minimum over the n
        readings) is below this fraction of the median range of all
        forcels.  A forcel that was never pressed looks stuck: use a
        recording in which every forcel was loaded at some time.

    Returns
    -------
    ndarray, shape (rows, cols), bool
        True at dead or stuck forcels.
    """
    readings = np.asarray(readings, dtype=np.float64)
    if readings.ndim != 3 or readings.shape[0] < 2:
        raise InputError(f"find_bad_forcels: readings must be (n >= 2, rows, cols), got {readings.shape}")
    spread = np.ptp(readings, axis=0)
    typical = float(np.median(spread))
    if typical <= 0:
        raise InputError("find_bad_forcels: the readings do not vary at all (nothing was pressed)")
    mask = spread < min_range_fraction * typical
    if mask.any():
        logger.info("bad forcels (row, col): %s", [tuple(int(v) for v in rc) for rc in np.argwhere(mask)])
    return mask


def fill_bad_forcels(image: np.ndarray, bad_mask: np.ndarray) -> np.ndarray:
    """Replace masked forcels by the mean of their valid 4-neighbours.

    Forcels whose neighbours are all masked are filled in later passes,
    from the forcels filled before them.

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
    bad_mask : ndarray, shape (rows, cols), bool

    Returns
    -------
    ndarray, shape (rows, cols), float64
    """
    image = _as_image(image, "fill_bad_forcels")
    bad = np.asarray(bad_mask, dtype=bool)
    if bad.shape != image.shape:
        raise InputError(f"fill_bad_forcels: mask shape {bad.shape} differs from image shape {image.shape}")
    if bad.all():
        raise InputError("fill_bad_forcels: every forcel is masked")
    out = np.where(bad, 0.0, image)
    valid = (~bad).astype(np.float64)
    kernel = FOUR_CONNECTED.astype(np.float64)
    kernel[1, 1] = 0.0
    while not valid.all():
        total = ndimage.convolve(out * valid, kernel, mode="constant")
        count = ndimage.convolve(valid, kernel, mode="constant")
        fill = (valid == 0) & (count > 0)
        out[fill] = total[fill] / count[fill]
        valid[fill] = 1.0
    return out


# --------------------------------------------------------------------------- calibration


@dataclass(frozen=True)
class ForcelCalibration:
    """Per-forcel inverse responses fitted from known loads.

    Attributes
    ----------
    loads : ndarray, shape (K,)
        The known loads, increasing.
    readings : ndarray, shape (K, rows, cols)
        Monotone (made strictly increasing) readings per forcel at those loads.
    bad_mask : ndarray, shape (rows, cols), bool
        Dead or stuck forcels (their loads are filled from neighbours).
    coefficients : ndarray, shape (4, K-1, rows, cols)
        Per forcel and interval, the cubic of the monotone (PCHIP) inverse
        ``load(r) = c0 d^3 + c1 d^2 + c2 d + c3`` with ``d = r - readings[k]``.
    """

    loads: np.ndarray
    readings: np.ndarray
    bad_mask: np.ndarray
    coefficients: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.readings.shape[1]), int(self.readings.shape[2]))

    def to_load(self, reading: np.ndarray, *, fill_bad: bool = True) -> np.ndarray:
        """Loads from one image of raw readings.

        Readings below the lowest (above the highest) calibrated reading map
        to the lowest (highest) calibration load: the inverse does not
        extrapolate.

        Parameters
        ----------
        reading : ndarray, shape (rows, cols)
            Raw readings.
        fill_bad : bool
            Fill bad forcels from their valid 4-neighbours (else NaN there).

        Returns
        -------
        ndarray, shape (rows, cols), float32
            Loads in the unit of the calibration loads.
        """
        reading = _as_image(reading, "ForcelCalibration.to_load")
        if reading.shape != self.shape:
            raise InputError(f"ForcelCalibration.to_load: image shape {reading.shape}, calibration {self.shape}")
        knots = self.readings
        value = np.clip(reading, knots[0], knots[-1])
        k = np.clip(np.sum(knots <= value[None], axis=0) - 1, 0, knots.shape[0] - 2)
        d = value - np.take_along_axis(knots, k[None], axis=0)[0]
        c = np.take_along_axis(self.coefficients, np.broadcast_to(k, (4, 1) + k.shape), axis=1)[:, 0]
        out = ((c[0] * d + c[1]) * d + c[2]) * d + c[3]
        out[self.bad_mask] = np.nan
        if fill_bad:
            out = fill_bad_forcels(out, self.bad_mask)
        return out.astype(np.float32)


def fit_calibration(
    loads: Sequence[float], readings: np.ndarray, *, min_range_fraction: float = 0.1
) -> ForcelCalibration:
    """Fit each forcel's monotone response from readings at known loads.

    Parameters
    ----------
    loads : sequence of float, length K >= 3
        Known uniform loads (any order, no repeats).
    readings : ndarray, shape (K, rows, cols)
        Readings at each load (averaged over repeats if there were any).
    min_range_fraction : float
        Passed to :func:`find_bad_forcels`.

    Returns
    -------
    ForcelCalibration
    """
    loads = np.asarray(loads, dtype=np.float64)
    readings = np.asarray(readings, dtype=np.float64)
    if loads.ndim != 1 or loads.size < 3:
        raise InputError(f"fit_calibration: need >= 3 known loads, got {loads.size}")
    if readings.ndim != 3 or readings.shape[0] != loads.size:
        raise InputError(f"fit_calibration: readings must be ({loads.size}, rows, cols), got {readings.shape}")
    if np.unique(loads).size != loads.size:
        raise InputError("fit_calibration: repeated load values; average their readings first")
    order = np.argsort(loads)
    loads, readings = loads[order], readings[order]
    bad = find_bad_forcels(readings, min_range_fraction=min_range_fraction)
    monotone = np.maximum.accumulate(readings, axis=0)
    # strictly increasing knots for the inverse (flat stretches get a tiny slope)
    scale = max(float(np.ptp(monotone)), 1.0)
    monotone = monotone + 1e-9 * scale * np.arange(loads.size)[:, None, None]
    n_fixed = int(np.sum(np.any(np.diff(readings, axis=0) < 0, axis=0) & ~bad))
    if n_fixed:
        logger.debug("calibration: %d forcels had non-monotone readings (noise); made monotone", n_fixed)
    coefficients = np.zeros((4, loads.size - 1) + readings.shape[1:])
    for r, c in np.ndindex(*readings.shape[1:]):
        if not bad[r, c]:
            coefficients[:, :, r, c] = PchipInterpolator(monotone[:, r, c], loads).c
    return ForcelCalibration(loads=loads, readings=monotone, bad_mask=bad, coefficients=coefficients)


# --------------------------------------------------------------------------- hole finder


@dataclass(frozen=True)
class HoleCandidate:
    """The best region at one threshold level.

    Attributes
    ----------
    level : float
        Threshold of the scaled image (0..1).
    centre_xy : ndarray, shape (2,)
        Region centroid (x, y), forcel units.
    error : float
        Discrepant areas (circle not covered, including any part off the
        pad, + region outside the circle) divided by the circle's area.
    confidence : float
        ``max(0, 1 - error / max_error)``.
    area : int
        Region size, forcels.
    """

    level: float
    centre_xy: np.ndarray
    error: float
    confidence: float
    area: int


@dataclass(frozen=True)
class HoleEstimate:
    """The combined estimate of the hole position.

    Attributes
    ----------
    centre_xy : ndarray, shape (2,)
        Confidence-weighted mean of the per-level centres (x, y), forcel
        units; NaN when no level found a plausible hole.
    confidence : float
        Mean confidence over all levels (0: no hole of that size).
    candidates : tuple of HoleCandidate
        The saved region of every level that had one.
    """

    centre_xy: np.ndarray
    confidence: float
    candidates: tuple[HoleCandidate, ...]

    @property
    def found(self) -> bool:
        return bool(np.all(np.isfinite(self.centre_xy)) and self.confidence > 0)


def _circle_coverage(shape: tuple[int, int], centre_xy: np.ndarray, radius: float, subsamples: int) -> np.ndarray:
    """Fraction of each forcel's unit square inside the circle, shape (rows, cols)."""
    offsets = (np.arange(subsamples) + 0.5) / subsamples - 0.5
    x = np.arange(shape[1])[:, None] + offsets[None, :] - centre_xy[0]  # (cols, s)
    y = np.arange(shape[0])[:, None] + offsets[None, :] - centre_xy[1]  # (rows, s)
    inside = (y[:, None, :, None] ** 2 + x[None, :, None, :] ** 2) <= radius * radius
    return inside.mean(axis=(2, 3))


def scale_image(image: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Scale a force image to [0, 1] by its minimum and maximum over valid forcels."""
    image = _as_image(image, "scale_image")
    values = image if valid is None else image[valid]
    lo, hi = float(np.min(values)), float(np.max(values))
    if not hi > lo:
        return np.zeros_like(image)
    return np.clip((image - lo) / (hi - lo), 0.0, 1.0)


def find_hole(
    image: np.ndarray,
    radius: float,
    *,
    levels: Sequence[float] = DEFAULT_LEVELS,
    bad_mask: np.ndarray | None = None,
    prior_xy: Sequence[float] | None = None,
    prior_sigma: float = 1.5,
    max_error: float = 0.5,
    subsamples: int = 6,
) -> HoleEstimate:
    """Locate a circular hole of known radius in a force image (seed 001's hole finder).

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
        Force image (calibrated loads, or raw readings: any monotone unit).
    radius : float
        Known hole radius, forcels.
    levels : sequence of float
        Thresholds of the image scaled to [0, 1].
    bad_mask : ndarray, shape (rows, cols), bool, optional
        Dead or stuck forcels: filled from their neighbours and left out of
        the discrepant areas.
    prior_xy : (x, y), optional
        Neighbourhood search: a region's score is multiplied by
        ``exp(-d^2 / (2 prior_sigma^2))``, d its centroid's distance to this
        point (forcels).
    prior_sigma : float
        Width of the neighbourhood, forcels.
    max_error : float
        Error (discrepant area / circle area) at which the confidence
        reaches 0: ``confidence = max(0, 1 - error / max_error)``.
    subsamples : int
        Area sampling of the circle: points per forcel side.

    Returns
    -------
    HoleEstimate
    """
    image = _as_image(image, "find_hole")
    if not radius > 0:
        raise InputError(f"find_hole: radius must be > 0 forcels, got {radius}")
    if not max_error > 0:
        raise InputError(f"find_hole: max_error must be > 0, got {max_error}")
    valid = np.ones(image.shape, dtype=bool)
    if bad_mask is not None:
        bad = np.asarray(bad_mask, dtype=bool)
        if bad.shape != image.shape:
            raise InputError(f"find_hole: mask shape {bad.shape} differs from image shape {image.shape}")
        image = fill_bad_forcels(image, bad)
        valid = ~bad
    scaled = scale_image(image, valid)
    circle_area = np.pi * radius * radius
    weight = valid.astype(np.float64)
    rows_idx, cols_idx = np.indices(image.shape)
    prior = None if prior_xy is None else np.asarray(prior_xy, dtype=np.float64)
    kept: list[HoleCandidate] = []
    kept_weights: list[float] = []
    for level in levels:
        binary = scaled >= level
        best: tuple[float, HoleCandidate] | None = None
        for value in (False, True):
            labels, n = ndimage.label(binary == value, structure=FOUR_CONNECTED)
            for k in range(1, n + 1):
                region = labels == k
                area = int(region.sum())
                centre = np.array([cols_idx[region].mean(), rows_idx[region].mean()])
                cover = _circle_coverage(image.shape, centre, radius, subsamples)
                m = region.astype(np.float64)
                # the circle's area off the pad counts as not covered; masked forcels count neither way
                covered = float(np.sum(weight * cover * m) + np.sum((1 - weight) * cover))
                outside = float(np.sum(weight * m * (1 - cover)))
                error = (circle_area - covered + outside) / circle_area
                confidence = max(0.0, 1.0 - error / max_error)
                score = confidence
                if prior is not None:
                    score *= float(np.exp(-np.sum((centre - prior) ** 2) / (2 * prior_sigma**2)))
                if score > 0 and (best is None or score > best[0]):
                    best = (score, HoleCandidate(float(level), centre, error, confidence, area))
        if best is not None:
            kept_weights.append(best[0])
            kept.append(best[1])
    if not kept:
        return HoleEstimate(np.full(2, np.nan), 0.0, ())
    w = np.asarray(kept_weights)
    centres = np.array([c.centre_xy for c in kept])
    centre = (w[:, None] * centres).sum(axis=0) / w.sum()
    confidence = float(sum(c.confidence for c in kept) / len(levels))
    return HoleEstimate(centre, confidence, tuple(kept))


# --------------------------------------------------------------------------- tracking


@dataclass(frozen=True)
class TrackPoint:
    """One step of :class:`HoleTracker`.

    Attributes
    ----------
    centre_xy : ndarray, shape (2,)
        Tracked hole centre (x, y), forcels.
    measured_xy : ndarray, shape (2,)
        The (neighbourhood-search) measurement of this frame; NaN if none.
    predicted_xy : ndarray, shape (2,)
        The extrapolation of the last estimates; NaN before there is one.
    confidence : float
        Measurement confidence of this frame.
    """

    centre_xy: np.ndarray
    measured_xy: np.ndarray
    predicted_xy: np.ndarray
    confidence: float


class HoleTracker:
    """Track a hole of known radius as the plate slides over the pad.

    With ``predict=True`` each frame's estimate is a weighted sum of the
    extrapolation of the last estimates (position plus velocity: an
    alpha-beta filter) and a neighbourhood search around that extrapolation
    (:func:`find_hole` with a prior).  The measurement's weight is its
    confidence relative to the track's mean confidence; the extrapolation's
    weight grows over the first ``warmup`` frames up to
    ``prediction_weight``.  The velocity is corrected by
    ``beta = alpha^2 / (2 - alpha)`` of the innovation (Benedict-Bordner),
    alpha being the measurement's share.  With ``predict=False`` every frame
    is located on its own.

    Parameters
    ----------
    radius : float
        Hole radius, forcels.
    predict : bool
        Use prediction and neighbourhood search.
    prediction_weight : float
        Weight of the extrapolation relative to a measurement of typical
        confidence, once the track is ``warmup`` frames long.
    warmup : int
        Frames over which the extrapolation's weight ramps up (>= 2).
    search_sigma : float
        Width of the neighbourhood search, forcels.
    bad_mask : ndarray, shape (rows, cols), bool, optional
    levels : sequence of float
    """

    def __init__(
        self,
        radius: float,
        *,
        predict: bool = True,
        prediction_weight: float = 1.5,
        warmup: int = 4,
        search_sigma: float = 1.5,
        bad_mask: np.ndarray | None = None,
        levels: Sequence[float] = DEFAULT_LEVELS,
    ) -> None:
        if warmup < 2:
            raise InputError(f"HoleTracker: warmup must be >= 2 frames, got {warmup}")
        if prediction_weight < 0 or not search_sigma > 0:
            raise InputError("HoleTracker: prediction_weight must be >= 0 and search_sigma > 0")
        self.radius = float(radius)
        self.predict = bool(predict)
        self.prediction_weight = float(prediction_weight)
        self.warmup = int(warmup)
        self.search_sigma = float(search_sigma)
        self.bad_mask = bad_mask
        self.levels = tuple(levels)
        self.reset()

    def reset(self) -> None:
        """Forget the track."""
        self._position: np.ndarray | None = None
        self._velocity = np.zeros(2)
        self._length = 0
        self._confidence_sum = 0.0
        self._found = 0

    def predicted(self) -> np.ndarray:
        """Extrapolated hole centre for the next frame, (x, y); NaN before the first estimate."""
        if self._position is None:
            return np.full(2, np.nan)
        return self._position + self._velocity

    def update(self, image: np.ndarray) -> TrackPoint:
        """Locate the hole in the next force image.

        Parameters
        ----------
        image : ndarray, shape (rows, cols)
            Force image (loads or raw readings).

        Returns
        -------
        TrackPoint
        """
        pred = self.predicted() if self.predict else np.full(2, np.nan)
        has_pred = bool(np.all(np.isfinite(pred)))
        meas = find_hole(
            image,
            self.radius,
            levels=self.levels,
            bad_mask=self.bad_mask,
            prior_xy=pred if has_pred else None,
            prior_sigma=self.search_sigma,
        )
        if not self.predict:
            return TrackPoint(meas.centre_xy, meas.centre_xy, pred, meas.confidence)
        if meas.found:
            self._confidence_sum += meas.confidence
            self._found += 1
        if not has_pred:
            if meas.found:
                self._position = meas.centre_xy.copy()
                self._length = 1
            return TrackPoint(meas.centre_xy, meas.centre_xy, pred, meas.confidence)
        if not meas.found:
            self._position = pred
            return TrackPoint(pred.copy(), meas.centre_xy, pred, meas.confidence)
        if self._length == 1:
            # two-point start: velocity from the first two measurements
            self._velocity = meas.centre_xy - self._position
            self._position = meas.centre_xy.copy()
        else:
            w_pred = self.prediction_weight * min(1.0, (self._length - 1) / (self.warmup - 1))
            w_meas = meas.confidence / (self._confidence_sum / self._found)
            alpha = w_meas / (w_meas + w_pred)
            innovation = meas.centre_xy - pred
            self._position = pred + alpha * innovation
            self._velocity = self._velocity + alpha**2 / (2 - alpha) * innovation
        self._length += 1
        return TrackPoint(self._position.copy(), meas.centre_xy, pred, meas.confidence)


# --------------------------------------------------------------------------- grasp statistics

#: names of the fingers of a five-fingered hand, in the order of the taxel arrays
FINGER_NAMES = ("thumb", "index", "middle", "ring", "little")


def grasp_feature_names(
    n_joints: int = 9, fingers: Sequence[str] = FINGER_NAMES, *, relative: bool = False
) -> tuple[str, ...]:
    """Names of the columns :func:`grasp_features` returns, in order."""
    names = ["n_steps"]
    for j in range(n_joints):
        names += [f"joint{j}_travel"] if relative else [f"joint{j}_final", f"joint{j}_travel"]
    for f in fingers:
        names += [f"{f}_pressure_final", f"{f}_pressure_peak", f"{f}_pressure_spread", f"{f}_taxels_loaded"]
    return tuple(names)


def grasp_features(
    encoders: np.ndarray,
    pressure: np.ndarray,
    *,
    relative: bool = False,
    final_steps: int = 3,
    loaded_threshold: float = 10.0,
) -> np.ndarray:
    """Statistics of one squeeze: joint positions and finger pressures.

    Parameters
    ----------
    encoders : ndarray, shape (t, n_joints)
        Joint positions per time step (degrees).
    pressure : ndarray, shape (t, n_fingers, n_taxels)
        Taxel pressures per time step (larger = more force; for the iCub
        ``255 - reading``).
    relative : bool
        Only what changed during the recording: joint positions and
        pressures relative to the first step (drops the end posture and the
        taxels' baselines, which also carry the recording session).
    final_steps : int
        The squeeze's end state is the mean of its last ``final_steps`` steps.
    loaded_threshold : float
        A taxel is loaded when its end pressure exceeds its first-step
        pressure by this much (the pressure unit).

    Returns
    -------
    ndarray, shape (len(grasp_feature_names(relative=relative)),), float64
        In the order of :func:`grasp_feature_names`: the number of steps;
        per joint the end position (absolute mode only) and its travel (end
        minus start); per finger the mean taxel pressure at the end, its
        peak over time, the spread (std) over the taxels at the end, and
        the fraction of loaded taxels.
    """
    enc = np.asarray(encoders, dtype=np.float64)
    p = np.asarray(pressure, dtype=np.float64)
    if enc.ndim != 2 or p.ndim != 3 or enc.shape[0] != p.shape[0] or enc.shape[0] < 1:
        raise InputError(
            f"grasp_features: encoders (t, joints) and pressure (t, fingers, taxels) with equal t >= 1, "
            f"got {enc.shape} and {p.shape}"
        )
    k = max(1, min(final_steps, enc.shape[0]))
    loaded = (p[-k:].mean(axis=0) - p[0]) > loaded_threshold
    if relative:
        enc = enc - enc[0]
        p = p - p[0]
    enc_end = enc[-k:].mean(axis=0)
    p_end = p[-k:].mean(axis=0)  # (fingers, taxels)
    finger_mean = p.mean(axis=2)  # (t, fingers)
    out = [float(enc.shape[0])]
    for j in range(enc.shape[1]):
        out += [enc_end[j] - enc[0, j]] if relative else [enc_end[j], enc_end[j] - enc[0, j]]
    for f in range(p.shape[1]):
        out += [p_end[f].mean(), finger_mean[:, f].max(), p_end[f].std(), loaded[f].mean()]
    return np.asarray(out)

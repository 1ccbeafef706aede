"""Mains flicker in a camera's brightness: where it lands after sampling, and whether it is there.

Lamps on 50 Hz (60 Hz) mains flicker at 100 Hz (120 Hz).  A camera running
at ``fps`` samples that flicker, which then appears in the video at the
aliased frequency ``|light_hz - k fps|`` (the ``k`` that brings it into
``[0, fps/2]``): 100 Hz at 60 fps shows as 20 Hz, 120 Hz at 60 fps as 0 Hz
(every frame sees the same phase of the light).  :func:`measure_flicker`
takes the mean brightness of each frame, looks for a spectral peak at
both aliased frequencies and compares its power with the rest of the
spectrum.  Pure numerics: no I/O, no camera.

Frequencies are in Hz (the camera's rate is the edge this module works at);
brightness in the frame's own grey levels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MAINS_HZ",
    "DETECTION_RATIO",
    "LOW_BINS",
    "FPS_UNCERTAINTY",
    "MIN_FRAMES",
    "aliased_frequency",
    "fill_dropped",
    "MainsFlicker",
    "FlickerReport",
    "measure_flicker",
    "flicker_advice",
]

#: mains frequencies in use in the world, Hz (lamps flicker at twice these)
MAINS_HZ = (50.0, 60.0)

#: peak power over the spectrum's mean power per bin above which flicker is "present": for noise alone a
#: bin's power is exponentially distributed (P(bin > r x mean) = exp(-r)), but the mean is estimated from a
#: short spectrum; on white noise (4000 series of 60 frames at 30 fps) 16 called flicker in 0.1 % of them
#: (12: 0.2 %; none of 4000 with 120 frames or more), and it finds half of the sinusoids of amplitude
#: sigma * sqrt(100 / n) and all of those 1.5 times stronger (sigma: the noise of one frame's mean)
DETECTION_RATIO = 16.0

#: frequency bins (of width fps / n) next to 0 Hz left out of the search and of the background: the
#: detrended mean, slow illumination drift and auto-exposure settling live there
LOW_BINS = 3

#: relative error of a measured frame rate the search allows for: the alias of ``light_hz`` moves by
#: about ``light_hz`` times the relative rate error (0.5 % is 0.5 Hz for a 100 Hz lamp)
FPS_UNCERTAINTY = 0.005

#: fewest frames a flicker estimate is made from (fewer give no spectrum worth the name)
MIN_FRAMES = 16

#: zero padding of the spectrum (a finer grid for the peak's frequency; resolution stays fps / n)
_PAD_FACTOR = 4


def aliased_frequency(light_hz: float, fps: float) -> float:
    """The frequency at which a light flickering at ``light_hz`` appears in video sampled at ``fps``.

    Parameters
    ----------
    light_hz : float
        Flicker frequency of the light, Hz (twice the mains frequency).
    fps : float
        Frame rate, Hz.

    Returns
    -------
    float
        ``|light_hz - k fps|`` for the integer ``k`` that puts it in ``[0, fps / 2]``, Hz.

    Raises
    ------
    ValueError
        For a rate or a frequency that is not finite and positive.
    """
    if not (math.isfinite(fps) and fps > 0 and math.isfinite(light_hz) and light_hz > 0):
        raise ValueError(f"light_hz and fps must be finite and > 0, got {light_hz} and {fps}")
    folded = math.fmod(light_hz, fps)
    return min(folded, fps - folded)


def fill_dropped(indices: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Values on every frame index from the first to the last, dropped frames linearly interpolated.

    Parameters
    ----------
    indices : ndarray, shape (n,), int
        Frame counters of the delivered frames, increasing (a gap = dropped frames).
    values : ndarray, shape (n,)
        One value per delivered frame (e.g. mean brightness).

    Returns
    -------
    ndarray, shape (indices[-1] - indices[0] + 1,), float64

    Raises
    ------
    ValueError
        When the shapes differ, or the indices do not increase.
    """
    idx = np.asarray(indices, dtype=np.int64)
    val = np.asarray(values, dtype=np.float64)
    if idx.ndim != 1 or idx.shape != val.shape:
        raise ValueError(f"indices and values must be 1-D of the same length, got {idx.shape} and {val.shape}")
    if idx.size == 0:
        return val.copy()
    if np.any(np.diff(idx) <= 0):
        raise ValueError("frame indices must increase")
    grid = np.arange(idx[0], idx[-1] + 1)
    return np.interp(grid, idx, val)


@dataclass(frozen=True)
class MainsFlicker:
    """The flicker check for one mains frequency.

    Attributes
    ----------
    mains_hz : float
        50 or 60 Hz.
    light_hz : float
        Flicker frequency of the lamps, twice ``mains_hz``.
    alias_hz : float
        Where that flicker appears at the frame rate, Hz.
    measurable : bool
        False when the alias is too close to 0 Hz to be told from drift:
        see ``reason``.
    reason : str
        Why it is not measurable: ``"rate"`` (the frame rate divides
        ``light_hz``, or nearly: every frame sees the same phase of the
        light, so it cannot flicker in the video) or ``"short"`` (the
        series is too short to resolve the alias from 0 Hz); ``""`` when measurable.
    frames_needed : int
        For ``reason == "short"``: the series length that resolves it; else 0.
    peak_hz : float
        Frequency of the strongest bin searched near ``alias_hz``, Hz (NaN when not measurable).
    ratio : float
        Power of that bin over the spectrum's mean power per bin (NaN when not measurable).
    amplitude : float
        Amplitude of a sinusoid fitted at ``peak_hz``, as a fraction of the mean brightness
        (0.01 = 1 % of the mean; NaN when not measurable or the mean is not positive).
    present : bool
        ``ratio >= DETECTION_RATIO`` (and measurable).
    """

    mains_hz: float
    light_hz: float
    alias_hz: float
    measurable: bool
    peak_hz: float
    ratio: float
    amplitude: float
    present: bool
    reason: str = ""
    frames_needed: int = 0


@dataclass(frozen=True)
class FlickerReport:
    """The flicker check of a brightness series at both mains frequencies.

    Attributes
    ----------
    fps : float
        Frame rate the series was sampled at, Hz.
    frames : int
        Length of the series.
    mean_brightness : float
        Mean of the series, grey levels.
    resolution_hz : float
        Frequency resolution ``fps / frames``, Hz.
    threshold : float
        The detection ratio used.
    mains : tuple of MainsFlicker
        One check per mains frequency.
    """

    fps: float
    frames: int
    mean_brightness: float
    resolution_hz: float
    threshold: float
    mains: tuple[MainsFlicker, ...]

    @property
    def present(self) -> bool:
        """Whether flicker was found at any mains frequency."""
        return any(m.present for m in self.mains)

    def at(self, mains_hz: float) -> MainsFlicker:
        """The check for ``mains_hz`` (50 or 60).

        Raises
        ------
        KeyError
            When that mains frequency was not checked.
        """
        for line in self.mains:
            if line.mains_hz == mains_hz:
                return line
        raise KeyError(f"mains {mains_hz:g} Hz was not checked (checked: {', '.join(f'{m.mains_hz:g}' for m in self.mains)})")


def _fit_amplitude(x: np.ndarray, f_cycles: float) -> float:
    """Amplitude of the least-squares sinusoid at ``f_cycles`` (cycles/frame) with a constant and a slope."""
    k = np.arange(x.size, dtype=np.float64)
    phase = 2 * np.pi * f_cycles * k
    design = np.column_stack([np.cos(phase), np.sin(phase), np.ones_like(k), k - k.mean()])
    coef, *_ = np.linalg.lstsq(design, x, rcond=None)
    return float(math.hypot(coef[0], coef[1]))


def measure_flicker(
    brightness: np.ndarray,
    fps: float,
    *,
    mains_hz: Sequence[float] = MAINS_HZ,
    threshold: float = DETECTION_RATIO,
) -> FlickerReport:
    """Whether mains flicker is in a series of frame brightnesses, and how strong.

    The series is detrended (a straight line) and Hann-windowed; its power
    spectrum is searched within ``max(2 fps/n, FPS_UNCERTAINTY light_hz)``
    of each aliased lamp frequency; the strongest bin there is compared
    with the mean power per bin of the rest of the spectrum (estimated as
    its median over ln 2, robust to other peaks), bins within
    :data:`LOW_BINS` of 0 Hz and the searched bands left out.

    Parameters
    ----------
    brightness : ndarray, shape (n,)
        Mean brightness of each frame, uniformly sampled (fill dropped
        frames first: :func:`fill_dropped`), grey levels.
    fps : float
        Frame rate of the series, Hz (the measured one, not the requested one).
    mains_hz : sequence of float
        Mains frequencies to check, Hz (lamps flicker at twice each).
    threshold : float
        Peak-to-background power ratio that counts as flicker.

    Returns
    -------
    FlickerReport

    Raises
    ------
    ValueError
        For fewer than :data:`MIN_FRAMES` frames, a non-finite value, or a
        rate that is not finite and positive.
    """
    x = np.asarray(brightness, dtype=np.float64)
    if x.ndim != 1 or x.size < MIN_FRAMES:
        raise ValueError(f"need a 1-D series of at least {MIN_FRAMES} frames, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("brightness series has non-finite values")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be finite and > 0, got {fps}")
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0, got {threshold}")
    n = x.size
    mean = float(x.mean())
    k = np.arange(n, dtype=np.float64)
    slope, intercept = np.polyfit(k, x, 1)
    detrended = x - (slope * k + intercept)
    nfft = 1 << int(math.ceil(math.log2(n * _PAD_FACTOR)))
    power = np.abs(np.fft.rfft(detrended * np.hanning(n), nfft)) ** 2
    freqs = np.fft.rfftfreq(nfft, d=1.0 / fps)
    resolution = fps / n
    low_edge = LOW_BINS * resolution

    bands = []
    for mains in mains_hz:
        light = 2.0 * float(mains)
        alias = aliased_frequency(light, fps)
        half_width = max(2.0 * resolution, FPS_UNCERTAINTY * light)
        bands.append((float(mains), light, alias, half_width))

    background = freqs > low_edge
    for _, _, alias, half_width in bands:
        background &= np.abs(freqs - alias) > half_width + 2.0 * resolution  # the Hann lobe's skirts too
    if np.count_nonzero(background) < 4:  # very short series: fall back to everything above the low bins
        background = freqs > low_edge
    floor = float(np.median(power[background])) / math.log(2.0) if np.any(background) else math.nan

    lines = []
    for mains, light, alias, half_width in bands:
        if not alias - half_width > low_edge:
            uncertainty = FPS_UNCERTAINTY * light
            if alias <= uncertainty:
                reason, needed = "rate", 0
            else:  # resolvable with more frames: alias - max(2 fps/n, u) > LOW_BINS fps/n
                needed = math.ceil(max((LOW_BINS + 2) * fps / alias, LOW_BINS * fps / (alias - uncertainty)))
                reason, needed = "short", max(needed + 1, MIN_FRAMES)
            lines.append(MainsFlicker(mains, light, alias, False, math.nan, math.nan, math.nan, False,
                                      reason=reason, frames_needed=needed))
            continue
        search = (freqs >= alias - half_width) & (freqs <= alias + half_width) & (freqs > low_edge)
        where = np.flatnonzero(search)
        best = int(where[np.argmax(power[where])])
        peak_hz = float(freqs[best])
        ratio = float(power[best] / floor) if floor > 0 else (math.inf if power[best] > 0 else 0.0)
        amplitude = _fit_amplitude(detrended, peak_hz / fps) / mean if mean > 0 else math.nan
        lines.append(MainsFlicker(mains, light, alias, True, peak_hz, ratio, amplitude, ratio >= threshold))
    return FlickerReport(fps=float(fps), frames=n, mean_brightness=mean, resolution_hz=resolution,
                         threshold=float(threshold), mains=tuple(lines))


def _divisors_below(light_hz: float, fps: float, count: int = 3) -> list[str]:
    """Frame rates up to about ``fps`` that divide ``light_hz`` (whole numbers only), highest first."""
    rates = [light_hz / m for m in range(1, 13) if (light_hz / m) <= fps * 1.01 and (light_hz / m).is_integer()]
    return [f"{r:g}" for r in rates[:count]] or [f"{light_hz / math.ceil(light_hz / fps):g}"]


def flicker_advice(report: FlickerReport) -> list[str]:
    """Plain sentences: is there flicker at each mains frequency, and what to do about it.

    Parameters
    ----------
    report : FlickerReport

    Returns
    -------
    list of str
        One sentence per mains frequency, then one with the remedy when flicker was found.
    """
    out = []
    for m in report.mains:
        head = f"{m.mains_hz:g} Hz mains (lamps at {m.light_hz:g} Hz, seen at {m.alias_hz:.2f} Hz at {report.fps:.3g} fps)"
        if not m.measurable and m.reason == "short":
            out.append(f"{head}: not checked, {report.frames} frames cannot tell it from a slow drift "
                       f"(needs {m.frames_needed} frames, {m.frames_needed / report.fps:.2g} s)")
        elif not m.measurable:
            out.append(f"{head}: cannot show as a periodic signal at this rate (every frame sees the same "
                       "phase of the light; a slow drift at most if the rates wander)")
        elif m.present:
            out.append(f"{head}: FLICKER PRESENT, {100 * m.amplitude:.2f} % of the mean brightness "
                       f"(peak {m.ratio:.0f}x the noise floor)")
        else:
            out.append(f"{head}: no flicker above the noise ({100 * m.amplitude:.3f} % at most, "
                       f"peak {m.ratio:.1f}x the noise floor, threshold {report.threshold:g}x)")
    for m in report.mains:
        if m.present:
            period_ms = 1000.0 / m.light_hz
            multiples = ", ".join(f"{period_ms * j:.3g}" for j in (1, 2, 3))
            rates = ", ".join(_divisors_below(m.light_hz, report.fps))
            out.append(f"to remove the {m.mains_hz:g} Hz flicker: lock the exposure to a whole multiple of "
                       f"{period_ms:.3g} ms ({multiples} ms: each frame then integrates whole flicker periods), "
                       f"or run at a frame rate that divides {m.light_hz:g} Hz ({rates} fps), "
                       "or light the object with DC (battery or flicker-free LED driver) lamps")
    return out

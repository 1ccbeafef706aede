"""The motion-amplifying, noise-rejecting filter matched to the stimulus (seed 000, eq. 4).

    H = H_low + G * H_n * (1 - H_high - H_low)

applied on the 3-D real DFT of a video ``(n, rows, cols)``.  Frequencies are
in cycles/frame (temporal, ``w_n``) and cycles/px (spatial, ``w_u``,
``w_v``); ``w_r = sqrt(w_u**2 + w_v**2)``.

- ``H_n(w_n)`` passes the stimulus harmonics ``|w_n| = k/T``, ``k >= 1`` up
  to the Nyquist rate 0.5, each with half-width ``bw_harmonic``.
- ``H_low`` passes content slower than ``v_min`` px/frame, the region
  ``|w_n| <= v_min * w_r`` (a wide cone around the plane ``w_n = 0``).
- ``H_high`` passes content faster than ``v_max`` px/frame,
  ``|w_n| >= v_max * w_r`` (a narrow cone around the ``w_n`` axis); ``None``
  turns it off.

Every edge rolls off outside its passband: the response is 1 inside and
falls to 1/2 at a distance ``bw`` (in cycles/frame along ``w_n``) outside,
with a Gaussian ``exp(-ln2 (d/bw)^2)`` or a Butterworth
``1 / (1 + (d/bw)^(2 order))`` shape.  The harmonic peaks use the same
shape with ``d = | |w_n| - k/T |``.  ``1 - H_high - H_low`` is clipped to
[0, 1].

The 3-D DFT is taken in two steps: a real DFT along time, then, plane by
plane, the spatial DFT.  H is diagonal in frequency, so each temporal
frequency's plane is filtered on its own: where H does not vary in space
(every plane away from ``w_n = 0`` when ``v_max`` is None: 0 between the
harmonics, ``G H_n`` on them) the plane is scaled without any spatial DFT,
and only the few planes near ``w_n = 0`` go through ``fft2``, H and
``ifft2``.  The result equals the full 3-D filtering (to float32 rounding)
at a fraction of its cost, and H is never held for more than one
``(rows, cols)`` plane.

Most temporal frequencies are rejected outright (H = 0 between the
harmonics, far from ``w_n = 0``).  When the planes that are kept are few
(:data:`SPARSE_PLANE_SHARE`), their DFT along time is taken directly as one
matrix product of the frames with the cosines and sines of those
frequencies, and the filtered video is rebuilt from them by another: the
same numbers as the FFT of every frequency followed by an inverse FFT of a
spectrum that is mostly zero, for less time and without holding the whole
spectrum.  That second product is per pixel (a pixel's filtered time series
is made of its own kept coefficients), so :func:`filtered_video` keeps the
kept coefficients (:class:`FilteredVideo`) and synthesises the frames only
where they are asked for: the flow's crop, the first frames of a clip, a
sample of grey levels; :func:`matched_filter` asks for the whole video.
"""

from __future__ import annotations

import logging
import math
import mmap
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.fft

from palpate.config import Validated
from palpate.perception.errors import InputError
from palpate.threads import thread_budget

__all__ = [
    "FilterSettings",
    "FilterPreset",
    "rolloff",
    "harmonic_response",
    "filter_plane",
    "filter_response",
    "matched_filter",
    "filtered_video",
    "FilteredVideo",
    "GainSeparatedFilter",
    "gain_separated_filter",
]

log = logging.getLogger(__name__)

_LN2 = math.log(2.0)


@dataclass(frozen=True)
class FilterSettings(Validated):
    """Settings of the matched filter (Table I of seed 000 is ``configs/filters/cups.yaml``).

    Attributes
    ----------
    v_min_px_per_frame : float
        Slowest motion that is amplified; slower content passes unamplified (H_low).
    v_max_px_per_frame : float or None
        Fastest motion kept; faster content is rejected (H_high).  None: no limit.
    bw_harmonic : float
        Half-width of each harmonic passband of H_n, cycles/frame.
    bw_rolloff : float
        Roll-off width of the H_low and H_high cones, cycles/frame.
    gain : float
        Motion gain G.
    shape : {"gaussian", "butterworth"}
        Roll-off shape.
    butterworth_order : int
        Order of the Butterworth roll-off.
    max_harmonic : int or None
        Highest harmonic k passed by H_n; None: all below Nyquist.
    """

    v_min_px_per_frame: float = field(default=1.0 / 30.0, metadata={"ge": 0.0, "le": 100.0})
    v_max_px_per_frame: float | None = field(default=None, metadata={"gt": 0.0, "le": 1000.0})
    bw_harmonic: float = field(default=0.25 / 243.0, metadata={"gt": 0.0, "le": 0.25})
    bw_rolloff: float = field(default=2.0 / 243.0, metadata={"gt": 0.0, "le": 0.5})
    gain: float = field(default=1.0, metadata={"ge": 0.0, "le": 1000.0})
    shape: str = field(default="gaussian", metadata={"choices": ("gaussian", "butterworth")})
    butterworth_order: int = field(default=4, metadata={"ge": 1, "le": 16})
    max_harmonic: int | None = field(default=None, metadata={"ge": 1, "le": 1000})

    def __post_init__(self) -> None:
        if self.v_max_px_per_frame is not None and self.v_max_px_per_frame <= self.v_min_px_per_frame:
            raise ValueError(
                f"v_max_px_per_frame ({self.v_max_px_per_frame}) must exceed v_min_px_per_frame ({self.v_min_px_per_frame})"
            )


@dataclass(frozen=True)
class FilterPreset(Validated):
    """A filter preset file (``configs/filters/*.yaml``): the filter and the clip it was made for.

    Attributes
    ----------
    n_frames : int or None
        Clip length the preset was tuned for (Table I: 243).
    period_frames : float or None
        Stimulus period in frames (Table I: 243/16).
    filter : FilterSettings
    """

    n_frames: int | None = field(default=None, metadata={"ge": 2})
    period_frames: float | None = field(default=None, metadata={"ge": 2.0})
    filter: FilterSettings = field(default_factory=FilterSettings)


def rolloff(distance: np.ndarray | float, bw: float, shape: str = "gaussian", order: int = 4) -> np.ndarray:
    """Response at ``distance`` outside a passband edge: 1 inside (d <= 0), 1/2 at d = bw.

    Parameters
    ----------
    distance : array_like
        Distance outside the passband, cycles/frame (negative or 0: inside).
    bw : float
        Roll-off width, cycles/frame.
    shape : {"gaussian", "butterworth"}
    order : int
        Butterworth order.

    Returns
    -------
    ndarray, float32, same shape as ``distance``
    """
    d = np.maximum(np.asarray(distance, dtype=np.float32), 0.0) / np.float32(bw)
    if shape == "gaussian":
        return np.exp(np.float32(-_LN2) * d * d)
    if shape == "butterworth":
        return 1.0 / (1.0 + d ** np.float32(2 * order))
    raise InputError(f"unknown roll-off shape {shape!r} (gaussian or butterworth)")


def _check_period(period_frames: float) -> float:
    period = float(period_frames)
    if not math.isfinite(period) or period < 2.0:
        raise InputError(f"period must be a finite number of frames >= 2, got {period_frames}")
    return period


def harmonic_response(freq: np.ndarray, period_frames: float, settings: FilterSettings) -> np.ndarray:
    """H_n at temporal frequencies ``freq`` (cycles/frame): peaks of 1 at ``+-k/T``.

    Returns
    -------
    ndarray, float32, same shape as ``freq``
    """
    period = _check_period(period_frames)
    f = np.abs(np.asarray(freq, dtype=np.float64))
    k_max = int(math.floor(0.5 * period + 1e-9))
    if settings.max_harmonic is not None:
        k_max = min(k_max, settings.max_harmonic)
    k = np.arange(1, k_max + 1, dtype=np.float64) / period
    nearest = np.min(np.abs(f[..., None] - k), axis=-1) if k.size else np.full(f.shape, np.inf)
    return rolloff(nearest, settings.bw_harmonic, settings.shape, settings.butterworth_order)


def filter_plane(
    freq_n: float, h_n: float, freq_r: np.ndarray, settings: FilterSettings, out: np.ndarray | None = None
) -> np.ndarray:
    """H on one temporal-frequency plane.

    Parameters
    ----------
    freq_n : float
        Temporal frequency of the plane, cycles/frame.
    h_n : float
        H_n at ``freq_n`` (from :func:`harmonic_response`).
    freq_r : ndarray, shape (rows, cols_r), float32
        Radial spatial frequency, cycles/px.
    settings : FilterSettings
    out : ndarray, optional
        float32 buffer of the same shape to write into.

    Returns
    -------
    ndarray, shape (rows, cols_r), float32
    """
    w = np.float32(abs(freq_n))
    shape, order, bw = settings.shape, settings.butterworth_order, settings.bw_rolloff
    h_low = rolloff(w - np.float32(settings.v_min_px_per_frame) * freq_r, bw, shape, order)
    gain_n = settings.gain * h_n
    if gain_n == 0.0:
        if out is not None:
            out[...] = h_low
            return out
        return h_low
    band = 1.0 - h_low
    if settings.v_max_px_per_frame is not None:
        band -= rolloff(np.float32(settings.v_max_px_per_frame) * freq_r - w, bw, shape, order)
    np.clip(band, 0.0, 1.0, out=band)
    band *= np.float32(gain_n)
    band += h_low
    if out is not None:
        out[...] = band
        return out
    return band


def _frequency_grid(shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    n, rows, cols = shape
    freq_n = scipy.fft.fftfreq(n)
    fu = scipy.fft.rfftfreq(cols).astype(np.float32)
    fv = scipy.fft.fftfreq(rows).astype(np.float32)
    freq_r = np.sqrt(fv[:, None] ** 2 + fu[None, :] ** 2)
    return freq_n, freq_r


def filter_response(shape: tuple[int, int, int], period_frames: float, settings: FilterSettings) -> np.ndarray:
    """The whole H on the rfft grid of a video of ``shape`` (for plots and tests; small shapes).

    Returns
    -------
    ndarray, shape (n, rows, cols//2 + 1), float32
        Axis 0 in ``scipy.fft.fftfreq(n)`` order, axis 1 ``fftfreq(rows)``,
        axis 2 ``rfftfreq(cols)``.
    """
    freq_n, freq_r = _frequency_grid(shape)
    h_n = harmonic_response(freq_n, period_frames, settings)
    return np.stack([filter_plane(f, float(h), freq_r, settings) for f, h in zip(freq_n, h_n)])


def _checked_video(video: np.ndarray) -> np.ndarray:
    """``video`` as an array, checked to be (n, rows, cols) with n >= 2 (InputError otherwise)."""
    x = np.asarray(video)
    if x.ndim != 3 or min(x.shape) < 1:
        raise InputError(f"matched_filter: video must be (n, rows, cols), got shape {x.shape}")
    if x.shape[0] < 2:
        raise InputError(f"matched_filter: need at least 2 frames, got {x.shape[0]}")
    return x


def _frequency_grids(shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The rfft temporal frequencies (n // 2 + 1,) and each spatial plane's radial frequency (rows, cols) float32,
    cycles per frame and per px."""
    n, rows, cols = shape
    fu = scipy.fft.fftfreq(cols).astype(np.float32)
    fv = scipy.fft.fftfreq(rows).astype(np.float32)
    return scipy.fft.rfftfreq(n), np.sqrt(fv[:, None] ** 2 + fu[None, :] ** 2)


def _plane_constants(freq_n: np.ndarray, period: float, settings: FilterSettings,
                     r_max: float) -> tuple[np.ndarray, list[float | None]]:
    """H_n per temporal frequency, and per plane the constant H takes on it (None where H varies in space)."""
    h_n = harmonic_response(freq_n, period, settings)
    return h_n, [_constant_plane(abs(float(f)), float(h), r_max, settings) for f, h in zip(freq_n, h_n)]


def matched_filter(
    video: np.ndarray, period_frames: float, settings: FilterSettings, *, gain: float | None = None
) -> np.ndarray:
    """Filter a video with H (eq. 4): keep slow content, amplify periodic motion by G, reject the rest.

    The whole filtered video (:func:`filtered_video` gives it where it is asked for only).

    Parameters
    ----------
    video : ndarray, shape (n, rows, cols)
        Grey levels; float32 is kept, anything else is converted to float32.
    period_frames : float
        Stimulus period T in frames (any value >= 2, need not be an integer).
    settings : FilterSettings
    gain : float, optional
        Overrides ``settings.gain``.

    Returns
    -------
    ndarray, shape (n, rows, cols), float32
        The filtered video (a new array; the input is not modified).
    """
    return filtered_video(video, period_frames, settings, gain=gain).full()


def filtered_video(
    video: np.ndarray, period_frames: float, settings: FilterSettings, *, gain: float | None = None
) -> FilteredVideo:
    """:func:`matched_filter` of ``video``, its frames synthesised where they are asked for (:class:`FilteredVideo`).

    Parameters are those of :func:`matched_filter`.  When the filter keeps
    too many temporal frequencies for the direct DFT
    (:data:`SPARSE_PLANE_SHARE`) the whole video is filtered at once and
    the result only wraps it.
    """
    x = _checked_video(video)
    if gain is not None:
        settings = _with_gain(settings, gain)
    period = _check_period(period_frames)
    n = x.shape[0]
    freq_n, freq_r = _frequency_grids(x.shape)
    h_n, constants = _plane_constants(freq_n, period, settings, float(freq_r.max()))
    kept = [i for i, c in enumerate(constants) if c is None or c != 0.0]
    if len(kept) <= SPARSE_PLANE_SHARE * len(freq_n):
        log.debug("matched filter: %s frames, T=%.3f, G=%.3g, %d of %d frequencies kept", n, period, settings.gain,
                  len(kept), len(freq_n))
        return _filter_kept_frequencies(x.astype(np.float32, copy=False), kept, constants, freq_n, h_n, freq_r,
                                        settings)
    # temporal real DFT first: H is diagonal in frequency, so each temporal-frequency plane is
    # filtered on its own, and only the planes where H varies in space need a spatial DFT
    spectrum = scipy.fft.rfft(x.astype(np.float32, copy=False), axis=0, workers=thread_budget())
    plane = np.empty(freq_r.shape, np.float32)
    for i, (f, h, constant) in enumerate(zip(freq_n, h_n, constants)):
        if constant is None:
            spatial = scipy.fft.fft2(spectrum[i], workers=thread_budget())
            spatial *= filter_plane(f, float(h), freq_r, settings, out=plane)
            spectrum[i] = scipy.fft.ifft2(spatial, workers=thread_budget(), overwrite_x=True)
        elif constant == 0.0:
            spectrum[i] = 0.0
        elif constant != 1.0:
            spectrum[i] *= np.float32(constant)
    log.debug("matched filter: %s frames, T=%.3f, G=%.3g", n, period, settings.gain)
    return FilteredVideo.of(scipy.fft.irfft(spectrum, n=n, axis=0, workers=thread_budget(), overwrite_x=True))


def _filter_kept_frequencies(
    video: np.ndarray, kept: list[int], constants: list[float | None], freq_n: np.ndarray, h_n: np.ndarray,
    freq_r: np.ndarray, settings: FilterSettings,
) -> FilteredVideo:
    """:func:`filtered_video` through a direct DFT at the ``kept`` rfft bins only (all others have H = 0).

    ``X_b = sum_t x_t exp(-2 pi i b t / n)`` for the kept bins b (one matrix
    product), each plane filtered as in :func:`matched_filter`, and
    ``x_t = sum_b c_b Re(X_b exp(2 pi i b t / n))`` with ``c_b = 1/n`` for
    DC and Nyquist and ``2/n`` otherwise (what ``irfft`` does with the
    other bins at 0), taken by :class:`FilteredVideo` where it is asked for.
    ``freq_r`` (rows, cols): each plane's radial spatial frequency, cycles/px.
    """
    there = _forward_dft(video, kept)
    plane = np.empty(freq_r.shape, np.float32)
    for j, i in enumerate(kept):
        constant = constants[i]
        if constant is None:  # H varies in space on this plane: through its spatial DFT
            there[0, j], there[1, j] = _spatially_filtered(there[:, j], freq_n[i], float(h_n[i]), freq_r, settings, plane)
        elif constant != 1.0:
            there[:, j] *= np.float32(constant)
    return FilteredVideo(there, kept, video.shape[0])


def _phases(kept: list[int], n: int) -> tuple[np.ndarray, np.ndarray]:
    """``cos`` and ``sin`` of ``2 pi b t / n`` for the kept bins b (rows) and frames t (columns), (B, n) float64."""
    phase = 2.0 * np.pi / n * np.asarray(kept, np.float64)[:, None] * np.arange(n, dtype=np.float64)[None, :]
    return np.cos(phase), np.sin(phase)


def _forward_dft(video: np.ndarray, kept: list[int]) -> np.ndarray:
    """Re and Im of the temporal DFT ``X_b`` at the kept bins, one matrix product; (2, B, rows, cols) float32."""
    n, rows, cols = video.shape
    cos, sin = _phases(kept, n)
    return (np.vstack([cos, -sin]).astype(np.float32) @ video.reshape(n, -1)).reshape(2, len(kept), rows, cols)


def _synthesis_matrix(kept: list[int], n: int) -> np.ndarray:
    """``x_t = sum_b c_b Re(X_b exp(2 pi i b t / n))`` as a matrix on (Re, Im) of the kept bins: (n, 2B) float32.

    ``c_b`` is 1/n at DC and Nyquist, else 2/n (what ``irfft`` does with the other bins at 0).
    """
    bins = np.asarray(kept, np.float64)
    cos, sin = _phases(kept, n)
    weight = np.where((bins == 0) | (2 * bins == n), 1.0, 2.0) / n
    return np.hstack([(cos * weight[:, None]).T, (-sin * weight[:, None]).T]).astype(np.float32)


def _zeros_resident_where_written(shape: tuple[int, ...]) -> np.ndarray:
    """float32 zeros of ``shape`` whose memory becomes resident only in the 4 kB pages written.

    An anonymous private memory map, not ``np.zeros``: numpy asks the kernel
    for 2 MB pages for large arrays, and a write anywhere in one makes all of
    it resident, so the crop's rows of each (1.2 MB at 640x480) frame would
    make nearly the whole video resident (measured: 285 MB for the 68 % of
    the rows of F1's crop, 194 MB this way, for 0.03 s more CPU).
    """
    count = math.prod(shape)
    if not hasattr(mmap, "MAP_ANONYMOUS"):  # not a POSIX system: ordinary zeros
        return np.zeros(shape, np.float32)
    pages = mmap.mmap(-1, max(4 * count, 1), flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    return np.frombuffer(pages, np.float32, count=count).reshape(shape)


class FilteredVideo:
    """A matched-filtered video ``(n, rows, cols)`` float32, synthesised from its kept temporal frequencies on demand.

    The filtered video is the inverse DFT of a few kept temporal
    frequencies, ``x_t = sum_b c_b Re(X_b exp(2 pi i b t / n))``, one
    matrix product per pixel's coefficients: a pixel's time series needs
    its own ``X_b`` only.  So the frames are synthesised only where they
    are asked for (rows of the frame, the first frames, a sample of grey
    levels), each number the same as in the whole video (the same product
    on a subset of its columns).  Rows once synthesised are kept, in one
    ``(n, rows, cols)`` buffer whose other rows cost no memory until they
    are asked for (:func:`_zeros_resident_where_written`).  Built by :func:`filtered_video` (or :meth:`of` for a
    video that is already whole); holds ``2 B`` planes of float32 (B kept
    frequencies).
    """

    def __init__(self, there: np.ndarray, kept: list[int], n: int) -> None:
        self.shape = (int(n),) + tuple(int(v) for v in there.shape[2:])
        # (2B, rows*cols): Re, then Im, of the kept bins; let go once every row is synthesised
        self._there: np.ndarray | None = there.reshape(2 * len(kept), self.shape[1] * self.shape[2])
        self._kept = list(kept)
        self._back: np.ndarray | None = None  # the synthesis matrix (n, 2B), made on first use
        self._video: np.ndarray | None = None  # the buffer of synthesised rows
        self._done = np.zeros(self.shape[1], bool)  # which rows of it are synthesised

    @classmethod
    def of(cls, video: np.ndarray) -> FilteredVideo:
        """A whole video ``(n, rows, cols)`` float32 (filtered at once, or not filtered) behind the same interface."""
        out = cls(np.empty((2, 0) + video.shape[1:], np.float32), [], video.shape[0])
        out._video = video
        out._done[:] = True
        return out

    @property
    def synthesised_rows(self) -> np.ndarray:
        """Which rows of the frame are synthesised so far, shape (rows,) bool (a copy)."""
        return self._done.copy()

    def _synthesis(self) -> np.ndarray:
        if self._back is None:
            self._back = _synthesis_matrix(self._kept, self.shape[0])
        return self._back

    def rows(self, start: int, stop: int) -> np.ndarray:
        """The video's buffer, shape (n, rows, cols), with at least rows ``start .. stop-1`` synthesised.

        Rows not asked for yet hold 0: read only the rows asked for (the
        flow of a crop reads the crop's).  The whole video once every row is.
        """
        if self._video is None:
            whole = start <= 0 and stop >= self.shape[1]
            self._video = np.empty(self.shape, np.float32) if whole else _zeros_resident_where_written(self.shape)
        cols = self.shape[2]
        missing = np.flatnonzero(~self._done[start:stop]) + start
        if missing.size:
            out = self._video.reshape(self.shape[0], -1)
            back = self._synthesis()
            # each maximal run of missing rows in one product, written in place
            breaks = np.flatnonzero(np.diff(missing) > 1)
            for first, last in zip(np.r_[missing[0], missing[breaks + 1]], np.r_[missing[breaks], missing[-1]]):
                columns = slice(int(first) * cols, (int(last) + 1) * cols)
                np.matmul(back, self._there[:, columns], out=out[:, columns])
            self._done[start:stop] = True
            if self._done.all():
                self._there = None  # the whole video is here: its coefficients are not needed again
        return self._video

    def region(self, box: tuple[slice, slice]) -> np.ndarray:
        """The video on ``box`` = (rows, cols) slices: shape (n, h, w) float32, a view (rows kept)."""
        rows, cols = box
        start, stop, _ = rows.indices(self.shape[1])
        return self.rows(start, stop)[:, rows, cols]

    def full(self) -> np.ndarray:
        """The whole filtered video, shape (n, rows, cols) float32 (synthesised once, then kept)."""
        return self.rows(0, self.shape[1])

    def first_frames(self, count: int) -> np.ndarray:
        """Frames ``0 .. count-1`` of the whole frame, shape (count, rows, cols) float32 (not kept)."""
        count = max(0, min(int(count), self.shape[0]))
        if self._done.all():
            return self._video[:count]
        return (self._synthesis()[:count] @ self._there).reshape((count,) + self.shape[1:])

    def pixels(self, step: int) -> np.ndarray:
        """Every ``step``-th pixel of the frame (in ``rows * cols`` order) in every frame, without the others.

        Returns
        -------
        ndarray, shape (n, ceil(rows * cols / step)), float32
            ``full().reshape(n, -1)[:, ::step]``.
        """
        n = self.shape[0]
        step = max(1, int(step))
        if self._done.all():
            return self._video.reshape(n, -1)[:, ::step]
        return self._synthesis() @ self._there[:, ::step]


def _spatially_filtered(
    re_im: np.ndarray, freq_n: float, h_n: float, freq_r: np.ndarray, settings: FilterSettings, plane: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One kept plane ``(2, rows, cols)`` (Re, Im) through its spatial DFT, times H, and back: (Re, Im)."""
    spatial = scipy.fft.fft2(re_im[0] + 1j * re_im[1], workers=thread_budget())
    spatial *= filter_plane(freq_n, h_n, freq_r, settings, out=plane)
    filtered = scipy.fft.ifft2(spatial, workers=thread_budget(), overwrite_x=True)
    return filtered.real, filtered.imag


class GainSeparatedFilter:
    """The matched filter of one video, split by its linearity in G, for filtering it again at other gains.

    H = H_low + G H_band, so at the kept temporal frequencies the filtered
    spectrum is ``X H_low + G X H_band``; both parts are taken once (the
    temporal DFT of the frames and the spatial DFTs near ``w_n = 0`` do not
    depend on G) and :meth:`at_gain` only adds them at G and takes the
    inverse temporal DFT.  Planes on which H is the constant ``G H_n`` keep
    the plain spectrum and planes on which ``H_n = 0`` keep ``X H_low``, so
    for those the result is the same number for number as
    :func:`matched_filter`; planes where both vary (``v_max`` set, or a
    harmonic near ``w_n = 0``) agree to float32 rounding.  Build it with
    :func:`gain_separated_filter`.  Holds ``2 B`` planes of float32 (B kept
    frequencies; for a 1 s window at 60 fps and two harmonics, B = 6).
    """

    def __init__(self, shape: tuple[int, int, int], period: float, settings: FilterSettings,
                 planes: dict[int, tuple[np.ndarray, np.ndarray | None, bool]], r_max: float) -> None:
        self.shape = shape
        self.period = period
        self.settings = settings
        self._planes = planes  # rfft bin -> (spectrum or its low part, band part or None, whether filtered in space)
        self._r_max = r_max  # the largest radial spatial frequency, cycles/px

    def at_gain(self, gain: float) -> np.ndarray:
        """The filtered video at gain G, shape (n, rows, cols) float32 (what :func:`matched_filter` gives)."""
        return self.video_at_gain(gain).full()

    def video_at_gain(self, gain: float) -> FilteredVideo:
        """The filtered video at gain G, synthesised where it is asked for (what :func:`filtered_video` gives)."""
        settings = _with_gain(self.settings, gain)
        n = self.shape[0]
        _, constants = _plane_constants(scipy.fft.rfftfreq(n), self.period, settings, self._r_max)
        kept = [i for i, c in enumerate(constants) if c is None or c != 0.0]
        there = np.empty((2, len(kept)) + self.shape[1:], np.float32)
        for j, i in enumerate(kept):
            part, band, spatial = self._planes[i]
            if spatial:  # X H_low (+ G X H_band)
                there[:, j] = part
                if band is not None:
                    there[:, j] += np.float32(gain) * band
            elif constants[i] != 1.0:
                np.multiply(part, np.float32(constants[i]), out=there[:, j])
            else:
                there[:, j] = part
        log.debug("matched filter (gain-separated): T=%.3f, G=%.3g, %d frequencies", self.period, gain, len(kept))
        return FilteredVideo(there, kept, n)


def gain_separated_filter(video: np.ndarray, period_frames: float,
                          settings: FilterSettings) -> GainSeparatedFilter | None:
    """The G-independent parts of :func:`matched_filter` of ``video`` (see :class:`GainSeparatedFilter`).

    None when the filter keeps too many frequencies for the direct DFT
    (:data:`SPARSE_PLANE_SHARE`, e.g. with ``v_max`` set): then filter at
    each gain with :func:`matched_filter`.  ``settings.gain`` is ignored.

    Parameters
    ----------
    video : ndarray, shape (n, rows, cols)
        Grey levels (converted to float32).
    period_frames : float
    settings : FilterSettings
    """
    x = _checked_video(video)
    period = _check_period(period_frames)
    unit = _with_gain(settings, 1.0)
    freq_n, freq_r = _frequency_grids(x.shape)
    r_max = float(freq_r.max())
    h_n, constants = _plane_constants(freq_n, period, unit, r_max)
    # every plane some gain keeps: H varies in space there, is a constant other than 0 (the mean frame's 1),
    # or H_n > 0 (G H_n >= the negligible level for some G)
    kept = [i for i, c in enumerate(constants) if c is None or c != 0.0 or h_n[i] > 0]
    if len(kept) > SPARSE_PLANE_SHARE * len(freq_n):
        return None
    there = _forward_dft(x.astype(np.float32, copy=False), kept)
    plane = np.empty(freq_r.shape, np.float32)
    planes: dict[int, tuple[np.ndarray, np.ndarray | None, bool]] = {}
    for j, i in enumerate(kept):
        if constants[i] is not None:
            planes[i] = (there[:, j], None, False)
            continue
        low = np.stack(_spatially_filtered(there[:, j], freq_n[i], 0.0, freq_r, unit, plane)).astype(np.float32)
        band = None
        if h_n[i] > 0:  # G H_n (1 - H_low - H_high) on this plane: its part per unit gain
            with_band = np.stack(_spatially_filtered(there[:, j], freq_n[i], float(h_n[i]), freq_r, unit, plane))
            band = (with_band - low).astype(np.float32)
        planes[i] = (low, band, True)
    return GainSeparatedFilter(x.shape, period, unit, planes, r_max)


_NEGLIGIBLE = 1e-7

#: the temporal DFT is taken as a matrix product of the kept frequencies only when they are at most this
#: share of the rfft's: 2 real rows per kept frequency, times two products (there and back).  Measured at
#: 243x480x640 (one run, load ~5): the shipped preset keeps 21 of 122 frequencies, 0.7 s CPU vs 0.9 s for
#: rfft + irfft; Table I's filter (every harmonic) keeps 37, 1.0-1.3 s vs 1.5-2.6 s
SPARSE_PLANE_SHARE = 0.4


def _constant_plane(w: float, h_n: float, r_max: float, settings: FilterSettings) -> float | None:
    """H on a plane where it does not vary in space, else None.

    At ``w_n = 0`` H_low is 1 at every spatial frequency (the band
    ``1 - H_high - H_low`` clips to 0), so H is 1 there at every G.  Far
    from ``w_n = 0`` the H_low cone does not reach any spatial frequency of
    the grid, so without H_high the plane is the constant ``G H_n``.
    """
    if w == 0.0:
        return 1.0
    if settings.v_max_px_per_frame is not None:
        return None
    reach = w - settings.v_min_px_per_frame * r_max
    if reach <= 0 or float(rolloff(reach, settings.bw_rolloff, settings.shape, settings.butterworth_order)) > _NEGLIGIBLE:
        return None
    value = settings.gain * h_n
    return 0.0 if value < _NEGLIGIBLE else value


def _with_gain(settings: FilterSettings, gain: float) -> FilterSettings:
    if not math.isfinite(gain) or gain < 0:
        raise InputError(f"gain must be a finite number >= 0, got {gain}")
    return replace(settings, gain=float(gain))

"""Stimulus families beyond the single raised cosine: multi-sine, m-sequence and stepped-sine squeezes.

Each family gives a squeeze depth ``d(t)`` below the contact opening, with
``0 <= d <= A`` at every time, ``d = 0`` and zero speed at ``t = 0`` and at
every whole repetition (so a window's rest checks at its cycle boundaries
still hold), and a known peak speed that :meth:`check` compares with the
limits.  Every setpoint still passes the limiter of
:class:`~palpate.actuators.limits.GuardedActuator`; the waveforms only
make sure it has nothing to clamp when they pass :meth:`check`.

* :class:`MultisineWaveform`: equal-amplitude cosines at the harmonics
  ``k / period_s`` of one repetition, their phases searched for a low crest
  factor, scaled to the depth range ``0..A``.
* :class:`PrbsWaveform`: a maximum-length binary sequence (m-sequence, from
  a linear feedback shift register) between depth 0 and ``A``, each chip a
  raised-cosine ramp to the next chip's level.
* :class:`SteppedSineWaveform`: whole raised-cosine squeezes at each of a
  set of periods in turn, for a frequency response step by step.
* :func:`waveform_from_settings` builds any family (or the plain
  :class:`~palpate.actuators.stimulus.SqueezeWaveform`) by name, for a loop
  that selects it by configuration; :func:`speed_matched_period_s` gives
  the repetition at which a code is no faster than the sine it replaces.
* :func:`achieved_depth` gives the squeeze depth the jaws achieved (from the
  MEASURED openings of a :class:`~palpate.actuators.stimulus.StreamTrace`)
  at any times, e.g. the camera frames'.

Units: openings, depths and amplitudes in mm, time in s, frequency in Hz,
speed in mm/s, phase in rad.  All classes satisfy
:class:`palpate.actuators.stimulus.Waveform`.
"""

from __future__ import annotations

import functools
import math
import numbers
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from palpate.actuators.base import LimitError
from palpate.actuators.stimulus import SqueezeWaveform, StreamTrace, Waveform

__all__ = [
    "MultisineWaveform",
    "PrbsWaveform",
    "SteppedSineWaveform",
    "m_sequence",
    "achieved_depth",
    "waveform_from_settings",
    "speed_matched_period_s",
    "WAVEFORM_KINDS",
]

#: highest multi-sine harmonic: far above what a camera resolves per repetition, and it bounds the design grid
MAX_HARMONIC = 1000
#: design of the multi-sine phases: Schroeder's phases and this many seeded random starts, each improved by ...
RANDOM_STARTS = 3
#: ... this many rounds of clipping the peaks and restoring the line amplitudes (the crest factor settles by then)
CLIP_ITERATIONS = 40
#: clip level as a fraction of the half range about the middle (lower: faster but rougher convergence)
CLIP_LEVEL = 0.9
#: samples per cycle of the highest harmonic on the grid that locates the extremes before Newton refines them
EXTREMA_SAMPLES_PER_CYCLE = 64
#: at most this many near-best grid extremes are refined (there are many only when one high line dominates)
EXTREME_CANDIDATES = 64
#: the refined extremes are exact to rounding; this relative margin keeps the stated peak speed an upper bound
PEAK_ROUNDING = 1e-9

#: times per block when a multi-sine is evaluated (bounds the memory of the times x lines table to ~ 64 MB)
EVALUATION_CHUNK = 1 << 16
#: m-sequence orders with a feedback polynomial below (2**order - 1 chips; 16 gives 65535, plenty for a probe)
MIN_PRBS_ORDER, MAX_PRBS_ORDER = 2, 16
#: Fibonacci feedback taps (exponents of a primitive polynomial x**n + ... + 1) for each order
_PRIMITIVE_TAPS: dict[int, tuple[int, ...]] = {
    2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4), 9: (9, 5),
    10: (10, 7), 11: (11, 9), 12: (12, 11, 10, 4), 13: (13, 12, 11, 8), 14: (14, 13, 12, 2), 15: (15, 14),
    16: (16, 15, 13, 4),
}
#: fraction of each chip the raised-cosine ramp to the next level takes.  The whole chip gives the lowest peak
#: speed for a chip rate, pi A / (2 chip_s): the code's fastest alternation (0101...) is then exactly a raised
#: cosine squeeze of period 2 chip_s, and the smoothed chip keeps its power below the chip rate.
RAMP_FRACTION = 1.0

#: names accepted by :func:`waveform_from_settings`
WAVEFORM_KINDS = ("sine", "multisine", "prbs", "stepped")
#: default multi-sine lines (harmonics of 1 / period_s): the fundamental and low harmonics keep the peak speed
#: near the sine's at the same amplitude, and the odd primes are not all hit by one distractor and its harmonics
DEFAULT_HARMONICS = (1, 2, 3, 5, 7)
#: default m-sequence order: 15 chips per repetition (14 lines); at the sine's speed (chip = T / 2) one repetition
#: lasts 7.5 sine periods, and every line lies below the chip rate 2 / T, well under a camera's Nyquist frequency
DEFAULT_PRBS_ORDER = 4
#: default stepped periods as fractions of period_s: a decade, four steps
DEFAULT_STEP_FRACTIONS = (1.0, 0.5, 0.25, 0.1)
#: default whole squeezes per stepped period
DEFAULT_STEP_CYCLES = 3


# -- shared checks ---------------------------------------------------------------------------------------------
def _finite_number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise ValueError(f"{name}: must be a finite number, got {value!r}")
    return float(value)


def _whole_number(name: str, value: object, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}: must be a whole number, got {value!r}")
    if value < low or (high is not None and value > high):
        span = f">= {low}" if high is None else f"within {low}..{high}"
        raise ValueError(f"{name}: must be {span}, got {value}")
    return int(value)


def _check_depth_range(contact_mm: object, amplitude_mm: object) -> None:
    contact = _finite_number("contact_mm", contact_mm)
    amplitude = _finite_number("amplitude_mm", amplitude_mm)
    if contact <= 0:
        raise ValueError(f"contact_mm: must be > 0, got {contact}")
    if not 0 <= amplitude <= contact:
        raise ValueError(f"amplitude_mm: must be within 0..contact_mm ({contact}), got {amplitude}")


def _check_limits(kind: str, amplitude_mm: float, peak_speed_mm_s: float, how: str,
                  max_amplitude_mm: float | None, max_speed_mm_s: float | None) -> None:
    """Refuse an amplitude or peak speed beyond its limit, naming the limit and both values."""
    if max_amplitude_mm is not None and amplitude_mm > max_amplitude_mm:
        raise LimitError(f"{kind} amplitude {amplitude_mm:g} mm exceeds max_amplitude_mm {max_amplitude_mm:g}")
    if max_speed_mm_s is not None and peak_speed_mm_s > max_speed_mm_s:
        raise LimitError(
            f"{kind} peak speed {peak_speed_mm_s:.3g} mm/s ({how}) exceeds max_speed_mm_s {max_speed_mm_s:g}"
        )


def _out(values: np.ndarray) -> float | np.ndarray:
    return float(values) if values.ndim == 0 else values


class _DepthWaveform:
    """What every family shares: the opening from the depth, and the check against the limits."""

    contact_mm: float
    amplitude_mm: float
    _kind = "waveform"
    _speed_formula = ""

    @property
    def peak_speed_mm_s(self) -> float:  # pragma: no cover - every family defines it
        raise NotImplementedError

    def depth_at(self, t: float | np.ndarray) -> float | np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def opening_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Commanded opening ``contact - d(t)`` in mm (never above contact, never below ``contact - A``)."""
        return self.contact_mm - self.depth_at(t)

    def check(self, *, max_amplitude_mm: float | None, max_speed_mm_s: float | None) -> None:
        """Refuse a waveform that exceeds the amplitude or speed limit (``None`` = unset).

        Raises
        ------
        LimitError
            Naming the limit and both values.
        """
        _check_limits(self._kind, self.amplitude_mm, self.peak_speed_mm_s, self._speed_formula,
                      max_amplitude_mm, max_speed_mm_s)


# -- multi-sine ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class _MultisineShape:
    """A unit multi-sine ``s(u) = sum_k cos(2 pi k u + phase_k)`` over one repetition ``u`` in [0, 1).

    The phases are shifted so that ``u = 0`` is the global minimum ``low``
    (there ``ds/du = 0``); ``span`` is ``max - min`` and ``peak_slope`` the
    largest ``|ds/du|``.
    """

    harmonics: np.ndarray  # (K,) int
    phases: np.ndarray  # (K,) rad
    low: float
    span: float
    peak_slope: float

    def derivative(self, u: float | np.ndarray, order: int) -> np.ndarray:
        """``d^order s / du^order`` at ``u`` (any shape; evaluated in chunks of ``EVALUATION_CHUNK`` times)."""
        w = 2.0 * np.pi * self.harmonics
        weights = w**order
        shift = self.phases + order * (np.pi / 2)
        u_arr = np.asarray(u, dtype=float)
        flat = u_arr.ravel()
        out = np.empty(flat.shape)
        for start in range(0, flat.size, EVALUATION_CHUNK):
            part = flat[start:start + EVALUATION_CHUNK]
            out[start:start + part.size] = np.cos(np.multiply.outer(part, w) + shift) @ weights
        return out.reshape(u_arr.shape)


def _grid_size(kmax: int, per_cycle: int) -> int:
    return max(256, 1 << math.ceil(math.log2(per_cycle * kmax)))


def _on_grid(harmonics: np.ndarray, phases: np.ndarray, n: int, order: int = 0) -> np.ndarray:
    """``d^order s / du^order`` at ``u = j / n``, j = 0..n-1, by one inverse FFT."""
    spectrum = np.zeros(n // 2 + 1, dtype=complex)
    spectrum[harmonics] = (n / 2) * (1j * 2 * np.pi * harmonics) ** order * np.exp(1j * phases)
    return np.fft.irfft(spectrum, n)


def _newton(shape: _MultisineShape, u: float, order: int, max_step: float, steps: int = 8) -> float:
    """Refine a stationary point of ``d^order s`` (a zero of the next derivative) by Newton's method.

    A step longer than ``max_step`` (a grid spacing or two) would leave the
    grid point's basin: the refinement stops there.
    """
    for _ in range(steps):
        curvature = float(shape.derivative(u, order + 2))
        if curvature == 0.0:
            break
        step = float(shape.derivative(u, order + 1)) / curvature
        if abs(step) > max_step:
            break
        u -= step
    return u


def _schroeder_phases(k: int) -> np.ndarray:
    """Schroeder's low-peak phases for ``k`` equal lines: ``-pi i (i - 1) / k``."""
    i = np.arange(1, k + 1)
    return -np.pi * i * (i - 1) / k


def _search_phases(harmonics: np.ndarray, seed: int) -> np.ndarray:
    """Phases with a low range ``max s - min s``: Schroeder's and seeded random starts, each clipped and restored."""
    n = _grid_size(int(harmonics.max()), 16)
    rng = np.random.default_rng(seed)
    starts = [_schroeder_phases(harmonics.size)] + [rng.uniform(0, 2 * np.pi, harmonics.size)
                                                    for _ in range(RANDOM_STARTS)]
    best, best_range = starts[0], math.inf
    for phases in starts:
        for _ in range(CLIP_ITERATIONS):
            x = _on_grid(harmonics, phases, n)
            top, bottom = float(x.max()), float(x.min())
            if top - bottom < best_range:
                best, best_range = phases, top - bottom
            middle, half = 0.5 * (top + bottom), 0.5 * (top - bottom)
            clipped = np.clip(x, middle - CLIP_LEVEL * half, middle + CLIP_LEVEL * half)
            phases = np.angle(np.fft.rfft(clipped)[harmonics])
    return np.asarray(best, dtype=float)


def _extreme(raw: _MultisineShape, values: np.ndarray, order: int, largest: bool) -> tuple[float, float]:
    """Where ``d^order s`` is largest (or smallest) over a repetition, and its value there.

    ``values`` are the derivative on the grid ``u = j / n``.  Between grid
    points a local extreme can lie beyond the nearest sample by at most
    ``sum (2 pi k)**(order + 2) / (8 n**2)``; every grid extreme within twice
    that of the grid's best is refined by Newton's method (at most
    ``EXTREME_CANDIDATES`` of them, best first) and the best refined one kept.
    """
    n = values.size
    sign = 1.0 if largest else -1.0
    v = sign * values
    local = (v >= np.roll(v, 1)) & (v >= np.roll(v, -1))
    bound = float(np.sum((2 * np.pi * raw.harmonics.astype(float)) ** (order + 2))) / (8.0 * n * n)
    candidates = np.flatnonzero(local & (v >= v.max() - 2.0 * bound))
    candidates = candidates[np.argsort(-v[candidates], kind="stable")][:EXTREME_CANDIDATES]
    best_u, best = float(np.argmax(v)) / n, float(v.max())
    for j in candidates:
        u = _newton(raw, j / n, order, 2.0 / n)
        value = sign * float(raw.derivative(u, order))
        if value > best:
            best_u, best = u, value
    return best_u, sign * best


@functools.lru_cache(maxsize=256)
def _multisine_shape(harmonics: tuple[int, ...], seed: int) -> _MultisineShape:
    """The unit shape for a set of harmonics (cached: it depends on neither amplitude nor period)."""
    k = np.asarray(harmonics, dtype=int)
    phases = _search_phases(k, seed)
    n = _grid_size(int(k.max()), EXTREMA_SAMPLES_PER_CYCLE)
    raw = _MultisineShape(k, phases, 0.0, 1.0, 1.0)
    x = _on_grid(k, phases, n)
    u_min, low = _extreme(raw, x, 0, largest=False)
    _, high = _extreme(raw, x, 0, largest=True)
    slope = _on_grid(k, phases, n, order=1)
    fastest = max(_extreme(raw, slope, 1, largest=True)[1], -_extreme(raw, slope, 1, largest=False)[1])
    shifted = np.mod(phases + 2 * np.pi * k * u_min, 2 * np.pi)  # u = 0 is now the minimum
    return _MultisineShape(k, shifted, low, high - low, fastest * (1.0 + PEAK_ROUNDING))


@dataclass(frozen=True)
class MultisineWaveform(_DepthWaveform):
    """A multi-sine squeeze: equal lines at ``k / period_s`` Hz, low crest factor, depth in ``0..A``.

    ``d(t) = A (s(t / T) - min s) / (max s - min s)`` with ``s(u) = sum_k
    cos(2 pi k u + phase_k)`` over ``harmonics``.  The phases are searched
    (Schroeder's phases and ``RANDOM_STARTS`` seeded random ones, each
    improved by clipping the peaks and restoring the line amplitudes) for
    the smallest range ``max s - min s``: the largest r.m.s. depth for the
    allowed depth ``A``.  Instead of a fade-in envelope (which would spread
    power off the code's lines and make the first repetition differ from the
    others), time zero is placed at the code's own minimum, where its slope
    is zero: ``d(0) = 0``, ``d'(0) = 0``, and every repetition is the same.
    One harmonic ``(1,)`` gives exactly the raised cosine of
    :class:`~palpate.actuators.stimulus.SqueezeWaveform`.

    Parameters
    ----------
    contact_mm : float
        Opening at which the jaws touch the object, mm (> 0).
    amplitude_mm : float
        Largest squeeze depth A, mm (``0 <= A <= contact_mm``); ``d`` spans exactly ``0..A``.
    period_s : float
        Duration of one repetition T, s (> 0); the lines are at ``k / T`` Hz.
    harmonics : tuple of int
        Distinct harmonic numbers ``k`` (1..``MAX_HARMONIC``); stored sorted.
    seed : int
        Seeds the random starts of the phase search (the same seed gives the same waveform).
    """

    contact_mm: float
    amplitude_mm: float
    period_s: float
    harmonics: tuple[int, ...]
    seed: int = 0

    _kind = "multisine"
    _speed_formula = "A max|s'| / (T (max s - min s))"

    def __post_init__(self) -> None:
        _check_depth_range(self.contact_mm, self.amplitude_mm)
        if _finite_number("period_s", self.period_s) <= 0:
            raise ValueError(f"period_s: must be > 0, got {self.period_s}")
        _whole_number("seed", self.seed, 0)
        if isinstance(self.harmonics, (str, bytes)) or not isinstance(self.harmonics, Iterable):
            raise ValueError(f"harmonics: must be a sequence of whole numbers, got {self.harmonics!r}")
        ks = tuple(_whole_number("harmonics", k, 1, MAX_HARMONIC) for k in self.harmonics)
        if not ks:
            raise ValueError("harmonics: give at least one harmonic")
        if len(set(ks)) != len(ks):
            raise ValueError(f"harmonics: must be distinct, got {ks}")
        object.__setattr__(self, "harmonics", tuple(sorted(ks)))

    @property
    def _shape(self) -> _MultisineShape:
        return _multisine_shape(self.harmonics, int(self.seed))

    @property
    def frequencies_hz(self) -> tuple[float, ...]:
        """The code's lines ``k / period_s``, Hz (ascending)."""
        return tuple(k / self.period_s for k in self.harmonics)

    @property
    def crest_factor(self) -> float:
        """Half the depth range over the r.m.s. of the depth about its mean (sqrt 2 for one line)."""
        return 0.5 * self._shape.span / math.sqrt(len(self.harmonics) / 2.0)

    @property
    def peak_speed_mm_s(self) -> float:
        """Largest speed ``A max|s'| / (T (max s - min s))``, mm/s (an upper bound to rounding)."""
        shape = self._shape
        return self.amplitude_mm * shape.peak_slope / (self.period_s * shape.span)

    def depth_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Squeeze depth ``d(t)`` in mm, ``0 <= d <= A``, periodic in ``period_s``; zero before ``t = 0``."""
        t_arr = np.asarray(t, dtype=float)
        shape = self._shape
        u = np.mod(t_arr / self.period_s, 1.0)
        depth = self.amplitude_mm * (shape.derivative(u, 0) - shape.low) / shape.span
        return _out(np.where(t_arr > 0, np.clip(depth, 0.0, self.amplitude_mm), 0.0))

    def velocity_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Rate of change of the opening (``-d'(t)``) in mm/s; zero at ``t = 0`` and at every whole repetition."""
        t_arr = np.asarray(t, dtype=float)
        shape = self._shape
        u = np.mod(t_arr / self.period_s, 1.0)
        v = -self.amplitude_mm * shape.derivative(u, 1) / (self.period_s * shape.span)
        return _out(np.where(t_arr > 0, v, 0.0))


# -- m-sequence --------------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=32)
def _base_m_sequence(order: int) -> np.ndarray:
    """The m-sequence of ``order`` from the register state 1 (checked maximal: the state returns after 2**n - 1)."""
    taps = _PRIMITIVE_TAPS[order]
    shifts = [order - tap for tap in taps]
    n_chips = (1 << order) - 1
    state, out = 1, np.empty(n_chips, dtype=np.uint8)
    for i in range(n_chips):
        out[i] = state & 1
        feedback = 0
        for s in shifts:
            feedback ^= state >> s
        state = (state >> 1) | ((feedback & 1) << (order - 1))
        if state == 1 and i < n_chips - 1:
            raise RuntimeError(f"feedback taps {taps} of order {order} are not maximal (period {i + 1})")
    if state != 1:
        raise RuntimeError(f"feedback taps {taps} of order {order} did not return to the start state")
    out.setflags(write=False)
    return out


def m_sequence(order: int, seed: int = 0) -> np.ndarray:
    """A maximum-length binary sequence of ``2**order - 1`` chips (0 or 1) that starts with a 0 chip.

    The sequence comes from a Fibonacci linear feedback shift register with
    a primitive feedback polynomial of degree ``order``; as ``+-1`` values
    its circular autocorrelation is ``N`` at lag 0 and ``-1`` at every other
    lag, and its line spectrum is flat.  ``seed`` picks which of its cyclic
    shifts that begin with a 0 chip is returned (``seed`` modulo their number,
    ``2**(order - 1) - 1``; for order 2 there is one).

    Parameters
    ----------
    order : int
        Register length n, ``MIN_PRBS_ORDER..MAX_PRBS_ORDER``.
    seed : int
        Which shift (>= 0).

    Returns
    -------
    ndarray, shape (2**order - 1,), uint8
    """
    order = _whole_number("order", order, MIN_PRBS_ORDER, MAX_PRBS_ORDER)
    seed = _whole_number("seed", seed, 0)
    base = _base_m_sequence(order)
    zeros = np.flatnonzero(base == 0)
    return np.roll(base, -int(zeros[seed % zeros.size]))


@dataclass(frozen=True)
class PrbsWaveform(_DepthWaveform):
    """An m-sequence squeeze: chips of depth 0 or A, each joined to the next by a raised-cosine ramp.

    Over chip ``j`` (``j chip_s <= t < (j + 1) chip_s``) the depth holds the
    chip's level ``A b_j`` for ``(1 - RAMP_FRACTION) chip_s`` and then ramps to
    ``A b_(j+1)`` along half a cosine over ``r = RAMP_FRACTION chip_s``, so the
    speed is zero at every chip boundary and at most ``pi A / (2 r)``: the ramp
    duration is ``r = pi A / (2 v)`` for a peak speed ``v``.  With the whole
    chip as the ramp (``RAMP_FRACTION = 1``), ``v = pi A / (2 chip_s)``, the
    speed of a raised cosine of period ``2 chip_s``.  The sequence starts with
    a 0 chip, so the squeeze starts (and every repetition starts) at contact
    with zero speed.

    Its power lies on the lines ``k / period_s``; below the chip rate
    (``k = 1 .. N - 1``, :attr:`frequencies_hz`) the code's lines are flat and
    the smoothed chip's spectrum shapes them (to a quarter of the power at
    half the chip rate, to zero at the chip rate, where the code has no line).

    Parameters
    ----------
    contact_mm : float
        Opening at which the jaws touch the object, mm (> 0).
    amplitude_mm : float
        Depth A of a 1 chip, mm (``0 <= A <= contact_mm``).
    chip_s : float
        Duration of one chip, s (> 0).
    order : int
        Register length n; ``N = 2**n - 1`` chips per repetition (``MIN_PRBS_ORDER..MAX_PRBS_ORDER``).
    seed : int
        Which cyclic shift of the sequence (see :func:`m_sequence`).
    """

    contact_mm: float
    amplitude_mm: float
    chip_s: float
    order: int
    seed: int = 0

    _kind = "prbs"
    _speed_formula = "pi A / (2 ramp), ramp = chip_s"

    def __post_init__(self) -> None:
        _check_depth_range(self.contact_mm, self.amplitude_mm)
        if _finite_number("chip_s", self.chip_s) <= 0:
            raise ValueError(f"chip_s: must be > 0, got {self.chip_s}")
        _whole_number("order", self.order, MIN_PRBS_ORDER, MAX_PRBS_ORDER)
        _whole_number("seed", self.seed, 0)

    @property
    def chips(self) -> np.ndarray:
        """The chip levels ``b_j`` (0 or 1), shape ``(2**order - 1,)``; chip 0 is 0."""
        return m_sequence(self.order, self.seed)

    @property
    def n_chips(self) -> int:
        """Chips per repetition, ``2**order - 1``."""
        return (1 << self.order) - 1

    @property
    def period_s(self) -> float:
        """Duration of one repetition, ``chip_s (2**order - 1)``, s."""
        return self.chip_s * self.n_chips

    @property
    def ramp_s(self) -> float:
        """Duration of each transition, ``RAMP_FRACTION chip_s``, s."""
        return RAMP_FRACTION * self.chip_s

    @property
    def frequencies_hz(self) -> tuple[float, ...]:
        """The lines below the chip rate, ``k / period_s`` for ``k = 1 .. 2**order - 2``, Hz."""
        return tuple(k / self.period_s for k in range(1, self.n_chips))

    @property
    def peak_speed_mm_s(self) -> float:
        """Largest speed ``pi A / (2 ramp_s)``, mm/s (reached mid-ramp of every transition)."""
        return math.pi * self.amplitude_mm / (2.0 * self.ramp_s)

    def _chip_phase(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Level now, level next and the ramp's progress ``w`` in [0, 1] at times ``t``."""
        chips = self.chips.astype(float)
        position = np.mod(t, self.period_s) / self.chip_s
        index = np.clip(np.floor(position).astype(np.int64), 0, self.n_chips - 1)
        within = np.clip(position - index, 0.0, 1.0)
        w = np.clip((within - (1.0 - RAMP_FRACTION)) / RAMP_FRACTION, 0.0, 1.0)
        return chips[index], chips[(index + 1) % self.n_chips], w

    def depth_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Squeeze depth ``d(t)`` in mm, ``0 <= d <= A``, periodic in ``period_s``; zero before ``t = 0``."""
        t_arr = np.asarray(t, dtype=float)
        now, nxt, w = self._chip_phase(t_arr)
        depth = self.amplitude_mm * (now + (nxt - now) * 0.5 * (1.0 - np.cos(np.pi * w)))
        return _out(np.where(t_arr > 0, np.clip(depth, 0.0, self.amplitude_mm), 0.0))

    def velocity_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Rate of change of the opening (``-d'(t)``) in mm/s; zero at every chip boundary."""
        t_arr = np.asarray(t, dtype=float)
        now, nxt, w = self._chip_phase(t_arr)
        v = -(nxt - now) * self.peak_speed_mm_s * np.sin(np.pi * w)
        return _out(np.where(t_arr > 0, v, 0.0))


# -- stepped sine ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SteppedSineWaveform(_DepthWaveform):
    """Whole raised-cosine squeezes at each period in turn: ``cycles`` at ``periods_s[0]``, then at the next, ...

    Within step ``i`` (period ``T_i``, from ``t_i``) the depth is
    ``A (1 - cos 2 pi (t - t_i) / T_i) / 2``: every step starts and ends at
    contact with zero speed.  One repetition (:attr:`period_s`) is all the
    steps; the peak speed is the shortest period's ``pi A / min T_i``.

    Parameters
    ----------
    contact_mm : float
        Opening at which the jaws touch the object, mm (> 0).
    amplitude_mm : float
        Peak squeeze depth A, mm (``0 <= A <= contact_mm``).
    periods_s : tuple of float
        Distinct periods, s (each > 0), in the order they are played.
    cycles : int
        Whole squeezes per period (>= 1).
    """

    contact_mm: float
    amplitude_mm: float
    periods_s: tuple[float, ...]
    cycles: int

    _kind = "stepped sine"
    _speed_formula = "pi A / shortest period"

    def __post_init__(self) -> None:
        _check_depth_range(self.contact_mm, self.amplitude_mm)
        _whole_number("cycles", self.cycles, 1)
        if isinstance(self.periods_s, (str, bytes)) or not isinstance(self.periods_s, Iterable):
            raise ValueError(f"periods_s: must be a sequence of periods in s, got {self.periods_s!r}")
        periods = tuple(_finite_number("periods_s", p) for p in self.periods_s)
        if not periods:
            raise ValueError("periods_s: give at least one period")
        if min(periods) <= 0:
            raise ValueError(f"periods_s: every period must be > 0, got {periods}")
        if len(set(periods)) != len(periods):
            raise ValueError(f"periods_s: periods must be distinct, got {periods}")
        object.__setattr__(self, "periods_s", periods)

    def steps(self) -> tuple[tuple[float, float, float], ...]:
        """``(t_start_s, t_end_s, period_s)`` of each step within one repetition, in the order played."""
        out, start = [], 0.0
        for period in self.periods_s:
            end = start + self.cycles * period
            out.append((start, end, period))
            start = end
        return tuple(out)

    @property
    def period_s(self) -> float:
        """Duration of one repetition, ``cycles * sum(periods_s)``, s."""
        return self.steps()[-1][1]

    @property
    def frequencies_hz(self) -> tuple[float, ...]:
        """``1 / T_i`` for each step, Hz, in the order played."""
        return tuple(1.0 / p for p in self.periods_s)

    @property
    def peak_speed_mm_s(self) -> float:
        """Largest speed ``pi A / min(periods_s)``, mm/s."""
        return math.pi * self.amplitude_mm / min(self.periods_s)

    def _local(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Time since the present step began and that step's period, at times ``t``."""
        steps = self.steps()
        starts = np.array([s[0] for s in steps])
        periods = np.array(self.periods_s)
        into = np.mod(t, self.period_s)
        index = np.clip(np.searchsorted(starts, into, side="right") - 1, 0, len(steps) - 1)
        return np.maximum(into - starts[index], 0.0), periods[index]

    def depth_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Squeeze depth ``d(t)`` in mm, ``0 <= d <= A``, periodic in ``period_s``; zero before ``t = 0``."""
        t_arr = np.asarray(t, dtype=float)
        local, period = self._local(t_arr)
        depth = 0.5 * self.amplitude_mm * (1.0 - np.cos(2.0 * np.pi * local / period))
        return _out(np.where(t_arr > 0, np.clip(depth, 0.0, self.amplitude_mm), 0.0))

    def velocity_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Rate of change of the opening (``-d'(t)``) in mm/s; zero at every step boundary."""
        t_arr = np.asarray(t, dtype=float)
        local, period = self._local(t_arr)
        v = -(np.pi * self.amplitude_mm / period) * np.sin(2.0 * np.pi * local / period)
        return _out(np.where(t_arr > 0, v, 0.0))


# -- selection by settings and the achieved depth ------------------------------------------------------------------
def waveform_from_settings(kind: str, contact_mm: float, amplitude_mm: float, period_s: float,
                           **params: object) -> Waveform:
    """Build a stimulus of the family named ``kind``, for a loop that selects it by configuration.

    ``period_s`` is the duration of one repetition for every family (so
    ``cycles`` of :meth:`StimulusStreamer.run` counts repetitions):

    * ``"sine"``: :class:`~palpate.actuators.stimulus.SqueezeWaveform` of period ``period_s``; no params.
    * ``"multisine"``: :class:`MultisineWaveform`; params ``harmonics``
      (default ``DEFAULT_HARMONICS``) and ``seed`` (0).
    * ``"prbs"``: :class:`PrbsWaveform` with ``chip_s = period_s / (2**order - 1)``;
      params ``order`` (default ``DEFAULT_PRBS_ORDER``) and ``seed`` (0).
    * ``"stepped"``: :class:`SteppedSineWaveform`; params ``periods_s``
      (default ``period_s`` times ``DEFAULT_STEP_FRACTIONS``) and ``cycles``
      (``DEFAULT_STEP_CYCLES``); here one repetition is all the steps, so
      its :attr:`~SteppedSineWaveform.period_s` is theirs, not ``period_s``.

    Parameters
    ----------
    kind : str
        One of ``WAVEFORM_KINDS``.
    contact_mm, amplitude_mm : float
        Contact opening and squeeze depth, mm.
    period_s : float
        Duration of one repetition (the stepped family's longest default period), s.
    **params
        The family's own settings (above); lists are accepted where tuples are named.

    Returns
    -------
    Waveform

    Raises
    ------
    ValueError
        For an unknown kind or parameter (naming it and the accepted ones), or a bad value (naming the field).
    """
    accepted = {"sine": (), "multisine": ("harmonics", "seed"), "prbs": ("order", "seed"),
                "stepped": ("periods_s", "cycles")}
    if kind not in accepted:
        raise ValueError(f"kind: unknown stimulus {kind!r}; choose one of {', '.join(WAVEFORM_KINDS)}")
    unknown = sorted(set(params) - set(accepted[kind]))
    if unknown:
        allowed = ", ".join(accepted[kind]) or "none"
        raise ValueError(f"{unknown[0]}: not a setting of the {kind!r} stimulus (accepted: {allowed})")
    if kind == "sine":
        return SqueezeWaveform(contact_mm, amplitude_mm, period_s)
    if kind == "multisine":
        harmonics = params.get("harmonics", DEFAULT_HARMONICS)
        if isinstance(harmonics, (str, bytes)) or not isinstance(harmonics, Iterable):
            raise ValueError(f"harmonics: must be a sequence of whole numbers, got {harmonics!r}")
        return MultisineWaveform(contact_mm, amplitude_mm, period_s, tuple(harmonics), params.get("seed", 0))
    _finite_number("period_s", period_s)
    if period_s <= 0:
        raise ValueError(f"period_s: must be > 0, got {period_s}")
    if kind == "prbs":
        order = _whole_number("order", params.get("order", DEFAULT_PRBS_ORDER), MIN_PRBS_ORDER, MAX_PRBS_ORDER)
        return PrbsWaveform(contact_mm, amplitude_mm, period_s / ((1 << order) - 1), order, params.get("seed", 0))
    periods = params.get("periods_s", tuple(period_s * f for f in DEFAULT_STEP_FRACTIONS))
    if isinstance(periods, (str, bytes)) or not isinstance(periods, Iterable):
        raise ValueError(f"periods_s: must be a sequence of periods in s, got {periods!r}")
    return SteppedSineWaveform(contact_mm, amplitude_mm, tuple(periods), params.get("cycles", DEFAULT_STEP_CYCLES))


def speed_matched_period_s(kind: str, sine_period_s: float, **params: object) -> float:
    """The repetition at which a family's peak speed equals the raised cosine's of period ``sine_period_s``.

    Every family's peak speed is proportional to ``A / period_s``, so at the
    returned repetition the code passes :meth:`check` exactly when the sine
    of the same amplitude does: a loop can keep its amplitude ramp and
    limits, and build ``waveform_from_settings(kind, contact, A,
    speed_matched_period_s(kind, T, **params), **params)``.  For the m-sequence
    this is a chip of ``T / 2`` (``RAMP_FRACTION = 1``); for the default
    multi-sine about 5 ``T`` (see bench/bench_stimulus_codes.py).

    Parameters
    ----------
    kind : str
        ``"sine"``, ``"multisine"`` or ``"prbs"`` (a stepped sine's speed is set by its own shortest period).
    sine_period_s : float
        Period T of the raised cosine to match, s.
    **params
        The family's settings, as for :func:`waveform_from_settings`.

    Returns
    -------
    float
        Duration of one repetition, s.
    """
    if kind not in ("sine", "multisine", "prbs"):
        raise ValueError(f"kind: no speed-matched repetition for {kind!r}; choose one of sine, multisine, prbs")
    probe = waveform_from_settings(kind, 1.0, 1.0, sine_period_s, **params)
    return sine_period_s * probe.peak_speed_mm_s / (math.pi / sine_period_s)


def achieved_depth(trace: StreamTrace, contact_mm: float, times_s: np.ndarray) -> np.ndarray:
    """The squeeze depth the jaws achieved, ``contact - measured opening`` (mm), at ``times_s``.

    Built from the MEASURED openings and their time stamps
    (``trace.measured_t``, ``trace.measured_mm``), never from the commands;
    non-finite readings are left out and the rest interpolated linearly.

    Parameters
    ----------
    trace : StreamTrace
        What a :class:`~palpate.actuators.stimulus.StimulusStreamer` run recorded.
    contact_mm : float
        The contact opening the depth is measured from, mm.
    times_s : ndarray, shape (m,)
        Times in s on the trace's time base (from the start of the stream), e.g. the camera frames'.

    Returns
    -------
    ndarray, shape (m,)
        Achieved depth in mm (positive: squeezed below contact); NaN outside
        the span of the finite readings (or for a non-finite time).
    """
    contact = _finite_number("contact_mm", contact_mm)
    times = np.asarray(times_s, dtype=float)
    t = np.asarray(trace.measured_t, dtype=float).ravel()
    opening = np.asarray(trace.measured_mm, dtype=float).ravel()
    if t.shape != opening.shape:
        raise ValueError(f"trace: measured_t and measured_mm differ in shape, {t.shape} and {opening.shape}")
    keep = np.isfinite(t) & np.isfinite(opening)
    t, opening = t[keep], opening[keep]
    out = np.full(times.shape, np.nan)
    if t.size == 0:
        return out
    order = np.argsort(t, kind="stable")
    t, depth = t[order], contact - opening[order]
    inside = np.isfinite(times) & (times >= t[0]) & (times <= t[-1])
    out[inside] = np.interp(times[inside], t, depth)
    return out

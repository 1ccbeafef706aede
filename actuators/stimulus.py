"""The squeeze stimulus: waveform, fixed-rate setpoint streaming, and what was actually achieved.

* :class:`SqueezeWaveform` is ``d(t) = A (1 - cos 2 pi t / T) / 2`` below the
  contact opening: ``opening(t) = contact - d(t)``.  It starts at zero speed,
  never opens past contact and never squeezes deeper than ``A``.
* :class:`Waveform` names what every stimulus offers (this raised cosine and
  the coded families of :mod:`palpate.actuators.stimulus_codes`).
* :class:`StimulusStreamer` commands ``opening(t)`` at a fixed rate on a
  :class:`~palpate.actuators.base.Clock`, sleeping to absolute deadlines,
  counting deadline overruns, recording ``(t, commanded, measured, effort)``
  and calling ``on_tick(t)`` (so a loop can grab a camera frame per tick).
* :func:`estimate_stimulus` measures the achieved amplitude, period and
  phase from measured ``(t, opening)`` samples with an extended Kalman
  filter (filterpy) over a harmonic model, with standard deviations.

Units: openings and amplitudes in mm, time in s, frequency in Hz, phase in rad.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from palpate.actuators.base import Clock, CommandChannel, LimitError
from palpate.actuators.trace import Trace

__all__ = [
    "Waveform",
    "SqueezeWaveform",
    "StreamTrace",
    "StimulusStreamer",
    "StimulusEstimate",
    "estimate_stimulus",
]

_log = logging.getLogger(__name__)


@runtime_checkable
class Waveform(Protocol):
    """A squeeze stimulus: depth ``d(t)`` in ``0..A`` below the contact opening, with its limits.

    Times are in s from the start of the stimulus (``d = 0`` before it),
    openings, depths and amplitudes in mm, speeds in mm/s, frequencies in Hz.
    ``period_s`` is the duration of one repetition (what
    :meth:`StimulusStreamer.run` counts in ``cycles``).
    """

    @property
    def contact_mm(self) -> float:
        """Opening at which the jaws touch the object, mm."""

    @property
    def amplitude_mm(self) -> float:
        """Largest squeeze depth A, mm."""

    @property
    def period_s(self) -> float:
        """Duration of one repetition, s."""

    @property
    def peak_speed_mm_s(self) -> float:
        """Largest speed of the opening, mm/s (what :meth:`check` compares with the speed limit)."""

    @property
    def frequencies_hz(self) -> tuple[float, ...]:
        """The frequencies the stimulus excites, Hz."""

    def depth_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Squeeze depth in mm, ``0 <= d <= A``."""

    def opening_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Commanded opening ``contact - d(t)`` in mm."""

    def velocity_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Rate of change of the opening in mm/s."""

    def check(self, *, max_amplitude_mm: float | None, max_speed_mm_s: float | None) -> None:
        """Raise :class:`LimitError` when the amplitude or the peak speed exceeds its limit."""


@dataclass(frozen=True)
class SqueezeWaveform:
    """One raised-cosine squeeze below the contact opening.

    Parameters
    ----------
    contact_mm : float
        Opening at which the jaws touch the object, in mm (> 0).
    amplitude_mm : float
        Peak squeeze depth A in mm (``0 <= A <= contact_mm``).
    period_s : float
        Period T in s (> 0).
    """

    contact_mm: float
    amplitude_mm: float
    period_s: float

    def __post_init__(self) -> None:
        for name in ("contact_mm", "amplitude_mm", "period_s"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name}: must be a finite number, got {value!r}")
        if self.contact_mm <= 0:
            raise ValueError(f"contact_mm: must be > 0, got {self.contact_mm}")
        if not 0 <= self.amplitude_mm <= self.contact_mm:
            raise ValueError(f"amplitude_mm: must be within 0..contact_mm ({self.contact_mm}), got {self.amplitude_mm}")
        if self.period_s <= 0:
            raise ValueError(f"period_s: must be > 0, got {self.period_s}")

    @classmethod
    def from_frames(cls, contact_mm: float, amplitude_mm: float, period_frames: float, fps: float) -> SqueezeWaveform:
        """A waveform whose period is ``period_frames`` camera frames at ``fps`` Hz."""
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps: must be > 0, got {fps}")
        if not (math.isfinite(period_frames) and period_frames > 0):
            raise ValueError(f"period_frames: must be > 0, got {period_frames}")
        return cls(contact_mm, amplitude_mm, period_frames / fps)

    @property
    def peak_speed_mm_s(self) -> float:
        """Largest speed of the squeeze, ``pi A / T``, in mm/s."""
        return math.pi * self.amplitude_mm / self.period_s

    @property
    def frequencies_hz(self) -> tuple[float, ...]:
        """The one excited frequency ``1 / T``, Hz (its harmonics carry no power)."""
        return (1.0 / self.period_s,)

    def depth_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Squeeze depth ``d(t)`` in mm, ``0 <= d <= A``; zero before ``t = 0``."""
        t_arr = np.asarray(t, dtype=float)
        depth = 0.5 * self.amplitude_mm * (1.0 - np.cos(2.0 * np.pi * t_arr / self.period_s))
        depth = np.where(t_arr > 0, np.clip(depth, 0.0, self.amplitude_mm), 0.0)
        return float(depth) if depth.ndim == 0 else depth

    def opening_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Commanded opening ``contact - d(t)`` in mm (never above contact)."""
        depth = self.depth_at(t)
        return self.contact_mm - depth

    def velocity_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """Rate of change of the opening in mm/s (zero at ``t = 0`` and at every whole cycle)."""
        t_arr = np.asarray(t, dtype=float)
        v = -self.peak_speed_mm_s * np.sin(2.0 * np.pi * t_arr / self.period_s)
        v = np.where(t_arr > 0, v, 0.0)
        return float(v) if v.ndim == 0 else v

    def check(self, *, max_amplitude_mm: float | None, max_speed_mm_s: float | None) -> None:
        """Refuse a waveform that exceeds the amplitude or speed limit (``None`` = unset).

        Raises
        ------
        LimitError
            Naming the limit and both values.
        """
        if max_amplitude_mm is not None and self.amplitude_mm > max_amplitude_mm:
            raise LimitError(f"squeeze amplitude {self.amplitude_mm:g} mm exceeds max_amplitude_mm {max_amplitude_mm:g}")
        if max_speed_mm_s is not None and self.peak_speed_mm_s > max_speed_mm_s:
            raise LimitError(
                f"squeeze peak speed {self.peak_speed_mm_s:.3g} mm/s (pi A / T) exceeds max_speed_mm_s {max_speed_mm_s:g}"
            )


@dataclass(frozen=True)
class StreamTrace:
    """What one streaming run commanded and measured.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Tick times in s from the start of the stream (when each command was sent).
    commanded_mm : ndarray, shape (n,)
        Opening asked of the actuator at each tick, in mm.
    measured_t : ndarray, shape (n,)
        Time stamp of each state reading in s from the start of the stream.
    measured_mm : ndarray, shape (n,)
        Measured opening in mm (NaN when unknown).
    effort : ndarray, shape (n,)
        Measured effort in ``effort_unit`` (NaN when unknown).
    effort_unit : str
        Unit of ``effort``.
    overruns : int
        Ticks that started later than ``overrun_tolerance_s`` after their deadline.
    skipped : int
        Deadlines dropped because the loop fell behind by a whole tick or more.
    max_lateness_s : float
        Worst lateness of a tick in s.
    rate_hz : float
        Nominal tick rate in Hz.
    """

    t: np.ndarray
    commanded_mm: np.ndarray
    measured_t: np.ndarray
    measured_mm: np.ndarray
    effort: np.ndarray
    effort_unit: str
    overruns: int
    skipped: int
    max_lateness_s: float
    rate_hz: float


class StimulusStreamer:
    """Stream a waveform's setpoints to an actuator at a fixed rate.

    Parameters
    ----------
    actuator : CommandChannel
        Usually a :class:`~palpate.actuators.limits.GuardedActuator`, enabled
        (anything with ``command_opening``, ``read_state`` and ``effort_unit``).
    clock : Clock
        Time base; ticks sleep to absolute deadlines ``t0 + k / rate_hz``.
    rate_hz : float
        Setpoint rate in Hz.
    on_tick : callable, optional
        ``on_tick(t)`` called after each tick's command and reading, with
        ``t`` in s from the start of the stream (e.g. to grab a frame).
    overrun_tolerance_s : float, optional
        Lateness above which a tick counts as an overrun (default: a quarter tick).
    """

    def __init__(
        self,
        actuator: CommandChannel,
        clock: Clock,
        rate_hz: float,
        *,
        on_tick: Callable[[float], None] | None = None,
        overrun_tolerance_s: float | None = None,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz: must be > 0, got {rate_hz}")
        self.actuator = actuator
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.on_tick = on_tick
        self.overrun_tolerance_s = 0.25 / rate_hz if overrun_tolerance_s is None else float(overrun_tolerance_s)

    def run(self, waveform: Waveform, cycles: float) -> StreamTrace:
        """Command ``cycles`` periods of ``waveform`` and record every tick.

        Any :class:`Waveform` streams (the raised cosine or a coded family);
        ``cycles`` counts its repetitions of ``period_s``.
        The last tick falls on ``t = cycles * T``; for whole cycles that
        commands the contact opening again.  Errors of the actuator
        propagate at once (the caller's ``finally`` brings it to safety).

        Returns
        -------
        StreamTrace
        """
        if not (math.isfinite(cycles) and cycles > 0):
            raise ValueError(f"cycles: must be > 0, got {cycles}")
        tick = 1.0 / self.rate_hz
        duration = cycles * waveform.period_s
        n_ticks = int(math.floor(duration * self.rate_hz + 1e-9)) + 1
        rows = Trace()
        unit = self.actuator.effort_unit
        overruns = skipped = 0
        max_late = 0.0
        t0 = self.clock.now()
        k = 0
        while k < n_ticks:
            deadline = t0 + k * tick
            wait = deadline - self.clock.now()
            if wait > 0:
                self.clock.sleep(wait)
            now = self.clock.now()
            lateness = now - deadline
            max_late = max(max_late, lateness)
            if lateness > self.overrun_tolerance_s:
                overruns += 1
                behind = int(lateness // tick)
                if behind > 0 and k + behind < n_ticks:
                    skipped += behind
                    k += behind
                    _log.warning("stimulus: %.1f ms late, skipping %d tick(s)", lateness * 1e3, behind)
            t = min(now - t0, duration) if k == n_ticks - 1 else now - t0
            commanded = float(waveform.opening_at(t))
            self.actuator.command_opening(commanded)
            state = self.actuator.read_state()
            rows.append(t, commanded, state.t - t0, state.opening_mm, state.effort)
            unit = state.effort_unit
            if self.on_tick is not None:
                self.on_tick(t)
            k += 1
        if overruns:
            _log.warning("stimulus: %d deadline overrun(s), %d tick(s) skipped, worst %.1f ms late",
                         overruns, skipped, max_late * 1e3)
        return StreamTrace(
            t=rows.t_s,
            commanded_mm=rows.commanded_mm,
            measured_t=rows.state_t_s,
            measured_mm=rows.opening_mm,
            effort=rows.effort,
            effort_unit=unit,
            overruns=overruns,
            skipped=skipped,
            max_lateness_s=max_late,
            rate_hz=self.rate_hz,
        )


@dataclass(frozen=True)
class StimulusEstimate:
    """The stimulus as measured, with one standard deviation on each value.

    The model is ``opening(t) = offset + r cos(2 pi t / T - phase)`` with the
    squeeze amplitude ``A = 2 r``.  For the ideal waveform
    (``contact - A (1 - cos 2 pi t/T) / 2``) phase is 0 and offset is
    ``contact - A / 2``; a positive phase is a lag of the jaws behind the
    command by ``phase T / (2 pi)`` s.

    Attributes
    ----------
    amplitude_mm, amplitude_sd_mm : float
        Peak-to-peak squeeze depth A and its s.d., in mm.
    period_s, period_sd_s : float
        Period T and its s.d., in s.
    phase_rad, phase_sd_rad : float
        Phase lag in rad, wrapped to (-pi, pi], and its s.d.
    offset_mm, offset_sd_mm : float
        Mean opening in mm and its s.d.
    residual_sd_mm : float
        Standard deviation of the residuals (measurement noise) in mm.
    n_samples : int
        Number of finite samples used.
    """

    amplitude_mm: float
    amplitude_sd_mm: float
    period_s: float
    period_sd_s: float
    phase_rad: float
    phase_sd_rad: float
    offset_mm: float
    offset_sd_mm: float
    residual_sd_mm: float
    n_samples: int

    @property
    def lag_s(self) -> float:
        """Delay of the jaws behind the command in s (``phase T / 2 pi``)."""
        return self.phase_rad * self.period_s / (2.0 * math.pi)


def _harmonic(x: np.ndarray, t: float) -> np.ndarray:
    offset, a, b, freq = x[:, 0] if x.ndim == 2 else x
    w = 2.0 * math.pi * freq * t
    return np.array([[offset + a * math.cos(w) + b * math.sin(w)]])


def _harmonic_jacobian(x: np.ndarray, t: float) -> np.ndarray:
    _, a, b, freq = x[:, 0] if x.ndim == 2 else x
    w = 2.0 * math.pi * freq * t
    c, s = math.cos(w), math.sin(w)
    return np.array([[1.0, c, s, 2.0 * math.pi * t * (-a * s + b * c)]])


def _linear_fit(t: np.ndarray, y: np.ndarray, freq: float) -> tuple[np.ndarray, float]:
    w = 2.0 * np.pi * freq * t
    design = np.column_stack([np.ones_like(t), np.cos(w), np.sin(w)])
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    residual = y - design @ coef
    return coef, float(np.sqrt(np.mean(residual**2)))


def estimate_stimulus(
    t: np.ndarray,
    opening_mm: np.ndarray,
    period_guess_s: float,
    *,
    passes: int = 3,
    period_prior_fraction: float = 0.1,
) -> StimulusEstimate:
    """Estimate the achieved squeeze from measured openings (never from the commands).

    An extended Kalman filter (filterpy) runs over the samples with the
    static state ``[offset, a, b, f]`` and the measurement
    ``offset + a cos(2 pi f t) + b sin(2 pi f t)``.  The state starts from a
    linear least-squares fit at the guessed frequency; the filter is run
    ``passes`` times, each pass linearising about the previous pass's
    result while restarting from the same prior covariance, and the
    measurement noise is the residual variance of the previous pass.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times in s (same time base as the commanded waveform, whose
        phase-zero is ``t = 0``).
    opening_mm : ndarray, shape (n,)
        Measured openings in mm; non-finite samples are ignored.
    period_guess_s : float
        The commanded period in s.
    passes : int
        Number of filter passes (>= 1).
    period_prior_fraction : float
        Prior s.d. of the frequency as a fraction of the guessed frequency.

    Returns
    -------
    StimulusEstimate

    Raises
    ------
    ValueError
        When the arrays differ in shape, fewer than 8 finite samples remain,
        or the samples span less than one guessed period.
    """
    t = np.asarray(t, dtype=float).ravel()
    y = np.asarray(opening_mm, dtype=float).ravel()
    if t.shape != y.shape:
        raise ValueError(f"t and opening_mm must have the same shape, got {t.shape} and {y.shape}")
    if not (math.isfinite(period_guess_s) and period_guess_s > 0):
        raise ValueError(f"period_guess_s: must be > 0, got {period_guess_s}")
    if passes < 1:
        raise ValueError(f"passes: must be >= 1, got {passes}")
    keep = np.isfinite(t) & np.isfinite(y)
    t, y = t[keep], y[keep]
    if t.size < 8:
        raise ValueError(f"need at least 8 finite samples to estimate the stimulus, got {t.size}")
    if np.ptp(t) < period_guess_s:
        raise ValueError(f"samples span {np.ptp(t):.3g} s, less than one period ({period_guess_s:.3g} s)")
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]

    freq0 = 1.0 / period_guess_s
    coef, rms = _linear_fit(t, y, freq0)
    x = np.array([coef[0], coef[1], coef[2], freq0])
    spread = max(float(np.ptp(y)), 1e-6)
    prior_p = np.diag([spread**2, spread**2, spread**2, (period_prior_fraction * freq0) ** 2])
    noise_var = max(rms**2, 1e-12)
    ekf = ExtendedKalmanFilter(dim_x=4, dim_z=1)
    for _ in range(passes):
        ekf.x = x.reshape(4, 1).copy()
        ekf.P = prior_p.copy()
        ekf.R = np.array([[noise_var]])
        ekf.Q = np.zeros((4, 4))
        for ti, yi in zip(t, y):
            ekf.update(np.array([[yi]]), _harmonic_jacobian, _harmonic, args=(ti,), hx_args=(ti,))
        x = ekf.x.ravel().copy()
        residual = y - np.array([_harmonic(x, ti)[0, 0] for ti in t])
        noise_var = max(float(np.mean(residual**2)), 1e-12)
    cov = np.asarray(ekf.P) * noise_var / float(ekf.R[0, 0])  # rescale to the final noise estimate

    offset, a, b, freq = (float(v) for v in x)
    r = math.hypot(a, b)
    if r == 0 or freq <= 0:
        raise ValueError("no periodic motion found in the samples")
    grad_r = np.array([0.0, a / r, b / r, 0.0])
    grad_phase = np.array([0.0, -b / r**2, a / r**2, 0.0])
    amplitude_sd = 2.0 * math.sqrt(max(grad_r @ cov @ grad_r, 0.0))
    phase_sd = math.sqrt(max(grad_phase @ cov @ grad_phase, 0.0))
    period = 1.0 / freq
    period_sd = math.sqrt(max(cov[3, 3], 0.0)) / freq**2
    # ``offset + r cos(wt - phase)``: a = r cos(phase), b = r sin(phase); the
    # squeeze closes (opening falls) after t = 0, so the ideal waveform has a > 0.
    phase = math.atan2(b, a)
    return StimulusEstimate(
        amplitude_mm=2.0 * r,
        amplitude_sd_mm=amplitude_sd,
        period_s=period,
        period_sd_s=period_sd,
        phase_rad=phase,
        phase_sd_rad=phase_sd,
        offset_mm=offset,
        offset_sd_mm=math.sqrt(max(cov[0, 0], 0.0)),
        residual_sd_mm=math.sqrt(noise_var),
        n_samples=int(t.size),
    )

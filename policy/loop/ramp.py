"""The gentle-first ramp of squeeze amplitude A and motion gain G.

Start at the gentlest amplitude and G = ``gain_start``.  While the periodic
flow energy E or its SNR is below threshold, raise G (free: the same
recorded window is filtered again with the higher gain) until the flow
saturates, then raise A by one step within the limits, reset G, and record
a new window.  Saturation is either clipping of the amplified frames or
flow that no longer scales with G (multiplying G by r should multiply the
measured flow by about r; less than ``saturation_scaling * r`` is
saturated).  A lack of scaling only counts while the motion is visible:
the flow of noise does not scale either, and that is "nothing visible",
not saturation.

"Visible" compares the window with a still reference window (the jaws
held at contact, same length, same gain): the matched filter turns noise
into a perfectly periodic video whose flow has harmonic energy and a high
SNR of its own, so E must also exceed ``null_ratio`` times the reference's
E at the same gain.  The reference's E costs an analysis of a whole still
window, so an observation may carry it as a callable: the ramp calls it
only when its decision turns on the comparison (E, SNR and periodicity
are tested first), and at most once per observation.

The ramp ends in one of three ways: ``enough`` (E and SNR at threshold,
not saturated), ``rigid`` (largest A and G reached, nothing seen) or
``saturated`` (saturated already at the first gain of an amplitude, so no
setting is left that is both visible and unsaturated).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from palpate.policy.loop.rig import RampSettings

__all__ = ["Observation", "RampStep", "Ramp"]

_log = logging.getLogger(__name__)

Action = Literal["raise_gain", "raise_amplitude", "enough", "rigid", "saturated"]


@dataclass(frozen=True)
class Observation:
    """What perception saw in one window at one gain.

    Attributes
    ----------
    amplitude_mm : float
        Commanded squeeze amplitude of the window, mm.
    gain : float
        Motion gain G the window was filtered with.
    energy : float
        Periodic flow energy E of the amplified flow, px^2/frame^2.
    snr : float
        Harmonic over non-harmonic flow energy (dimensionless).
    flow_abs : float
        Mean absolute flow as measured (amplified), px/frame.
    clip_fraction : float
        Fraction of amplified pixels outside the valid grey range.
    null_energy : float or callable () -> float
        E of the still reference window at the same gain, px^2/frame^2
        (0: no reference, the absolute thresholds alone decide), or a
        zero-argument callable returning it, called (once) only if the
        ramp needs it (:attr:`reference_energy`).
    periodic : bool
        Perception's own verdict that the flow is periodic (it reports no
        nu otherwise).
    """

    amplitude_mm: float
    gain: float
    energy: float
    snr: float
    flow_abs: float
    clip_fraction: float = 0.0
    null_energy: float | Callable[[], float] = 0.0
    periodic: bool = True

    @functools.cached_property
    def reference_energy(self) -> float:
        """The still reference's E, px^2/frame^2 (``null_energy``, called on first use if it is a callable)."""
        return float(self.null_energy() if callable(self.null_energy) else self.null_energy)

    @property
    def known_reference_energy(self) -> float | None:
        """The still reference's E if given or already read, px^2/frame^2; None while it was not needed."""
        if not callable(self.null_energy):
            return float(self.null_energy)
        return self.__dict__.get("reference_energy")  # cached_property's slot: set once read

    @property
    def contrast(self) -> float:
        """E over the still reference's E (inf without a reference); reads :attr:`reference_energy`."""
        null = self.reference_energy
        return self.energy / null if null > 0 else math.inf


@dataclass(frozen=True)
class RampStep:
    """The ramp's answer to an observation.

    ``amplitude_mm`` and ``gain`` are the setting to use next (for the
    ending actions: the setting that ended the ramp).
    """

    action: Action
    amplitude_mm: float
    gain: float
    reason: str

    @property
    def final(self) -> bool:
        """True for ``rigid`` and ``saturated`` (the ramp has nothing left to try)."""
        return self.action in ("rigid", "saturated")


class Ramp:
    """State machine over (A, G); feed it one :class:`Observation` at a time.

    Parameters
    ----------
    settings : RampSettings
        Thresholds, steps and maxima.
    amplitude_max_mm : float, optional
        A tighter amplitude ceiling from the rig (safety limits, opening
        window); the smaller of this and ``settings.amplitude_max_mm`` is used.
    """

    def __init__(self, settings: RampSettings, amplitude_max_mm: float | None = None) -> None:
        self.settings = settings
        ceiling = settings.amplitude_max_mm
        if amplitude_max_mm is not None:
            ceiling = min(ceiling, amplitude_max_mm)
        if ceiling <= 0:
            raise ValueError(f"no room to squeeze: amplitude ceiling {ceiling:.3g} mm")
        self.amplitude_max_mm = ceiling
        self.amplitude_mm = min(settings.amplitude_start_mm, ceiling)
        self.gain = settings.gain_start
        self._previous: Observation | None = None  # last observation at the current amplitude

    def _saturation(self, obs: Observation) -> str | None:
        s = self.settings
        if obs.clip_fraction > s.clip_fraction:
            return f"{obs.clip_fraction:.1%} of amplified pixels clip (limit {s.clip_fraction:.1%})"
        prev = self._previous
        if prev is None or obs.gain <= prev.gain:
            return None
        if not (prev.flow_abs > 0 and math.isfinite(obs.flow_abs)):
            return None
        gain_ratio = obs.gain / prev.gain
        flow_ratio = obs.flow_abs / prev.flow_abs
        # visibility last: it may need the still reference's E at the previous gain
        if flow_ratio < s.saturation_scaling * gain_ratio and self._visible(prev):
            return f"G x{gain_ratio:.3g} scaled the flow only x{flow_ratio:.3g}"
        return None

    def _visible(self, obs: Observation) -> bool:
        # the contrast last: the only test that may need an analysis of the still reference
        return obs.periodic and obs.snr >= self.settings.snr_threshold and obs.contrast >= self.settings.null_ratio

    def _enough(self, obs: Observation) -> bool:
        return obs.energy >= self.settings.energy_threshold and self._visible(obs)

    def observe(self, obs: Observation) -> RampStep:
        """Decide what to do after ``obs`` (taken at the ramp's current setting)."""
        s = self.settings
        if not (math.isclose(obs.amplitude_mm, self.amplitude_mm) and math.isclose(obs.gain, self.gain)):
            raise ValueError(
                f"observation at A={obs.amplitude_mm:g} mm, G={obs.gain:g} but the ramp is at "
                f"A={self.amplitude_mm:g} mm, G={self.gain:g}"
            )
        measurable = not any(math.isnan(v) for v in (obs.energy, obs.snr))
        if not measurable:
            obs = Observation(obs.amplitude_mm, obs.gain, 0.0, 0.0, obs.flow_abs, obs.clip_fraction,
                              obs.null_energy, periodic=False)
        saturated = self._saturation(obs)
        if saturated is not None:
            if obs.gain <= s.gain_start:
                step = RampStep("saturated", obs.amplitude_mm, obs.gain, f"saturated at the first gain: {saturated}")
                _log.info("ramp: %s", step.reason)
                return step
            # the previous gain was unsaturated but not enough: more amplitude
            return self._raise_amplitude(f"{_seen(obs, measurable)}; {saturated}")
        self._previous = obs
        if self._enough(obs):
            return RampStep("enough", obs.amplitude_mm, obs.gain, f"{_seen(obs, measurable)}: enough")
        seen = _seen(obs, measurable)  # after the decision: the contrast is shown only if it was needed
        if self.gain < s.gain_max:
            self.gain = min(self.gain * s.gain_factor, s.gain_max)
            return RampStep("raise_gain", self.amplitude_mm, self.gain, f"{seen}: below threshold, raise G")
        return self._raise_amplitude(f"{seen}: below threshold at the largest G")

    def _raise_amplitude(self, why: str) -> RampStep:
        s = self.settings
        if self.amplitude_mm >= self.amplitude_max_mm - 1e-9:
            return RampStep(
                "rigid", self.amplitude_mm, self.gain, f"{why}; largest A and G reached: rigid or not visible"
            )
        self.amplitude_mm = min(self.amplitude_mm + s.amplitude_step_mm, self.amplitude_max_mm)
        self.gain = s.gain_start
        self._previous = None
        return RampStep("raise_amplitude", self.amplitude_mm, self.gain, f"{why}; raise A")


def _seen(obs: Observation, measurable: bool) -> str:
    """What ``obs`` showed, for a step's reason; its contrast with the still reference only if that is known."""
    where = f"at A={obs.amplitude_mm:.3g} mm, G={obs.gain:.3g}"
    if not measurable:
        return f"E and SNR not measurable {where}"
    contrast = "" if obs.known_reference_energy is None else f" ({obs.contrast:.3g} x still)"
    return f"E={obs.energy:.3g}{contrast}, SNR={obs.snr:.3g} {where}"

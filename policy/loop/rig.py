"""A rig: one gripper, one camera and one clock, described by a YAML file.

``RigConfig`` is the schema of ``configs/rigs/*.yaml`` (loaded with
:func:`palpate.config.load_config`); its ``actuator``, ``camera`` and
``clock`` name registered drivers (:mod:`palpate.drivers`), each section
typed by its driver's config class, and :func:`build_rig` builds each
device through the registry (or takes one the caller made), so neither the
loop nor a driver ever asks "am I a mock?".  Every actuator passes through
:class:`palpate.actuators.limits.GuardedActuator`, and :meth:`Rig.close`
brings every touched actuator to its safe state (open to the contact
opening or wider, then torque off) even when one step fails
(:func:`release_safely`, shared with the cooperative schemas).
"""

from __future__ import annotations

import logging
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from palpate import drivers
from palpate.actuators.base import Actuator, Lifecycle
from palpate.clock import Clock
from palpate.actuators.limits import EffortCap, GuardedActuator, SafetyLimits, effort_cap_problem
from palpate.perception.pipeline import DEFAULT_ANALYSIS, AnalysisSettings
from palpate.config import FieldError, Validated, load_config, parse_config, sections_field
from palpate.sensing.base import FrameSource, ReportsSettings
from palpate.sensing.errors import SourceError

_log = logging.getLogger(__name__)

__all__ = [
    "ActuatorSection",
    "CameraSection",
    "ContactSettings",
    "WindowSettings",
    "RampSettings",
    "DamageSettings",
    "ConvergenceSettings",
    "GripCheckSettings",
    "SpectroscopySettings",
    "MIN_SPECTROSCOPY_PERIOD_FRAMES",
    "ProbeSettings",
    "DecisionSettings",
    "RigConfig",
    "Rig",
    "release_safely",
    "camera_record",
    "build_rig",
    "build_clock",
    "load_rig_config",
    "parse_rig_config",
    "default_rig_path",
]


def _article(word: str) -> str:
    return "an" if word[:1].lower() in "aeiou" else "a"


def _check_selection(kind: str, selector: str, name: str, sections: typing.Mapping[str, Any]) -> None:
    """The registered driver ``name`` of ``kind`` exists and its section is there and of its config class."""
    spec = drivers.get(kind, name)
    schema = spec.config_class()
    settings = sections.get(name)
    if schema is None:
        if settings is not None:
            raise ValueError(f"{kind}.{name}: the {name} {kind} driver takes no settings")
        return
    if settings is None:
        raise ValueError(f"{selector} {name!r} needs {_article(kind)} {kind}.{name} section")
    if not isinstance(settings, schema):
        raise ValueError(f"{kind}.{name}: expected {schema.__name__}, got {type(settings).__name__}")


def _default_settings(kind: str, name: str) -> dict[str, Any]:
    schema = drivers.get(kind, name).config_class()
    return {} if schema is None else {name: schema()}


#: longest wait a probe setting may ask for, s: a setting beyond it is a typo (1e9) that would hang the run
MAX_WAIT_S = 60.0

@dataclass(frozen=True)
class ActuatorSection(Validated):
    """Which driver moves the jaws, and its settings (the ``actuator`` mapping of a rig file).

    ``driver`` names a registered actuator driver (:mod:`palpate.drivers`:
    ``mock``, ``dynamixel``, ``baxter`` or one a plugin or script adds);
    the key of the same name holds its settings, typed by that driver's
    config class (e.g. ``dynamixel:`` is a
    :class:`~palpate.actuators.dynamixel_config.DynamixelConfig`).  Sections
    of other registered drivers may stand beside it: they are validated and
    kept, so overriding ``driver`` switches between prepared sections.

    Attributes
    ----------
    driver : str
        The registered name of the driver.
    sections : dict of str to config
        Every driver section given, by driver name (written inline in the file).
    """

    driver: str = field(metadata={"choices": drivers.registered_names("actuator")})
    sections: dict[str, Any] = sections_field(drivers.section_schemas("actuator"))

    def __post_init__(self) -> None:
        _check_selection("actuator", "driver", self.driver, self.sections)

    @property
    def settings(self) -> Any:
        """The section of the selected driver (None for a driver without settings)."""
        return self.sections.get(self.driver)

    @classmethod
    def of(cls, driver: str, settings: Any = None) -> ActuatorSection:
        """The section of one driver; ``settings`` default to its config class's defaults."""
        return cls(driver=driver, sections=_default_settings("actuator", driver) if settings is None
                   else {driver: settings})


@dataclass(frozen=True)
class CameraSection(Validated):
    """Which frame source films the object, and its settings (the ``camera`` mapping of a rig file).

    ``source`` names a registered camera driver (``synthetic``, ``opencv``
    or one a plugin adds) and the key of the same name holds its settings,
    typed by that driver's config class; every camera's settings have
    ``fps`` (Hz).  Sections of other cameras may stand beside it, as for
    :class:`ActuatorSection`.

    Attributes
    ----------
    source : str
        The registered name of the frame source.
    sections : dict of str to config
        Every camera section given, by name (written inline in the file).
    """

    source: str = field(default="synthetic", metadata={"choices": drivers.registered_names("camera")})
    sections: dict[str, Any] = sections_field(drivers.section_schemas("camera"))

    def __post_init__(self) -> None:
        _check_selection("camera", "source", self.source, self.sections)

    @property
    def settings(self) -> Any:
        """The section of the selected source."""
        return self.sections.get(self.source)

    @property
    def fps(self) -> float:
        """Nominal frame rate of the selected source in Hz."""
        return self.settings.fps

    @property
    def seed(self) -> int | None:
        """The seed of a simulated source's randomness (its settings' ``seed``), None for a real camera."""
        return getattr(self.settings, "seed", None)

    @classmethod
    def of(cls, source: str, settings: Any = None) -> CameraSection:
        """The section of one source; ``settings`` default to its config class's defaults."""
        return cls(source=source, sections=_default_settings("camera", source) if settings is None
                   else {source: settings})


@dataclass(frozen=True)
class ContactSettings(Validated):
    """Finding the object: close slowly until effort rises or the jaws stop."""

    start_opening_mm: float | None = None  # None = the limits' widest opening
    close_speed_mm_s: float = field(default=4.0, metadata={"gt": 0, "le": 100})
    rate_hz: float = field(default=100.0, metadata={"gt": 0, "le": 2000})
    effort_threshold: float = field(default=0.3, metadata={"gt": 0})  # device effort unit
    stall_window_s: float = field(default=0.2, metadata={"gt": 0, "le": MAX_WAIT_S})
    stall_tolerance_mm: float = field(default=0.02, metadata={"gt": 0})
    settle_s: float = field(default=0.2, metadata={"ge": 0, "le": MAX_WAIT_S})


#: stimulus families a window may play (:func:`palpate.actuators.stimulus_codes.waveform_from_settings`)
WINDOW_STIMULI = ("sine", "multisine", "prbs")


@dataclass(frozen=True)
class StimulusSettings(Validated):
    """The squeeze a window plays: the raised cosine (default) or a code (see :mod:`palpate.policy.loop.coded_window`).

    A code repeats every ``speed_matched_period_s(kind, T)`` s, ``T`` the
    window's sine period, so its peak speed is the sine's at the same
    amplitude and the ramp's amplitude ceiling and every limit hold as for
    the sine; ``window.cycles`` then counts repetitions.

    Attributes
    ----------
    kind : str
        ``sine``, ``multisine`` or ``prbs``.
    harmonics : tuple of int or None
        Multisine lines, harmonics of one repetition (None: the family's default, 1, 2, 3, 5, 7).
    order : int or None
        m-sequence register length, ``2**order - 1`` chips (None: the family's default, 4).
    seed : int
        Multisine phase search / m-sequence shift.
    """

    kind: str = field(default="sine", metadata={"choices": WINDOW_STIMULI})
    harmonics: tuple[int, ...] | None = field(default=None, metadata={"ge": 1, "le": 1000})
    order: int | None = field(default=None, metadata={"ge": 2, "le": 16})
    seed: int = field(default=0, metadata={"ge": 0})

    def __post_init__(self) -> None:
        if self.harmonics is not None and self.kind != "multisine":
            raise ValueError(f"harmonics: a setting of the multisine stimulus, not of {self.kind!r}")
        if self.harmonics is not None and (not self.harmonics or len(set(self.harmonics)) != len(self.harmonics)):
            raise ValueError(f"harmonics: give distinct harmonics, got {list(self.harmonics)}")
        if self.order is not None and self.kind != "prbs":
            raise ValueError(f"order: a setting of the prbs stimulus, not of {self.kind!r}")


@dataclass(frozen=True)
class WindowSettings(Validated):
    """One probing window: whole cycles of the squeeze (repetitions of a code), filmed."""

    cycles: int = field(default=4, metadata={"ge": 3, "le": 100})
    period_frames: float | None = field(default=15.0, metadata={"gt": 2, "le": 1000})  # bounds a window's frames
    period_s: float | None = field(default=None, metadata={"gt": 0, "le": 60})
    settle_s: float = field(default=0.3, metadata={"ge": 0, "le": MAX_WAIT_S})
    stimulus: StimulusSettings = field(default_factory=StimulusSettings)

    def __post_init__(self) -> None:
        if (self.period_frames is None) == (self.period_s is None):
            raise ValueError("give exactly one of window.period_frames and window.period_s")


@dataclass(frozen=True)
class RampSettings(Validated):
    """Gentle first: amplitude A and motion gain G, thresholds on E and SNR."""

    amplitude_start_mm: float = field(default=0.25, metadata={"gt": 0})
    amplitude_step_mm: float = field(default=1.15, metadata={"gt": 0})
    amplitude_max_mm: float = field(default=6.0, metadata={"gt": 0})
    gain_start: float = field(default=1.0, metadata={"ge": 1})
    gain_factor: float = field(default=4.0, metadata={"gt": 1})
    gain_max: float = field(default=16.0, metadata={"ge": 1})
    energy_threshold: float = field(default=0.02, metadata={"gt": 0})  # px^2/frame^2, amplified flow
    snr_threshold: float = field(default=1.0, metadata={"gt": 0})
    null_ratio: float = field(default=5.0, metadata={"ge": 1})  # E over the still reference's E
    saturation_scaling: float = field(default=0.6, metadata={"gt": 0, "lt": 1})
    clip_fraction: float = field(default=0.01, metadata={"gt": 0, "lt": 1})

    def __post_init__(self) -> None:
        if self.amplitude_start_mm > self.amplitude_max_mm:
            raise ValueError("amplitude_start_mm must not exceed amplitude_max_mm")
        if self.gain_start > self.gain_max:
            raise ValueError("gain_start must not exceed gain_max")


@dataclass(frozen=True)
class DamageSettings(Validated):
    """Signs of crushing or permanent set, checked during and between windows."""

    effort_tolerance: float = field(default=0.01, metadata={"ge": 0})  # effort noise, device unit
    rest_opening_drift_mm: float = field(default=0.05, metadata={"gt": 0})
    rest_effort_drop: float = field(default=0.5, metadata={"gt": 0, "le": 1})  # fraction of the first rest effort
    peak_effort_drop: float = field(default=0.3, metadata={"gt": 0, "le": 1})  # fraction of the previous cycle's peak
    confirm_readings: int = field(default=3, metadata={"ge": 1})  # a drop while pressing must last this many readings
    # a rest effort that fell after a window is read again after holding still this long: a relaxing
    # (viscoelastic) object recovers within a few relaxation times, a permanent set does not
    recovery_hold_s: float = field(default=1.0, metadata={"ge": 0, "le": MAX_WAIT_S})


@dataclass(frozen=True)
class ConvergenceSettings(Validated):
    """Stop early once nu and the normalized statistics are stable."""

    tolerance: float = field(default=0.04, metadata={"gt": 0})
    min_windows: int = field(default=2, metadata={"ge": 2})
    process_noise: float = field(default=1e-5, metadata={"ge": 0})  # variance per window
    measurement_noise: float = field(default=2.5e-4, metadata={"gt": 0})  # variance of one window


@dataclass(frozen=True)
class GripCheckSettings(Validated):
    """Proving the grasp: squeezes of growing depth up to ``proof_factor`` x the lifting effort."""

    enabled: bool = True
    proof_factor: float = field(default=3.0, metadata={"ge": 1, "le": 20})
    step_mm: float = field(default=1.0, metadata={"gt": 0})
    speed_mm_s: float = field(default=10.0, metadata={"gt": 0})
    hold_s: float = field(default=0.1, metadata={"ge": 0, "le": MAX_WAIT_S})
    rest_s: float = field(default=0.3, metadata={"ge": 0, "le": MAX_WAIT_S})


#: fewest camera frames (= setpoints, one per frame) a spectroscopy period may span: the lock-in of one
#: cycle needs its fundamental and second harmonic below the Nyquist rate with room to spare (> 4)
MIN_SPECTROSCOPY_PERIOD_FRAMES = 5.0


@dataclass(frozen=True)
class SpectroscopySettings(Validated):
    """The optional spectroscopy phase after "enough": whole-cycle squeezes at a few periods.

    The jaws first close slowly to a preload (``preload_fraction`` of the
    last accepted window's amplitude past contact) and rest there while the
    object relaxes; then, at each period in turn, they squeeze ``cycles``
    raised-cosine cycles of ``amplitude_fraction`` of that amplitude below
    the preload (clipped, at each period, to what the limits allow at that
    speed), filmed and traced like a window; the effort against the
    measured compression at that frequency gives one point of the frequency
    response (:mod:`palpate.policy.loop.spectroscopy`).  Last they open
    slowly back to contact, rest, and the rest is checked for a permanent set.

    Attributes
    ----------
    enabled : bool
        Off by default: runs without it are unchanged.
    periods_s : tuple of float
        Squeeze periods, s, in the order they are run (default: a decade,
        0.5 to 5 Hz).  Each must span at least
        :data:`MIN_SPECTROSCOPY_PERIOD_FRAMES` camera frames (checked with
        the rig's camera rate).
    cycles : int
        Whole cycles at each period; the first is left out of the lock-in
        (it starts from rest: a transient).
    amplitude_fraction : float
        Squeeze amplitude as a fraction of the last accepted window's.
    preload_fraction : float
        Depth past contact the squeezes start from, as a fraction of the
        last accepted window's amplitude.  A damped object recovers more
        slowly than the jaws open: squeezed from contact it leaves the jaws
        on every release (the effort falls to zero) and its stiffness reads
        low; from a preload it stays in contact.  ``preload_fraction +
        amplitude_fraction`` is at most 1: never deeper than the squeeze
        the windows proved harmless.
    move_speed_mm_s : float
        Speed of the moves to the preload and back to contact, mm/s.
    settle_s : float
        Rest at the preload before the first period and after each, and at
        contact at the end, s (the rest effort is checked for damage).
    visual : bool
        Also measure the visible strain per mm of squeeze from the frames
        filmed at each period (perception's lock-in displacement field).
    """

    enabled: bool = False
    periods_s: tuple[float, ...] = field(default=(2.0, 1.0, 0.5, 0.2), metadata={"gt": 0, "le": 60})
    cycles: int = field(default=3, metadata={"ge": 3, "le": 50})
    amplitude_fraction: float = field(default=0.25, metadata={"gt": 0, "le": 1})
    preload_fraction: float = field(default=0.75, metadata={"ge": 0, "lt": 1})
    move_speed_mm_s: float = field(default=5.0, metadata={"gt": 0, "le": 100})
    settle_s: float = field(default=0.5, metadata={"ge": 0, "le": MAX_WAIT_S})
    visual: bool = True

    def __post_init__(self) -> None:
        if not self.periods_s:
            raise ValueError("periods_s: give at least one period")
        if len(set(self.periods_s)) != len(self.periods_s):
            raise ValueError(f"periods_s: each period once, got {list(self.periods_s)}")
        if self.preload_fraction + self.amplitude_fraction > 1.0 + 1e-9:
            raise ValueError(f"preload_fraction + amplitude_fraction must be at most 1 (never deeper than the "
                             f"accepted window's squeeze), got {self.preload_fraction:g} + "
                             f"{self.amplitude_fraction:g}")


@dataclass(frozen=True)
class ProbeSettings(Validated):
    """Everything the probing loop needs besides the hardware."""

    contact: ContactSettings = field(default_factory=ContactSettings)
    window: WindowSettings = field(default_factory=WindowSettings)
    ramp: RampSettings = field(default_factory=RampSettings)
    damage: DamageSettings = field(default_factory=DamageSettings)
    convergence: ConvergenceSettings = field(default_factory=ConvergenceSettings)
    grip_check: GripCheckSettings = field(default_factory=GripCheckSettings)
    max_windows: int = field(default=6, metadata={"ge": 1, "le": 100})
    release_clearance_mm: float = field(default=10.0, metadata={"ge": 0})  # opening past contact when done
    spectroscopy: SpectroscopySettings = field(default_factory=SpectroscopySettings)


@dataclass(frozen=True)
class DecisionSettings(Validated):
    """Rules that turn the findings into a grasp decision (efforts in the device's unit)."""

    lift_effort: float = field(default=2.0, metadata={"gt": 0})
    max_closing_fraction: float = field(default=0.25, metadata={"gt": 0, "le": 1})  # of the object's width
    rigid_closing_mm: float = field(default=0.5, metadata={"ge": 0})  # without effort sensing
    fragile_margin: float = field(default=0.5, metadata={"gt": 0, "le": 1})


@dataclass(frozen=True)
class RigConfig(Validated):
    """One rig: gripper, limits, camera, clock, probing and decision settings."""

    name: str
    actuator: ActuatorSection
    limits: SafetyLimits
    camera: CameraSection = field(default_factory=lambda: CameraSection.of("synthetic"))
    clock: str = field(default="realtime", metadata={"choices": drivers.registered_names("clock")})
    probe: ProbeSettings = field(default_factory=ProbeSettings)
    decision: DecisionSettings = field(default_factory=DecisionSettings)
    analysis: AnalysisSettings = field(default_factory=lambda: DEFAULT_ANALYSIS)  # perception's shared preset
    model: str | None = None  # a classifier saved by palpate.perception.classification; relative to the config file

    def __post_init__(self) -> None:
        _check_effort_cap(self.actuator, self.limits)
        _check_spectroscopy(self.probe.spectroscopy, self.camera.fps)
        if self.limits.max_opening_mm is None and self.probe.contact.start_opening_mm is None:
            raise ValueError("probe.contact.start_opening_mm is needed when limits.max_opening_mm is null "
                             "(the contact search starts from one of them)")
        if drivers.get("clock", self.clock).time_base != "simulated":
            return
        for kind, key, name in (("actuator", "actuator.driver", self.actuator.driver),
                                ("camera", "camera.source", self.camera.source)):
            if drivers.get(kind, name).time_base == "real":
                able = [n for n in drivers.names(kind) if drivers.get(kind, n).time_base != "real"]
                raise ValueError(f"clock: {self.clock} needs {key} {' or '.join(able) or '(none)'} "
                                 f"({key} {name} runs in real time)")


def _check_spectroscopy(settings: SpectroscopySettings, fps: float) -> None:
    """An enabled spectroscopy phase's periods must each span enough camera frames (one setpoint a frame)."""
    if not settings.enabled:
        return
    short = [p for p in settings.periods_s if p * fps < MIN_SPECTROSCOPY_PERIOD_FRAMES]
    if short:
        raise FieldError("probe.spectroscopy.periods_s",
                         f"{', '.join(f'{p:g} s' for p in short)} at the camera's {fps:g} fps "
                         f"span{'s' if len(short) == 1 else ''} fewer than {MIN_SPECTROSCOPY_PERIOD_FRAMES:g} "
                         f"frames (shortest allowed {MIN_SPECTROSCOPY_PERIOD_FRAMES / fps:.3g} s)")


def _check_effort_cap(actuator: ActuatorSection, limits: SafetyLimits) -> None:
    """The selected driver's own effort cap must hold the jaws within ``limits.max_effort``.

    The cap is what the driver config says (its ``effort_cap``: Goal Current
    of a Dynamixel, moving/holding force of a Baxter gripper, the mock's
    stall force); a driver whose config says nothing is not checked (the
    guard still trips above ``max_effort`` plus its margin).

    Raises
    ------
    FieldError
        At the ``limits`` key, naming both keys and both values, when the cap
        is above ``max_effort``, in another unit, or absent in the configured mode.
    """
    cap = getattr(actuator.settings, "effort_cap", None)
    if not isinstance(cap, EffortCap):
        return
    problem = effort_cap_problem(cap, limits, section=f"actuator.{actuator.driver}")
    if problem is not None:
        raise FieldError("limits", problem)


def default_rig_path() -> Path:
    """The shipped mock rig, ``palpate/configs/rigs/mock.yaml``."""
    from importlib import resources

    return Path(str(resources.files("palpate.configs") / "rigs" / "mock.yaml"))


def load_rig_config(path: str | Path | None = None, overrides: typing.Iterable[str] = ()) -> RigConfig:
    """Load and validate a rig file (default: the shipped mock rig)."""
    return load_config(default_rig_path() if path is None else path, RigConfig, overrides)


def parse_rig_config(text: str, *, source: str = "<string>", overrides: typing.Iterable[str] = ()) -> RigConfig:
    """Validate a rig document given as text."""
    return parse_config(text, RigConfig, source=source, overrides=overrides)



# --------------------------------------------------------------------------- building a rig


@dataclass
class Rig:
    """A built rig: the guarded gripper, the camera and the clock they share.

    Attributes
    ----------
    config : RigConfig
        What it was built from.
    actuator : GuardedActuator
        The driver wrapped by the safety limits; every command goes through it.
    camera : FrameSource
        The frame source (not yet opened).
    clock : Clock
        The time base of the gripper, the camera and the loop.
    world : World or None
        The simulated object the simulated devices share, when one was
        made or given (truth for tests).
    """

    config: RigConfig
    actuator: GuardedActuator
    camera: FrameSource
    clock: Clock
    world: Any = None

    def close(self, *, opening_mm: float | None = None) -> list[str]:
        """Bring the gripper to its safe state, then release the camera (see :func:`release_safely`).

        Returns
        -------
        list of str
            One line per step that failed (empty when all went well); each
            failure is also logged as an error.
        """
        return release_safely(self.actuator, [("camera", self.camera)], opening_mm=opening_mm,
                              log_as=f"rig {self.config.name}")

    def camera_info(self) -> dict[str, Any]:
        """What the camera reports about its settings, for the run's start record (see :func:`camera_record`)."""
        return camera_record(self.camera, self.config.camera.source)


def camera_record(camera: FrameSource, source: str | None = None) -> dict[str, Any]:
    """The camera's part of a run's device info: each setting asked for and what the camera reported back.

    A source that can say (:class:`~palpate.sensing.base.ReportsSettings`:
    the OpenCV camera, the synthetic camera) gives its
    :class:`~palpate.sensing.base.CameraReport` (``settings`` by name with
    ``requested``, ``reported`` and ``status``, and the ``refused`` ones
    listed); it is read back now, so call it once the camera is open.  Any
    other source gives its driver name, class and nominal rate.

    Parameters
    ----------
    camera : FrameSource
    source : str, optional
        The rig's ``camera.source`` (recorded when the camera cannot say).

    Returns
    -------
    dict
        Plain values (JSON-ready but for NaN, which the run writer turns into null).
    """
    if isinstance(camera, ReportsSettings):
        try:
            return camera.camera_report().to_plain()
        except SourceError as exc:  # not opened yet: said in the record, not hidden
            _log.warning("camera report failed: %s", exc)
            return {"source": source, "class": type(camera).__qualname__, "report_error": str(exc)}
    return {"source": source, "class": type(camera).__qualname__, "fps": float(getattr(camera, "fps", float("nan")))}


def release_safely(
    actuator: GuardedActuator,
    devices: Sequence[tuple[str, Any]] = (),
    *,
    opening_mm: float | None = None,
    log_as: str = "rig",
) -> list[str]:
    """Safe state of a gripper and release of the devices around it, in order; every step is tried.

    The gripper opens to ``max(opening_mm, contact)`` (or its last command
    when neither is known) at the permitted speed if it is enabled and was
    ever commanded, then torque goes off and the driver closes; then each
    device's ``close()`` is called in the order given, whatever failed before.

    Parameters
    ----------
    actuator : GuardedActuator
    devices : sequence of (name, device)
        Sensors to close after the gripper (a camera, a tactile pad, ...).
    opening_mm : float, optional
        Opening to release to, mm.
    log_as : str
        Prefix of the logged failures.

    Returns
    -------
    list of str
        One line per step that failed, e.g. ``"camera: close failed: ..."``.
    """
    steps: list[tuple[str, Callable[[], object]]] = []
    if actuator.lifecycle is Lifecycle.ENABLED and actuator.last_command_mm is not None:
        steps.append((f"{actuator.name}: safe open", lambda: actuator.safe_open(opening_mm)))
    steps.append((f"{actuator.name}: close", actuator.close))
    steps.extend((f"{name}: close", device.close) for name, device in devices)
    problems: list[str] = []
    for what, step in steps:
        try:
            step()
        except Exception as exc:  # noqa: BLE001 - every device must still be released
            problems.append(f"{what} failed: {exc}")
    for line in problems:
        _log.error("%s: %s", log_as, line)
    return problems


def build_clock(kind: str) -> Clock:
    """The registered clock ``kind`` (``realtime``: :class:`palpate.clock.ElapsedClock`; ``simulated``: simulated time)."""
    return drivers.build("clock", kind, None, drivers.BuildContext())


def build_rig(
    cfg: RigConfig,
    *,
    actuator: Actuator | None = None,
    camera: FrameSource | None = None,
    clock: Clock | None = None,
    world: Any = None,
) -> Rig:
    """Build the rig a config describes, each device by its registered driver (:mod:`palpate.drivers`).

    The clock comes first (``cfg.clock``), then the gripper
    (``actuator.driver``, wrapped in the safety limits), then the camera
    (``camera.source``); the builders share one
    :class:`~palpate.drivers.BuildContext` (the clock, and objects such as
    the simulated world of the mock gripper and the synthetic camera).
    Nothing is connected or opened yet.

    Parameters
    ----------
    cfg : RigConfig
    actuator : Actuator, optional
        A driver object to use instead of the configured one (your own
        gripper class): the limits still wrap it, and the run records
        carry what its ``connect()`` reports.
    camera : FrameSource, optional
        A frame source to use instead of the configured one.
    clock : Clock, optional
        Shared time base (default: the registered clock ``cfg.clock``).
    world : object, optional
        The simulated world the simulated devices share (default: made from
        ``camera.synthetic`` by the first that needs it); an emulated device
        coupled to a world passes the same one here so the camera films what
        the device squeezes.

    Raises
    ------
    UnknownDriverError
        A driver name no longer registered.
    MissingExtraError
        A driver's SDK is not installed (names the ``pip install palpate[...]``).
    ConfigError, ValueError
        For a combination the config validation cannot see (e.g. a mock
        driver without a simulated world, an object not in the catalogue).
    ActuatorError
        When the limits do not fit the driver (effort units differ).
    """
    context = drivers.BuildContext(rig=cfg, shared={} if world is None else {drivers.SHARED_WORLD: world})
    context.clock = drivers.build("clock", cfg.clock, None, context) if clock is None else clock
    if actuator is None:
        actuator = drivers.build("actuator", cfg.actuator.driver, cfg.actuator.settings, context)
        actuator_name = cfg.actuator.driver
    else:
        actuator_name = f"{type(actuator).__qualname__} (given)"
    guard = GuardedActuator(actuator, cfg.limits, context.clock)
    if camera is None:
        camera = drivers.build("camera", cfg.camera.source, cfg.camera.settings, context)
        camera_name = cfg.camera.source
    else:
        camera_name = f"{type(camera).__qualname__} (given)"
    _log.info("rig %s: driver %s, camera %s, clock %s", cfg.name, actuator_name, camera_name, cfg.clock)
    return Rig(config=cfg, actuator=guard, camera=camera, clock=context.clock,
               world=context.shared.get(drivers.SHARED_WORLD))

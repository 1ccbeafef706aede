"""Settings of a Dynamixel jaw gripper, without the SDK: the ``actuator.dynamixel`` rig section.

:class:`DynamixelConfig` is the schema of the rig file's section and
:data:`DRIVER` the registry entry of ``actuator.driver: dynamixel``; neither
imports ``dynamixel_sdk`` or ``serial``: they are imported when the driver
is built (:func:`palpate.actuators.dynamixel.build_driver`), and a missing
SDK is then reported as ``pip install palpate[dynamixel]``.

Units: opening in mm (larger is more open), current in mA, time in s;
effort in mA of motor current, or in N once ``effort_n_per_ma`` calibrates it
(:attr:`DynamixelConfig.effort_unit` says which).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Literal

from palpate.actuators.jaw_map import JawMap, OpeningMap, map_problem
from palpate.actuators.limits import EffortCap
from palpate.config import FieldError, Validated
from palpate.drivers import DriverSpec

__all__ = ["SDK_BAUD_RATES", "WATCHDOG_UNIT_S", "WATCHDOG_MAX_S", "DEVICE_EFFORT_UNIT", "CalibrationRecord",
           "DynamixelConfig", "TickConversion", "DRIVER"]

#: the unit of the servo's own effort reading (Present Current, converted by the model's mA per unit)
DEVICE_EFFORT_UNIT = "mA"

#: the Bus Watchdog's time unit and longest timeout in s (1..127 units of 20 ms; the same numbers as
#: palpate.actuators.dynamixel_tables, repeated here so that this module stays free of the driver)
WATCHDOG_UNIT_S = 0.020
WATCHDOG_MAX_S = 127 * WATCHDOG_UNIT_S
#: the loop must send at least this many packets per watchdog timeout ("well inside" it)
WATCHDOG_FEEDS_PER_TIMEOUT = 4

#: the only baud rates ``dynamixel_sdk.PortHandler`` accepts
SDK_BAUD_RATES = (
    9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
    1_000_000, 1_152_000, 2_000_000, 2_500_000, 3_000_000, 3_500_000, 4_000_000,
)


@dataclass(frozen=True)
class CalibrationRecord(Validated):
    """What ``palpate calibrate`` measured, kept in the calibrated rig file (the driver does not use it).

    Attributes
    ----------
    date : str
        When, ISO 8601 in UTC (``2026-12-19T21:40:00Z``).
    source : str
        The rig file that was calibrated.
    servo : str
        Model and firmware of the servo(s) measured.
    closed_stop : str
        How the closed stop was found: ``"hand"`` (torque off, jaws moved by
        hand) or ``"auto"`` (closed under a low current until they stalled).
    points : tuple of (ticks, mm)
        The measured points of the opening map (stops included).
    reference : str or None
        The effort reference, in words (``"spring 2.5 N/mm"``, ``"weight 0.5 kg"``,
        ``"force gauge"``); None when effort was not calibrated.
    effort_points : tuple of (mA, N)
        Measured squeezing current and reference force of each effort point.
    effort_rms_n : float or None
        Root mean square residual of the effort fit, N.
    """

    date: str
    source: str = ""
    servo: str = ""
    closed_stop: Literal["hand", "auto"] = "hand"
    points: tuple[tuple[float, float], ...] = ()
    reference: str | None = None
    effort_points: tuple[tuple[float, float], ...] = ()
    effort_rms_n: float | None = field(default=None, metadata={"ge": 0})


@dataclass(frozen=True)
class DynamixelConfig(Validated):
    """Settings of one Dynamixel gripper (the ``actuator.dynamixel`` rig section).

    The jaw calibration is two points (``ticks_closed`` at ``closed_mm``
    and ``ticks_open`` at ``open_mm``), a line (``opening = offset_mm +
    mm_per_tick * ticks``) -- both linear -- or ``opening_map``, several
    measured ``[ticks, mm]`` points (strictly monotone) interpolated
    monotonically both ways (``opening_map_interpolation``: ``pchip``, the
    default, or ``linear``; see :class:`~palpate.actuators.jaw_map.JawMap`),
    as ``palpate calibrate`` writes it for a linkage that is not linear.

    Effort: the driver reports motor current in mA, unless
    ``effort_n_per_ma`` calibrates it against a reference force: then
    ``effort_N = effort_offset_n + effort_n_per_ma * current_mA`` and the
    effort unit (of the state, the effort cap, and so of the rig's limits,
    thresholds and lifting effort) is N (:attr:`effort_unit`).
    ``calibration`` is the record of what ``palpate calibrate`` measured
    (date, points, reference); the driver does not use it.  The opening window
    (min, max in mm) becomes the servos' Min/Max Position Limit and is also
    enforced in software: a command outside it raises ``LimitError``.

    With several ``ids`` (e.g. one servo per finger) every servo gets the
    same calibration (mirror a finger with the servo's Drive Mode), the
    goal goes to all of them in one sync write, and the reported opening
    and current are their means.

    ``bus_watchdog_s`` is the servo's own fail-safe (control-table item
    "Bus Watchdog"): armed while torque is on, it stops the servo when no
    instruction packet arrived for that long (the host died, hung or lost
    the cable); the servo then holds where it stopped, with torque on, and
    refuses new goals until the driver clears it (:meth:`recover`).  It
    takes 0.02 .. 2.54 s (rounded up to 20 ms units); ``None`` leaves it
    off.  With ``watchdog_keepalive`` the driver itself sends a short read
    whenever the bus has been quiet for a quarter of the timeout (while the
    loop analyses a window, say), so the watchdog fires only when the
    process is gone, not when the loop merely pauses.  Models without the
    item (the old-firmware RH-P12-RN, an XM430 below firmware 38) run
    without it, with a warning at enable.
    """

    port: str
    opening_window_mm: tuple[float, float]
    current_limit_ma: float = field(metadata={"gt": 0})
    ids: tuple[int, ...] = (1,)
    baud: int = 57600
    protocol: float = 2.0
    model: str | None = None  # expected model, e.g. "XM430-W350" or "RH-P12-RN" (either firmware); None = any
    ticks_closed: int | None = None
    ticks_open: int | None = None
    closed_mm: float = 0.0
    open_mm: float | None = None
    mm_per_tick: float | None = None
    offset_mm: float | None = None
    goal_current_ma: float | None = field(default=None, metadata={"gt": 0})
    operating_mode: Literal[3, 5] = 5
    retries: int = field(default=2, metadata={"ge": 0, "le": 10})
    reboot_timeout_s: float = field(default=1.0, metadata={"gt": 0, "le": 30})
    bus_watchdog_s: float | None = field(default=1.0, metadata={"ge": WATCHDOG_UNIT_S, "le": WATCHDOG_MAX_S})
    watchdog_keepalive: bool = True
    opening_map: tuple[tuple[float, float], ...] | None = None  # [[ticks, mm], ...], strictly monotone
    opening_map_interpolation: Literal["pchip", "linear"] = "pchip"
    effort_n_per_ma: float | None = field(default=None, metadata={"gt": 0})
    effort_offset_n: float = 0.0
    calibration: CalibrationRecord | None = None
    name: str = "dynamixel"

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("port must name a serial device, e.g. /dev/ttyUSB0")
        if self.baud not in SDK_BAUD_RATES:
            raise ValueError(f"baud {self.baud} is not one the SDK accepts: {', '.join(map(str, SDK_BAUD_RATES))}")
        if self.protocol != 2.0:
            raise ValueError(f"protocol must be 2.0, got {self.protocol}")
        if not self.ids or len(set(self.ids)) != len(self.ids) or not all(0 <= i <= 252 for i in self.ids):
            raise ValueError(f"ids must be distinct servo IDs within 0..252, got {list(self.ids)}")
        low, high = self.opening_window_mm
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(f"opening_window_mm must be (min, max) with min < max, got {self.opening_window_mm}")
        if self.goal_current_ma is not None and self.goal_current_ma > self.current_limit_ma:
            raise ValueError("goal_current_ma must not exceed current_limit_ma")
        if self.effort_n_per_ma is None and self.effort_offset_n != 0.0:
            raise FieldError("effort_offset_n", "needs effort_n_per_ma (the offset belongs to an effort calibration)")
        self.conversion()  # validates the calibration

    @property
    def bus_watchdog_units(self) -> int:
        """The Bus Watchdog value to write while torque is on (20 ms units, 1..127); 0 = not armed."""
        if self.bus_watchdog_s is None:
            return 0
        return min(127, max(1, math.ceil(self.bus_watchdog_s / WATCHDOG_UNIT_S - 1e-6)))

    @property
    def keepalive_interval_s(self) -> float | None:
        """Bus silence in s after which the driver feeds the watchdog itself (None: it never does)."""
        if not self.bus_watchdog_units or not self.watchdog_keepalive:
            return None
        return self.bus_watchdog_units * WATCHDOG_UNIT_S / WATCHDOG_FEEDS_PER_TIMEOUT

    def check_feed_rate(self, rate_hz: float, what: str = "the loop") -> None:
        """Raise ValueError unless commands at ``rate_hz`` feed the Bus Watchdog well inside its timeout.

        "Well inside" is at least :data:`WATCHDOG_FEEDS_PER_TIMEOUT` packets per timeout.
        """
        if not self.bus_watchdog_units:
            return
        timeout_s = self.bus_watchdog_units * WATCHDOG_UNIT_S
        if not rate_hz > 0 or 1.0 / rate_hz > timeout_s / WATCHDOG_FEEDS_PER_TIMEOUT:
            raise ValueError(
                f"{what} commands at {rate_hz:g} Hz, too slow for bus_watchdog_s {timeout_s:g}: it needs at least "
                f"{WATCHDOG_FEEDS_PER_TIMEOUT / timeout_s:g} Hz (a packet every {timeout_s / WATCHDOG_FEEDS_PER_TIMEOUT:g} s); "
                "raise the rate or bus_watchdog_s"
            )

    @property
    def effort_unit(self) -> str:
        """The unit the driver reports effort in: ``"N"`` with ``effort_n_per_ma``, else ``"mA"``."""
        return DEVICE_EFFORT_UNIT if self.effort_n_per_ma is None else "N"

    def effort_from_ma(self, current_ma: float) -> float:
        """An effort in :attr:`effort_unit` from a squeezing current in mA."""
        if self.effort_n_per_ma is None:
            return current_ma
        return self.effort_offset_n + self.effort_n_per_ma * current_ma

    def effort_to_ma(self, effort: float) -> float:
        """The squeezing current in mA of an effort in :attr:`effort_unit` (inverse of :meth:`effort_from_ma`)."""
        if self.effort_n_per_ma is None:
            return effort
        return (effort - self.effort_offset_n) / self.effort_n_per_ma

    @property
    def effort_cap(self) -> EffortCap:
        """The effort the servo holds the squeeze to, in :attr:`effort_unit` (mA, or N once calibrated).

        In current-based position mode (5) that is Goal Current
        (``goal_current_ma``, or ``current_limit_ma`` when unset, as the driver
        writes it), converted by the effort calibration when there is one;
        position mode (3) does not limit the current, so there is no cap.
        """
        unit = self.effort_unit
        via = "" if self.effort_n_per_ma is None else " (in N through effort_n_per_ma)"
        if self.operating_mode == 5:
            if self.goal_current_ma is not None:
                return EffortCap(self.effort_from_ma(self.goal_current_ma), unit, "goal_current_ma",
                                 f"Goal Current in current-based position mode{via}")
            return EffortCap(self.effort_from_ma(self.current_limit_ma), unit, "current_limit_ma",
                             f"Goal Current (= Current Limit) in current-based position mode{via}")
        return EffortCap(None, unit, "operating_mode", "position control mode (3) does not limit the current")

    def conversion(self) -> OpeningMap:
        """The tick <-> mm map this config describes (:class:`TickConversion` or :class:`JawMap`)."""
        return self._opening_map

    @functools.cached_property
    def _opening_map(self) -> OpeningMap:
        two_point = (self.ticks_closed, self.ticks_open, self.open_mm)
        line = (self.mm_per_tick, self.offset_mm)
        if self.opening_map is not None:
            if any(v is not None for v in two_point + line):
                raise FieldError("opening_map", "give opening_map alone, without ticks_closed, ticks_open, open_mm, "
                                 "mm_per_tick or offset_mm")
            problem = map_problem(self.opening_map)
            if problem is not None:
                raise FieldError("opening_map", problem)
            return JawMap(self.opening_map, self.opening_map_interpolation)
        if all(v is not None for v in two_point) and all(v is None for v in line):
            if self.ticks_closed == self.ticks_open or self.open_mm == self.closed_mm:  # type: ignore[comparison-overlap]
                raise ValueError("ticks_closed/ticks_open and closed_mm/open_mm must differ")
            mm_per_tick = (self.open_mm - self.closed_mm) / (self.ticks_open - self.ticks_closed)  # type: ignore[operator]
            return TickConversion(mm_per_tick, self.closed_mm - mm_per_tick * self.ticks_closed)  # type: ignore[operator]
        if all(v is not None for v in line) and all(v is None for v in two_point):
            if self.mm_per_tick == 0:
                raise ValueError("mm_per_tick must not be 0")
            return TickConversion(self.mm_per_tick, self.offset_mm)  # type: ignore[arg-type]
        raise ValueError("give either ticks_closed, ticks_open and open_mm, or mm_per_tick and offset_mm, "
                         "or opening_map")


@dataclass(frozen=True)
class TickConversion(Validated):
    """Linear jaw calibration: ``opening_mm = offset_mm + mm_per_tick * ticks``."""

    mm_per_tick: float
    offset_mm: float

    @property
    def closing_sign(self) -> int:
        """+1 when closing the jaws increases the ticks."""
        return 1 if self.mm_per_tick < 0 else -1

    def to_mm(self, ticks: float) -> float:
        return self.offset_mm + self.mm_per_tick * ticks

    def to_ticks(self, opening_mm: float) -> float:
        return (opening_mm - self.offset_mm) / self.mm_per_tick


#: registry entry of ``actuator.driver: dynamixel`` (entry point ``palpate.drivers``)
DRIVER = DriverSpec(
    "dynamixel", "actuator", build="palpate.actuators.dynamixel:build_driver", config=DynamixelConfig,
    extra="dynamixel", summary="Dynamixel servo gripper (Protocol 2.0) through dynamixel_sdk",
)

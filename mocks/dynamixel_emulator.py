"""Emulated Dynamixel servos on a POSIX pseudo-terminal, answering Protocol 2.0.

:class:`DynamixelEmulator` opens a pty pair (``os.openpty``), puts the slave
in raw mode and runs one thread that reads instruction packets from the
master side and writes status packets back, so the real ``dynamixel_sdk``
(or ``palpate find-port``) can open :attr:`DynamixelEmulator.port` like a
USB serial adapter.  It answers ping, broadcast ping, read, write, reg
write / action, sync read / write, bulk read / write, reboot, factory
reset and clear, only at the baud rate the servo is set to (read back from
the pty's termios settings).  Fast sync/bulk read (0x8A, 0x9A) are not
emulated: a unicast gets an instruction error, a broadcast no answer.

Each :class:`EmulatedServo` holds a control table from
:mod:`palpate.actuators.dynamixel_tables`, refuses EEPROM writes while its
torque is on (access error), checks ranges and limits, and runs a simple
motor model: goal position tracked with a first-order lag and a speed
limit, force limited by the current limit.  Coupled to a world (anything
with ``update(jaw_opening_mm, t)`` and ``force_n()``, e.g.
:class:`palpate.mocks.world.World`) through :class:`JawMechanics`, the
present current rises on contact (``current = force / newton_per_ma``).

Bus Watchdog: each servo notes the time of the last valid instruction
packet addressed to it (its ID or broadcast).  With Bus Watchdog at 1..127
and torque on, once that gap exceeds value x 20 ms the servo does what the
e-manual describes (see :mod:`palpate.actuators.dynamixel_tables`): it
stops (Goal Position := present position, no further motion), Bus Watchdog
reads -1 (0xFF), torque stays on, and writes to Goal PWM / Current /
Velocity / Position get a Data Range Error until 0 is written to Bus
Watchdog.  (Emulator choices where the manual is silent: only 0 clears an
expiry, another value then is a Data Range Error; a reboot clears it with
the rest of RAM.)  Without a simulated clock the motor model and the
watchdog run in real time on the emulator's thread, also when no packet
arrives (a host that died).

Jaws: :class:`JawMechanics` may have hard stops at its closed and open
ticks (the motor stalls on them and its current rises to Goal Current) and a
non-linear linkage (``bend``), the truth a calibration must recover;
:meth:`DynamixelEmulator.move_by_hand` moves the jaws with torque off and
:meth:`DynamixelEmulator.true_opening_mm` is what calipers would read.

Fault knobs: :attr:`DynamixelEmulator.no_reply` (instructions are executed,
status packets are lost), :attr:`DynamixelEmulator.corrupt_crc` (status
packets with a wrong CRC) and :attr:`DynamixelEmulator.corrupt_next_replies`
(only the next N), :attr:`DynamixelEmulator.late_next_replies` (the next N answers come
``late_reply_s`` late), :attr:`DynamixelEmulator.garble_next_requests` (the next
N instruction packets arrive with a bad CRC: the servo answers a CRC error
and ignores them), :meth:`EmulatedServo.raise_hardware_error`
(Hardware Error Status bits and the alert bit, torque shut off per the
Shutdown register, cleared only by reboot),
:meth:`EmulatedServo.expire_bus_watchdog` (an expiry now) and
:meth:`DynamixelEmulator.vanish` (the port disappears; the servos go on,
so their watchdogs still fire).
"""

from __future__ import annotations

import logging
import math
import os
import select
import termios
import contextlib
import threading
import tty
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from palpate.config import Validated
from palpate.actuators.base import Clock, MonotonicClock
from palpate.actuators.dynamixel_tables import (
    ALERT_BIT,
    BAUD_RATE_CODES,
    BUS_WATCHDOG_EXPIRED,
    BUS_WATCHDOG_GOAL_ITEMS,
    BUS_WATCHDOG_MAX_UNITS,
    BUS_WATCHDOG_UNIT_S,
    SIGNED_ITEMS,
    ModelSpec,
    model_spec,
    to_signed,
)
from palpate.mocks.dynamixel_protocol import (
    BROADCAST_ID,
    Instruction,
    Packet,
    PacketReader,
    build_status,
    from_le,
    le_bytes,
)

__all__ = [
    "WorldLike",
    "JawMechanics",
    "MotorModel",
    "EmulatedServo",
    "DynamixelEmulator",
    "ERR_RESULT_FAIL",
    "ERR_INSTRUCTION",
    "ERR_CRC",
    "ERR_DATA_RANGE",
    "ERR_DATA_LENGTH",
    "ERR_DATA_LIMIT",
    "ERR_ACCESS",
]

_log = logging.getLogger(__name__)

#: a goal this many ticks beyond a hard stop counts as pushing on it (a goal on the stop itself does not)
STOP_PUSH_TICKS = 2.0

ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7

_CLEAR_MULTI_TURN = bytes([0x01, 0x44, 0x58, 0x4C, 0x22])

#: items a host may not write
_READ_ONLY = frozenset(
    {
        "Model Number",
        "Model Information",
        "Firmware Version",
        "Registered Instruction",
        "Hardware Error Status",
        "Realtime Tick",
        "Moving",
        "Moving Status",
        "Present PWM",
        "Present Current",
        "Present Velocity",
        "Present Position",
        "Velocity Trajectory",
        "Position Trajectory",
        "Present Input Voltage",
        "Present Temperature",
    }
)

#: factory values (e-manual defaults where known; emulator choices otherwise)
_COMMON_DEFAULTS = {
    "ID": 1,
    "Baud Rate": 1,  # 57600 bit/s
    "Return Delay Time": 250,
    "Operating Mode": 3,
    "Temperature Limit": 80,
    "Shutdown": 0b110100,  # overheating, electrical shock, overload
    "Status Return Level": 2,
    "Present Temperature": 36,
    "Moving Threshold": 10,
}
_FAMILY_DEFAULTS = {
    "XM430": {"Max Voltage Limit": 160, "Min Voltage Limit": 95, "Present Input Voltage": 119},
    "XL330": {"Max Voltage Limit": 70, "Min Voltage Limit": 35, "Present Input Voltage": 50},
    "RH-P12-RN": {"Operating Mode": 5, "Max Voltage Limit": 300, "Min Voltage Limit": 150,
                  "Present Input Voltage": 240},
}
_FIRMWARE = {1020: 48, 1030: 38, 1200: 52, 1190: 52, 35074: 22, 35073: 20}


class WorldLike(Protocol):
    """What the emulator needs of the simulated world (``palpate.mocks.world.World``)."""

    def update(self, jaw_opening_mm: float, t: float) -> None: ...

    def force_n(self) -> float: ...


@dataclass(frozen=True)
class JawMechanics(Validated):
    """The emulated gripper's linkage: servo ticks <-> jaw opening in mm.

    Attributes
    ----------
    ticks_closed, ticks_open : int
        Present Position (ticks) with the jaws closed and fully open.
    closed_mm, open_mm : float
        Jaw opening in mm at those two positions.
    stops : bool
        Whether ``ticks_closed`` and ``ticks_open`` are hard stops: the horn
        cannot pass them (nor be moved past them by hand), and a goal beyond
        a stop leaves the motor pushing on it with all the current it may
        draw (Present Current rises to Goal Current), as a real gripper
        stalls on its closed stop.  Default False (the old, stop-less jaw).
    bend : float
        Non-linearity of the linkage, ``-1 < bend < 1`` (0: linear).  With
        ``f = (ticks - ticks_closed) / (ticks_open - ticks_closed)`` the
        opening is ``closed_mm + (open_mm - closed_mm) * (f + bend * f * (1 - f))``,
        monotone in ticks (straight beyond the two positions, with the end
        slopes); mid-stroke it is ``bend / 4`` of the stroke off the line.
    """

    ticks_closed: int
    ticks_open: int
    closed_mm: float = 0.0
    open_mm: float = 80.0
    stops: bool = False
    bend: float = field(default=0.0, metadata={"gt": -1.0, "lt": 1.0})

    @property
    def closing_sign(self) -> int:
        """+1 when closing increases the ticks, -1 otherwise."""
        return 1 if self.ticks_closed > self.ticks_open else -1

    @property
    def travel(self) -> tuple[float, float] | None:
        """(lowest, highest) ticks the horn can reach with hard stops; None without them."""
        if not self.stops:
            return None
        return float(min(self.ticks_closed, self.ticks_open)), float(max(self.ticks_closed, self.ticks_open))

    def opening_mm(self, ticks: float) -> float:
        """Jaw opening in mm at a horn position in ticks (the truth calipers would measure)."""
        frac = (ticks - self.ticks_closed) / (self.ticks_open - self.ticks_closed)
        if frac < 0.0:  # beyond the stops the linkage goes on straight (monotone everywhere)
            shaped = (1.0 + self.bend) * frac
        elif frac > 1.0:
            shaped = 1.0 + (1.0 - self.bend) * (frac - 1.0)
        else:
            shaped = frac + self.bend * frac * (1.0 - frac)
        return self.closed_mm + shaped * (self.open_mm - self.closed_mm)

    def ticks_at(self, opening_mm: float) -> float:
        """Horn position in ticks (float) at which the jaws open ``opening_mm`` (inverse of :meth:`opening_mm`)."""
        shaped = (opening_mm - self.closed_mm) / (self.open_mm - self.closed_mm)
        if self.bend == 0.0:
            frac = shaped
        elif shaped < 0.0:
            frac = shaped / (1.0 + self.bend)
        elif shaped > 1.0:
            frac = 1.0 + (shaped - 1.0) / (1.0 - self.bend)
        else:  # bend*f^2 - (1 + bend)*f + shaped = 0, the root that is 0 at shaped = 0
            b = 1.0 + self.bend
            frac = (b - math.sqrt(b * b - 4.0 * self.bend * shaped)) / (2.0 * self.bend)
        return self.ticks_closed + frac * (self.ticks_open - self.ticks_closed)


@dataclass(frozen=True)
class MotorModel(Validated):
    """A servo's mechanics in its emulated gripper.

    Attributes
    ----------
    time_constant_s : float
        First-order lag of position tracking.
    max_speed_ticks_s : float
        Speed limit of the horn in ticks/s.
    newton_per_ma : float
        Jaw force per mA of motor current (torque constant over lever arm).
    """

    time_constant_s: float = field(default=0.02, metadata={"gt": 0})
    max_speed_ticks_s: float = field(default=6000.0, metadata={"gt": 0})
    newton_per_ma: float = field(default=0.01, metadata={"gt": 0})


class EmulatedServo:
    """One servo: a control table, access rules and a motor model.

    Parameters
    ----------
    dxl_id : int
        Servo ID (0..252).
    model_number : int
        One of :data:`palpate.actuators.dynamixel_tables.MODELS`.
    firmware : int, optional
        Firmware Version; a per-model default when omitted.
    values : dict, optional
        Initial control table values by item name (raw, signed allowed),
        e.g. ``{"Present Position": 166}``.
    motor : MotorModel, optional
        Mechanics of the emulated motor.
    """

    def __init__(
        self,
        dxl_id: int,
        model_number: int,
        *,
        firmware: int | None = None,
        values: dict[str, int] | None = None,
        motor: MotorModel | None = None,
    ) -> None:
        self.spec: ModelSpec = model_spec(model_number)
        self.motor = motor or MotorModel()
        size = max(address + width for address, width in self.spec.table.values())
        self._memory = bytearray(size)
        self._lock = threading.RLock()
        self._registered: tuple[int, bytes] | None = None
        self._factory: dict[str, int] = self._factory_values(dxl_id, model_number, firmware)
        self._factory.update(values or {})
        self._position = 0.0
        self._load(self._factory)
        self.reboot_count = 0
        #: time (emulator clock, s) of the last valid instruction packet addressed to this servo
        self.last_packet_t: float | None = None
        #: Bus Watchdog expiries so far, and the time of the last (emulator clock, s; None before any)
        self.watchdog_expiries = 0
        self.watchdog_expired_t: float | None = None

    # -- table access (host side and test side) --------------------------------
    def _factory_values(self, dxl_id: int, model_number: int, firmware: int | None) -> dict[str, int]:
        spec = self.spec
        low, high = spec.position_range
        values = dict(_COMMON_DEFAULTS)
        for family, extra in _FAMILY_DEFAULTS.items():
            if spec.name.startswith(family):
                values.update(extra)
        values.update(
            {
                "ID": dxl_id,
                "Model Number": model_number,
                "Firmware Version": _FIRMWARE.get(model_number, 1) if firmware is None else firmware,
                "Current Limit": spec.current_limit_max,
                "Max Position Limit": high,
                "Min Position Limit": low,
                "Present Position": (low + high) // 2,
            }
        )
        return {k: v for k, v in values.items() if k in spec.table}

    def _load(self, values: dict[str, int]) -> None:
        for name, value in values.items():
            self.set(name, value)
        self._position = float(self.get("Present Position"))
        self.set("Goal Position", int(self._position))

    @property
    def id(self) -> int:
        return self.get("ID")

    def get(self, name: str) -> int:
        """Value of item ``name`` (signed for signed items)."""
        address, size = self.spec.item(name)
        with self._lock:
            raw = from_le(self._memory[address : address + size])
        return to_signed(raw, size) if name in SIGNED_ITEMS else raw

    def set(self, name: str, value: int) -> None:
        """Set item ``name`` directly (test side: no access rules; moves the motor for Present Position)."""
        with self._lock:
            self._store(name, value)
            if name == "Present Position":
                self._position = float(value)

    def _store(self, name: str, value: int) -> None:
        address, size = self.spec.item(name)
        with self._lock:
            self._memory[address : address + size] = le_bytes(int(value), size)

    def _has(self, name: str) -> bool:
        return name in self.spec.table

    @property
    def torque_on(self) -> bool:
        return self.get("Torque Enable") == 1

    @property
    def alert(self) -> bool:
        return self.get("Hardware Error Status") != 0

    @property
    def bus_watchdog_expired(self) -> bool:
        """Whether the Bus Watchdog reads -1 (expired: stopped, goals refused)."""
        return self._has("Bus Watchdog") and self.get("Bus Watchdog") == BUS_WATCHDOG_EXPIRED

    def heard(self, t: float) -> None:
        """An instruction packet for this servo arrived at ``t`` (resets the Bus Watchdog's count)."""
        self.last_packet_t = t

    def watchdog_deadline(self) -> float | None:
        """When the Bus Watchdog fires if nothing more arrives (s, emulator clock); None when it is not watching."""
        if not self._has("Bus Watchdog") or self.last_packet_t is None or not self.torque_on:
            return None
        units = self.get("Bus Watchdog")
        if not 1 <= units <= BUS_WATCHDOG_MAX_UNITS:
            return None
        return self.last_packet_t + units * BUS_WATCHDOG_UNIT_S

    def error_byte(self, code: int = 0) -> int:
        """Status error byte: ``code`` plus the alert bit when a hardware error is latched."""
        return code | (ALERT_BIT if self.alert else 0)

    # -- faults ------------------------------------------------------------------
    def raise_hardware_error(self, bits: int) -> None:
        """Latch Hardware Error Status ``bits``; torque shuts off for bits in Shutdown."""
        with self._lock:
            self.set("Hardware Error Status", self.get("Hardware Error Status") | bits)
            shutdown = self.get("Shutdown") if self._has("Shutdown") else 0xFF
            if bits & shutdown:
                self.set("Torque Enable", 0)

    def expire_bus_watchdog(self, t: float | None = None) -> None:
        """The Bus Watchdog fires (at ``t``): stop where the horn is, Bus Watchdog := -1, goals read-only.

        Torque stays on: the servo holds where it stopped.
        """
        with self._lock:
            self._store("Goal Position", int(round(self._position)))
            self._store("Bus Watchdog", BUS_WATCHDOG_EXPIRED)
            self.watchdog_expiries += 1
            self.watchdog_expired_t = t
        _log.info("emulated servo ID %d: bus watchdog expired at %.0f ticks", self.id, self._position)

    # -- instructions --------------------------------------------------------------
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(error code, data) for a read of ``length`` bytes at ``address``."""
        if length == 0 or address + length > len(self._memory):
            return ERR_ACCESS, b""
        with self._lock:
            return 0, bytes(self._memory[address : address + length])

    def _items_in(self, address: int, length: int) -> list[str]:
        end = address + length
        return [n for n, (a, s) in self.spec.table.items() if a < end and address < a + s]

    def check_write(self, address: int, data: bytes) -> int:
        """Error code a write of ``data`` at ``address`` would get (0 = accepted)."""
        if not data or address + len(data) > len(self._memory):
            return ERR_ACCESS
        items = self._items_in(address, len(data))
        if any(name in _READ_ONLY for name in items):
            return ERR_ACCESS
        if address < self.spec.eeprom_end and self.torque_on:
            return ERR_ACCESS
        for name in items:
            item_address, size = self.spec.table[name]
            if item_address < address or item_address + size > address + len(data):
                return ERR_DATA_LENGTH  # partial item
            raw = from_le(data[item_address - address : item_address - address + size])
            value = to_signed(raw, size) if name in SIGNED_ITEMS else raw
            code = self._check_value(name, value)
            if code:
                return code
        return 0

    def _check_value(self, name: str, value: int) -> int:
        spec = self.spec
        if name in BUS_WATCHDOG_GOAL_ITEMS and self.bus_watchdog_expired:
            return ERR_DATA_RANGE  # goals are read-only until the watchdog is cleared
        if name == "Bus Watchdog":
            if self.bus_watchdog_expired:
                return 0 if value == 0 else ERR_DATA_RANGE
            return 0 if 0 <= value <= BUS_WATCHDOG_MAX_UNITS else ERR_DATA_RANGE
        if name == "Operating Mode" and value not in spec.operating_modes:
            return ERR_DATA_RANGE
        if name == "Torque Enable":
            if value not in (0, 1):
                return ERR_DATA_RANGE
            if value == 1 and self.alert:
                return ERR_RESULT_FAIL
        if name == "Current Limit" and not 0 <= value <= spec.current_limit_max:
            return ERR_DATA_RANGE
        if name in ("Max Position Limit", "Min Position Limit"):
            low, high = spec.position_range
            if not low <= value <= high:
                return ERR_DATA_RANGE
        if name == "Goal Current" and abs(value) > self.get("Current Limit"):
            return ERR_DATA_LIMIT
        if name == "Goal Position" and self.get("Operating Mode") in (3, 5):
            if not self.get("Min Position Limit") <= value <= self.get("Max Position Limit"):
                return ERR_DATA_LIMIT
        if name == "Baud Rate" and value not in BAUD_RATE_CODES:
            return ERR_DATA_RANGE
        return 0

    def write(self, address: int, data: bytes) -> int:
        """Apply a write if allowed; returns the error code."""
        with self._lock:
            code = self.check_write(address, data)
            if code == 0:
                self._memory[address : address + len(data)] = data
        return code

    def reg_write(self, address: int, data: bytes) -> int:
        with self._lock:
            code = self.check_write(address, data)
            if code == 0:
                self._registered = (address, bytes(data))
                self.set("Registered Instruction", 1)
        return code

    def action(self) -> int:
        with self._lock:
            if self._registered is None:
                return ERR_INSTRUCTION
            address, data = self._registered
            self._registered = None
            self.set("Registered Instruction", 0)
            return self.write(address, data)

    def reboot(self) -> None:
        """Restart: clears hardware errors, torque off, goal := present position."""
        with self._lock:
            self.set("Hardware Error Status", 0)
            self.set("Torque Enable", 0)
            if self._has("Bus Watchdog"):
                self.set("Bus Watchdog", 0)  # RAM starts again from its initial value
            self.set("Goal Position", int(round(self._position)))
            self._registered = None
            self.reboot_count += 1

    def factory_reset(self, option: int) -> int:
        """Reset to factory values: 0xFF all, 0x01 all but ID, 0x02 all but ID and baud.

        Refused with an access error while torque is on (the emulator's choice).
        """
        if option not in (0xFF, 0x01, 0x02):
            return ERR_DATA_RANGE
        if self.torque_on:
            return ERR_ACCESS
        with self._lock:
            keep = {"ID": self.get("ID"), "Baud Rate": self.get("Baud Rate")}
            position = self._position
            values = dict(self._factory, **{"Present Position": int(round(position))})
            if option == 0xFF:
                values["ID"], values["Baud Rate"] = 1, 1
            else:
                values["ID"] = keep["ID"]
                if option == 0x02:
                    values["Baud Rate"] = keep["Baud Rate"]
            self._memory[:] = bytes(len(self._memory))
            self._load(values)
        return 0

    # -- motor model ----------------------------------------------------------------
    def available_current_ma(self) -> float:
        """Current the servo may draw in mA (limit, and goal current in current modes)."""
        limit = self.get("Current Limit")
        if self.get("Operating Mode") in (0, 5) and self._has("Goal Current"):
            goal = abs(self.get("Goal Current"))
            limit = min(limit, goal) if goal else limit
        return self.spec.current_to_ma(limit)

    def step(
        self,
        dt: float,
        load_ma: float,
        closing_sign: int,
        load_at: Callable[[float], float] | None = None,
        travel: tuple[float, float] | None = None,
    ) -> None:
        """Advance the motor by ``dt`` s against the object between the jaws (and the jaws' stops).

        Parameters
        ----------
        dt : float
            Time step in s (0: only refresh the present values).
        load_ma : float
            Current (mA, >= 0) the present squeeze force needs.
        closing_sign : int
            +1 when increasing ticks squeezes the object, -1 otherwise.
        load_at : callable, optional
            ``load_at(ticks) -> mA`` needed to hold the object at a position
            (no state change).  With it the motor stops where the load equals
            the current it may draw (and is pushed back there); without it
            the motor simply stalls once the load reaches that current.
        travel : (float, float), optional
            Hard stops in ticks (:attr:`JawMechanics.travel`): the horn stays
            within them, and with the goal beyond one (by more than
            :data:`STOP_PUSH_TICKS`) it pushes on it with all the current it may draw.
        """
        with self._lock:
            available = self.available_current_ma()
            velocity = 0.0
            if self.torque_on and dt > 0:
                goal = float(self.get("Goal Position"))
                move = (goal - self._position) * (1.0 - math.exp(-dt / self.motor.time_constant_s))
                limit = self.motor.max_speed_ticks_s * dt
                target = self._position + max(-limit, min(limit, move))
                if load_at is not None:
                    target = self._force_limited(target, closing_sign, available, load_at)
                elif (target - self._position) * closing_sign > 0 and load_ma >= available:
                    target = self._position  # stalled against the object
                if travel is not None:
                    target = min(max(target, travel[0]), travel[1])
                velocity = (target - self._position) / dt
                self._position = target
            current_ma = min(load_ma, available) * closing_sign if self.torque_on else 0.0
            push = self._stop_push(travel) if self.torque_on else 0
            if push:
                current_ma = available * push  # stalled on a stop: the current rises to what it may draw
            self._store("Present Position", int(round(self._position)))
            self._store("Present Current", self.spec.ma_to_current(current_ma))
            if self._has("Present Velocity"):
                self._store("Present Velocity", int(round(velocity / 4096 * 60 / 0.229)))  # 0.229 rpm units
            if self._has("Moving"):
                moving = self.torque_on and abs(self.get("Goal Position") - self._position) > self.get("Moving Threshold")
                self._store("Moving", int(moving))

    def _stop_push(self, travel: tuple[float, float] | None) -> int:
        """+1 / -1 when the horn sits on a stop with its goal beyond it (pushing towards more / fewer ticks)."""
        if travel is None:
            return 0
        goal = self.get("Goal Position")
        if self._position <= travel[0] + 0.5 and goal < travel[0] - STOP_PUSH_TICKS:
            return -1
        if self._position >= travel[1] - 0.5 and goal > travel[1] + STOP_PUSH_TICKS:
            return 1
        return 0

    def move_by_hand(self, ticks: float) -> None:
        """Test side: someone turns the horn to ``ticks`` with torque off (refused with torque on).

        Raises
        ------
        RuntimeError
            With torque on: the servo holds its position against the hand.
        """
        with self._lock:
            if self.torque_on:
                raise RuntimeError(f"emulated servo ID {self.id}: torque is on, the horn cannot be moved by hand")
            self._position = float(ticks)
            self._store("Present Position", int(round(ticks)))

    @staticmethod
    def _force_limited(target: float, closing_sign: int, available: float, load_at: Callable[[float], float]) -> float:
        """``target``, or the position nearer open where the load equals ``available`` mA."""
        if load_at(target) <= available:
            return target
        lo, hi = target - closing_sign * 8192.0, target  # lo: far open (no load), hi: too deep
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if load_at(mid) <= available:
                lo = mid
            else:
                hi = mid
        return lo

    @property
    def position_ticks(self) -> float:
        """The motor's true position in ticks (float)."""
        return self._position


def _read_reply(servo: EmulatedServo | None, dxl_id: int, address: int, length: int) -> bytes | None:
    """The status packet a servo sends for one read of a sync or bulk read (None: no such servo, silence)."""
    if servo is None:
        return None
    code, data = servo.read(address, length)
    return build_status(dxl_id, servo.error_byte(code), data)


def _termios_speeds() -> dict[int, int]:
    speeds = {}
    for name in dir(termios):
        if name.startswith("B") and name[1:].isdigit():
            speeds[getattr(termios, name)] = int(name[1:])
    return speeds


_SPEEDS = _termios_speeds()


class DynamixelEmulator:
    """A bus of emulated servos behind a pseudo-terminal.

    Parameters
    ----------
    servos : sequence of EmulatedServo
        The servos on the bus (distinct IDs).
    world : WorldLike, optional
        Simulated object between the jaws; needs ``mechanics``.
    mechanics : JawMechanics, optional
        Ticks <-> opening of the emulated gripper (same for every jaw servo).
    clock : Clock, optional
        Time base of the motor model (``now()`` in s); wall time by default.
        A clock with ``on_advance`` (``palpate.mocks.clock.SimulatedClock``)
        drives the motor at every advance, after first applying every packet
        already written to the port, so simulated runs are deterministic.
    check_baud : bool
        Only answer when the port's baud rate matches the servo's Baud Rate.

    Use as a context manager (``with DynamixelEmulator(...) as emu``) or call
    :meth:`start` / :meth:`stop`; :attr:`port` is the path to open.
    """

    def __init__(
        self,
        servos: Sequence[EmulatedServo],
        *,
        world: WorldLike | None = None,
        mechanics: JawMechanics | None = None,
        clock: Clock | None = None,
        check_baud: bool = True,
    ) -> None:
        ids = [s.id for s in servos]
        if len(set(ids)) != len(ids):
            raise ValueError(f"servo IDs must be distinct, got {ids}")
        if world is not None and mechanics is None:
            raise ValueError("a world needs the jaw mechanics (ticks <-> mm)")
        self.servos = list(servos)
        self.world = world
        self.mechanics = mechanics
        self._clock = (clock or MonotonicClock()).now
        self._unsubscribe = clock.on_advance(self._on_clock) if hasattr(clock, "on_advance") else None
        #: whether the servos run in real time on the emulator's thread (no simulated clock to follow)
        self.real_time = self._unsubscribe is None
        self.check_baud = check_baud
        self.no_reply = False
        self.corrupt_crc = False
        #: fault knobs: corrupt the CRC of this many next status packets / receive this many next
        #: instruction packets with a bad CRC (each counts down to 0)
        self.corrupt_next_replies = 0
        self.garble_next_requests = 0
        #: the next this many answers are sent ``late_reply_s`` late, from another thread (a starved host or
        #: a USB-serial latency timer: a reply that comes after the host stopped waiting for it)
        self.late_next_replies = 0
        self.late_reply_s = 0.06
        self.reboot_time_s = 0.02
        self.packets_seen = 0
        self._reader = PacketReader()
        self._last_t: float | None = None
        self._world_started = False
        self._asleep_until: dict[int, float] = {}
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._ticker: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.RLock()  # guards the bus state and the master fd
        self.port = ""

    # -- lifecycle ---------------------------------------------------------------
    def start(self) -> DynamixelEmulator:
        """Open the pty and start answering."""
        if self._thread is not None:
            return self
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name=f"dxl-emulator {self.port}", daemon=True)
        self._thread.start()
        _log.debug("emulator on %s with IDs %s", self.port, [s.id for s in self.servos])
        return self

    def stop(self) -> None:
        """Stop the thread and close both ends of the pty (idempotent)."""
        self._stop.set()
        for attribute in ("_thread", "_ticker"):
            thread = getattr(self, attribute)
            if thread is not None:
                thread.join(timeout=2.0)
                if thread.is_alive():  # pragma: no cover - would be a bug
                    raise RuntimeError("emulator thread did not stop")
                setattr(self, attribute, None)
        with self._lock:
            for fd in (self._master, self._slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = None

    def detach_clock(self) -> None:
        """Stop following a simulated clock's advances."""
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None

    def vanish(self) -> None:
        """Fault: the port disappears (adapter unplugged); the servos keep their state and go on running.

        In real time the servos' motor model and Bus Watchdog keep running
        on a thread of their own until :meth:`stop` (on a simulated clock
        they follow its advances as before).
        """
        port = self.port
        self.stop()
        if self.real_time:
            self._stop.clear()
            self._ticker = threading.Thread(target=self._tick_until_stopped, name=f"dxl-emulator servos {port}",
                                            daemon=True)
            self._ticker.start()

    def _tick_until_stopped(self) -> None:
        while not self._stop.wait(0.01):
            with self._lock:
                self._advance()

    def __enter__(self) -> DynamixelEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.detach_clock()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def move_by_hand(self, *, ticks: float | None = None, opening_mm: float | None = None,
                     dxl_id: int | None = None) -> float:
        """Test side: move the jaws by hand (torque off) to ``ticks`` or to ``opening_mm``; returns the ticks.

        The jaws stop at the hard stops (:attr:`JawMechanics.stops`) as a
        hand would feel them; ``opening_mm`` needs the mechanics.  Every
        servo is moved (one per finger), or only ``dxl_id``.

        Raises
        ------
        RuntimeError
            A servo has torque on (it holds against the hand).
        ValueError
            Neither or both of ``ticks`` and ``opening_mm``; ``opening_mm`` without mechanics.
        """
        if (ticks is None) == (opening_mm is None):
            raise ValueError("give ticks or opening_mm")
        if opening_mm is not None:
            if self.mechanics is None:
                raise ValueError("opening_mm needs the jaw mechanics")
            ticks = self.mechanics.ticks_at(opening_mm)
        assert ticks is not None
        travel = None if self.mechanics is None else self.mechanics.travel
        if travel is not None:
            ticks = min(max(ticks, travel[0]), travel[1])
        with self._lock:
            self._advance()
            for servo in self.servos if dxl_id is None else [self.servo(dxl_id)]:
                servo.move_by_hand(ticks)
        return float(ticks)

    def true_opening_mm(self, dxl_id: int | None = None) -> float:
        """Test side: the jaw opening in mm calipers would measure now (the mechanics' truth)."""
        if self.mechanics is None:
            raise ValueError("the true opening needs the jaw mechanics")
        with self._lock:
            self._advance()
            servos = self.servos if dxl_id is None else [self.servo(dxl_id)]
            return sum(self.mechanics.opening_mm(s.position_ticks) for s in servos) / len(servos)

    def servo(self, dxl_id: int) -> EmulatedServo:
        for s in self.servos:
            if s.id == dxl_id:
                return s
        raise KeyError(f"no emulated servo with ID {dxl_id}")

    # -- serving -------------------------------------------------------------------
    def _port_baud(self) -> int | None:
        try:
            speed = termios.tcgetattr(self._master)[5]
        except (termios.error, TypeError):
            return None
        return _SPEEDS.get(speed)

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.01)
            except (OSError, TypeError, ValueError):
                return
            if ready and not self._pump():
                return
            if self.real_time:  # the motor and the watchdog go on between packets (and after the last)
                with self._lock:
                    self._advance()

    def _pump(self) -> bool:
        """Answer every packet waiting on the master side; False once the pty is gone."""
        with self._lock:
            master = self._master
            if master is None:
                return False
            try:
                if not select.select([master], [], [], 0)[0]:
                    return True
                data = os.read(master, 4096)
                replies = self.feed(data, baud=self._port_baud() if self.check_baud else None)
                if replies and self.late_next_replies > 0:
                    self.late_next_replies -= 1
                    late = threading.Timer(self.late_reply_s, self._write_late, args=(replies,))
                    late.daemon = True
                    late.start()
                elif replies:
                    os.write(master, replies)
            except OSError:
                return False
        return True

    def _write_late(self, replies: bytes) -> None:
        with self._lock:
            if self._master is not None:
                with contextlib.suppress(OSError):
                    os.write(self._master, replies)

    def _on_clock(self, t: float) -> None:
        """Simulated time moved: apply what the host already sent, then run the motor to ``t``."""
        if self.running:
            self._pump()
        with self._lock:
            self._advance()

    def feed(self, data: bytes, baud: int | None = None) -> bytes:
        """Process raw bytes from the host; return every status byte to send back.

        ``baud`` is the line's rate: servos set to another rate do not hear
        the packet (None = everyone hears).  This is the pty thread's core and
        can be used without a pty for byte-exact tests.
        """
        out = bytearray()
        for packet in self._reader.feed(data):
            self.packets_seen += 1
            out += self.handle(packet, baud)
        return bytes(out)

    def handle(self, packet: Packet, baud: int | None = None) -> bytes:
        """Status bytes answering one instruction packet."""
        with self._lock:
            self._advance()
            now = self._clock()
            listening = [
                s for s in self.servos
                if (baud is None or BAUD_RATE_CODES.get(s.get("Baud Rate")) == baud)
                and self._asleep_until.get(s.id, -math.inf) <= now
            ]
            if self.garble_next_requests > 0:
                self.garble_next_requests -= 1
                packet = Packet(packet.id, packet.instruction, packet.params, packet.error, crc_ok=False)
            if packet.crc_ok:
                for servo in listening:
                    if packet.id in (BROADCAST_ID, servo.id):
                        servo.heard(now)
            replies = self._dispatch(packet, listening)
            if self.no_reply:
                return b""
            out = bytearray()
            for reply in replies:
                if self.corrupt_crc or self.corrupt_next_replies > 0:
                    self.corrupt_next_replies = max(0, self.corrupt_next_replies - 1)
                    reply = reply[:-2] + bytes([reply[-2] ^ 0xFF, reply[-1] ^ 0xFF])
                out += reply
        return bytes(out)

    def _advance(self) -> None:
        """Run the motor model (and the world) up to now; a Bus Watchdog due on the way fires at its time."""
        now = self._clock()
        while True:
            due = [(deadline, s) for s in self.servos
                   if (deadline := s.watchdog_deadline()) is not None and deadline <= now]
            if not due:
                break
            first = min(deadline for deadline, _ in due)
            self._advance_to(max(first, self._last_t if self._last_t is not None else first))
            for deadline, servo in due:
                if deadline <= first:
                    servo.expire_bus_watchdog(first)
        self._advance_to(now)

    def _advance_to(self, now: float) -> None:
        """Run the motor model (and the world) up to ``now`` (s, emulator clock)."""
        dt = 0.0 if self._last_t is None else max(0.0, now - self._last_t)
        self._last_t = now
        world, mechanics = self.world, self.mechanics
        travel = None if mechanics is None else mechanics.travel
        if world is None or mechanics is None:
            for servo in self.servos:
                servo.step(dt, 0.0, 1 if mechanics is None else mechanics.closing_sign, travel=travel)
            return
        elastic = getattr(world, "elastic_force_n", None)
        for servo in self.servos:
            load_at = None
            if elastic is not None and dt > 0:
                def load_at(ticks: float, k: float = servo.motor.newton_per_ma) -> float:
                    return elastic(world.rest_width_mm - mechanics.opening_mm(ticks)) / k  # type: ignore[attr-defined]
            force_n = max(0.0, float(world.force_n()))
            servo.step(dt, force_n / servo.motor.newton_per_ma, mechanics.closing_sign, load_at, travel)
        if dt > 0 or not self._world_started:  # a zero step would reset the world's squeeze rate
            openings = [max(0.0, mechanics.opening_mm(s.position_ticks)) for s in self.servos]
            world.update(sum(openings) / len(openings), now)
            self._world_started = True
        force_n = max(0.0, float(world.force_n()))
        for servo in self.servos:
            servo.step(0.0, force_n / servo.motor.newton_per_ma, mechanics.closing_sign, travel=travel)

    # -- instructions --------------------------------------------------------------
    def _dispatch(self, packet: Packet, servos: list[EmulatedServo]) -> list[bytes]:
        inst, params = packet.instruction, packet.params
        if packet.id == BROADCAST_ID:
            targets = servos
        else:
            targets = [s for s in servos if s.id == packet.id]
        if not packet.crc_ok:
            return [build_status(s.id, s.error_byte(ERR_CRC)) for s in targets if packet.id != BROADCAST_ID]
        if inst == Instruction.SYNC_READ:
            return self._sync_read(params, servos)
        if inst == Instruction.SYNC_WRITE:
            self._sync_write(params, servos)
            return []
        if inst == Instruction.BULK_READ:
            return self._bulk_read(params, servos)
        if inst == Instruction.BULK_WRITE:
            self._bulk_write(params, servos)
            return []
        replies = []
        for servo in sorted(targets, key=lambda s: s.id):
            dxl_id = servo.id  # before a factory reset may change it
            code, data = self._unicast(servo, inst, params)
            if packet.id == BROADCAST_ID and inst != Instruction.PING:
                continue
            level = servo.get("Status Return Level")
            if inst == Instruction.PING or level >= 2 or (level == 1 and inst == Instruction.READ):
                replies.append(build_status(dxl_id, servo.error_byte(code), data))
        return replies

    def _unicast(self, servo: EmulatedServo, inst: int, params: bytes) -> tuple[int, bytes]:
        if inst == Instruction.PING:
            return 0, le_bytes(servo.get("Model Number"), 2) + bytes([servo.get("Firmware Version")])
        if inst == Instruction.READ:
            if len(params) != 4:
                return ERR_DATA_LENGTH, b""
            code, data = servo.read(from_le(params[0:2]), from_le(params[2:4]))
            return code, data
        if inst in (Instruction.WRITE, Instruction.REG_WRITE):
            if len(params) < 3:
                return ERR_DATA_LENGTH, b""
            address, data = from_le(params[0:2]), params[2:]
            write = servo.write if inst == Instruction.WRITE else servo.reg_write
            return write(address, data), b""
        if inst == Instruction.ACTION:
            return servo.action(), b""
        if inst == Instruction.REBOOT:
            servo.reboot()
            self._asleep_until[servo.id] = self._clock() + self.reboot_time_s
            return 0, b""
        if inst == Instruction.FACTORY_RESET:
            return (servo.factory_reset(params[0]) if len(params) == 1 else ERR_DATA_LENGTH), b""
        if inst == Instruction.CLEAR:
            return (0 if params == _CLEAR_MULTI_TURN else ERR_DATA_RANGE), b""
        return ERR_INSTRUCTION, b""

    @staticmethod
    def _by_id(servos: Iterable[EmulatedServo]) -> dict[int, EmulatedServo]:
        return {s.id: s for s in servos}

    def _sync_read(self, params: bytes, servos: list[EmulatedServo]) -> list[bytes]:
        if len(params) < 5:
            return []
        address, length = from_le(params[0:2]), from_le(params[2:4])
        present = self._by_id(servos)
        replies = []
        for dxl_id in params[4:]:
            reply = _read_reply(present.get(dxl_id), dxl_id, address, length)
            if reply is not None:
                replies.append(reply)
        return replies

    def _sync_write(self, params: bytes, servos: list[EmulatedServo]) -> None:
        address, length = from_le(params[0:2]), from_le(params[2:4])
        present = self._by_id(servos)
        body = params[4:]
        for i in range(0, len(body) - length, length + 1):
            servo = present.get(body[i])
            if servo is not None:
                servo.write(address, body[i + 1 : i + 1 + length])

    def _bulk_read(self, params: bytes, servos: list[EmulatedServo]) -> list[bytes]:
        present = self._by_id(servos)
        replies = []
        for i in range(0, len(params) - 4, 5):
            dxl_id, address, length = params[i], from_le(params[i + 1 : i + 3]), from_le(params[i + 3 : i + 5])
            reply = _read_reply(present.get(dxl_id), dxl_id, address, length)
            if reply is not None:
                replies.append(reply)
        return replies

    def _bulk_write(self, params: bytes, servos: list[EmulatedServo]) -> None:
        present = self._by_id(servos)
        i = 0
        while i + 5 <= len(params):
            dxl_id, address, length = params[i], from_le(params[i + 1 : i + 3]), from_le(params[i + 3 : i + 5])
            servo = present.get(dxl_id)
            if servo is not None:
                servo.write(address, params[i + 5 : i + 5 + length])
            i += 5 + length

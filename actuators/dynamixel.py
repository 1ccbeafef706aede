"""Dynamixel jaw gripper on the real ``dynamixel_sdk`` (Protocol 2.0).

Two layers, after LeRobot and pymeasure:

- :class:`DynamixelBus` is the transport: one port, the SDK's
  ``PortHandler`` / ``PacketHandler(2.0)`` / ``GroupSyncRead`` /
  ``GroupSyncWrite``.  Every transaction goes through one method that logs
  it at DEBUG, retries a lost or corrupt reply a bounded number of times
  (each retry logged), and turns failures into typed errors:
  :class:`~palpate.actuators.base.CommunicationError` (no reply, bad CRC,
  port gone), :class:`~palpate.actuators.base.DeviceFaultError` (error byte
  in a status packet) and :class:`HardwareAlertError` (alert bit).
- :class:`DynamixelGripper` is the driver: it reads the model number of
  every servo, picks the control table from
  :mod:`palpate.actuators.dynamixel_tables`, writes the EEPROM settings
  with torque off, runs current-based position mode, converts ticks to jaw
  opening in mm and back, and leaves torque off on every way out.
- The servo's own fail-safe, the Bus Watchdog (see
  :mod:`palpate.actuators.dynamixel_tables` for what the servo does), is
  armed while torque is on (``bus_watchdog_s``), fed by every packet the
  loop sends and, while the loop is busy elsewhere, by a keepalive thread,
  so that a host that dies (kill -9, a crash, the USB cable pulled) leaves
  a servo that stops on its own within the timeout.  An expiry while the
  driver lives is the named fault ``bus_watchdog_expired``.

Units: opening in mm (larger is more open) through the config's tick <-> mm
map (linear, or monotone through measured points:
:class:`~palpate.actuators.jaw_map.JawMap`), effort in mA of motor current
(positive squeezes) or, with ``effort_n_per_ma``, in N
(:attr:`DynamixelGripper.effort_unit` and every state say which), time from
the injected clock.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import termios
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any, TypeVar

import dynamixel_sdk as sdk
import serial

from palpate.actuators.base import (
    ActuatorError,
    ActuatorState,
    Clock,
    CommunicationError,
    DeviceFaultError,
    DeviceInfo,
    LifecycleActuator,
    Lifecycle,
    LimitError,
    MonotonicClock,
)
from palpate.actuators.dynamixel_config import SDK_BAUD_RATES, DynamixelConfig
from palpate.config import ConfigError
from palpate.drivers import BuildContext
from palpate.actuators.dynamixel_tables import (
    ALERT_BIT,
    BUS_WATCHDOG_EXPIRED,
    BUS_WATCHDOG_UNIT_S,
    SIGNED_ITEMS,
    STATUS_ERRORS,
    ModelSpec,
    UnsupportedModelError,
    decode_hardware_error,
    model_spec,
    to_signed,
    to_unsigned,
)

__all__ = [
    "BUS_WATCHDOG_FAULT",
    "BusWatchdogExpiredError",
    "HardwareAlertError",
    "WrongModelError",
    "DynamixelBus",
    "DynamixelGripper",
    "from_config",
    "build_driver",
    "port_error_message",
]

_log = logging.getLogger(__name__)
T = TypeVar("T")

_OPERATING_MODE_NAMES = {3: "position", 5: "current-based position"}


class HardwareAlertError(DeviceFaultError):
    """A status packet had the alert bit set: read Hardware Error Status."""

    def __init__(self, message: str, dxl_id: int) -> None:
        super().__init__(message, ("hardware_alert",))
        self.dxl_id = dxl_id


#: the fault name of an expired Bus Watchdog (in ``DeviceFaultError.faults``)
BUS_WATCHDOG_FAULT = "bus_watchdog_expired"

#: after a failed attempt (and after a retry that succeeded) the line is read until it has been quiet this
#: long, s, so a late answer is dropped rather than taken for the next one: longer than a USB-serial adapter's
#: latency timer (16 ms by default) plus a reply's transmission at 57,600 baud (~10 ms for 60 bytes)
LATE_REPLY_QUIET_S = 0.05
#: ...for at most this long, s (a line that keeps talking meets the retries' own errors instead)
LATE_REPLY_MAX_WAIT_S = 0.5


class BusWatchdogExpiredError(DeviceFaultError):
    """A servo's Bus Watchdog expired: it heard no packet within the timeout, stopped and refuses goals.

    Attributes
    ----------
    ids : tuple of int
        The servos whose watchdog reads expired.
    """

    def __init__(self, message: str, ids: tuple[int, ...], faults: tuple[str, ...] = (BUS_WATCHDOG_FAULT,)) -> None:
        super().__init__(message, faults)
        self.ids = tuple(ids)


class WrongModelError(ActuatorError):
    """A servo reports a model palpate has no table for, or not the configured one."""


def _os_reason(exc: BaseException) -> str:
    """``[Errno 5] Input/output error`` style text for OSError, termios.error and SerialException."""
    if isinstance(exc, termios.error) and len(exc.args) == 2:
        return f"[Errno {exc.args[0]}] {exc.args[1]}"
    return str(exc) or type(exc).__name__


def port_error_message(port: str, exc: BaseException) -> str:
    """One line saying why ``port`` could not be opened."""
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code == errno.ENOENT or "No such file" in text:
        reason = "no such port (is the adapter plugged in? try `palpate find-port`)"
    elif code == errno.EACCES or "Permission denied" in text:
        reason = "permission denied (add the user to the dialout group or fix the udev rule)"
    elif code == errno.EBUSY or "busy" in text.lower():
        reason = "port busy (another program has it open)"
    else:
        reason = text.splitlines()[0] if text else type(exc).__name__
    return f"cannot open Dynamixel port {port}: {reason}"


class DynamixelBus:
    """The transport: one serial port speaking Protocol 2.0 through ``dynamixel_sdk``.

    Parameters
    ----------
    port : str
        Serial device path.
    baud : int
        One of :data:`SDK_BAUD_RATES`.
    retries : int
        How often a lost or corrupt reply is retried (then CommunicationError).
    """

    def __init__(self, port: str, baud: int, *, retries: int = 2) -> None:
        if baud not in SDK_BAUD_RATES:
            raise ValueError(f"baud {baud} is not one the SDK accepts")
        self.port_name = port
        self.baud = baud
        self.retries = retries
        self._port = sdk.PortHandler(port)
        self._packets = sdk.PacketHandler(2.0)
        self._sync_reads: dict[tuple[int, int, tuple[int, ...]], Any] = {}
        self._sync_writes: dict[tuple[int, int], Any] = {}
        # one transaction at a time: the keepalive thread shares the port with the loop
        self._lock = threading.RLock()
        #: wall time (time.monotonic, s) of the last packet sent, whatever its outcome
        self.last_activity_s = -math.inf

    # -- port ------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return bool(self._port.is_open)

    def open(self) -> None:
        """Open the port at :attr:`baud`; CommunicationError with one line when it cannot."""
        with self._lock:
            try:
                opened = self._port.openPort() and self._port.setBaudRate(self.baud)
            except (serial.SerialException, OSError, termios.error) as exc:
                raise CommunicationError(port_error_message(self.port_name, exc)) from None
            if not opened:
                self.close()
                raise CommunicationError(f"cannot open Dynamixel port {self.port_name} at {self.baud} baud")
        _log.debug("%s open at %d baud", self.port_name, self.baud)

    def set_baud(self, baud: int) -> None:
        """Switch the open port to another SDK baud rate."""
        if baud not in SDK_BAUD_RATES:
            raise ValueError(f"baud {baud} is not one the SDK accepts")
        self.baud = baud
        with self._lock:
            if self.is_open:
                self._guarded(f"set baud {baud}", lambda: self._port.setBaudRate(baud))

    def close(self) -> None:
        """Close the port (idempotent; never raises for a port that is already gone)."""
        with self._lock:
            if self._port.ser is not None:
                try:
                    self._port.closePort()
                except (serial.SerialException, OSError, termios.error) as exc:
                    _log.debug("%s: closing raised %s", self.port_name, exc)
            self._port.is_open = False

    # -- one place for every transaction -----------------------------------------
    def _guarded(self, what: str, call: Callable[[], T]) -> T:
        self.last_activity_s = time.monotonic()
        try:
            return call()
        except (serial.SerialException, OSError, termios.error) as exc:
            self._port.is_using = False  # the SDK leaves its busy flag set when the port raises
            raise CommunicationError(f"{self.port_name}: {what}: port failed ({_os_reason(exc)})") from None

    def _transact(self, what: str, call: Callable[[], tuple[Any, int, int]], *, dxl_id: int | None,
                  allow_alert: bool = False) -> Any:
        """Run ``call() -> (value, comm_result, error)`` with bounded retries and typed errors."""
        with self._lock:
            return self._transact_locked(what, call, dxl_id=dxl_id, allow_alert=allow_alert)

    def _transact_locked(self, what: str, call: Callable[[], tuple[Any, int, int]], *, dxl_id: int | None,
                         allow_alert: bool) -> Any:
        if not self.is_open:
            raise CommunicationError(f"{self.port_name}: {what}: port is not open")
        attempts = self.retries + 1
        for attempt in range(1, attempts + 1):
            value, result, error = self._guarded(what, call)
            _log.debug("%s: %s -> result %d error 0x%02x value %r", self.port_name, what, result, error, value)
            retry_status = result == sdk.COMM_SUCCESS and (error & ~ALERT_BIT) == 3  # servo saw a bad CRC
            if result == sdk.COMM_SUCCESS and not retry_status:
                break
            if attempt < attempts:
                _log.warning("%s: %s failed (%s), retry %d of %d", self.port_name, what,
                             self._describe(result, error), attempt, self.retries)
                self._drop_late_replies()
        else:
            if result != sdk.COMM_SUCCESS:
                reason = self._packets.getTxRxResult(result).replace("[TxRxResult] ", "")
                raise CommunicationError(
                    f"{self.port_name} at {self.baud} baud: {what}: {reason} (after {attempts} attempts)"
                )
        if attempt > 1:  # an earlier attempt's answer may still be on its way: not the next instruction's
            self._drop_late_replies()
        code = error & ~ALERT_BIT
        if code:
            name = STATUS_ERRORS.get(code, f"unknown_error_{code}")
            raise DeviceFaultError(f"{self.port_name}: {what}: servo answered {name}", (name,))
        if error & ALERT_BIT and not allow_alert and dxl_id is not None:
            raise HardwareAlertError(f"{self.port_name}: {what}: servo ID {dxl_id} reports a hardware alert", dxl_id)
        return value

    def _drop_late_replies(self) -> None:
        """Read and drop what the line still brings until it has been quiet :data:`LATE_REPLY_QUIET_S`.

        The SDK takes the first bytes of any status packet from the right ID
        as the answer it waits for, whatever its length: a reply that comes
        after its attempt timed out would otherwise be read as the answer to
        the retry or to the next instruction (a read of another address
        then returns that block's bytes).  Bounded by :data:`LATE_REPLY_MAX_WAIT_S`.
        """
        deadline = time.monotonic() + LATE_REPLY_MAX_WAIT_S
        while True:
            time.sleep(LATE_REPLY_QUIET_S)
            waiting = self._port.getBytesAvailable()
            if not waiting or time.monotonic() >= deadline:
                return
            dropped = self._port.readPort(waiting)
            _log.info("%s: dropped %d late bytes before going on", self.port_name, len(dropped))

    def _describe(self, result: int, error: int) -> str:
        if result != sdk.COMM_SUCCESS:
            return self._packets.getTxRxResult(result).replace("[TxRxResult] ", "")
        return STATUS_ERRORS.get(error & ~ALERT_BIT, "ok")

    # -- instructions ---------------------------------------------------------------
    def ping(self, dxl_id: int, *, allow_alert: bool = True) -> int:
        """Model number from a ping of ``dxl_id``."""
        return self._transact(
            f"ping ID {dxl_id}", lambda: self._packets.ping(self._port, dxl_id), dxl_id=dxl_id, allow_alert=allow_alert
        )

    def broadcast_ping(self) -> dict[int, tuple[int, int]]:
        """Every servo that answers: ID -> (model number, firmware). Empty when none answers."""
        with self._lock:
            if not self.is_open:
                raise CommunicationError(f"{self.port_name}: broadcast ping: port is not open")
            found, result = self._guarded("broadcast ping", lambda: self._packets.broadcastPing(self._port))
        _log.debug("%s: broadcast ping -> result %d found %r", self.port_name, result, found)
        return {int(i): (int(v[0]), int(v[1])) for i, v in found.items()}

    def read(self, dxl_id: int, address: int, size: int, *, allow_alert: bool = False) -> int:
        """Raw unsigned value of ``size`` bytes at ``address``."""
        readers = {1: self._packets.read1ByteTxRx, 2: self._packets.read2ByteTxRx, 4: self._packets.read4ByteTxRx}
        return self._transact(
            f"read ID {dxl_id} addr {address}/{size}",
            lambda: readers[size](self._port, dxl_id, address),
            dxl_id=dxl_id,
            allow_alert=allow_alert,
        )

    def write(self, dxl_id: int, address: int, size: int, value: int, *, allow_alert: bool = False) -> None:
        """Write a raw unsigned ``value`` of ``size`` bytes at ``address``."""
        writers = {1: self._packets.write1ByteTxRx, 2: self._packets.write2ByteTxRx, 4: self._packets.write4ByteTxRx}

        def call() -> tuple[None, int, int]:
            result, error = writers[size](self._port, dxl_id, address, value)
            return None, result, error

        self._transact(f"write ID {dxl_id} addr {address}/{size} = {value}", call, dxl_id=dxl_id,
                       allow_alert=allow_alert)

    def sync_read(self, address: int, size: int, ids: Sequence[int]) -> dict[int, int]:
        """Raw unsigned values of one 1-, 2- or 4-byte item at ``address`` for every ID (one sync read).

        The SDK's GroupSyncRead drops the status error byte, so a hardware
        alert is not seen here: read Hardware Error Status to know.
        """
        values = self.sync_read_items(address, size, ids, [(address, size)])
        return {dxl_id: items[0] for dxl_id, items in values.items()}

    def sync_read_items(self, address: int, length: int, ids: Sequence[int],
                        items: Sequence[tuple[int, int]]) -> dict[int, tuple[int, ...]]:
        """Several items out of one block of ``length`` bytes from ``address``, for every ID (one sync read).

        Parameters
        ----------
        address, length : int
            The block read from each servo.
        ids : sequence of int
        items : sequence of (address, size)
            Items inside the block (sizes 1, 2 or 4), e.g. two status bytes 28 apart.

        Returns
        -------
        dict of int to tuple of int
            ID -> raw unsigned value of each item, in the order of ``items``.
        """
        key = (address, length, tuple(ids))
        group = self._sync_reads.get(key)
        if group is None:
            group = sdk.GroupSyncRead(self._port, self._packets, address, length)
            for dxl_id in ids:
                group.addParam(dxl_id)
            self._sync_reads[key] = group

        def call() -> tuple[dict[int, tuple[int, ...]] | None, int, int]:
            result = group.txRxPacket()
            if result != sdk.COMM_SUCCESS:
                return None, result, 0
            values = {}
            for dxl_id in ids:
                if not all(group.isAvailable(dxl_id, a, n) for a, n in items):
                    return None, sdk.COMM_RX_CORRUPT, 0
                values[dxl_id] = tuple(int(group.getData(dxl_id, a, n)) for a, n in items)
            return values, result, 0

        return self._transact(f"sync read IDs {list(ids)} addr {address}/{length}", call, dxl_id=None)

    def sync_write(self, address: int, size: int, values: dict[int, int]) -> None:
        """Write raw unsigned values (ID -> value) of ``size`` bytes at ``address`` in one packet."""
        key = (address, size)
        group = self._sync_writes.get(key)
        if group is None:
            group = self._sync_writes[key] = sdk.GroupSyncWrite(self._port, self._packets, address, size)
        group.clearParam()
        for dxl_id, value in values.items():
            group.addParam(dxl_id, list(int(value).to_bytes(size, "little")))

        def call() -> tuple[None, int, int]:
            return None, group.txPacket(), 0

        self._transact(f"sync write addr {address}/{size} {values}", call, dxl_id=None)

    def reboot(self, dxl_id: int) -> None:
        """Send the reboot instruction (clears a latched hardware error)."""

        def call() -> tuple[None, int, int]:
            result, error = self._packets.reboot(self._port, dxl_id)
            return None, result, error

        self._transact(f"reboot ID {dxl_id}", call, dxl_id=dxl_id, allow_alert=True)


class _Keepalive:
    """Feeds the Bus Watchdog from a daemon thread whenever the bus has been quiet for ``interval_s``.

    Any instruction packet resets the servo's watchdog; the loop's own
    commands and reads do so while it runs, and this thread covers its
    pauses (a window being analysed).  It dies with the process, so a host
    that is gone still lets the watchdog fire.  Failures are logged, never
    raised: the loop's next call meets the same fault and raises it.
    """

    def __init__(self, name: str, bus: DynamixelBus, interval_s: float, feed: Callable[[], None]) -> None:
        self.interval_s = interval_s
        self._bus = bus
        self._feed = feed
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"dxl-keepalive {name}", daemon=True)
        #: packets this thread sent
        self.feeds = 0

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Stop and join the thread (bounded by one transaction)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        failing = False
        while not self._stop.wait(self.interval_s / 2):
            if time.monotonic() - self._bus.last_activity_s < self.interval_s:
                continue
            try:
                self._feed()
                self.feeds += 1
                failing = False
            except ActuatorError as exc:
                if not failing:
                    _log.warning("%s: keepalive of the bus watchdog failed: %s", self._bus.port_name, exc)
                failing = True


class DynamixelGripper(LifecycleActuator):
    """A jaw gripper of one or more Dynamixel servos in current-based position mode.

    Parameters
    ----------
    config : DynamixelConfig
    clock : Clock
        Time base of the state timestamps (and of the reboot wait).
    bus : DynamixelBus, optional
        The transport; built from ``config`` when omitted.

    Notes
    -----
    The lifecycle of :class:`~palpate.actuators.base.LifecycleActuator`,
    with these specifics.  Every bus transaction waits at most the SDK's
    packet timeout per attempt, ``retries + 1`` attempts.  ``connect``
    pings and identifies each servo; ``enable`` writes and reads back the
    EEPROM settings with torque off, refuses a latched hardware error or
    jaws outside the window (torque left off), then sets Goal := Present
    Position and turns torque on.  ``command_opening`` is one sync write;
    ``read_state`` three sync reads (the first takes Hardware Error Status
    and Bus Watchdog in one block).  ``stop`` holds: Goal := Present
    Position, torque stays on.  ``disable`` is torque off on every servo,
    then the watchdog is disarmed (0).
    A communication failure while enabled sends torque off before raising;
    a hardware error or an expired Bus Watchdog turns torque off and moves
    the gripper to ERROR, from which :meth:`recover` brings it back to
    CONNECTED: it clears an expired watchdog (writes 0) and reboots the
    servos with a latched hardware error (at most ``reboot_timeout_s`` per
    servo; :meth:`reboot` reboots on request).

    For calibration (``palpate calibrate``): :meth:`read_ticks` reads raw
    Present Position (torque off too), :meth:`torque_off` frees the jaws
    from CONNECTED, and :meth:`set_goal_current_ma` lowers Goal Current
    (never above the configured cap).  Opening goes through the config's map
    (:meth:`DynamixelConfig.conversion`), effort through its effort
    calibration (:attr:`effort_unit` is ``"N"`` once calibrated, else ``"mA"``).

    Bus Watchdog: ``enable`` first clears one left expired by an earlier
    session (logged: that host went silent), then turns torque on and arms
    it with ``bus_watchdog_s``; a keepalive thread feeds it while the bus is
    quiet (``watchdog_keepalive``).  Should it expire anyway (the process
    stalled longer than the timeout), the servo has stopped and refuses
    goals; the next ``read_state`` (or ``command_opening`` after the
    keepalive saw it) raises :class:`BusWatchdogExpiredError`
    (``bus_watchdog_expired``).  Servos without the item are driven without
    it, with a warning.
    """

    #: the unit of an uncalibrated gripper; an instance reports its config's (``"N"`` once calibrated)
    effort_unit = "mA"

    def __init__(self, config: DynamixelConfig, clock: Clock, bus: DynamixelBus | None = None) -> None:
        super().__init__()
        self.config = config
        self.effort_unit = config.effort_unit
        self.name = config.name
        self.clock = clock
        self.bus = bus or DynamixelBus(config.port, config.baud, retries=config.retries)
        self.conversion = config.conversion()
        self.specs: dict[int, ModelSpec] = {}
        self.firmware: dict[int, int] = {}
        #: servo ID -> (address, size) of its Bus Watchdog (servos without one are absent)
        self.watchdog_items: dict[int, tuple[int, int]] = {}
        self._keepalive: _Keepalive | None = None
        self._expired_seen: set[int] = set()
        low_mm, high_mm = config.opening_window_mm
        ends = sorted(self.conversion.to_ticks(mm) for mm in (low_mm, high_mm))
        #: (min, max) Goal Position in ticks derived from the opening window
        self.tick_limits = (math.ceil(ends[0] - 1e-9), math.floor(ends[1] + 1e-9))

    @property
    def ids(self) -> tuple[int, ...]:
        return self.config.ids

    # -- item access by name -------------------------------------------------------
    def _read_item(self, dxl_id: int, name: str, *, allow_alert: bool = False) -> int:
        address, size = self.specs[dxl_id].item(name)
        raw = self.bus.read(dxl_id, address, size, allow_alert=allow_alert)
        return to_signed(raw, size) if name in SIGNED_ITEMS else raw

    def _write_item(self, dxl_id: int, name: str, value: int, *, allow_alert: bool = False) -> None:
        address, size = self.specs[dxl_id].item(name)
        self.bus.write(dxl_id, address, size, to_unsigned(int(value), size), allow_alert=allow_alert)

    def _sync_read_item(self, name: str) -> dict[int, int]:
        address, size = self._common_item(name)
        raw = self.bus.sync_read(address, size, self.ids)
        return {i: to_signed(v, size) if name in SIGNED_ITEMS else v for i, v in raw.items()}

    def _sync_write_item(self, name: str, values: dict[int, int]) -> None:
        address, size = self._common_item(name)
        self.bus.sync_write(address, size, {i: to_unsigned(int(v), size) for i, v in values.items()})

    def _common_item(self, name: str) -> tuple[int, int]:
        items = {self.specs[i].item(name) for i in self.ids}
        if len(items) != 1:
            raise WrongModelError(f"{self.name}: servos {list(self.ids)} disagree on where {name!r} is; use one model")
        return items.pop()

    # -- lifecycle hooks -------------------------------------------------------------
    def _connect(self) -> DeviceInfo:
        self.specs.clear()
        self.firmware.clear()
        self.watchdog_items.clear()
        self.bus.open()
        try:
            for dxl_id in self.ids:
                self._identify(dxl_id)
        except BaseException:
            self.bus.close()
            raise
        names = sorted({s.name for s in self.specs.values()})
        return DeviceInfo(
            driver="dynamixel",
            model="+".join(names),
            firmware=",".join(str(self.firmware[i]) for i in self.ids),
            extra={"port": self.config.port, "baud": str(self.config.baud), "ids": ",".join(map(str, self.ids)),
                   "bus_watchdog": self._watchdog_summary(), "opening_map": self._map_summary(),
                   "effort": self._effort_summary()},
        )

    def _watchdog_summary(self) -> str:
        """How the Bus Watchdog is used, for the device record: ``"1 s"``, ``"off"``, ``"absent on ID 1"``."""
        if not self.config.bus_watchdog_units:
            return "off"
        missing = [i for i in self.ids if i not in self.watchdog_items]
        timeout = f"{self.config.bus_watchdog_units * BUS_WATCHDOG_UNIT_S:g} s"
        if missing:
            return f"{timeout}, absent on ID {','.join(map(str, missing))}"
        return timeout

    def _map_summary(self) -> str:
        """The tick <-> mm map in words, for the device record."""
        describe = getattr(self.conversion, "describe", None)
        if describe is not None:
            return str(describe())
        return f"linear, {self.conversion.mm_per_tick:.5g} mm/tick"  # type: ignore[attr-defined]

    def _effort_summary(self) -> str:
        """The effort unit in force and where it comes from, for the device record."""
        cfg = self.config
        if cfg.effort_n_per_ma is None:
            return "mA of motor current (not calibrated to N)"
        when = f", calibrated {cfg.calibration.date}" if cfg.calibration is not None else ""
        return f"N = {cfg.effort_offset_n:g} + {cfg.effort_n_per_ma:.6g} N/mA x current{when}"

    def _identify(self, dxl_id: int) -> None:
        """Ping, read the model number at address 0 and the firmware; choose the table."""
        where = f"servo ID {dxl_id} on {self.config.port} at {self.config.baud} baud"
        try:
            self.bus.ping(dxl_id)
        except CommunicationError as exc:
            raise CommunicationError(f"no reply from {where} (check ID, baud rate and power): {exc}") from None
        number = self.bus.read(dxl_id, 0, 2, allow_alert=True)
        try:
            spec = model_spec(number)
        except UnsupportedModelError as exc:
            raise WrongModelError(f"{where}: {exc}") from None
        if self.config.model is not None and self.config.model not in (spec.name, spec.name.split(" (")[0]):
            raise WrongModelError(f"{where} is a {spec.name} (model {number}), the config expects {self.config.model}")
        if self.config.operating_mode not in spec.operating_modes:
            raise WrongModelError(f"{where}: {spec.name} has no operating mode {self.config.operating_mode}")
        limit = spec.ma_to_current(self.config.current_limit_ma)
        if limit > spec.current_limit_max:
            raise ValueError(
                f"current_limit_ma {self.config.current_limit_ma} exceeds the {spec.name} maximum "
                f"{spec.current_to_ma(spec.current_limit_max):.0f} mA"
            )
        low, high = spec.position_range
        if not (low <= self.tick_limits[0] and self.tick_limits[1] <= high):
            raise ValueError(
                f"opening_window_mm {self.config.opening_window_mm} maps to ticks {self.tick_limits}, "
                f"outside the {spec.name} range {spec.position_range}"
            )
        self.specs[dxl_id] = spec
        self.firmware[dxl_id] = self.bus.read(dxl_id, spec.item("Firmware Version")[0], 1, allow_alert=True)
        watchdog = spec.bus_watchdog(self.firmware[dxl_id])
        if watchdog is not None:
            self.watchdog_items[dxl_id] = watchdog
        _log.info("%s: %s firmware %d", where, spec.name, self.firmware[dxl_id])

    def _enable(self) -> None:
        try:
            for dxl_id in self.ids:
                self._configure(dxl_id)
            present = self._sync_read_item("Present Position")
            for dxl_id, ticks in present.items():
                if not self.tick_limits[0] <= ticks <= self.tick_limits[1]:
                    opening = self.conversion.to_mm(ticks)
                    raise LimitError(
                        f"{self.name}: servo ID {dxl_id} is at {opening:.2f} mm, outside the opening window "
                        f"{self.config.opening_window_mm}; move the jaws into it before enabling"
                    )
            self._sync_write_item("Goal Position", present)  # nothing jumps when torque comes on
            for dxl_id in self.ids:
                self._write_item(dxl_id, "Torque Enable", 1)
            self._arm_watchdog()
        except BaseException:
            self._torque_off_all(quiet=True)
            raise
        _log.info("%s: torque on, %s mode, current limit %.0f mA, ticks %s",
                  self.name, _OPERATING_MODE_NAMES[self.config.operating_mode], self.config.current_limit_ma,
                  self.tick_limits)

    def _configure(self, dxl_id: int) -> None:
        """Torque off, refuse a latched fault, write EEPROM settings and read them back."""
        spec = self.specs[dxl_id]
        self._write_item(dxl_id, "Torque Enable", 0, allow_alert=True)
        self._clear_watchdog(dxl_id, why="left by an earlier session")
        self._raise_if_faulted(dxl_id)
        settings = {
            "Operating Mode": self.config.operating_mode,
            "Current Limit": spec.ma_to_current(self.config.current_limit_ma),
            "Max Position Limit": self.tick_limits[1],
            "Min Position Limit": self.tick_limits[0],
        }
        for name, value in settings.items():
            self._write_item(dxl_id, name, value)
            back = self._read_item(dxl_id, name)
            if back != value:
                raise DeviceFaultError(f"{self.name}: servo ID {dxl_id} kept {name} = {back} after writing {value}",
                                       ("write_not_applied",))
        if self.config.operating_mode == 5:
            goal_ma = self.config.goal_current_ma or self.config.current_limit_ma
            self._write_item(dxl_id, "Goal Current", spec.ma_to_current(goal_ma))

    # -- Bus Watchdog -----------------------------------------------------------------
    def _arm_watchdog(self) -> None:
        """Write ``bus_watchdog_s`` to every servo that has the item (torque is on); start the keepalive."""
        units = self.config.bus_watchdog_units
        if not units:
            _log.info("%s: bus watchdog not armed (bus_watchdog_s is null)", self.name)
            return
        for dxl_id in self.ids:
            item = self.watchdog_items.get(dxl_id)
            if item is None:
                _log.warning("%s: servo ID %d (%s firmware %d) has no Bus Watchdog: it will not stop by itself "
                             "if this host goes silent", self.name, dxl_id, self.specs[dxl_id].name,
                             self.firmware[dxl_id])
                continue
            self.bus.write(dxl_id, item[0], item[1], units)
        armed = [i for i in self.ids if i in self.watchdog_items]
        if not armed:
            return
        self._expired_seen.clear()
        _log.info("%s: bus watchdog armed at %g s on ID %s", self.name, units * BUS_WATCHDOG_UNIT_S,
                  ",".join(map(str, armed)))
        interval = self.config.keepalive_interval_s
        if interval is not None:
            self._keepalive = _Keepalive(self.name, self.bus, interval, self._feed_watchdog)
            self._keepalive.start()

    def _feed_watchdog(self) -> None:
        """One short read of Bus Watchdog per armed servo (the keepalive); notes an expiry it sees."""
        for dxl_id, (address, size) in self.watchdog_items.items():
            if self.bus.read(dxl_id, address, size, allow_alert=True) == BUS_WATCHDOG_EXPIRED:
                if dxl_id not in self._expired_seen:
                    _log.error("%s: servo ID %d: bus watchdog expired (seen by the keepalive)", self.name, dxl_id)
                self._expired_seen.add(dxl_id)

    def _stop_keepalive(self) -> None:
        keepalive, self._keepalive = self._keepalive, None
        if keepalive is not None:
            keepalive.stop()

    def _clear_watchdog(self, dxl_id: int, *, why: str) -> bool:
        """Write 0 to a servo's Bus Watchdog when it is not 0; True when it had expired (logged)."""
        item = self.watchdog_items.get(dxl_id)
        if item is None:
            return False
        value = self.bus.read(dxl_id, item[0], item[1], allow_alert=True)
        if value:
            self.bus.write(dxl_id, item[0], item[1], 0, allow_alert=True)
        if value == BUS_WATCHDOG_EXPIRED:
            _log.warning("%s: servo ID %d: cleared an expired bus watchdog (%s: the host went silent, "
                         "the servo had stopped)", self.name, dxl_id, why)
            return True
        return False

    def _disarm_watchdog(self) -> None:
        """Best effort: Bus Watchdog := 0 on every servo that has it (logged on failure)."""
        for dxl_id, (address, size) in self.watchdog_items.items():
            try:
                self.bus.write(dxl_id, address, size, 0, allow_alert=True)
            except ActuatorError as exc:
                _log.warning("%s: could not disarm the bus watchdog of servo ID %d: %s", self.name, dxl_id, exc)

    def _watchdog_expired(self, ids: Iterable[int]) -> BusWatchdogExpiredError:
        """Torque off, then the error to raise for servos whose watchdog expired."""
        self._torque_off_all(quiet=True)
        ids = tuple(sorted(ids))
        timeout = self.config.bus_watchdog_units * BUS_WATCHDOG_UNIT_S
        return BusWatchdogExpiredError(
            f"{self.name}: bus watchdog expired on servo ID {','.join(map(str, ids))} (no packet for more than "
            f"{timeout:g} s): the servo stopped and refused goals; torque off, recover() clears it", ids)

    def _raise_if_faulted(self, dxl_id: int) -> None:
        status = self._read_item(dxl_id, "Hardware Error Status", allow_alert=True)
        if status:
            faults = decode_hardware_error(status)
            raise DeviceFaultError(
                f"{self.name}: servo ID {dxl_id} reports {', '.join(faults)} (Hardware Error Status 0x{status:02x}); "
                "torque is off, reboot to clear", faults
            )

    def _command_opening(self, opening_mm: float) -> None:
        low, high = self.config.opening_window_mm
        if not low <= opening_mm <= high:
            raise LimitError(f"{self.name}: opening {opening_mm:.3f} mm outside the window [{low}, {high}] mm")
        ticks = int(round(self.conversion.to_ticks(opening_mm)))
        ticks = min(max(ticks, self.tick_limits[0]), self.tick_limits[1])  # rounding only
        if self._expired_seen:
            raise self._watchdog_expired(self._expired_seen)
        with self._safe_on_failure():
            self._sync_write_item("Goal Position", {dxl_id: ticks for dxl_id in self.ids})

    def _read_state(self) -> ActuatorState:
        t0 = self.clock.now()
        with self._safe_on_failure():
            errors, watchdogs = self._read_status_bytes()
            positions = self._sync_read_item("Present Position")
            currents = self._sync_read_item("Present Current")
        t = 0.5 * (t0 + self.clock.now())
        faulted = {i: decode_hardware_error(v) for i, v in errors.items() if v}
        expired = {i for i, v in watchdogs.items() if v == BUS_WATCHDOG_EXPIRED} | self._expired_seen
        if faulted:
            self._torque_off_all(quiet=True)
            faults = tuple(sorted({f for names in faulted.values() for f in names}))
            faults += (BUS_WATCHDOG_FAULT,) if expired else ()
            detail = "; ".join(f"servo ID {i}: {', '.join(n)}" for i, n in faulted.items())
            raise DeviceFaultError(f"{self.name}: hardware error ({detail}); torque off, reboot to clear", faults)
        if expired:
            raise self._watchdog_expired(expired)
        opening = sum(self.conversion.to_mm(p) for p in positions.values()) / len(positions)
        effort = sum(self.specs[i].current_to_ma(c) for i, c in currents.items()) / len(currents)
        squeeze_ma = effort * self.conversion.closing_sign + 0.0  # + 0.0: no negative zero
        return ActuatorState(t=t, opening_mm=opening, effort=self.config.effort_from_ma(squeeze_ma),
                             effort_unit=self.effort_unit)

    def read_ticks(self) -> dict[int, int]:
        """Present Position of every servo in raw ticks (calibration); allowed with torque off (CONNECTED).

        Raises
        ------
        LifecycleError
            Outside CONNECTED and ENABLED.
        """
        self._require(Lifecycle.CONNECTED, Lifecycle.ENABLED, action="read ticks")
        return self._sync_read_item("Present Position")

    def set_goal_current_ma(self, current_ma: float) -> float:
        """Write Goal Current (current-based position mode) to every servo; returns the mA written.

        Lower than the configured cap (``goal_current_ma``, or
        ``current_limit_ma``) is allowed, higher is not: the cap is what the
        rig's ``limits.max_effort`` was checked against.

        Raises
        ------
        LimitError
            Above the configured cap, not positive, or not in operating mode 5.
        LifecycleError
            Outside CONNECTED and ENABLED.
        """
        self._require(Lifecycle.CONNECTED, Lifecycle.ENABLED, action="set goal current")
        cap = self.config.goal_current_ma or self.config.current_limit_ma
        if self.config.operating_mode != 5:
            raise LimitError(f"{self.name}: Goal Current needs operating_mode 5 (current-based position)")
        if not (math.isfinite(current_ma) and 0 < current_ma <= cap):
            raise LimitError(f"{self.name}: goal current {current_ma:g} mA outside (0, {cap:g}] mA (the configured cap)")
        written = 0.0
        for dxl_id in self.ids:
            raw = max(1, self.specs[dxl_id].ma_to_current(current_ma))
            self._write_item(dxl_id, "Goal Current", raw)
            written = self.specs[dxl_id].current_to_ma(raw)
        return written

    def _read_status_bytes(self) -> tuple[dict[int, int], dict[int, int]]:
        """(Hardware Error Status, Bus Watchdog) raw values per ID; one sync read when every servo has both.

        The two items are 28 bytes apart on every model with a watchdog
        (70/98, 518/546), so one block read costs no extra round trip.
        Servos without a watchdog are left out of the second dict.
        """
        error_item = self._common_item("Hardware Error Status")
        watchdog = {self.watchdog_items.get(i) for i in self.ids}
        if len(watchdog) == 1 and None not in watchdog:
            watchdog_item = watchdog.pop()
            assert watchdog_item is not None
            start = min(error_item[0], watchdog_item[0])
            length = max(error_item[0] + error_item[1], watchdog_item[0] + watchdog_item[1]) - start
            raw = self.bus.sync_read_items(start, length, self.ids, [error_item, watchdog_item])
            return {i: v[0] for i, v in raw.items()}, {i: v[1] for i, v in raw.items()}
        errors = self.bus.sync_read(error_item[0], error_item[1], self.ids)
        watchdogs = {i: self.bus.read(i, *self.watchdog_items[i], allow_alert=True)
                     for i in self.ids if i in self.watchdog_items}
        return errors, watchdogs

    def _stop(self) -> None:
        present = self._sync_read_item("Present Position")
        self._sync_write_item("Goal Position", present)

    def _disable(self) -> None:
        # torque off first: from then on the watchdog has nothing to watch, so no moment is left with
        # torque on and the watchdog disarmed; the disarm keeps the next user of the servo clear of it
        self._torque_off_all(quiet=False)
        self._disarm_watchdog()
        self._expired_seen.clear()

    def _close(self) -> None:
        try:
            if self.specs and self.bus.is_open:
                self._torque_off_all(quiet=False)
        finally:
            self.bus.close()

    # -- safety and maintenance ----------------------------------------------------------
    @contextlib.contextmanager
    def _safe_on_failure(self) -> Iterator[None]:
        """On a communication failure try torque off on every servo, then re-raise."""
        try:
            yield
        except CommunicationError:
            _log.error("%s: communication failed while enabled; turning torque off", self.name)
            self._torque_off_all(quiet=True)
            raise

    def _torque_off_all(self, *, quiet: bool) -> None:
        """Torque off on every identified servo; tries each, then raises the first failure.

        ``quiet=True`` logs failures instead (used while another error is propagating).
        The keepalive stops first: without torque there is nothing to feed.
        """
        self._stop_keepalive()
        failures: list[ActuatorError] = []
        for dxl_id in self.ids:
            if dxl_id not in self.specs:
                continue
            try:
                self._write_item(dxl_id, "Torque Enable", 0, allow_alert=True)
            except ActuatorError as exc:
                failures.append(exc)
                _log.error("%s: torque off failed on servo ID %d: %s", self.name, dxl_id, exc)
        if failures and not quiet:
            first = failures[0]
            message = f"{self.name}: could not turn torque off on {len(failures)} servo(s), torque may still be on: {first}"
            raise type(first)(message) if not isinstance(first, DeviceFaultError) else DeviceFaultError(message, first.faults)

    def torque_off(self) -> None:
        """Torque off on every servo, from CONNECTED too (jaws free to move by hand); ENABLED -> CONNECTED.

        A freshly connected servo may still have torque on from an earlier
        program: ``disable`` (a no-op in CONNECTED) would not touch it.
        """
        self._require(Lifecycle.CONNECTED, Lifecycle.ENABLED, action="torque off")
        if self.lifecycle is Lifecycle.ENABLED:
            self.disable()
            return
        self._torque_off_all(quiet=False)

    def torque_enabled(self) -> dict[int, bool]:
        """Torque Enable of every servo as read back from the device (allowed in ERROR: a diagnosis)."""
        self._require(Lifecycle.CONNECTED, Lifecycle.ENABLED, Lifecycle.ERROR, action="read torque")
        return {i: self._read_item(i, "Torque Enable", allow_alert=True) == 1 for i in self.ids}

    def hardware_errors(self) -> dict[int, tuple[str, ...]]:
        """Named Hardware Error Status faults per servo (empty tuples when none); allowed in ERROR."""
        self._require(Lifecycle.CONNECTED, Lifecycle.ENABLED, Lifecycle.ERROR, action="read hardware errors")
        return {i: decode_hardware_error(self._read_item(i, "Hardware Error Status", allow_alert=True))
                for i in self.ids}

    def reboot(self, ids: Iterable[int] | None = None) -> None:
        """Reboot servos (clears latched hardware errors); leaves the gripper CONNECTED, torque off.

        The recovery of this driver (:meth:`recover` reboots every servo);
        allowed in CONNECTED, ENABLED (a reboot drops torque) and ERROR.
        Waits up to ``reboot_timeout_s`` for each servo to answer a ping again.

        Raises
        ------
        CommunicationError
            A servo did not answer in time after its reboot (the gripper is then in ERROR).
        DeviceFaultError
            A servo still reports a hardware error after its reboot (ERROR).
        """
        targets = tuple(self.ids if ids is None else ids)
        unknown = set(targets) - set(self.ids)
        if unknown:
            raise ValueError(f"{self.name}: cannot reboot IDs {sorted(unknown)}, not in {list(self.ids)}")
        self._run_recovery(lambda: self._reboot(targets), action="reboot")

    def _recover(self) -> None:
        """Clear expired watchdogs (write 0), reboot servos with a latched hardware error, torque off."""
        self._stop_keepalive()
        for dxl_id in self.ids:
            self._clear_watchdog(dxl_id, why="recover")
        faulted = tuple(i for i in self.ids if self._read_item(i, "Hardware Error Status", allow_alert=True))
        if faulted:
            self._reboot(faulted)
        self._torque_off_all(quiet=False)
        self._expired_seen.clear()

    def _reboot(self, targets: tuple[int, ...]) -> None:
        for dxl_id in targets:
            _log.warning("%s: rebooting servo ID %d", self.name, dxl_id)
            self.bus.reboot(dxl_id)
        deadline = self.clock.now() + self.config.reboot_timeout_s
        for dxl_id in targets:
            while True:
                try:
                    self.bus.ping(dxl_id)
                    break
                except CommunicationError:
                    if self.clock.now() > deadline:
                        raise CommunicationError(
                            f"{self.name}: servo ID {dxl_id} did not answer within {self.config.reboot_timeout_s} s "
                            "after reboot"
                        ) from None
                    self.clock.sleep(0.01)
            self._raise_if_faulted(dxl_id)


def from_config(cfg: DynamixelConfig, clock: Clock | None = None) -> DynamixelGripper:
    """A :class:`DynamixelGripper` on its own :class:`DynamixelBus` (not yet connected)."""
    return DynamixelGripper(cfg, clock or MonotonicClock())


def _loop_rates(rig: Any) -> list[tuple[str, float]]:
    """The rates (Hz) at which a rig's loop sends commands: contact and grip check, and the window's frames."""
    if rig is None:
        return []
    return [("probe.contact.rate_hz", float(rig.probe.contact.rate_hz)),
            ("the window's command rate (camera fps)", float(rig.camera.fps))]


def build_driver(settings: DynamixelConfig, context: BuildContext) -> DynamixelGripper:
    """The registry's builder of ``actuator.driver: dynamixel`` (see :data:`~palpate.actuators.dynamixel_config.DRIVER`).

    Checks that the rig's loop feeds the Bus Watchdog well inside its
    timeout (contact and grip-check rate, and the window's command rate,
    the camera's frame rate).

    Raises
    ------
    ConfigError
        When one of those rates is too slow for ``bus_watchdog_s``.
    """
    for what, rate in _loop_rates(context.rig):
        try:
            settings.check_feed_rate(rate, what)
        except ValueError as exc:
            raise ConfigError(f"actuator.dynamixel.bus_watchdog_s: {exc}") from None
    return from_config(settings, context.clock)


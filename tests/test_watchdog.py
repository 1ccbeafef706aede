"""The Dynamixel Bus Watchdog on the real dynamixel-sdk against the pty emulator, and the host that dies.

What the servo does is the e-manual's (see palpate.actuators.dynamixel_tables):
armed while torque is on, it stops the servo when no instruction packet came
within the timeout; the servo then holds with torque on and refuses goals
(Data Range Error) until 0 is written to Bus Watchdog.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from palpate.actuators.base import CommunicationError, DeviceFaultError, Lifecycle, MonotonicClock
from palpate.actuators.dynamixel import BUS_WATCHDOG_FAULT, BusWatchdogExpiredError, DynamixelGripper
from palpate.actuators.dynamixel_config import DynamixelConfig
from palpate.actuators.dynamixel_tables import BUS_WATCHDOG_EXPIRED, MODELS
from palpate.actuators.limits import GuardedActuator, SafetyLimits
from palpate.config import ConfigError
from palpate.mocks.dynamixel_emulator import DynamixelEmulator, EmulatedServo, JawMechanics, MotorModel

PROJECT = Path(__file__).resolve().parents[1]
SLOW = MotorModel(max_speed_ticks_s=200.0)  # 2900 -> 2176 ticks (10 mm) takes about 3.6 s


def xm_config(port: str, **overrides: object) -> DynamixelConfig:
    settings: dict[str, object] = dict(
        port=port, opening_window_mm=(5.0, 75.0), current_limit_ma=600.0,
        ticks_closed=2048, ticks_open=3072, open_mm=80.0, retries=1,
    )
    settings.update(overrides)
    return DynamixelConfig(**settings)  # type: ignore[arg-type]


def _until(condition, timeout_s: float, step_s: float = 0.005) -> float:
    """Wait until ``condition()``; the wall time it took (s), or fail after ``timeout_s``."""
    start = time.monotonic()
    while not condition():
        assert time.monotonic() - start < timeout_s, "condition not reached in time"
        time.sleep(step_s)
    return time.monotonic() - start


def _no_emulator_threads() -> bool:
    return not any(t.name.startswith(("dxl-emulator", "dxl-keepalive")) for t in threading.enumerate())


# -- armed, fed, disarmed ---------------------------------------------------------------


def test_armed_on_enable_and_disarmed_on_disable() -> None:
    servo = EmulatedServo(1, 1020, values={"Present Position": 2800})
    with DynamixelEmulator([servo]) as emu:
        gripper = DynamixelGripper(xm_config(emu.port, bus_watchdog_s=0.5), MonotonicClock())
        info = gripper.connect()
        assert info.extra["bus_watchdog"] == "0.5 s"
        assert servo.get("Bus Watchdog") == 0  # not armed while torque is off
        gripper.enable()
        assert servo.torque_on and servo.get("Bus Watchdog") == 25  # 0.5 s in 20 ms units
        gripper.command_opening(60.0)
        gripper.read_state()
        gripper.disable()
        assert not servo.torque_on and servo.get("Bus Watchdog") == 0
        gripper.enable()
        assert servo.get("Bus Watchdog") == 25
        gripper.close()
        assert not servo.torque_on and servo.get("Bus Watchdog") == 0 and servo.watchdog_expiries == 0
    assert _no_emulator_threads()


def test_keepalive_feeds_the_watchdog_while_the_loop_pauses() -> None:
    servo = EmulatedServo(1, 1020, values={"Present Position": 2800})
    with DynamixelEmulator([servo]) as emu:
        gripper = DynamixelGripper(xm_config(emu.port, bus_watchdog_s=0.2), MonotonicClock())
        gripper.connect()
        gripper.enable()
        try:
            time.sleep(0.8)  # the loop analysing a window: four timeouts without a command of its own
            assert servo.watchdog_expiries == 0 and servo.get("Bus Watchdog") == 10
            assert gripper._keepalive is not None and gripper._keepalive.feeds >= 3
            gripper.command_opening(60.0)
            assert gripper.read_state().faults == ()
        finally:
            gripper.close()
        assert gripper._keepalive is None and not servo.torque_on
    assert _no_emulator_threads()


def test_expiry_while_the_driver_lives_is_a_named_fault_and_recovered() -> None:
    servo = EmulatedServo(1, 1020, values={"Present Position": 2900}, motor=SLOW)
    with DynamixelEmulator([servo]) as emu:
        # 0.3 s: the emulator is a thread of this process, so a host starved for longer than the watchdog (a
        # loaded test machine) lets it expire between two of the driver's packets; 0.1 s failed once so
        gripper = DynamixelGripper(xm_config(emu.port, bus_watchdog_s=0.3, watchdog_keepalive=False),
                                   MonotonicClock())
        gripper.connect()
        gripper.enable()
        try:
            gripper.command_opening(10.0)  # a long, slow close
            _until(lambda: servo.bus_watchdog_expired, 2.0)  # the driver is silent: the servo stops by itself
            stopped = servo.position_ticks
            assert 2200 < stopped < 2890  # stopped on the way, short of the goal (2176)
            time.sleep(0.2)
            assert abs(servo.position_ticks - stopped) < 1.0 and servo.get("Goal Position") == round(stopped)
            assert servo.torque_on  # the e-manual's servo holds where it stopped
            with pytest.raises(DeviceFaultError, match="data_range_error"):  # goals are read-only now
                gripper.bus.write(1, 116, 4, 2500)
            with pytest.raises(BusWatchdogExpiredError, match="bus watchdog expired on servo ID 1") as caught:
                gripper.read_state()
            assert caught.value.faults == (BUS_WATCHDOG_FAULT,) and caught.value.ids == (1,)
            assert gripper.lifecycle is Lifecycle.ERROR and not servo.torque_on  # the driver's safe state
            gripper.recover()  # clears the watchdog by writing 0; no hardware error, so no reboot
            assert gripper.lifecycle is Lifecycle.CONNECTED
            assert servo.get("Bus Watchdog") == 0 and servo.reboot_count == 0 and not servo.torque_on
            gripper.enable()
            assert servo.get("Bus Watchdog") == 15  # 0.3 s in 20 ms units
            target = gripper.read_state().opening_mm - 1.0
            gripper.command_opening(target)
            gripper.read_state()  # a sync write has no status packet: the next exchange shows it was applied
            assert servo.get("Goal Position") == round(gripper.conversion.to_ticks(target))  # goals accepted again
        finally:
            gripper.close()
        assert not servo.torque_on


def test_an_expiry_seen_by_the_keepalive_stops_the_next_command() -> None:
    servo = EmulatedServo(1, 1020, values={"Present Position": 2800})
    with DynamixelEmulator([servo]) as emu:
        gripper = DynamixelGripper(xm_config(emu.port, bus_watchdog_s=0.2), MonotonicClock())
        gripper.connect()
        gripper.enable()
        try:
            servo.expire_bus_watchdog()  # e.g. the process stalled longer than the timeout
            _until(lambda: gripper._expired_seen, 2.0)
            with pytest.raises(BusWatchdogExpiredError):
                gripper.command_opening(60.0)
            assert not servo.torque_on and gripper.lifecycle is Lifecycle.ERROR
        finally:
            gripper.close()
        assert servo.get("Bus Watchdog") == 0  # disable from ERROR disarms (and so clears) it


def test_a_hardware_error_and_an_expiry_together_name_both() -> None:
    servo = EmulatedServo(1, 1020, values={"Present Position": 2800})
    with DynamixelEmulator([servo]) as emu:
        gripper = DynamixelGripper(xm_config(emu.port, watchdog_keepalive=False), MonotonicClock())
        gripper.connect()
        gripper.enable()
        try:
            servo.expire_bus_watchdog()
            servo.raise_hardware_error(1 << 5)
            with pytest.raises(DeviceFaultError) as caught:
                gripper.read_state()
            assert caught.value.faults == ("overload_error", BUS_WATCHDOG_FAULT)
            gripper.recover()  # clears the watchdog, reboots for the latched overload
            assert servo.reboot_count == 1 and servo.get("Bus Watchdog") == 0
            assert gripper.hardware_errors() == {1: ()}
        finally:
            gripper.close()


# -- the host that dies -------------------------------------------------------------------

HOLDER = """
import sys, time
from palpate.actuators.base import MonotonicClock
from palpate.actuators.dynamixel import DynamixelGripper
from palpate.actuators.dynamixel_config import DynamixelConfig
watchdog = None if sys.argv[2] == "none" else float(sys.argv[2])
config = DynamixelConfig(port=sys.argv[1], opening_window_mm=(5.0, 75.0), current_limit_ma=600.0,
                         ticks_closed=2048, ticks_open=3072, open_mm=80.0, bus_watchdog_s=watchdog)
gripper = DynamixelGripper(config, MonotonicClock())
gripper.connect()
gripper.enable()
gripper.command_opening(10.0)
print("moving", flush=True)
while True:  # the loop: reads at 50 Hz, holding torque, until it is killed
    gripper.read_state()
    time.sleep(0.02)
"""


def _hold_then_kill(emu: DynamixelEmulator, servo: EmulatedServo, watchdog: str) -> float:
    """Start a child that enables and commands a slow close, SIGKILL it mid-motion; the kill's wall time."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(PROJECT), os.environ.get("PYTHONPATH")])))
    with subprocess.Popen([sys.executable, "-c", HOLDER, emu.port, watchdog], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True, env=env) as child:
        try:
            line = child.stdout.readline()  # type: ignore[union-attr]
            assert line.strip() == "moving", child.stderr.read()[-2000:]  # type: ignore[union-attr]
            # a sync write has no status reply: "moving" can be printed before the emulator has read it
            _until(lambda: servo.get("Goal Position") == 2176, 3.0)
            assert servo.torque_on
            start = servo.position_ticks
            _until(lambda: servo.position_ticks < start - 20, 3.0)  # it really moves
            os.kill(child.pid, signal.SIGKILL)
            killed = time.monotonic()
            child.wait(timeout=10)
            assert child.returncode == -signal.SIGKILL
            return killed
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()


def test_host_killed_mid_squeeze_leaves_a_servo_that_stops_by_itself(caplog: pytest.LogCaptureFixture) -> None:
    servo = EmulatedServo(1, 1020, values={"Present Position": 2900}, motor=SLOW)
    with DynamixelEmulator([servo]) as emu:
        killed = _hold_then_kill(emu, servo, "0.2")
        _until(lambda: servo.bus_watchdog_expired, 3.0)
        assert servo.watchdog_expired_t is not None
        assert servo.watchdog_expired_t - killed < 0.2 + 0.3  # within the timeout (+ margin for a busy machine)
        stopped = servo.position_ticks
        assert stopped > 2176 + 100  # it did not go on to the dead host's goal
        time.sleep(0.3)
        assert abs(servo.position_ticks - stopped) < 1.0  # and stays stopped
        assert servo.torque_on and servo.get("Bus Watchdog") == BUS_WATCHDOG_EXPIRED  # per the e-manual: holds
        # the next session finds it, clears it and takes over without a jump
        gripper = DynamixelGripper(xm_config(emu.port), MonotonicClock())
        gripper.connect()
        with caplog.at_level(logging.WARNING, logger="palpate.actuators.dynamixel"):
            gripper.enable()
        assert any("cleared an expired bus watchdog" in r.getMessage() for r in caplog.records)
        assert servo.get("Goal Position") == round(stopped) and servo.get("Bus Watchdog") == 50
        gripper.close()
        assert not servo.torque_on
    assert _no_emulator_threads()


def test_without_the_watchdog_a_dead_host_leaves_the_servo_going() -> None:
    """The contrast (bus_watchdog_s: null): the servo carries out the dead host's last goal."""
    servo = EmulatedServo(1, 1020, values={"Present Position": 2900}, motor=MotorModel(max_speed_ticks_s=800.0))
    with DynamixelEmulator([servo]) as emu:
        _hold_then_kill(emu, servo, "none")
        _until(lambda: abs(servo.position_ticks - 2176) < 2.0, 5.0)
        assert servo.torque_on and servo.watchdog_expiries == 0


# -- the port vanishes ----------------------------------------------------------------------


def test_port_vanishes_under_the_guard_then_the_servo_stops_by_itself() -> None:
    servo = EmulatedServo(1, 1020, values={"Present Position": 2900}, motor=SLOW)
    emu = DynamixelEmulator([servo]).start()
    clock = MonotonicClock()
    limits = SafetyLimits(min_opening_mm=5.0, max_opening_mm=75.0, max_amplitude_mm=6.0, max_speed_mm_s=None,
                          max_effort=700.0, effort_unit="mA", max_step_mm=None, fault_margin_mm=0.5)
    guard = GuardedActuator(DynamixelGripper(xm_config(emu.port, bus_watchdog_s=0.2), clock), limits, clock)
    try:
        guard.connect()
        guard.enable()
        guard.command_opening(10.0)
        emu.vanish()  # the USB cable pulled
        started = time.monotonic()
        with pytest.raises(CommunicationError, match=emu.port):
            guard.read_state()
        with pytest.raises(CommunicationError):
            guard.close()  # best effort: nothing reaches the servo, and it says so
        assert time.monotonic() - started < 2.0  # no hang
        assert guard.lifecycle is Lifecycle.CLOSED
        _until(lambda: servo.bus_watchdog_expired, 2.0)  # the servo, on its own, stops
        stopped = servo.position_ticks
        time.sleep(0.2)
        assert abs(servo.position_ticks - stopped) < 1.0 and stopped > 2176 + 100
    finally:
        emu.stop()
    assert _no_emulator_threads()


# -- models, firmware, settings -------------------------------------------------------------


@pytest.mark.parametrize(("number", "firmware", "expected"), [
    (35074, None, 546),  # RH-P12-RN(A): the SDK's table has it
    (35073, None, None),  # RH-P12-RN old firmware: none documented
    (1020, 37, None),  # XM430 before firmware 38 (e-manual)
    (1200, None, 98),  # XL330
])
def test_models_without_the_item_run_without_it_and_say_so(number: int, firmware: int | None, expected: int | None,
                                                           caplog: pytest.LogCaptureFixture) -> None:
    gripper_model = MODELS[number].position_range[1] == 1150
    values = {"Present Position": 300 if gripper_model else 2900}
    cfg = (dict(opening_window_mm=(10.0, 100.0), current_limit_ma=400.0, ticks_closed=1150, ticks_open=0,
                open_mm=106.0) if gripper_model else {})
    servo = EmulatedServo(1, number, firmware=firmware, values=values)
    with DynamixelEmulator([servo]) as emu:
        gripper = DynamixelGripper(xm_config(emu.port, **cfg), MonotonicClock())
        info = gripper.connect()
        try:
            with caplog.at_level(logging.WARNING, logger="palpate.actuators.dynamixel"):
                gripper.enable()
            state = gripper.read_state()
            assert state.faults == ()
            if expected is None:
                assert info.extra["bus_watchdog"] == "1 s, absent on ID 1"
                assert any("has no Bus Watchdog" in r.getMessage() for r in caplog.records)
                assert gripper._keepalive is None
            else:
                assert info.extra["bus_watchdog"] == "1 s"
                assert gripper.watchdog_items[1] == (expected, 1) and servo.get("Bus Watchdog") == 50
        finally:
            gripper.close()
        assert not servo.torque_on


def test_watchdog_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="bus_watchdog_s: must be <= 2.54"):
        xm_config("/dev/x", bus_watchdog_s=3.0)
    with pytest.raises(ConfigError, match="bus_watchdog_s: must be >= 0.02"):
        xm_config("/dev/x", bus_watchdog_s=0.01)
    assert xm_config("/dev/x", bus_watchdog_s=0.05).bus_watchdog_units == 3  # rounded up to 20 ms units
    assert xm_config("/dev/x", bus_watchdog_s=None).bus_watchdog_units == 0
    assert xm_config("/dev/x", bus_watchdog_s=0.2).keepalive_interval_s == pytest.approx(0.05)
    with pytest.raises(ValueError, match="needs at least 20 Hz"):
        xm_config("/dev/x", bus_watchdog_s=0.2).check_feed_rate(10.0)
    xm_config("/dev/x", bus_watchdog_s=0.2).check_feed_rate(20.0)
    xm_config("/dev/x", bus_watchdog_s=None).check_feed_rate(0.1)


def test_a_rig_whose_loop_is_too_slow_for_the_watchdog_is_refused() -> None:
    from palpate.policy.loop.rig import build_rig, load_rig_config

    path = PROJECT / "configs" / "rigs" / "dynamixel_xm430.yaml"
    cfg = load_rig_config(path, overrides=["actuator.dynamixel.bus_watchdog_s=0.2", "probe.contact.rate_hz=10"])
    with pytest.raises(ConfigError, match="probe.contact.rate_hz commands at 10 Hz, too slow for bus_watchdog_s 0.2"):
        build_rig(cfg)


# -- the fault matrix at driver level, inside a probing run (simulated clock) ------------------

XM_MECHANICS = JawMechanics(ticks_closed=2048, ticks_open=3072, closed_mm=0.0, open_mm=80.0)


class _FaultAt:
    """A clock callback that injects ``fault`` once, at the first advance at or after ``t_s``."""

    def __init__(self, emu: DynamixelEmulator, servo: EmulatedServo, fault: str, t_s: float) -> None:
        self.emu, self.servo, self.fault, self.t_s = emu, servo, fault, t_s
        self.done = False

    def __call__(self, t: float) -> None:
        if not self.done and t >= self.t_s:
            self.done = True
            _inject(self.emu, self.servo, self.fault)


def _inject(emu: DynamixelEmulator, servo: EmulatedServo, fault: str) -> None:
    if fault == "bus_watchdog_expiry":
        servo.expire_bus_watchdog()
    elif fault == "hardware_error":
        servo.raise_hardware_error(1 << 5)  # overload
    elif fault == "servo_silent":
        emu.no_reply = True
    elif fault == "crc_error":
        emu.corrupt_crc = True


@pytest.mark.parametrize("fault", ["bus_watchdog_expiry", "hardware_error", "servo_silent", "crc_error"])
def test_a_fault_mid_probe_ends_safe_with_the_records_readable(tmp_path, fault: str) -> None:
    from palpate.mocks.catalogue import get_object
    from palpate.mocks.clock import SimulatedClock
    from palpate.mocks.world import World
    from palpate.policy.loop.probe import run_probe
    from palpate.policy.loop.records import RunWriter, read_run
    from palpate.policy.loop.rig import build_rig, load_rig_config

    clock = SimulatedClock()
    world = World(get_object("F1"))
    servo = EmulatedServo(1, 1020, values={"Present Position": 2950}, motor=MotorModel(newton_per_ma=0.005))
    with DynamixelEmulator([servo], world=world, mechanics=XM_MECHANICS, clock=clock) as emu:
        injector = _FaultAt(emu, servo, fault, t_s=6.0)  # after contact, while the windows stream
        clock.on_advance(injector)
        cfg = load_rig_config(overrides=[
            "actuator.driver=dynamixel",
            f"actuator.dynamixel={{port: '{emu.port}', ids: [1], model: XM430-W350, ticks_closed: 2048,"
            " ticks_open: 3072, open_mm: 80.0, opening_window_mm: [5.0, 75.0], current_limit_ma: 1200.0,"
            " goal_current_ma: 1000.0, retries: 6}",  # a busy CI machine can starve the emulator thread
            "limits.max_opening_mm=75", "limits.effort_unit=mA", "limits.max_effort=1100",
            "probe.contact.start_opening_mm=70", "probe.contact.effort_threshold=12",
            "probe.contact.stall_tolerance_mm=0.1", "decision.lift_effort=300", "camera.synthetic.object=F1",
        ])
        rig = build_rig(cfg, clock=clock, world=world)
        writer = RunWriter(tmp_path, f"dxl-{fault}")
        result = run_probe(rig, writer=writer)
        emu.no_reply = emu.corrupt_crc = False
    assert injector.done and result.status == "device_fault", result.reason
    assert rig.actuator.lifecycle is Lifecycle.CLOSED
    assert not servo.torque_on  # ended safe: the driver turned torque off before raising
    run = read_run(writer.path)
    assert run.start is not None and not run.torn
    assert run.stop is not None and run.stop["status"] == "device_fault"
    assert run.events  # what was recorded before the fault is there to read
    if fault == "bus_watchdog_expiry":  # the named fault reaches the record
        assert "bus watchdog expired on servo ID 1" in run.stop["reason"]

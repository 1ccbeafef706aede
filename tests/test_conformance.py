"""The actuator conformance suite on every shipped driver, and on broken drivers it must catch."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import pytest

from palpate.actuators.base import ActuatorState, Lifecycle
from palpate.actuators.baxter import BaxterGripper
from palpate.actuators.baxter_config import BaxterConfig
from palpate.actuators.conformance import CHECKS, DriverFixture, Outcome, check_actuator
from palpate.actuators.dynamixel import DynamixelGripper
from palpate.actuators.dynamixel_config import DynamixelConfig
from palpate.clock import MonotonicClock
from palpate.mocks.catalogue import get_object
from palpate.mocks.clock import SimulatedClock
from palpate.mocks.dynamixel_emulator import DynamixelEmulator, EmulatedServo, JawMechanics
from palpate.mocks.gripper import MockGripper
from palpate.mocks.gripper_config import MockGripperConfig
from palpate.mocks.rosbridge_emulator import EmulatedGripperSettings, RosbridgeEmulator
from palpate.mocks.world import World

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
from my_gripper import MyGripper  # noqa: E402  (the example a user copies)

OVERLOAD = 1 << 5
ALL = set(CHECKS)


# -- fixtures: one fresh driver per call ---------------------------------------------


def mock_fixture(**config: object) -> DriverFixture:
    clock = SimulatedClock()
    gripper = MockGripper(World(get_object("F1")), clock, MockGripperConfig(**config))

    def set_knob(value: int | None) -> None:
        gripper.config = dataclasses.replace(gripper.config, fault_after_calls=value)

    unknown = () if gripper.config.effort_available else ("effort",)
    return DriverFixture(gripper, clock, unknown=unknown, inject_fault=lambda: set_knob(0),
                         heal=lambda: set_knob(None))


def example_fixture() -> DriverFixture:
    clock = SimulatedClock()
    gripper = MyGripper(clock)

    def link(up: bool) -> None:
        gripper.link_up = up

    return DriverFixture(gripper, clock, unknown=("effort",), inject_fault=lambda: link(False),
                         heal=lambda: link(True))


def dynamixel_fixture() -> DriverFixture:
    servo = EmulatedServo(1, 1020, values={"Present Position": 2800})  # 58.75 mm
    mechanics = JawMechanics(ticks_closed=2048, ticks_open=3072, closed_mm=0.0, open_mm=80.0)
    emulator = DynamixelEmulator([servo], mechanics=mechanics).start()
    # retries: a late status packet on a loaded host (the emulator is a thread of this process; the SDK waits
    # ~34 ms) is retried, as the shipped default (2) does; 1 failed the reboot test once, under a load of 10
    config = DynamixelConfig(port=emulator.port, opening_window_mm=(5.0, 75.0), current_limit_ma=800.0,
                             ticks_closed=2048, ticks_open=3072, closed_mm=0.0, open_mm=80.0, retries=3)
    clock = MonotonicClock()
    return DriverFixture(DynamixelGripper(config, clock), clock,
                         inject_fault=lambda: servo.raise_hardware_error(OVERLOAD), teardown=emulator.stop)


def baxter_fixture() -> DriverFixture:
    hardware = EmulatedGripperSettings(closed_mm=0.0, open_mm=80.0, max_speed_mm_s=80.0, max_force_n=40.0)
    emulator = RosbridgeEmulator(World(get_object("F1")), hardware=hardware).start()
    config = BaxterConfig(closed_mm=0.0, open_mm=80.0, port=emulator.port, velocity=60.0, dead_zone=0.25,
                          connect_timeout_s=2.0, state_timeout_s=1.0, ack_timeout_s=0.5, stale_after_s=0.2)
    clock = MonotonicClock()
    return DriverFixture(BaxterGripper(config, clock), clock,
                         inject_fault=lambda: emulator.set_error(True, "emulated overheating"),
                         teardown=emulator.stop)


# -- every shipped driver passes -----------------------------------------------------------


def _passes_everything(report, skipped=("unknown_is_nan",)) -> None:  # type: ignore[no-untyped-def]
    assert set(report.names) == ALL
    assert report.passed, report.summary()
    assert {r.name for r in report.results if r.outcome is Outcome.SKIPPED} == set(skipped), report.summary()


def test_mock_gripper_keeps_the_contract() -> None:
    _passes_everything(check_actuator(mock_fixture, strict=True))


def test_mock_gripper_without_force_sensing_reads_nan() -> None:
    report = check_actuator(lambda: mock_fixture(effort_available=False), only=["unknown_is_nan"], strict=True)
    assert report.outcome("unknown_is_nan") is Outcome.PASSED


def test_example_driver_keeps_the_contract() -> None:
    _passes_everything(check_actuator(example_fixture, strict=True), skipped=())


def test_dynamixel_driver_on_the_sdk_keeps_the_contract() -> None:
    _passes_everything(check_actuator(dynamixel_fixture, strict=True))


def test_baxter_driver_on_roslibpy_keeps_the_contract() -> None:
    _passes_everything(check_actuator(baxter_fixture, strict=True, tolerance_mm=0.6))


# -- the checks can fail -----------------------------------------------------------------------


class ZeroForUnknown(MyGripper):
    """Reports 0 N for a force it cannot measure."""

    def _read_state(self) -> ActuatorState:
        return dataclasses.replace(super()._read_state(), effort=0.0)


class Eager(MyGripper):
    """Takes setpoints in any state."""

    def command_opening(self, opening_mm: float) -> None:
        self._command_opening(float(opening_mm))


class JumpsOnEnable(MyGripper):
    """Drives to a home opening when enabled instead of holding where it is."""

    def _enable(self) -> None:
        super()._enable()
        self._goal = 50.0


class NoUnit(MyGripper):
    effort_unit = ""


class NoStop(MyGripper):
    """Acknowledges stop but lets the jaws go on to the last setpoint."""

    def _stop(self) -> None:
        self._exchange()


def _broken(cls: type[MyGripper]) -> DriverFixture:
    clock = SimulatedClock()
    return DriverFixture(cls(clock), clock, unknown=("effort",))


def test_a_zero_for_an_unknown_force_is_caught() -> None:
    report = check_actuator(lambda: _broken(ZeroForUnknown))
    assert not report.passed
    assert [r.name for r in report.failures] == ["unknown_is_nan"]
    assert "must be NaN, never 0" in report.failures[0].reason


def test_commands_before_enable_are_caught() -> None:
    report = check_actuator(lambda: _broken(Eager))
    failed = {r.name for r in report.failures}
    assert {"refuses_before_connect", "refuses_before_enable", "disable_refuses_commands",
            "close_from_connected"} <= failed
    assert "moves_to_setpoint" not in failed
    with pytest.raises(AssertionError, match="refuses_before_enable: command_opening while connected"):
        check_actuator(lambda: _broken(Eager), strict=True)


def test_a_jump_on_enable_is_caught() -> None:
    report = check_actuator(lambda: _broken(JumpsOnEnable), only=["enable_holds_position", "moves_to_setpoint"])
    assert report.outcome("enable_holds_position") is Outcome.FAILED
    assert report.outcome("moves_to_setpoint") is Outcome.PASSED


def test_a_stop_that_does_not_stop_is_caught() -> None:
    report = check_actuator(lambda: _broken(NoStop), only=["stop_holds"])
    assert report.outcome("stop_holds") is Outcome.FAILED
    assert "stop (hold where it is)" in report.failures[0].reason


def test_an_undeclared_effort_unit_is_caught() -> None:
    report = check_actuator(lambda: _broken(NoUnit), only=["identity"])
    assert "effort_unit must be declared" in report.failures[0].reason


def test_report_lists_every_check_and_skips_fault_checks_without_injection() -> None:
    clock = MonotonicClock()
    report = check_actuator(lambda: MyGripper(clock))  # a bare driver: real time, no fault injection
    assert report.names == list(CHECKS) and report.passed, report.summary()
    skipped = {r.name for r in report.results if r.outcome is Outcome.SKIPPED}
    assert skipped == {"unknown_is_nan", "close_from_error", "error_state", "recover"}
    assert "passed" in report.summary() and report.driver == "my_gripper"
    with pytest.raises(KeyError, match="no_such_check"):
        check_actuator(lambda: MyGripper(clock), only=["no_such_check"])


# -- the error state on the drivers themselves --------------------------------------------------


def test_error_state_refuses_commands_until_recovered() -> None:
    fx = mock_fixture()
    gripper = fx.actuator
    gripper.connect()
    gripper.enable()
    fx.inject_fault()
    with pytest.raises(Exception, match="overload"):
        gripper.read_state()
    assert gripper.lifecycle is Lifecycle.ERROR and "overload" in str(gripper.error)
    with pytest.raises(Exception, match="in error .*recover"):
        gripper.command_opening(100.0)
    fx.heal()
    gripper.recover()
    assert gripper.lifecycle is Lifecycle.CONNECTED and gripper.error is None and not gripper.torque_on
    assert gripper.events[-1] == "recover"
    gripper.enable()
    gripper.command_opening(100.0)
    gripper.close()


def test_a_refusal_does_not_move_to_error() -> None:
    fx = mock_fixture()
    gripper = fx.actuator
    gripper.connect()
    gripper.enable()
    with pytest.raises(Exception, match="outside"):
        gripper.command_opening(500.0)  # LimitError from the hook: the request was wrong, not the device
    with pytest.raises(Exception, match="non-finite"):
        gripper.command_opening(math.nan)
    assert gripper.lifecycle is Lifecycle.ENABLED
    gripper.close()


def test_dynamixel_reboot_is_the_public_recovery() -> None:
    fx = dynamixel_fixture()
    gripper = fx.actuator
    try:
        gripper.connect()
        gripper.enable()
        fx.inject_fault()
        with pytest.raises(Exception, match="overload_error"):
            gripper.read_state()
        assert gripper.lifecycle is Lifecycle.ERROR
        assert gripper.hardware_errors() == {1: ("overload_error",)}  # diagnosis allowed in ERROR
        gripper.reboot([1])
        assert gripper.lifecycle is Lifecycle.CONNECTED and gripper.error is None
        gripper.enable()
        assert gripper.read_state().faults == ()
    finally:
        gripper.close()
        fx.teardown()


def test_baxter_recovers_a_dropped_link_by_reconnecting() -> None:
    hardware = EmulatedGripperSettings(closed_mm=0.0, open_mm=80.0)
    with RosbridgeEmulator(World(get_object("F1")), hardware=hardware) as emulator:
        config = BaxterConfig(closed_mm=0.0, open_mm=80.0, port=emulator.port, connect_timeout_s=2.0,
                              state_timeout_s=1.0, ack_timeout_s=0.5, stale_after_s=0.2)
        gripper = BaxterGripper(config, MonotonicClock())
        try:
            gripper.connect()
            gripper.enable()
            emulator.drop_connections()
            with pytest.raises(Exception, match="lost"):
                for _ in range(50):
                    gripper.read_state()
                    MonotonicClock().sleep(0.02)
            assert gripper.lifecycle is Lifecycle.ERROR
            gripper.recover()
            assert gripper.lifecycle is Lifecycle.CONNECTED and emulator.connections_seen == 2
            gripper.enable()
            assert gripper.read_state().opening_mm == pytest.approx(80.0, abs=0.5)
        finally:
            gripper.close()

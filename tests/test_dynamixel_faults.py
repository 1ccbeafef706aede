"""Each emulator fault knob ends in the right typed error, with torque off afterwards where reachable."""

from __future__ import annotations

import errno
import threading

import pytest
import serial

from palpate.actuators.base import (
    CommunicationError,
    DeviceFaultError,
    Lifecycle,
    MonotonicClock,
)
from palpate.actuators.dynamixel import (
    DynamixelBus,
    DynamixelGripper,
    WrongModelError,
    port_error_message,
)
from palpate.actuators.dynamixel_config import DynamixelConfig
from palpate.mocks.dynamixel_emulator import DynamixelEmulator, EmulatedServo

OVERLOAD = 1 << 5
INPUT_VOLTAGE = 1 << 0


def config(port: str, **overrides: object) -> DynamixelConfig:
    settings: dict[str, object] = dict(
        port=port, opening_window_mm=(5.0, 75.0), current_limit_ma=600.0,
        ticks_closed=2048, ticks_open=3072, open_mm=80.0, retries=1,
    )
    settings.update(overrides)
    return DynamixelConfig(**settings)  # type: ignore[arg-type]


@pytest.fixture
def bus_and_gripper():
    """An enabled gripper on one emulated XM430-W350; stops the emulator afterwards."""
    servo = EmulatedServo(1, 1020, values={"Present Position": 2800})
    emulator = DynamixelEmulator([servo]).start()
    gripper = DynamixelGripper(config(emulator.port), MonotonicClock())
    gripper.connect()
    gripper.enable()
    assert servo.torque_on
    try:
        yield emulator, servo, gripper
    finally:
        emulator.stop()
        assert not any(t.name.startswith("dxl-emulator") for t in threading.enumerate())


def test_no_reply_mid_run(bus_and_gripper) -> None:
    emulator, servo, gripper = bus_and_gripper
    gripper.command_opening(60.0)
    emulator.no_reply = True
    with pytest.raises(CommunicationError, match="no status packet"):
        gripper.read_state()
    assert not servo.torque_on  # the driver sent torque off before raising (the servo still hears)
    with pytest.raises(CommunicationError, match="torque may still be on"):
        gripper.close()
    assert gripper.lifecycle is Lifecycle.CLOSED and not servo.torque_on


def test_corrupt_crc(bus_and_gripper) -> None:
    emulator, servo, gripper = bus_and_gripper
    emulator.corrupt_crc = True
    with pytest.raises(CommunicationError, match="[Ii]ncorrect status packet"):
        gripper.read_state()
    assert not servo.torque_on
    emulator.corrupt_crc = False
    gripper.close()
    assert not servo.torque_on


def test_hardware_error_is_named_and_cleared_by_reboot(bus_and_gripper) -> None:
    emulator, servo, gripper = bus_and_gripper
    servo.raise_hardware_error(OVERLOAD)
    assert not servo.torque_on  # overload is in the Shutdown mask
    with pytest.raises(DeviceFaultError, match="overload_error") as caught:
        gripper.read_state()
    assert caught.value.faults == ("overload_error",)
    assert gripper.hardware_errors() == {1: ("overload_error",)}
    with pytest.raises(DeviceFaultError, match="reboot"):  # enabling again is refused until reboot
        gripper.disable()
        gripper.enable()
    assert not servo.torque_on
    gripper.reboot()
    assert servo.reboot_count == 1 and servo.get("Hardware Error Status") == 0
    assert gripper.lifecycle is Lifecycle.CONNECTED
    gripper.enable()
    assert servo.torque_on and gripper.read_state().faults == ()
    gripper.close()
    assert not servo.torque_on


def test_hardware_error_outside_shutdown_mask_still_turns_torque_off(bus_and_gripper) -> None:
    _, servo, gripper = bus_and_gripper
    servo.raise_hardware_error(INPUT_VOLTAGE)
    assert servo.torque_on  # the servo itself keeps going for an input voltage error
    with pytest.raises(DeviceFaultError) as caught:
        gripper.read_state()
    assert caught.value.faults == ("input_voltage_error",)
    assert not servo.torque_on  # the driver turned it off before raising
    gripper.close()


def test_port_vanishes(bus_and_gripper) -> None:
    emulator, servo, gripper = bus_and_gripper
    emulator.vanish()
    assert not emulator.running
    with pytest.raises(CommunicationError, match=gripper.config.port):
        gripper.read_state()
    with pytest.raises(CommunicationError, match="torque may still be on"):
        gripper.close()  # nothing can reach the servo: said, not hidden
    assert gripper.lifecycle is Lifecycle.CLOSED
    assert servo.torque_on  # the honest outcome: the link is gone, the servo kept its state


def test_no_such_port() -> None:
    gripper = DynamixelGripper(config("/dev/palpate-no-such-port"), MonotonicClock())
    with pytest.raises(CommunicationError) as caught:
        gripper.connect()
    message = str(caught.value)
    assert message == "cannot open Dynamixel port /dev/palpate-no-such-port: no such port " \
                      "(is the adapter plugged in? try `palpate find-port`)"
    assert gripper.lifecycle is Lifecycle.DISCONNECTED


def test_permission_denied_message() -> None:
    # as root a chmod cannot take a port away, so the translation is checked on pyserial's own exception
    exc = serial.SerialException(errno.EACCES, "could not open port /dev/ttyUSB0: [Errno 13] Permission denied")
    message = port_error_message("/dev/ttyUSB0", exc)
    assert message.startswith("cannot open Dynamixel port /dev/ttyUSB0: permission denied")
    assert "\n" not in message


def test_no_servo_at_the_id() -> None:
    with DynamixelEmulator([EmulatedServo(1, 1020)]) as emulator:
        gripper = DynamixelGripper(config(emulator.port, ids=(7,)), MonotonicClock())
        with pytest.raises(CommunicationError, match="no reply from servo ID 7 on .* at 57600 baud"):
            gripper.connect()
        assert gripper.lifecycle is Lifecycle.DISCONNECTED


def test_wrong_baud_rate_is_no_reply() -> None:
    with DynamixelEmulator([EmulatedServo(1, 1020)]) as emulator:
        gripper = DynamixelGripper(config(emulator.port, baud=1_000_000), MonotonicClock())
        with pytest.raises(CommunicationError, match="at 1000000 baud"):
            gripper.connect()


def test_unsupported_model() -> None:
    servo = EmulatedServo(1, 1020)
    servo.set("Model Number", 1060)  # an XL430-W250: no table in palpate
    with DynamixelEmulator([servo]) as emulator:
        gripper = DynamixelGripper(config(emulator.port), MonotonicClock())
        with pytest.raises(WrongModelError, match="XL430-W250 .*not supported"):
            gripper.connect()
        assert gripper.lifecycle is Lifecycle.DISCONNECTED and not gripper.bus.is_open


def test_model_other_than_configured() -> None:
    with DynamixelEmulator([EmulatedServo(1, 1200)]) as emulator:
        gripper = DynamixelGripper(config(emulator.port, model="XM430-W350"), MonotonicClock())
        with pytest.raises(WrongModelError, match="is a XL330-M288 .*expects XM430-W350"):
            gripper.connect()


def test_status_error_byte_is_a_device_fault() -> None:
    servo = EmulatedServo(1, 1020)
    servo.set("Torque Enable", 1)
    with DynamixelEmulator([servo]) as emulator:
        bus = DynamixelBus(emulator.port, 57600, retries=0)
        bus.open()
        try:
            with pytest.raises(DeviceFaultError, match="access_error") as caught:
                bus.write(1, 11, 1, 5)  # Operating Mode is EEPROM: refused with torque on
            assert caught.value.faults == ("access_error",)
            assert servo.get("Operating Mode") == 3
        finally:
            bus.close()


def test_fault_during_enable_leaves_torque_off() -> None:
    servo = EmulatedServo(1, 1020, values={"Present Position": 2800})
    servo.raise_hardware_error(OVERLOAD)
    with DynamixelEmulator([servo]) as emulator:
        gripper = DynamixelGripper(config(emulator.port), MonotonicClock())
        gripper.connect()
        with pytest.raises(DeviceFaultError, match="overload_error"):
            gripper.enable()
        assert gripper.lifecycle is Lifecycle.CONNECTED and not servo.torque_on
        gripper.close()


def test_config_rejects_baud_the_sdk_does_not_accept() -> None:
    with pytest.raises(ValueError, match="baud 250000 is not one the SDK accepts"):
        config("/dev/null", baud=250000)
    with pytest.raises(ValueError, match="either ticks_closed"):
        DynamixelConfig(port="/dev/x", opening_window_mm=(5.0, 75.0), current_limit_ma=100.0)


def test_current_limit_above_model_maximum() -> None:
    with DynamixelEmulator([EmulatedServo(1, 1200)]) as emulator:  # XL330: 1750 mA max
        gripper = DynamixelGripper(config(emulator.port, current_limit_ma=2500.0), MonotonicClock())
        with pytest.raises(ValueError, match="exceeds the XL330-M288 maximum 1750 mA"):
            gripper.connect()


def test_retries_are_bounded_and_logged(bus_and_gripper, caplog: pytest.LogCaptureFixture) -> None:
    emulator, servo, gripper = bus_and_gripper
    emulator.no_reply = True
    before = emulator.packets_seen
    with caplog.at_level("WARNING", logger="palpate.actuators.dynamixel"), pytest.raises(CommunicationError):
        gripper.bus.read(1, 132, 4)
    assert emulator.packets_seen - before == 2  # one try + retries=1
    assert [r.getMessage() for r in caplog.records if "retry" in r.getMessage()] == [
        f"{gripper.config.port}: read ID 1 addr 132/4 failed (There is no status packet!), retry 1 of 1"]
    emulator.no_reply = False
    gripper.close()
    assert not servo.torque_on


def test_one_corrupt_reply_is_retried_and_the_run_goes_on(bus_and_gripper, caplog: pytest.LogCaptureFixture) -> None:
    emulator, servo, gripper = bus_and_gripper
    emulator.corrupt_next_replies = 1  # one status packet with a bad CRC, as from a noisy cable
    with caplog.at_level("WARNING", logger="palpate.actuators.dynamixel"):
        state = gripper.read_state()
    assert state.faults == () and gripper.lifecycle is Lifecycle.ENABLED and servo.torque_on
    assert any("Incorrect status packet" in r.getMessage() and "retry 1 of 1" in r.getMessage()
               for r in caplog.records)
    gripper.close()
    assert not servo.torque_on


def test_servo_that_saw_a_bad_crc_is_asked_again(bus_and_gripper, caplog: pytest.LogCaptureFixture) -> None:
    emulator, servo, gripper = bus_and_gripper
    emulator.garble_next_requests = 1  # the instruction arrives damaged: the servo answers crc_error
    with caplog.at_level("WARNING", logger="palpate.actuators.dynamixel"):
        assert gripper.torque_enabled() == {1: True}
    assert any("failed (crc_error), retry 1 of 1" in r.getMessage() for r in caplog.records)
    emulator.garble_next_requests = 5  # more than the retries: a typed error, torque still reachable
    with pytest.raises(DeviceFaultError, match="crc_error"):
        gripper.torque_enabled()
    emulator.garble_next_requests = 0
    gripper.close()
    assert not servo.torque_on


def test_late_answers_are_dropped_not_taken_for_the_next_read(bus_and_gripper, caplog: pytest.LogCaptureFixture) -> None:
    """Four answers come after the host stopped waiting; the next read, of another block, gets its own bytes.

    The SDK takes the first bytes of any status packet from the servo as the answer it waits for: without the
    drain, the error block's late answer would be read as the position (its first bytes are zeros: 0 ticks).
    """
    emulator, servo, gripper = bus_and_gripper
    gripper.bus.retries = 6
    emulator.late_reply_s = 0.06  # past the SDK's packet timeout (~35 ms), before the retry's own would end
    emulator.late_next_replies = 4  # measured: without the drain the position then reads 0 ticks (-160 mm)
    with caplog.at_level("INFO", logger="palpate.actuators.dynamixel"):
        gripper.bus.sync_read_items(70, 29, [1], [(70, 1), (98, 1)])
        position = gripper.bus.sync_read(132, 4, [1])
    assert position == {1: servo.get("Present Position")} and position[1] > 2000
    assert any("dropped" in r.getMessage() and "late bytes" in r.getMessage() for r in caplog.records)
    gripper.close()
    assert not servo.torque_on

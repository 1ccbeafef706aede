"""The Baxter gripper driver on the real roslibpy client against the local rosbridge emulator."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from palpate.actuators.base import (
    CommunicationError,
    DeviceFaultError,
    Lifecycle,
    LimitError,
    MonotonicClock,
    StaleDataError,
)
from palpate.actuators.baxter import BaxterGripper, NotCalibratedError, from_config
from palpate.actuators.baxter_config import BaxterConfig
from palpate.actuators.limits import GuardedActuator, SafetyLimits
from palpate.actuators.stimulus import SqueezeWaveform, StimulusStreamer, estimate_stimulus
from palpate.mocks.rosbridge_emulator import EmulatedGripperSettings, RosbridgeEmulator
from palpate.mocks.world import World
from palpate.mocks.catalogue import get_object
from palpate.config import ConfigError, parse_config

OPEN_MM = 80.0
HARDWARE = EmulatedGripperSettings(closed_mm=0.0, open_mm=OPEN_MM, max_speed_mm_s=80.0, max_force_n=40.0)
LIMITS = SafetyLimits(
    min_opening_mm=20.0, max_opening_mm=OPEN_MM, max_amplitude_mm=4.0, max_speed_mm_s=60.0,
    max_effort=60.0, effort_unit="percent", max_step_mm=5.0,
)


def _eventually(condition: object, timeout_s: float = 1.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:  # type: ignore[operator]
        time.sleep(0.01)
    return bool(condition())  # type: ignore[operator]


def _threads() -> set[str]:
    return {t.name for t in threading.enumerate() if t.name in ("roslibpy-asyncio", "rosbridge-emulator")}


@pytest.fixture(autouse=True)
def no_thread_left_behind() -> Iterator[None]:
    yield
    deadline = time.monotonic() + 3.0
    while _threads() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not _threads(), f"threads left running: {_threads()}"


@pytest.fixture
def world() -> World:
    return World(get_object("F1"))  # 60 mm wide soft foam


@pytest.fixture
def emulator(world: World) -> Iterator[RosbridgeEmulator]:
    with RosbridgeEmulator(world, hardware=HARDWARE) as emu:
        yield emu


def _config(port: int, **changes: object) -> BaxterConfig:
    base = dict(closed_mm=0.0, open_mm=OPEN_MM, port=port, velocity=60.0, dead_zone=0.25,
                connect_timeout_s=2.0, state_timeout_s=1.0, ack_timeout_s=0.5, stale_after_s=0.2)
    base.update(changes)
    return BaxterConfig(**base)  # type: ignore[arg-type]


@pytest.fixture
def gripper(emulator: RosbridgeEmulator) -> Iterator[BaxterGripper]:
    driver = BaxterGripper(_config(emulator.port), MonotonicClock())
    yield driver
    driver.close()


def test_config_from_yaml_and_mapping() -> None:
    cfg = parse_config("closed_mm: 2\nopen_mm: 46\nport: 9090\nside: right\ndead_zone: 0.5\n", BaxterConfig)
    assert cfg.namespace == "/robot/end_effector/right_gripper"
    assert cfg.percent_from_mm(24.0) == pytest.approx(50.0)
    assert cfg.mm_from_percent(100.0) == pytest.approx(46.0)
    with pytest.raises(ConfigError, match="open_mm .* must be above closed_mm"):
        parse_config("closed_mm: 50\nopen_mm: 46\n", BaxterConfig, source="rig.yaml")
    with pytest.raises(ConfigError, match="rig.yaml:3: velocity: must be <= 100"):
        parse_config("closed_mm: 0\nopen_mm: 46\nvelocity: 150\n", BaxterConfig, source="rig.yaml")


def test_connect_speaks_rosbridge_v2(gripper: BaxterGripper, emulator: RosbridgeEmulator) -> None:
    info = gripper.connect()
    assert info.driver == "baxter" and info.firmware == "emulated-1.0" and info.extra["id"] == "65538"
    ops = {(m["op"], m.get("topic")): m for m in emulator.received}
    advertise = ops[("advertise", "/robot/end_effector/left_gripper/command")]
    assert advertise["type"] == "baxter_core_msgs/EndEffectorCommand"
    assert ops[("subscribe", "/robot/end_effector/left_gripper/state")]["type"] == "baxter_core_msgs/EndEffectorState"
    assert ("subscribe", "/robot/state") in ops
    state = gripper.read_state()
    assert state.opening_mm == pytest.approx(OPEN_MM) and state.effort_unit == "percent"
    assert abs(gripper.state_stamp_s - time.time()) < 5.0  # the robot's own time stamp is kept


def test_enable_configures_and_acknowledges(gripper: BaxterGripper, emulator: RosbridgeEmulator) -> None:
    gripper.connect()
    gripper.enable()
    configure = [c for c in emulator.commands if c["command"] == "configure"]
    assert len(configure) == 1 and configure[0]["sender"] == "palpate" and configure[0]["id"] == 65538
    assert json.loads(configure[0]["args"]) == {"velocity": 60.0, "moving_force": 40.0, "holding_force": 30.0,
                                                "dead_zone": 0.25}
    assert emulator.model.settings["dead_zone"] == 0.25
    assert gripper.acked_count == 1
    gripper.configure(velocity=30.0)
    assert emulator.model.settings["velocity"] == 30.0 and gripper.acked_count == 2
    with pytest.raises(ValueError, match="unknown setting.*'force'"):
        gripper.configure(force=10.0)


def test_go_moves_and_waits_for_arrival(gripper: BaxterGripper, emulator: RosbridgeEmulator) -> None:
    gripper.connect()
    gripper.enable()
    state = gripper.go(90.0)
    assert abs(emulator.snapshot()["position"] - 90.0) < 0.5
    assert state.opening_mm == pytest.approx(72.0, abs=0.5)
    with pytest.raises(LimitError, match="0..100 percent"):
        gripper.go(120.0)


def test_not_calibrated_is_refused_with_one_clear_message(world: World) -> None:
    with RosbridgeEmulator(world, hardware=HARDWARE, calibrated=False) as emu:
        driver = BaxterGripper(_config(emu.port), MonotonicClock())
        try:
            driver.connect()
            with pytest.raises(NotCalibratedError, match="not calibrated .call calibrate.. or set calibrate_on_enable"):
                driver.enable()
            assert driver.lifecycle is Lifecycle.CONNECTED
            assert not [c for c in emu.commands if c["command"] == "go"]
            driver.calibrate()
            assert emu.snapshot()["calibrated"] == 1 and emu.snapshot()["ready"] == 1
            driver.enable()
            assert driver.lifecycle is Lifecycle.ENABLED
        finally:
            driver.close()


def test_calibrate_on_enable(world: World) -> None:
    with RosbridgeEmulator(world, hardware=HARDWARE, calibrated=False) as emu:
        driver = BaxterGripper(_config(emu.port, calibrate_on_enable=True), MonotonicClock())
        try:
            driver.connect()
            driver.enable()
            assert [c["command"] for c in emu.commands][:2] == ["calibrate", "configure"]
        finally:
            driver.close()
        assert emu.opening_mm == pytest.approx(OPEN_MM)


def test_robot_not_enabled_is_refused(world: World) -> None:
    with RosbridgeEmulator(world, hardware=HARDWARE, robot_enabled=False) as emu:
        driver = BaxterGripper(_config(emu.port), MonotonicClock())
        try:
            driver.connect()
            with pytest.raises(DeviceFaultError, match="robot is not enabled"):
                driver.enable()
        finally:
            driver.close()


def _squeeze_rig(emulator: RosbridgeEmulator, world: World) -> tuple[GuardedActuator, BaxterGripper, float]:
    clock = MonotonicClock()
    driver = from_config(_config(emulator.port), clock)
    guard = GuardedActuator(driver, LIMITS, clock)
    guard.connect()
    guard.enable()
    contact = world.rest_width_mm  # contact finding is the loop's job; the emulated object is known here
    guard.set_contact(contact)
    deadline = time.monotonic() + 5.0
    while abs(guard.read_state().opening_mm - contact) > 0.3:  # close to contact, rate-limited by the guard
        assert time.monotonic() < deadline, "did not reach contact"
        guard.command_opening(contact)
        time.sleep(0.02)
    return guard, driver, contact


def test_squeeze_session_with_acknowledgements(emulator: RosbridgeEmulator, world: World) -> None:
    guard, driver, contact = _squeeze_rig(emulator, world)
    try:
        assert guard.read_state().opening_mm == pytest.approx(contact, abs=0.5)
        wave = SqueezeWaveform(contact, amplitude_mm=3.0, period_s=0.6)
        sent_before, clamps_before = driver.acked_count, guard.clamp_count
        trace = StimulusStreamer(guard, MonotonicClock(), rate_hz=50.0).run(wave, cycles=3)
        time.sleep(0.1)
        guard.read_state()
        assert trace.t.size + trace.skipped == 91  # 3 cycles at 50 Hz; a late tick is skipped and counted
        assert driver.acked_count - sent_before == trace.t.size  # every setpoint echoed back
        assert driver.max_ack_latency_s < 0.5
        # a loaded machine may be late a few times (11 of 91 once, beside the suite's numerics); counted, not hidden
        assert trace.overruns <= 0.25 * 91
        assert guard.clamp_count == clamps_before  # the squeeze stays inside the limits
        est = estimate_stimulus(trace.measured_t, trace.measured_mm, wave.period_s)
        assert est.amplitude_mm == pytest.approx(3.0, abs=0.4)
        assert est.period_s == pytest.approx(0.6, rel=0.03)
        assert 0.0 <= est.lag_s < 0.15  # the jaws follow behind the command (bridge + dead zone)
        squeezed = trace.measured_mm < contact - 2.0
        assert np.nanmin(trace.effort[squeezed]) > 0.5  # percent of max force: effort rises on contact
        assert np.nanmax(trace.effort) < 5.0
    finally:
        guard.close()
    assert emulator.opening_mm == pytest.approx(OPEN_MM, abs=0.5)  # left open
    assert driver.lifecycle is Lifecycle.CLOSED


def test_dropped_connection_gives_typed_error_and_gripper_opened(emulator: RosbridgeEmulator, world: World) -> None:
    guard, driver, contact = _squeeze_rig(emulator, world)
    guard.command_opening(contact - 1.0)
    emulator.drop_connections()
    with pytest.raises(CommunicationError, match="connection to ws://127.0.0.1:\\d+ lost"):
        for _ in range(50):
            guard.command_opening(contact - 1.0)
            time.sleep(0.02)
    with pytest.raises(CommunicationError, match="lost"):
        guard.close()  # opening at speed fails on the dead link; the driver then reopens once and opens
    assert driver.lifecycle is Lifecycle.CLOSED
    assert emulator.connections_seen == 2
    assert emulator.opening_mm == pytest.approx(OPEN_MM, abs=0.5)


def test_stale_state_raises_and_holds(gripper: BaxterGripper, emulator: RosbridgeEmulator) -> None:
    # issue 13: a fault used to send "go 100 %" past the limiter; now the driver only stops (holds)
    gripper.connect()
    gripper.enable()
    gripper.read_state()
    emulator.publish_state = False
    time.sleep(0.3)
    with pytest.raises(StaleDataError, match=r"s old \(limit 0.2 s\).*gripper told to stop and hold"):
        gripper.read_state()
    assert _eventually(lambda: emulator.commands[-1]["command"] == "stop")
    assert not [c for c in emulator.commands if c["command"] == "go"]  # no motion on a fault
    with pytest.raises(CommunicationError, match="not acknowledged"):
        gripper.close()  # closing cannot confirm anything while the state stays silent: says so
    assert gripper.lifecycle is Lifecycle.CLOSED


def test_gripper_error_is_a_device_fault(gripper: BaxterGripper, emulator: RosbridgeEmulator) -> None:
    gripper.connect()
    gripper.enable()
    emulator.set_error(True, "motor overheated")
    time.sleep(0.05)
    with pytest.raises(DeviceFaultError, match="motor overheated") as info:
        gripper.read_state()
    assert info.value.faults == ("error",)
    emulator.set_error(False)


def test_unacknowledged_commands_are_an_error(gripper: BaxterGripper, emulator: RosbridgeEmulator) -> None:
    gripper.connect()
    gripper.enable()
    emulator.ignore_commands = True
    gripper.command_opening(70.0)
    time.sleep(0.6)
    with pytest.raises(CommunicationError, match="not acknowledged within 0.5 s"):
        gripper.command_opening(70.0)
    emulator.ignore_commands = False


def test_no_rosbridge_is_a_clear_error() -> None:
    import socket

    with socket.socket() as sock:  # a port that nothing listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    driver = BaxterGripper(_config(port, connect_timeout_s=0.5), MonotonicClock())
    started = time.monotonic()
    with pytest.raises(CommunicationError, match=f"no rosbridge answering at ws://127.0.0.1:{port} within 0.5 s"):
        driver.connect()
    assert time.monotonic() - started < 3.0
    driver.close()


@pytest.mark.hardware
def test_real_baxter_reports_state(baxter_host: str) -> None:
    host, _, port = baxter_host.partition(":")
    driver = BaxterGripper(BaxterConfig(closed_mm=0.0, open_mm=OPEN_MM, host=host, port=int(port or 9090)),
                           MonotonicClock())
    try:
        driver.connect()
        state = driver.read_state()
        assert 0.0 <= state.opening_mm <= OPEN_MM
    finally:
        driver.close()


def test_shipped_baxter_rig_builds_and_drives_the_emulator(world: World) -> None:
    from palpate.mocks.capture import EmulatedCapture
    from palpate.policy.loop.rig import build_rig, default_rig_path, load_rig_config
    from palpate.sensing.camera import CameraSource

    path = default_rig_path().parent / "baxter_left.yaml"
    hardware = EmulatedGripperSettings(closed_mm=40.0, open_mm=84.0)
    with RosbridgeEmulator(world, hardware=hardware) as emu:
        cfg = load_rig_config(path, ["actuator.baxter.host=127.0.0.1", f"actuator.baxter.port={emu.port}"])
        assert cfg.actuator.driver == "baxter" and isinstance(cfg.actuator.settings, BaxterConfig)
        assert cfg.limits.effort_unit == BaxterGripper.effort_unit
        clock = MonotonicClock()
        camera = CameraSource(0, capture_factory=lambda _device: EmulatedCapture(clock, fps=30.0), clock=clock)
        rig = build_rig(cfg, clock=clock, world=world, camera=camera)
        try:
            rig.actuator.connect()
            rig.actuator.enable()
            state = rig.actuator.read_state()
            assert state.opening_mm == pytest.approx(84.0) and state.effort_unit == "percent"
            assert "  max effort      : 60 percent" in cfg.limits.describe()
        finally:
            assert rig.close() == []
        assert emu.opening_mm == pytest.approx(84.0, abs=0.5)


TWISTED_CHILD = """
import sys
from palpate.actuators.base import MonotonicClock
from palpate.actuators.baxter import BaxterGripper
from palpate.actuators.baxter_config import BaxterConfig
for i in range(2):  # two connections on the one Twisted reactor a process may start
    g = BaxterGripper(BaxterConfig(closed_mm=0.0, open_mm=80.0, port=int(sys.argv[1]), transport="twisted",
                                   dead_zone=0.25), MonotonicClock())
    try:
        g.connect()
        g.enable()
        g.go(90.0)
    finally:
        g.close()
    print("session", i, "acks", g.acked_count, flush=True)
"""


def test_twisted_transport_in_its_own_process(emulator: RosbridgeEmulator) -> None:
    import subprocess
    import sys

    # txaio binds one framework per process, and this process uses asyncio: Twisted runs in a child
    result = subprocess.run([sys.executable, "-c", TWISTED_CHILD, str(emulator.port)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.split("\n")[:2] == ["session 0 acks 3", "session 1 acks 3"]  # configure, go, open
    assert emulator.connections_seen == 2
    assert emulator.opening_mm == pytest.approx(OPEN_MM, abs=0.5)


def test_a_new_session_numbers_on_after_the_old_echo(emulator: RosbridgeEmulator) -> None:
    for _ in range(2):  # the gripper still echoes the first session's last sequence when the second starts
        driver = BaxterGripper(_config(emulator.port), MonotonicClock())
        try:
            driver.connect()
            driver.enable()
        finally:
            driver.close()
    sequences = [c["sequence"] for c in emulator.commands]
    assert len(sequences) == 4 and sequences == sorted(set(sequences))  # configure + open, twice


NARROW = SafetyLimits(  # narrower than the gripper: its 100 % (80 mm) lies outside
    min_opening_mm=20.0, max_opening_mm=70.0, max_amplitude_mm=4.0, max_speed_mm_s=60.0,
    max_effort=60.0, effort_unit="percent", max_step_mm=5.0,
)


def _inject(emulator: RosbridgeEmulator, fault: str) -> None:
    if fault == "stale":
        emulator.publish_state = False
    elif fault == "error":
        emulator.set_error(True, "motor overheated")
    elif fault == "unacknowledged":
        emulator.ignore_commands = True
    else:
        emulator.drop_connections()


@pytest.mark.parametrize("fault", ["stale", "error", "unacknowledged", "drop"])
def test_a_fault_publishes_no_command_outside_the_limits(world: World, fault: str) -> None:
    hardware = EmulatedGripperSettings(closed_mm=0.0, open_mm=OPEN_MM, max_speed_mm_s=80.0, max_force_n=40.0,
                                       start_percent=80.0)  # 64 mm, inside NARROW
    with RosbridgeEmulator(world, hardware=hardware) as emulator:
        clock = MonotonicClock()
        config = _config(emulator.port)
        guard = GuardedActuator(from_config(config, clock), NARROW, clock)
        try:
            guard.connect()
            guard.enable()
            contact = world.rest_width_mm
            guard.set_contact(contact)
            for _ in range(40):  # close on the object and squeeze a little
                guard.command_opening(contact - 1.0)
                guard.read_state()
                time.sleep(0.02)
            mark = len(emulator.commands)
            _inject(emulator, fault)
            deadline = time.monotonic() + 3.0
            with pytest.raises((CommunicationError, DeviceFaultError, StaleDataError)):
                while time.monotonic() < deadline:
                    guard.command_opening(contact - 1.0)
                    guard.read_state()
                    time.sleep(0.02)
            assert guard.lifecycle is Lifecycle.ERROR
            time.sleep(0.1)
            after = list(emulator.commands)[mark:]
            ceiling = config.percent_from_mm(NARROW.max_opening_mm)
            published = [json.loads(c["args"])["position"] for c in after if c["command"] == "go"]
            assert all(position <= ceiling + 1e-9 for position in published), published
            if fault != "drop":  # over a dead link nothing arrives at all
                assert after[-1]["command"] == "stop"
            assert emulator.opening_mm < NARROW.max_opening_mm  # held, not thrown open
        finally:
            emulator.publish_state, emulator.ignore_commands = True, False
            with pytest.raises(Exception):
                guard.close()  # in ERROR the guard cannot open at speed and says so
        assert guard.lifecycle is Lifecycle.CLOSED


BAXTER_HOLDER = """
import sys, time
from palpate.actuators.base import MonotonicClock
from palpate.actuators.baxter import BaxterGripper
from palpate.actuators.baxter_config import BaxterConfig
gripper = BaxterGripper(BaxterConfig(closed_mm=0.0, open_mm=80.0, port=int(sys.argv[1]), velocity=10.0,
                                     dead_zone=0.25), MonotonicClock())
gripper.connect()
gripper.enable()
gripper.command_opening(50.0)
print("moving", flush=True)
while True:  # the loop: reads at 50 Hz until it is killed
    gripper.read_state()
    time.sleep(0.02)
"""


def test_host_killed_leaves_the_gripper_on_its_last_goal() -> None:
    """Baxter has no device-side command timeout: after kill -9 the gripper finishes its last goal and holds it."""
    import os
    import signal
    import subprocess
    import sys

    hardware = EmulatedGripperSettings(closed_mm=0.0, open_mm=OPEN_MM, start_percent=80.0)  # 64 mm
    with RosbridgeEmulator(None, hardware=hardware) as emulator:
        with subprocess.Popen([sys.executable, "-c", BAXTER_HOLDER, str(emulator.port)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) as child:
            try:
                assert child.stdout.readline().strip() == "moving", child.stderr.read()[-2000:]
                assert _eventually(lambda: emulator.opening_mm < 63.0, 3.0)  # closing at 8 mm/s
                os.kill(child.pid, signal.SIGKILL)
                child.wait(timeout=10)
            finally:
                if child.poll() is None:
                    child.kill()
                    child.wait()
        killed_at = emulator.opening_mm
        sent = len(emulator.commands)
        assert killed_at > 51.0  # killed mid-motion
        assert _eventually(lambda: abs(emulator.opening_mm - 50.0) < 0.3, 5.0)  # it carries on to the last goal
        time.sleep(0.3)
        assert abs(emulator.opening_mm - 50.0) < 0.3 and not emulator.snapshot()["moving"]  # and holds it
        assert len(emulator.commands) == sent  # nobody else moved it

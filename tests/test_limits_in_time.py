"""Limits that limit (issue 13): speed limited in time, measured motion checked, effort held by the cap.

* every setpoint the guard sends, for every raised cosine the streamer can
  produce and for arbitrary setpoint sequences with idle gaps of any
  length, stays in the window, within ``max_step`` of the previous one and
  within ``max_speed * (time since it was sent)`` (Hypothesis);
* the issue's idle-gap case: ``max_step_mm: null``, an idle second, then
  100 -> 10 mm: the mock's motion stays within the speed limit and the far
  target is reached over several commands; with a whole idle second of
  credit the measured-speed check catches the jump;
* the issue's RIGID case (``decision.lift_effort=20``): the mock's cap holds
  the squeeze within ``max_effort``, or the trip is in the report with
  ``respected: false`` and the status of the exit code.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpate.actuators.base import ActuatorState, DeviceInfo, LimitError
from palpate.actuators.limits import GuardedActuator, SafetyLimits
from palpate.actuators.stimulus import SqueezeWaveform, StimulusStreamer
from palpate.mocks.catalogue import get_object
from palpate.mocks.clock import SimulatedClock
from palpate.mocks.gripper import MockGripper
from palpate.mocks.world import World
from palpate.policy.cli.main import main
from palpate.policy.loop.limits_report import LimitsReport, limits_report
from palpate.policy.loop.probe import run_probe
from palpate.policy.loop.records import read_run
from palpate.policy.loop.rig import build_rig, load_rig_config
from palpate.policy.loop.status import Status

from doubles import ManualClock, QuietActuator

EXAMPLES = 300
ROUNDING = 1e-9


class RecordingJaws(QuietActuator):
    """A device double that records every setpoint with its clock time; the jaws follow at once."""

    name = "recorder"
    effort_unit = "N"

    def __init__(self, clock: ManualClock, opening_mm: float) -> None:
        super().__init__()
        self.clock = clock
        self.opening_mm = opening_mm
        self.sent: list[tuple[float, float]] = []

    def _connect(self) -> DeviceInfo:
        return DeviceInfo(driver="recorder", model="jaws")

    def _command_opening(self, opening_mm: float) -> None:
        self.sent.append((self.clock.now(), opening_mm))
        self.opening_mm = opening_mm

    def _read_state(self) -> ActuatorState:
        return ActuatorState(t=self.clock.now(), opening_mm=self.opening_mm, effort=0.0)


@st.composite

def limit_sets(draw: st.DrawFn) -> SafetyLimits:
    low = draw(st.floats(1.0, 40.0))
    high = low + draw(st.floats(5.0, 150.0))
    return SafetyLimits(
        min_opening_mm=low,
        max_opening_mm=high,
        max_amplitude_mm=draw(st.one_of(st.none(), st.floats(0.1, 30.0))),
        max_speed_mm_s=draw(st.floats(1.0, 300.0)),
        max_effort=None,
        effort_unit="N",
        max_step_mm=draw(st.one_of(st.none(), st.floats(0.01, 20.0))),
        rate_horizon_s=draw(st.floats(0.005, 0.5)),
    )


def _guard(limits: SafetyLimits, start_mm: float) -> tuple[GuardedActuator, RecordingJaws, ManualClock]:
    clock = ManualClock()
    jaws = RecordingJaws(clock, start_mm)
    guard = GuardedActuator(jaws, limits, clock)
    guard.connect()
    guard.enable()
    return guard, jaws, clock


def _assert_every_setpoint_within_limits(
    limits: SafetyLimits, start: tuple[float, float], sent: list[tuple[float, float]], contact: float | None = None
) -> None:
    """Window, step per command and speed in time (at most one horizon of credit), for each sent setpoint."""
    low, high = limits.window(contact)
    previous_t, previous = start
    for t, opening in sent:
        slack = ROUNDING * max(1.0, abs(previous))
        dt = t - previous_t
        assert low - slack <= opening <= high + slack
        assert abs(opening - previous) <= limits.max_speed_mm_s * min(dt, limits.rate_horizon_s) + slack
        assert abs(opening - previous) <= limits.max_speed_mm_s * dt + slack  # never faster than the limit in time
        if limits.max_step_mm is not None:
            assert abs(opening - previous) <= limits.max_step_mm + slack
        previous_t, previous = t, opening


# -- every waveform the streamer produces ---------------------------------------------------------
@settings(max_examples=EXAMPLES, deadline=None)
@given(
    limit_sets(),
    st.floats(0.0, 1.0),  # where the contact lies in the window
    st.floats(0.0, 2.0),  # amplitude as a fraction of the allowed one (above 1: the guard must clamp)
    st.floats(0.05, 3.0),  # period, s
    st.sampled_from([15.0, 30.0, 60.0, 100.0, 200.0]),  # streaming rate, Hz
    st.floats(0.0, 30.0),  # idle gap before the stream, s
)
def test_every_streamed_setpoint_respects_window_step_and_speed_in_time(
    limits: SafetyLimits, where: float, fraction: float, period: float, rate: float, idle: float
) -> None:
    contact = limits.min_opening_mm + where * (limits.max_opening_mm - limits.min_opening_mm)
    guard, jaws, clock = _guard(limits, contact)
    guard.set_contact(contact)
    clock.sleep(idle)
    amplitude = min(fraction * (limits.max_amplitude_mm or 10.0), contact)
    wave = SqueezeWaveform(contact, amplitude, period)
    StimulusStreamer(guard, clock, rate).run(wave, cycles=2)
    assert jaws.sent, "the streamer sent nothing"
    _assert_every_setpoint_within_limits(limits, (0.0, contact), jaws.sent, contact)


# -- arbitrary setpoint sequences with idle gaps of any length -------------------------------------
@settings(max_examples=EXAMPLES, deadline=None)
@given(
    limit_sets(),
    st.floats(0.0, 1.0),
    st.lists(st.tuples(st.floats(-50.0, 300.0), st.one_of(st.floats(0.0, 0.05), st.floats(0.0, 1000.0))),
             min_size=1, max_size=40),
)
def test_arbitrary_setpoints_after_any_idle_gap_respect_the_limits(
    limits: SafetyLimits, where: float, requests: list[tuple[float, float]]
) -> None:
    start = limits.min_opening_mm + where * (limits.max_opening_mm - limits.min_opening_mm)
    guard, jaws, clock = _guard(limits, start)
    for wanted, gap in requests:
        clock.sleep(gap)
        guard.command_opening(wanted)
    _assert_every_setpoint_within_limits(limits, (0.0, start), jaws.sent)
    assert guard.command_count == len(requests)


@settings(max_examples=EXAMPLES, deadline=None)
@given(limit_sets(), st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 100.0), st.floats(0.005, 0.05))
def test_a_far_target_is_reached_over_several_commands_at_the_speed_limit(
    limits: SafetyLimits, where: float, to: float, idle: float, tick: float
) -> None:
    low, high = limits.min_opening_mm, limits.max_opening_mm
    start, target = low + where * (high - low), low + to * (high - low)
    guard, jaws, clock = _guard(limits, start)
    clock.sleep(idle)
    per_command = limits.max_move(tick)
    needed = math.ceil(abs(target - start) / per_command - 1e-9) if per_command > 0 else 0
    for _ in range(needed + 2):
        guard.command_opening(target)
        if guard.last_command_mm == target:
            break
        clock.sleep(tick)
    assert guard.last_command_mm == pytest.approx(target, abs=1e-9)
    assert len(jaws.sent) <= needed + 2
    _assert_every_setpoint_within_limits(limits, (0.0, start), jaws.sent)


# -- the idle-gap case on the mock rig ------------------------------------------------------
def _mock_speeds(gripper: MockGripper, clock: SimulatedClock, seconds: float, step_s: float = 0.001) -> np.ndarray:
    """The mock motor's opening sampled every ``step_s`` for ``seconds`` (truth, not the guard's readings)."""
    samples = [gripper.motor_opening_mm]
    for _ in range(int(round(seconds / step_s))):
        clock.sleep(step_s)
        samples.append(gripper.motor_opening_mm)
    return np.asarray(samples)


def _fastest_over(samples: np.ndarray, span_samples: int, step_s: float = 0.001) -> float:
    moved = np.abs(samples[span_samples:] - samples[:-span_samples])
    return float(moved.max() / (span_samples * step_s)) if moved.size else 0.0


def test_one_command_after_an_idle_gap_does_not_jump_with_max_step_unset() -> None:
    cfg = load_rig_config(overrides=["limits.max_step_mm=null"])
    rig = build_rig(cfg)
    guard, gripper, clock = rig.actuator, rig.actuator.actuator, rig.clock
    lim = cfg.limits
    guard.connect()
    guard.enable()
    assert gripper.motor_opening_mm == pytest.approx(100.0)
    clock.sleep(1.2)  # idle: before issue 13 this second earned a 96 mm step
    guard.command_opening(10.0)
    assert guard.last_command_mm >= 100.0 - lim.max_speed_mm_s * lim.rate_horizon_s - 1e-9
    motion = _mock_speeds(gripper, clock, 0.5)
    horizon = int(round(lim.rate_horizon_s / 0.001))
    assert _fastest_over(motion, horizon) <= lim.max_speed_mm_s * (1 + lim.speed_margin)
    # the far target is approached over several commands, at the speed limit
    t0, commands = clock.now(), 0
    samples = [gripper.motor_opening_mm]
    while guard.last_command_mm > 10.0 and commands < 1000:
        clock.sleep(0.01)
        guard.command_opening(10.0)
        guard.read_state()  # every reading is checked: no speed exceedance, no trip
        samples.append(gripper.motor_opening_mm)
        commands += 1
    assert guard.last_command_mm == pytest.approx(10.0) and commands > 10
    first_step = lim.max_speed_mm_s * lim.rate_horizon_s  # the first command after the 0.5 s above
    assert clock.now() - t0 >= (96.0 - 10.0 - first_step) / lim.max_speed_mm_s - 0.01
    span = int(round(lim.rate_horizon_s / 0.01))  # measured speed: over spans of the stated horizon
    speeds = np.abs(np.asarray(samples[span:]) - np.asarray(samples[:-span])) / (span * 0.01)
    assert speeds.max() <= lim.max_speed_mm_s * (1 + lim.speed_margin)
    assert guard.exceedances == [] and guard.trips == []
    assert guard.extremes.fastest_speed_mm_s <= lim.max_speed_mm_s * (1 + lim.speed_margin)
    rig.close()


def _jump_past_the_limiter(overrides: list[str]):  # type: ignore[no-untyped-def]
    """A mock rig whose gripper is sent 100 -> 10 mm directly (as a driver moving on its own would be)."""
    cfg = load_rig_config(overrides=["limits.max_step_mm=null", *overrides])
    rig = build_rig(cfg)
    guard, clock = rig.actuator, rig.clock
    guard.connect()
    guard.enable()
    clock.sleep(1.2)
    guard.actuator.command_opening(10.0)  # not through limit(): the mock runs at its own 150 mm/s
    return cfg, rig, guard, clock


def test_the_measured_speed_check_catches_motion_faster_than_the_limit() -> None:
    cfg, rig, guard, clock = _jump_past_the_limiter([])
    for _ in range(60):
        clock.sleep(0.01)
        guard.read_state()
    speed = [e for e in guard.exceedances if e.kind == "speed"]
    assert len(speed) == 1 and not speed[0].tripped and speed[0].readings > 1  # one episode, every reading in it
    assert speed[0].reading > cfg.limits.max_speed_mm_s * (1 + cfg.limits.speed_margin)
    assert speed[0].reading == pytest.approx(150.0, rel=0.05)  # the mock's own top speed
    assert speed[0].limit == cfg.limits.max_speed_mm_s and speed[0].unit == "mm/s"
    report = limits_report(guard, None, [])
    assert not report.respected and report.exceedances and report.fastest_speed_mm_s > 100.0
    assert any("speed" in line for line in report.violations)
    rig.close()


def test_a_speed_exceedance_trips_when_configured() -> None:
    _, rig, guard, clock = _jump_past_the_limiter(["limits.speed_trips=true"])
    with pytest.raises(LimitError, match="measured speed"):
        for _ in range(60):
            clock.sleep(0.01)
            guard.read_state()
    assert guard.fault is not None and guard.trips and guard.trips[0].kind == "speed"
    with pytest.raises(LimitError, match="fault latched"):
        guard.command_opening(50.0)
    assert rig.close() == []  # the safe open still runs after the trip
    assert not limits_report(guard, None, []).respected


def test_safe_open_after_a_long_idle_gap_ramps_at_the_speed_limit_and_arrives() -> None:
    cfg = load_rig_config(overrides=["limits.max_step_mm=null"])
    rig = build_rig(cfg)
    guard, gripper, clock = rig.actuator, rig.actuator.actuator, rig.clock
    guard.connect()
    guard.enable()
    while guard.last_command_mm > 20.0:
        clock.sleep(0.01)
        guard.command_opening(20.0)
    start = (clock.now(), guard.last_command_mm)
    clock.sleep(30.0)  # idle for long
    sent: list[tuple[float, float]] = []
    original = gripper.command_opening

    def recording(opening_mm: float) -> None:
        sent.append((clock.now(), opening_mm))
        original(opening_mm)

    gripper.command_opening = recording  # type: ignore[method-assign]
    reached = guard.safe_open(90.0)
    assert reached == pytest.approx(90.0, abs=cfg.limits.fault_margin_mm)
    assert len(sent) > 10
    _assert_every_setpoint_within_limits(cfg.limits, start, sent)
    assert guard.exceedances == []
    rig.close()


# -- the RIGID case -----------------------------------------------------------------------------
def _final_json(out: str) -> dict:
    lines = out.splitlines()
    return json.loads("\n".join(lines[lines.index("{"):]))


def test_rigid_with_a_heavy_lift_is_held_by_the_cap_and_the_record_agrees(tmp_path, capsys) -> None:
    code = main(["probe", "--json", "--object", "RIGID", "--set", "decision.lift_effort=20", "--out", str(tmp_path)])
    result = _final_json(capsys.readouterr().out)
    limits = result["limits"]
    run = read_run(result["run_dir"])
    assert code == result["exit_code"] == run.stop["exit_code"]
    assert run.stop["status"] == result["status"]
    if limits["largest_effort"] <= 30.0:  # the cap (actuator.mock.max_force_n) holds the squeeze
        assert limits["respected"] and limits["trips"] == [] and limits["exceedances"] == []
        assert result["status"] != "device_fault"
    else:  # or the trip is recorded, with its reading, and the record says so
        assert not limits["respected"] and limits["trips"]
        assert result["status"] == "device_fault" and code == 3
    assert run.stop["result"]["limits"]["respected"] == limits["respected"]


def test_a_driver_pushing_past_the_limit_trips_and_the_report_shows_the_reading() -> None:
    cfg = load_rig_config(overrides=["camera.synthetic.object=RIGID", "decision.lift_effort=20"])
    clock = SimulatedClock()
    world = World(get_object("RIGID"))
    strong = dataclasses.replace(cfg.actuator.settings, max_force_n=40.0)  # a driver whose cap the config does not say
    rig = build_rig(cfg, actuator=MockGripper(world, clock, strong), clock=clock, world=world)
    result = run_probe(rig)
    report = result.limits
    assert isinstance(report, LimitsReport)
    assert result.status is Status.DEVICE_FAULT and result.exit_code == 3
    assert not report.respected and report.trips
    trip = report.trips[0]
    assert trip.kind == "effort" and trip.tripped and trip.limit == 30.0
    assert trip.reading > cfg.limits.effort_trip_level and trip.reading == report.largest_effort
    assert trip.t_s > 0 and "effort" in report.violations[0]
    assert rig.actuator.actuator.motor_opening_mm >= result.contact_mm - 1e-6  # stopped safe: opened


def test_respected_cannot_be_claimed_with_a_trip() -> None:
    with pytest.raises(TypeError):
        LimitsReport(respected=True)  # type: ignore[call-arg]
    assert LimitsReport().respected
    assert not LimitsReport(violations=["something"]).respected

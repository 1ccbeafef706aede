"""``palpate calibrate`` against emulated servos through the real dynamixel-sdk.

The emulated jaws have hard stops and a known non-linear linkage (the truth
calipers read), and a spring or force gauge of known stiffness between the
jaws couples force to motor current at a known N per mA: the calibration
must recover both, and the calibrated file must drive the same servo in mm
through its map and in N.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import yaml

from palpate.actuators.base import Lifecycle
from palpate.actuators.jaw_map import JawMap
from palpate.config import ConfigError
from palpate.errors import OperatorStopError, UserError
from palpate.mocks.clock import SimulatedClock
from palpate.mocks.dynamixel_emulator import DynamixelEmulator, EmulatedServo, JawMechanics, MotorModel
from palpate.policy.loop.calibration import (
    RELEASE_INSET_MM,
    STANDARD_GRAVITY,
    Question,
    effort_fit,
    open_gripper,
    run_calibration,
)
from palpate.policy.loop.contact import move_to
from palpate.policy.loop.rig import load_rig_config
from palpate.policy.loop.shutdown import StopRequest

from emulated_lab import Operator, SpringBetweenJaws, WeightOnAString

RIGS = Path(__file__).resolve().parents[1] / "configs" / "rigs"
#: the RH-P12-RN-like jaw: stops inside the servo's range, 0.35 bend (about 9 mm off the line mid-stroke)
RH_TRUTH = JawMechanics(ticks_closed=1100, ticks_open=40, closed_mm=1.5, open_mm=104.0, stops=True, bend=0.35)
XM_TRUTH = JawMechanics(ticks_closed=2060, ticks_open=3050, closed_mm=0.0, open_mm=78.0, stops=True)


def _on(emu: DynamixelEmulator) -> list[str]:
    """The rig on the emulator's port; retries for a busy machine that starves the emulator thread."""
    return [f"actuator.dynamixel.port={emu.port}", "actuator.dynamixel.retries=6"]


def _rh_emulator(clock: SimulatedClock, spring: SpringBetweenJaws, newton_per_ma: float) -> DynamixelEmulator:
    servo = EmulatedServo(1, 35074, values={"Present Position": 600}, motor=MotorModel(newton_per_ma=newton_per_ma))
    return DynamixelEmulator([servo], world=spring, mechanics=RH_TRUTH, clock=clock)


def test_auto_calibration_recovers_a_nonlinear_jaw_and_n_per_ma(tmp_path: Path) -> None:
    clock = SimulatedClock()
    spring = SpringBetweenJaws(rest_width_mm=50.0, n_per_mm=5.0)
    out = tmp_path / "rh_calibrated.yaml"
    source_text = (RIGS / "rh_p12_rn.yaml").read_text()
    with _rh_emulator(clock, spring, newton_per_ma=0.1) as emu:
        operator = Operator(emu, spring)
        result = run_calibration("rh_p12_rn", operator, out, closed_stop="auto", points=6, speed_mm_s=50.0,
                                 overrides=_on(emu), clock=clock)
        servo = emu.servo(1)
        assert not servo.torque_on
        # the jaws were left open: just inside the calibrated window's widest opening (100 mm)
        assert emu.true_opening_mm() == pytest.approx(100.0 - RELEASE_INSET_MM, abs=0.2)
    assert (RIGS / "rh_p12_rn.yaml").read_text() == source_text  # the original is untouched
    ticks = np.linspace(45, 1095, 200)
    truth = np.array([RH_TRUTH.opening_mm(t) for t in ticks])
    fitted = np.array([result.opening_map.to_mm(t) for t in ticks])
    assert np.max(np.abs(fitted - truth)) < 0.2
    linear = JawMap([result.points[0], result.points[-1]], "linear")  # what a two-point file would say
    assert np.max(np.abs(np.array([linear.to_mm(t) for t in ticks]) - truth)) > 5.0
    assert result.effort_n_per_ma == pytest.approx(0.1, rel=0.03)
    assert result.points[0][0] == pytest.approx(40, abs=2) and result.points[-1][0] == pytest.approx(1100, abs=2)
    written = yaml.safe_load(out.read_text())
    record = written["actuator"]["dynamixel"]["calibration"]
    assert record["date"].endswith("Z") and record["closed_stop"] == "auto" and len(record["points"]) == 8
    assert len(record["effort_points"]) == 2
    cfg = result.config
    assert cfg.limits.effort_unit == "N" and cfg.actuator.settings.effort_unit == "N"
    assert cfg.limits.max_effort == pytest.approx(380.0 * result.effort_n_per_ma, rel=1e-3)
    assert cfg.decision.lift_effort == pytest.approx(250.0 * result.effort_n_per_ma, rel=1e-3)
    assert operator.asked.count("point_mm") == 6


def test_calibrated_file_drives_the_servo_in_mm_through_the_map_and_in_newtons(tmp_path: Path) -> None:
    """Hand-found stops, a spring reference; then the calibrated rig reports the truth in mm and N."""
    clock = SimulatedClock()
    spring = SpringBetweenJaws(rest_width_mm=40.0, n_per_mm=2.0)
    servo = EmulatedServo(1, 1020, values={"Present Position": 2900}, motor=MotorModel(newton_per_ma=0.02))
    with DynamixelEmulator([servo], world=spring, mechanics=XM_TRUTH, clock=clock) as emu:
        operator = Operator(emu, spring, reference="spring", currents="150, 400", hand=True)
        result = run_calibration(RIGS / "dynamixel_xm430.yaml", operator, tmp_path / "xm.yaml", closed_stop="hand",
                                 points=3, speed_mm_s=30.0, overrides=_on(emu),
                                 clock=clock)
        assert operator.asked[:2] == ["closed_ready", "closed_mm"]
        assert not servo.torque_on
        assert result.effort_n_per_ma == pytest.approx(0.02, rel=0.03)
        assert result.points[0][0] == pytest.approx(2060, abs=1) and result.points[-1][0] == pytest.approx(3050, abs=1)
        cfg = load_rig_config(result.out_path)
        assert cfg.limits.max_opening_mm == pytest.approx(75.0) and cfg.limits.effort_unit == "N"
        spring.present = True
        session = open_gripper(cfg, clock=clock)
        session.guard.connect()
        try:
            session.guard.enable()
            for target in (60.0, 42.0, 20.0):  # the last one squeezes the spring (rest width 40 mm)
                state = move_to(session.guard, clock, target, speed_mm_s=40.0, rate_hz=50.0, timeout_s=0.5)
                assert state.effort_unit == "N"
                if target > spring.rest_width_mm:
                    assert state.opening_mm == pytest.approx(emu.true_opening_mm(), abs=0.2)
                    assert state.opening_mm == pytest.approx(target, abs=0.2)
            # squeezing at Goal Current 600 mA: the reported force is the spring's
            assert state.effort == pytest.approx(spring.force_n(), rel=0.03)
            assert state.opening_mm == pytest.approx(emu.true_opening_mm(), abs=0.2)
        finally:
            session.guard.close()
        assert not servo.torque_on


def test_a_known_weight_gives_n_per_ma_from_the_current_that_lifts_it(tmp_path: Path) -> None:
    clock = SimulatedClock()
    weight = WeightOnAString(rest_width_mm=100.0, kg=1.0)  # engages just below the jaws' release opening
    servo = EmulatedServo(1, 35074, values={"Present Position": 600}, motor=MotorModel(newton_per_ma=0.1))
    with DynamixelEmulator([servo], world=weight, mechanics=RH_TRUTH, clock=clock) as emu:
        operator = Operator(emu, weight, reference="weight")  # type: ignore[arg-type]
        result = run_calibration("rh_p12_rn", operator, tmp_path / "w.yaml", points=2, speed_mm_s=50.0,
                                 overrides=_on(emu), clock=clock)
        assert not servo.torque_on
    (current, force), = result.effort_points
    assert force == pytest.approx(STANDARD_GRAVITY)
    assert current == pytest.approx(STANDARD_GRAVITY / 0.1, abs=1.5)  # the current that holds 9.8 N
    assert result.effort_n_per_ma == pytest.approx(0.1, rel=0.02)
    assert result.config.actuator.settings.calibration.reference == "weight 1 kg"


def test_operator_stop_releases_and_writes_nothing(tmp_path: Path) -> None:
    clock = SimulatedClock()
    spring = SpringBetweenJaws(rest_width_mm=50.0, n_per_mm=5.0)
    stop = StopRequest()
    out = tmp_path / "never.yaml"
    with _rh_emulator(clock, spring, newton_per_ma=0.1) as emu:
        inner = Operator(emu, spring)

        def operator(question: Question) -> str:
            if question.key == "point_mm" and question.index == 1:
                stop.request("SIGINT")  # Ctrl+C while the operator measures the second point
            return inner(question)

        with pytest.raises(OperatorStopError):
            run_calibration("rh_p12_rn", operator, out, points=4, speed_mm_s=50.0, stop=stop, clock=clock,
                            overrides=_on(emu))
        assert not emu.servo(1).torque_on
        assert emu.true_opening_mm() > 95.0  # opened to the rig file's widest opening on the way out
    assert not out.exists()


def test_an_answer_that_breaks_monotonicity_is_asked_again_then_refused(tmp_path: Path) -> None:
    clock = SimulatedClock()
    spring = SpringBetweenJaws(rest_width_mm=50.0, n_per_mm=5.0)
    with _rh_emulator(clock, spring, newton_per_ma=0.1) as emu:
        inner = Operator(emu, spring)
        said: list[str] = []

        def operator(question: Question) -> str:
            return "500" if question.key == "point_mm" else inner(question)  # beyond the open stop

        with pytest.raises(UserError, match="point_mm.*outside"):
            run_calibration("rh_p12_rn", operator, tmp_path / "x.yaml", points=2, speed_mm_s=50.0, clock=clock,
                            overrides=_on(emu), say=said.append)
        assert sum("again" in line for line in said) == 2
        assert not emu.servo(1).torque_on


def test_calibrate_refuses_a_rig_without_a_dynamixel() -> None:
    with pytest.raises(ConfigError, match="needs actuator.driver dynamixel"):
        run_calibration("mock", [])


def test_opening_map_must_be_monotone_and_names_the_key_and_file(tmp_path: Path) -> None:
    text = (RIGS / "dynamixel_xm430.yaml").read_text()
    text = text.replace("    ticks_closed: 2048          # Present Position with the jaws touching\n", "")
    text = text.replace("    ticks_open: 3072            # Present Position fully open\n", "")
    text = text.replace("    open_mm: 80.0\n", "    opening_map: [[2048, 0.0], [2500, 40.0], [2700, 35.0], [3072, 80.0]]\n")
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_rig_config(path)
    message = str(info.value)
    assert str(path) in message and "actuator.dynamixel.opening_map" in message and "not monotone" in message
    line = next(i for i, row in enumerate(text.splitlines(), 1) if row.startswith("    opening_map:"))
    assert f":{line}:" in message
    path.write_text(text.replace("[2700, 35.0]", "[2700, 55.0]"))
    settings = load_rig_config(path).actuator.settings
    assert settings.conversion().to_mm(2500) == pytest.approx(40.0)
    assert settings.conversion().to_ticks(55.0) == pytest.approx(2700.0)


def test_effort_fit_through_the_origin_and_with_an_offset() -> None:
    pairs = [(100.0, 9.5), (200.0, 19.5), (300.0, 29.5)]  # 0.1 N/mA, -0.5 N
    slope, offset, rms = effort_fit(pairs, offset=True)
    assert (slope, offset) == pytest.approx((0.1, -0.5)) and rms == pytest.approx(0.0, abs=1e-9)
    slope, offset, _ = effort_fit(pairs)
    assert offset == 0.0 and slope == pytest.approx((100 * 9.5 + 200 * 19.5 + 300 * 29.5) / (100**2 + 200**2 + 300**2))
    with pytest.raises(UserError, match="two currents"):
        effort_fit([(100.0, 9.5)], offset=True)


def test_a_source_without_calibration_still_loads_as_before() -> None:
    cfg = load_rig_config(RIGS / "dynamixel_xm430.yaml")
    settings = cfg.actuator.settings
    assert settings.effort_unit == "mA" and settings.effort_cap.unit == "mA" and settings.effort_cap.value == 600.0
    assert settings.conversion().to_mm(3072) == pytest.approx(80.0)
    assert open_gripper(cfg).guard.lifecycle is Lifecycle.DISCONNECTED


class _HandsOnStdin(io.StringIO):
    """Typed answers, and a person who moves the jaws by hand when a stop's prompt is answered."""

    def __init__(self, text: str, emu: DynamixelEmulator, moves: dict[int, float]) -> None:
        super().__init__(text)
        self.emu, self.moves, self.lines = emu, moves, 0

    def readline(self, *args: object) -> str:
        if self.lines in self.moves:
            self.emu.move_by_hand(opening_mm=self.moves[self.lines])
        self.lines += 1
        return super().readline(*args)


def test_calibrate_command_line_with_answers_on_stdin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      capsys) -> None:
    """Real time, as the command runs: stops by hand, two points typed from a linear truth."""
    from palpate.policy.cli import main as cli

    servo = EmulatedServo(1, 1020, values={"Present Position": 2700})
    out = tmp_path / "xm_cal.yaml"
    with DynamixelEmulator([servo], mechanics=XM_TRUTH) as emu:
        # truth: 2060 ticks = 0 mm, 3050 ticks = 78 mm (linear); the points sit at 1/3 and 2/3 of the ticks
        answers = "\n0\n\n78\n26\n52\nskip\n"
        monkeypatch.setattr("sys.stdin", _HandsOnStdin(answers, emu, {0: -3.0, 2: 90.0}))  # onto the stops
        code = cli.main(["calibrate", "--config", "dynamixel_xm430", "--out", str(out), "--points", "2",
                         "--closed-stop", "hand", "--speed-mm-s", "60",
                         "--set", f"actuator.dynamixel.port={emu.port}", "--set", "actuator.dynamixel.retries=6"])
        assert not servo.torque_on
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "Opening at the closed stop, measured with calipers (mm) [0]:" in captured.out
    cfg = load_rig_config(out)
    jaw = cfg.actuator.settings.conversion()
    assert jaw.to_mm(2555) == pytest.approx(39.0, abs=0.2) and jaw.to_ticks(78.0) == pytest.approx(3050, abs=1)
    assert cfg.limits.effort_unit == "mA" and cfg.actuator.settings.effort_n_per_ma is None
    assert cfg.actuator.settings.retries == 6  # the session's settings are the copy's
    assert f"palpate calibrate: {out}" in captured.out


def test_jaw_map_is_monotone_exact_both_ways_and_two_points_are_the_old_line() -> None:
    from palpate.actuators.dynamixel_config import TickConversion

    points = [(RH_TRUTH.ticks_at(mm), mm) for mm in np.linspace(1.5, 104.0, 8)]
    jaw = JawMap(points)
    ticks = np.linspace(0, 1150, 1151)
    mm = np.array([jaw.to_mm(t) for t in ticks])
    assert np.all(np.diff(mm) < 0) and jaw.closing_sign == 1  # closing = more ticks, everywhere (also beyond)
    assert max(abs(jaw.to_ticks(jaw.to_mm(t)) - t) for t in ticks) < 1e-6
    for t, opening in points:
        assert jaw.to_mm(t) == pytest.approx(opening, abs=1e-9)
    line = JawMap([(2048, 0.0), (3072, 80.0)])
    old = TickConversion(80.0 / 1024, -2048 * 80.0 / 1024)
    assert line.interpolation == "linear" and line.closing_sign == old.closing_sign
    for t in (0.0, 2048.0, 2500.5, 3072.0, 4095.0):
        assert line.to_mm(t) == pytest.approx(old.to_mm(t)) and line.to_ticks(old.to_mm(t)) == pytest.approx(t)
    with pytest.raises(ValueError, match="ticks must all differ"):
        JawMap([(10, 1.0), (10, 2.0)])
    with pytest.raises(ValueError, match="not monotone"):
        JawMap([(0, 0.0), (10, 5.0), (20, 5.0)])

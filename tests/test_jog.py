"""``palpate jog`` against an emulated XM430 gripper through the real dynamixel-sdk."""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import pytest

from palpate.mocks.clock import SimulatedClock
from palpate.mocks.dynamixel_emulator import DynamixelEmulator, EmulatedServo, JawMechanics
from palpate.policy.cli import main as cli
from palpate.policy.cli.cmd_jog import run_jog
from palpate.policy.loop.calibration import RELEASE_INSET_MM

RIG = Path(__file__).resolve().parents[1] / "configs" / "rigs" / "dynamixel_xm430.yaml"
#: the shipped rig's own (linear) map is the truth here: 2048 ticks = 0 mm, 3072 = 80 mm
XM = JawMechanics(ticks_closed=2048, ticks_open=3072, closed_mm=0.0, open_mm=80.0, stops=True)


def _on(emu: DynamixelEmulator) -> list[str]:
    """The rig on the emulator's port; retries for a busy machine that starves the emulator thread."""
    return [f"actuator.dynamixel.port={emu.port}", "actuator.dynamixel.retries=6"]


def _ticks(opening_mm: float) -> int:
    return round(XM.ticks_at(opening_mm))


def test_jog_steps_move_the_servo_by_the_step_and_exit_open_with_torque_off() -> None:
    clock = SimulatedClock()
    servo = EmulatedServo(1, 1020, values={"Present Position": _ticks(50.0)})
    with DynamixelEmulator([servo], mechanics=XM, clock=clock) as emu:
        truth: list[float] = []

        def keys() -> Iterator[str]:
            for key in ["c", "c", "]", "c", "o", "[", "[", "o", "q", "c"]:  # the last one comes after q
                truth.append(emu.true_opening_mm())
                yield key

        result = run_jog(RIG, keys(), step_mm=1.0, clock=clock, overrides=_on(emu))
        assert not servo.torque_on
        assert emu.true_opening_mm() == pytest.approx(75.0 - RELEASE_INSET_MM, abs=0.2)
    # truth[i] is the opening before key i: c c ] c o [ [ o  ->  -1 -1 . -2 +2 . . +0.5
    moves = [b - a for a, b in zip(truth, truth[1:])]
    expected = [-1.0, -1.0, 0.0, -2.0, 2.0, 0.0, 0.0, 0.5]
    assert moves == pytest.approx(expected, abs=0.15)
    assert [s.target_mm for s in result.steps] == pytest.approx([49.0, 48.0, 46.0, 48.0, 48.5], abs=0.1)
    assert all(s.unit == "mA" for s in result.steps) and result.step_mm == 0.5 and result.safe_state == []


def test_a_jog_step_outside_the_limits_is_refused_and_not_sent() -> None:
    clock = SimulatedClock()
    servo = EmulatedServo(1, 1020, values={"Present Position": _ticks(72.5)})  # 2976 ticks; window ends at 75 mm
    said: list[str] = []
    with DynamixelEmulator([servo], mechanics=XM, clock=clock) as emu:
        goals: list[int] = []

        def keys() -> Iterator[str]:
            for key in ["c", "+", "+", "+", "q"]:  # 70.5, 72.5, 74.5, then 76.5 is beyond the window
                yield key
                goals.append(servo.get("Goal Position"))

        result = run_jog(RIG, keys(), step_mm=2.0, clock=clock, say=said.append,
                         overrides=_on(emu))
        assert not servo.torque_on
    assert result.refused == pytest.approx([76.5])
    assert goals[2] == goals[3] == _ticks(74.5)  # the refused step sent nothing
    assert any(line.startswith("refused: 76.50 mm is outside the opening window 5..75 mm") for line in said)
    assert [s.target_mm for s in result.steps] == pytest.approx([70.5, 72.5, 74.5])
    assert [s.opening_mm for s in result.steps] == pytest.approx([70.5, 72.5, 74.5], abs=0.1)


def test_jog_command_line_reads_one_key_per_line(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    servo = EmulatedServo(1, 1020, values={"Present Position": _ticks(40.0)})
    with DynamixelEmulator([servo], mechanics=XM) as emu:  # real time, as the command runs
        monkeypatch.setattr("sys.stdin", io.StringIO("c\n-\nx\nq\n"))
        settings = [arg for override in _on(emu) for arg in ("--set", override)]
        code = cli.main(["jog", "--config", str(RIG), "--step-mm", "1.5", *settings])
        assert not servo.torque_on
    out = capsys.readouterr().out
    assert code == 0
    assert "target 38.50 mm" in out and "target 37.00 mm" in out and "keys: o/+ open" in out
    assert "2 step(s), 0 refused" in out

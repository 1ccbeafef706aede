"""One shutdown path for SIGINT, SIGTERM and SIGHUP, and the guard that releases a stuck loop.

The signal tests run ``palpate probe`` in a subprocess (signals go to that
process only, never to the test runner): on the mock rig through
``tests/probe_runner.py`` (which reports the mock gripper's true state when it
is closed, and can make the camera block for ever), and on the emulated XM430
servo, whose torque and position the test reads itself.  Every case ends with
the gripper open to the contact opening or wider, torque off, exit code 130,
a stop record whose exit code is the process's, and every record before it
readable.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from palpate.errors import OperatorStopError
from palpate.policy.loop.probe import run_probe
from palpate.policy.loop.records import RunWriter, read_run
from palpate.policy.loop.recording import read_window
from palpate.policy.loop.rig import build_rig, load_rig_config
from palpate.policy.loop.shutdown import (
    AttachedRun,
    MotionFence,
    OnceRelease,
    ShutdownGuard,
    StopRequest,
)

ROOT = Path(__file__).resolve().parents[1]
RUNNER = ROOT / "tests" / "probe_runner.py"
WAIT_S = 90.0


# --------------------------------------------------------------------------- the pieces


def test_levels_sources_and_the_fence():
    stop = StopRequest()
    fence = MotionFence(stop)
    with fence.call():
        pass
    assert stop.request("SIGTERM") == 1 and stop.requested and not stop.now
    with fence.call():  # level 1: the loop finishes its cycle, device calls still pass
        pass
    assert stop.request("SIGHUP") == 2 and stop.request("SIGINT") == 2
    assert stop.describe() == "SIGTERM, SIGHUP, SIGINT"
    with pytest.raises(OperatorStopError, match="stop now"):
        with fence.call():
            pass
    stop.finishing = True  # the loop's own release may use the devices
    with fence.call():
        pass
    assert fence.shut("taken over", timeout_s=1.0)
    with pytest.raises(OperatorStopError, match="taken over"):
        fence.check()


def test_the_release_runs_once_whichever_thread_asks():
    calls = []
    gate = threading.Event()

    def release():
        calls.append(threading.current_thread().name)
        gate.wait(5)
        return ["one problem"]

    once = OnceRelease(release)
    results = []
    threads = [threading.Thread(target=lambda: results.append(once("t"))) for _ in range(4)]
    for t in threads:
        t.start()
    time.sleep(0.1)
    assert once("busy", timeout_s=0.05) is None  # another release is still running
    gate.set()
    for t in threads:
        t.join(5)
    assert len(calls) == 1 and results == [["one problem"]] * 4 and once.done


def test_the_guard_releases_a_loop_that_does_not_stop_in_time():
    stop = StopRequest()
    released, recorded, exits = [], [], []
    fence = MotionFence(stop)
    run = AttachedRun(fence, OnceRelease(lambda: released.append(1) or []),
                      record=lambda reason, problems: recorded.append(reason) or 130)
    stop.attach(run)
    guard = ShutdownGuard(stop, stop_within_s=0.1, finish_within_s=0.2, on_forced_exit=exits.append).start()
    try:
        stop.request("SIGTERM")
        deadline = time.monotonic() + 10
        while not exits and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        guard.close()
    assert released == [1] and exits == [130] and guard.took_over
    assert "within 0.2 s of the first signal (SIGTERM)" in recorded[0]
    with pytest.raises(OperatorStopError):
        fence.check()  # the loop can no longer touch the gripper


def test_the_guard_leaves_a_loop_that_releases_on_its_own_alone():
    stop = StopRequest()
    released = []
    run = AttachedRun(MotionFence(stop), OnceRelease(lambda: released.append("guard") or []))
    stop.attach(run)
    guard = ShutdownGuard(stop, stop_within_s=0.1).start()
    try:
        stop.request("SIGINT")
        stop.request("SIGINT")
        stop.finishing = True  # the loop began its release in time
        time.sleep(0.4)
    finally:
        guard.close()
    assert released == [] and not guard.took_over


def test_a_stuck_loop_is_released_by_the_guard_in_process(tmp_path):
    """The camera blocks mid-window until the guard has opened the gripper and turned torque off."""
    cfg = load_rig_config(overrides=["camera.synthetic.object=F1"])
    rig = build_rig(cfg)
    gripper = rig.actuator.actuator
    stop = StopRequest()
    camera = rig.camera
    seen = {}

    class Stuck:
        fps = camera.fps
        reads = 0

        def open(self):
            camera.open()

        def close(self):
            camera.close()

        def read(self):
            Stuck.reads += 1
            if Stuck.reads == 95:
                stop.request("test")
                stop.request("test")
                deadline = time.monotonic() + 20
                while gripper.torque_on and time.monotonic() < deadline:
                    time.sleep(0.01)
                seen["torque_on"], seen["opening"] = gripper.torque_on, gripper.motor_opening_mm
            return camera.read()

    rig.camera = Stuck()
    writer = RunWriter(tmp_path, "stuck")
    guard = ShutdownGuard(stop, stop_within_s=0.2).start()
    try:
        result = run_probe(rig, writer=writer, stop=stop)
    finally:
        guard.close()
    run = read_run(writer.path)
    assert guard.took_over and seen["torque_on"] is False
    assert seen["opening"] >= result.contact_mm - 1e-6
    assert result.status == "operator_stop" and "shutdown guard" in result.reason
    assert run.complete and run.stop["exit_code"] == 130 == result.exit_code
    assert run.stop["status"] == "operator_stop" and "shutdown guard" in run.stop["reason"]


# --------------------------------------------------------------------------- real signals, subprocesses


def _wait_for(predicate, timeout_s: float = WAIT_S, what: str = "the run") -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"{what}: not in time")


def _records_file(out: Path) -> Path | None:
    found = list(out.glob("*/records.jsonl"))
    return found[0] if found else None


def _window_recorded(out: Path) -> bool:
    records = _records_file(out)
    return records is not None and '"event": "window"' in records.read_text(encoding="utf-8")


def _check_records(out: Path, returncode: int) -> dict:
    """The stop record has the process's exit code, and everything before it reads back."""
    run = read_run(_records_file(out).parent)
    assert run.complete, "start and stop records, no torn line"
    assert run.stop["exit_code"] == returncode == 130 and run.stop["status"] == "operator_stop"
    assert run.of("approach") and read_window(run.path, run.of("approach")[0]["file"]).trace.opening_mm.size
    for window in run.of("reference") + run.of("window"):
        assert read_window(run.path, window["file"]).frames.ndim == 3
    return {"run": run, "contact_mm": run.of("contact")[0]["opening_mm"]}


def _probe_on_the_mock(tmp_path, env_extra=None, stdout=subprocess.DEVNULL):
    out = tmp_path / "runs"
    truth = tmp_path / "truth.json"
    env = {**os.environ, "PALPATE_TRUTH": str(truth), **(env_extra or {})}
    proc = subprocess.Popen([sys.executable, str(RUNNER), "probe", "--object", "F1", "--out", str(out)],
                            stdout=stdout, stderr=subprocess.PIPE, env=env)
    return proc, out, truth


def _end(proc, timeout_s: float = WAIT_S) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate(timeout=10)
        raise
    return proc.returncode, err.decode(errors="replace")


def _assert_mock_safe(truth: Path, contact_mm: float) -> dict:
    state = json.loads(truth.read_text(encoding="utf-8"))
    assert state["torque_on"] is False
    assert state["motor_opening_mm"] >= contact_mm - 1e-6, "open to contact or wider"
    return state


@pytest.mark.parametrize(
    ("signals", "gap_s"),
    [
        ((signal.SIGINT,), 0.0),
        ((signal.SIGINT, signal.SIGINT), 0.002),  # two fast Ctrl+C
        ((signal.SIGTERM,), 0.0),
        ((signal.SIGHUP,), 0.0),
        ((signal.SIGTERM, signal.SIGHUP), 0.01),
    ],
    ids=["sigint", "sigint-twice", "sigterm", "sighup", "sigterm-then-sighup"],
)
def test_a_signal_mid_window_opens_turns_torque_off_and_records_the_exit_code(tmp_path, signals, gap_s):
    proc, out, truth = _probe_on_the_mock(tmp_path)
    try:
        _wait_for(lambda: _window_recorded(out) or proc.poll() is not None, what="a window")
        assert proc.poll() is None, "the probe ended before the signal"
        for signum in signals:
            proc.send_signal(signum)
            time.sleep(gap_s)
    finally:
        code, err = _end(proc)
    assert "Traceback" not in err, err
    found = _check_records(out, code)
    _assert_mock_safe(truth, found["contact_mm"])
    reason = found["run"].stop["reason"]
    assert signal.Signals(signals[0]).name in reason, reason


def test_sighup_with_the_terminal_gone_still_exits_130(tmp_path):
    """A dropped SSH session: the output pipe is closed before SIGHUP; printing fails, the exit code does not."""
    proc, out, truth = _probe_on_the_mock(tmp_path, stdout=subprocess.PIPE)
    try:
        _wait_for(lambda: _window_recorded(out) or proc.poll() is not None, what="a window")
        proc.stdout.close()
        proc.send_signal(signal.SIGHUP)
        code = proc.wait(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        proc.stderr.close()
    found = _check_records(out, code)
    _assert_mock_safe(truth, found["contact_mm"])


@pytest.mark.parametrize(("signals", "env"), [
    ((signal.SIGINT, signal.SIGINT), {"PALPATE_STOP_WITHIN_S": "0.5"}),
    ((signal.SIGTERM,), {"PALPATE_FINISH_WITHIN_S": "1.0"}),
], ids=["sigint-twice", "sigterm"])
def test_a_stuck_loop_is_released_by_the_guard(tmp_path, signals, env):
    """The camera blocks for ever mid-window: the guard opens, turns torque off, records and exits 130."""
    proc, out, truth = _probe_on_the_mock(tmp_path, {"PALPATE_STALL_AT": "95", **env})
    try:
        _wait_for(lambda: proc.poll() is not None or _stalled(out), what="the stall")
        assert proc.poll() is None, "the probe ended before the signal"
        for signum in signals:
            proc.send_signal(signum)
            time.sleep(0.01)
    finally:
        code, err = _end(proc, timeout_s=60)
    found = _check_records(out, code)
    state = _assert_mock_safe(truth, found["contact_mm"])
    assert state["thread"] == "palpate-shutdown-guard", "released by the guard, not by the stuck loop"
    assert "shutdown guard" in found["run"].stop["reason"]


def _stalled(out: Path) -> bool:
    """The still reference is recorded and nothing moves on (the camera blocks at read 95, in window 0)."""
    records = _records_file(out)
    if records is None or '"event": "reference"' not in records.read_text(encoding="utf-8"):
        return False
    size = records.stat().st_size
    time.sleep(0.5)
    return records.stat().st_size == size


def test_sigterm_on_the_emulated_dynamixel_leaves_torque_off_and_the_jaws_open(tmp_path):
    """The issue's case: SIGTERM used to leave the servo squeezing with torque on."""
    pytest.importorskip("dynamixel_sdk")
    from palpate.mocks.catalogue import get_object
    from palpate.mocks.dynamixel_emulator import DynamixelEmulator, EmulatedServo, MotorModel
    from palpate.mocks.world import World
    from test_probe_emulators import NEWTON_PER_MA, XM_MECHANICS, _dynamixel_overrides

    for attempt in range(2):  # a real-time bus across two busy processes may drop a reply: one more try
        world = World(get_object("F1"))
        servo = EmulatedServo(1, 1020, values={"Present Position": 2950},
                              motor=MotorModel(newton_per_ma=NEWTON_PER_MA))
        out = tmp_path / f"runs-{attempt}"
        with DynamixelEmulator([servo], world=world, mechanics=XM_MECHANICS) as emu:
            argv = ["probe", "--out", str(out), "--set", "clock=realtime"]
            for item in _dynamixel_overrides(emu.port, "F1"):
                argv += ["--set", item]
            proc = subprocess.Popen([sys.executable, "-m", "palpate.policy.cli.main", *argv],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            try:
                _wait_for(lambda: _window_recorded(out) or proc.poll() is not None, what="a window")
                ended_early = proc.poll() is not None
                if not ended_early:
                    proc.send_signal(signal.SIGTERM)
            finally:
                code, err = _end(proc)
            torque_on, opening = servo.torque_on, XM_MECHANICS.opening_mm(servo.position_ticks)
        if not ended_early:
            break
    assert not ended_early, f"the probe ended before the signal twice: {err}"
    found = _check_records(out, code)
    assert torque_on is False, err
    assert opening >= found["contact_mm"] - 0.5, "open to contact or wider (the servo's own position)"
    assert "SIGTERM" in found["run"].stop["reason"]

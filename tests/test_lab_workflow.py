"""A lab's first session on the emulated Dynamixel rig, end to end (issue 12's "what it must show").

calibrate -> cameras (the virtual camera) -> dry run -> probe -> report ->
replay, each step through the same entry points the commands use, on the
shipped ``dynamixel_xm430`` rig file: the real dynamixel-sdk talks to the
emulated servo on a pseudo-terminal, whose jaws have hard stops and move the
simulated world.  The first emulator session has a force gauge between the
jaws (the calibration's reference); the second squeezes the catalogue's
soft foam F1, filmed by the synthetic camera.
"""

from __future__ import annotations


import cv2
import numpy as np
import pytest

from palpate.actuators.base import Lifecycle
from palpate.mocks.catalogue import get_object
from palpate.mocks.clock import SimulatedClock
from palpate.mocks.dynamixel_emulator import DynamixelEmulator, EmulatedServo, JawMechanics, MotorModel
from palpate.mocks.world import World
from palpate.policy.cli.cmd_cameras import preview
from palpate.policy.cli.main import main
from palpate.policy.cli.report_page import write_report
from palpate.policy.cli.report_replay import replay_run
from palpate.policy.loop.calibration import run_calibration
from palpate.policy.loop.probe import run_probe
from palpate.policy.loop.records import RunWriter, read_run
from palpate.policy.loop.recording import read_window
from palpate.policy.loop.rig import build_rig, load_rig_config

from chromium import MISSING_REASON, check_page_in_chromium, chromium_executable
from emulated_lab import Operator, SpringBetweenJaws

#: the lab's gripper: stops a little inside the file's example numbers (2048..3072 ticks for 0..80 mm)
TRUTH = JawMechanics(ticks_closed=2060, ticks_open=3050, closed_mm=0.0, open_mm=78.0, stops=True)
#: the servo's motor: squeezing force per mA of current, the truth the effort calibration must find
NEWTON_PER_MA = 0.005
#: the virtual camera films the soft foam the second session squeezes, small and fast
CAMERA = ["camera.source=synthetic", "camera.synthetic.object=F1", "camera.synthetic.scene.size=[128, 96]"]


def _servo() -> EmulatedServo:
    return EmulatedServo(1, 1020, values={"Present Position": 2950}, motor=MotorModel(newton_per_ma=NEWTON_PER_MA))


def _port(emu: DynamixelEmulator) -> list[str]:
    return [f"actuator.dynamixel.port={emu.port}", "actuator.dynamixel.retries=6"]  # a busy CI machine


@pytest.fixture(scope="module")
def lab(tmp_path_factory) -> dict:
    """The whole session, once: the calibrated file, the camera preview, the dry run and the probe's run folder."""
    root = tmp_path_factory.mktemp("lab")
    out: dict = {"root": root}
    clock = SimulatedClock()
    gauge = SpringBetweenJaws(rest_width_mm=40.0, n_per_mm=0.4)
    with DynamixelEmulator([_servo()], world=gauge, mechanics=TRUTH, clock=clock) as emu:
        out["calibration"] = run_calibration(
            "dynamixel_xm430", Operator(emu, gauge, reference="gauge", currents="200, 500"), root / "my_rig.yaml",
            closed_stop="auto", points=5, speed_mm_s=50.0, overrides=_port(emu), clock=clock)
        out["calibration_servo_torque"] = emu.servo(1).torque_on
    calibrated = root / "my_rig.yaml"
    out["calibrated"] = calibrated

    cfg = load_rig_config(calibrated, overrides=CAMERA)
    out["preview"] = preview(camera=build_rig(cfg, clock=SimulatedClock()).camera, seconds=1.0,
                             out=root / "camera.png")

    out["dry_run_code"] = main(["probe", "--config", str(calibrated), *sum((["--set", o] for o in CAMERA), []),
                                "--dry-run", "--out", str(root / "dry")])

    clock = SimulatedClock()
    world = World(get_object("F1"))
    servo = _servo()
    with DynamixelEmulator([servo], world=world, mechanics=TRUTH, clock=clock) as emu:
        rig = build_rig(load_rig_config(calibrated, overrides=[*CAMERA, *_port(emu)]), clock=clock, world=world)
        writer = RunWriter(root / "runs", "first-probe")
        out["result"] = run_probe(rig, writer=writer)
        out["probe_servo_torque"] = servo.torque_on
        out["lifecycle"] = rig.actuator.lifecycle
    out["run"] = writer.path
    return out


def test_calibration_finds_the_jaws_and_newtons_and_writes_a_file_that_loads(lab):
    assert not lab["calibration_servo_torque"]  # left with torque off
    cfg = load_rig_config(lab["calibrated"])
    dxl = cfg.actuator.settings
    conversion = dxl.conversion()
    for ticks in (2100, 2500, 3000):
        assert conversion.to_mm(ticks) == pytest.approx(TRUTH.opening_mm(ticks), abs=0.2)
    assert dxl.effort_n_per_ma == pytest.approx(NEWTON_PER_MA, rel=0.05)
    assert cfg.limits.effort_unit == "N" and dxl.calibration is not None


def test_the_virtual_camera_preview_saves_a_frame_at_the_rigs_rate(lab):
    result = lab["preview"]
    frame = cv2.imread(str(result.image), cv2.IMREAD_UNCHANGED)
    assert frame is not None and frame.shape[:2] == (96, 128) and float(frame.std()) > 5.0  # a textured object
    assert result.measured_fps == pytest.approx(60.0, rel=0.02)
    assert result.frames >= 55


def test_the_dry_run_of_the_calibrated_file_passes(lab, capsys):
    assert lab["dry_run_code"] == 0


def test_the_probe_decides_soft_in_newtons_and_leaves_the_gripper_safe(lab):
    result = lab["result"]
    assert (result.status, result.decision.category) == ("enough", "soft"), result.reason
    # in N now: the grip check's proved force against the file's lifting effort (300 mA, calibrated to ~1.5 N)
    lift_n = load_rig_config(lab["calibrated"]).decision.lift_effort
    assert lift_n == pytest.approx(300 * NEWTON_PER_MA, rel=0.05)
    assert result.decision.effort_unit == "N" and result.limits.respected
    assert result.decision.graspable == (max(result.grip_check.peak_effort) >= lift_n)
    assert not lab["probe_servo_torque"] and lab["lifecycle"] is Lifecycle.CLOSED
    run = read_run(lab["run"])
    assert run.complete
    assert run.start["device"]["camera"]["source"] == "synthetic"
    windows = run.of("window")
    assert windows
    recording = read_window(lab["run"], windows[-1]["file"])
    assert recording.files["video"].endswith(".mkv") and recording.frames.shape[1:3] == (96, 128)
    assert np.array_equal(recording.frames, np.round(recording.frames))  # 8-bit levels, stored losslessly
    assert recording.effort_unit == "N"


def test_the_report_page_of_the_run_is_self_contained(lab):
    page = write_report(lab["run"], lab["root"] / "report.html")
    html = page.read_text(encoding="utf-8")
    assert "src=\"http" not in html and "href=\"http" not in html  # nothing fetched
    assert "F1" in html and "soft" in html
    assert html.count("data:image/png;base64,") >= 6


@pytest.mark.skipif(chromium_executable() is None, reason=MISSING_REASON)
def test_the_report_page_loads_clean_in_headless_chromium(lab):
    page = write_report(lab["run"], lab["root"] / "report-browser.html")
    check = check_page_in_chromium(page)
    assert check.ok, check.problems


def test_replay_with_the_runs_settings_gives_the_recorded_numbers(lab):
    rows = replay_run(lab["run"])
    assert rows and all(row.problem is None for row in rows)
    for row in rows:
        if row.recorded is None:
            continue
        for name in ("energy", "snr", "nu"):
            recorded, new = getattr(row.recorded, name), getattr(row.new, name)
            if recorded is None:
                assert new is None
            else:
                assert new == pytest.approx(recorded, rel=1e-6, abs=1e-12)

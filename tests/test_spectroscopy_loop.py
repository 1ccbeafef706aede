"""The loop's spectroscopy phase on the mock rig: after "enough", a few periods, within the limits, recorded.

The object is the catalogue's viscoelastic gel V1 (a standard linear
solid), whose complex stiffness (``ObjectSpec.complex_stiffness``) is the
truth.  One setting differs from the shipped mock rig, for the truth's
sake: rigid fingers (``actuator.mock.jaw_stiffness_n_per_mm=null``); the
gripper measures its own position, so compliant fingers in series would be
part of what it measures (the report draws that truth too).  The damage
rule is the shipped one: the gel's relaxation at rest is not a set.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from palpate.config import ConfigError
from palpate.jsonable import to_json
from palpate.mocks.catalogue import get_object
from palpate.perception.frequency_response import FrequencyPoint, FrequencyResponse
from palpate.policy.cli.main import main
from palpate.policy.cli.report_figures import FREQUENCY_RESPONSE_PNG
from palpate.policy.cli.report_page import write_report
from palpate.policy.loop.decision import DAMPED_LOSS_TANGENT, LOSS_TANGENT_FEATURE, Findings, assemble_findings, \
    ForceCurve, decide
from palpate.policy.loop.probe import run_probe
from palpate.policy.loop.records import RunWriter, read_run
from palpate.policy.loop.recording import read_window
from palpate.policy.loop.rig import DecisionSettings, ProbeSettings, SpectroscopySettings, build_rig, load_rig_config
from palpate.policy.loop.shutdown import StopRequest
from palpate.policy.loop.spectroscopy import median_loss_tangent
from palpate.policy.loop.status import Status

#: the settings every run here shares (see the module docstring)
V1_RIG = ["camera.synthetic.object=V1", "actuator.mock.jaw_stiffness_n_per_mm=null"]
ON = ["probe.spectroscopy.enabled=true"]
#: the phase without the visible strain (faster: for the runs that test stops)
MECHANICAL = ["probe.spectroscopy.visual=false"]
#: the issue's bound on the recovered storage stiffness and loss tangent, relative
TOLERANCE = 0.10


def _sets(overrides: list[str]) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


@pytest.fixture(scope="module")
def probed(tmp_path_factory):
    """``palpate probe`` on V1 with the phase on (the default periods: a decade, 0.5-5 Hz)."""
    out = tmp_path_factory.mktemp("runs")
    import contextlib
    import io

    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(io.StringIO()):
        code = main(["probe", "--json", "--out", str(out), *_sets(V1_RIG + ON)])
    result = json.loads(stdout.getvalue())
    return {"code": code, "result": result, "run": read_run(result["run_dir"])}


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """The same probe with the phase off (the default)."""
    cfg = load_rig_config(overrides=V1_RIG)
    writer = RunWriter(tmp_path_factory.mktemp("plain"), "plain")
    result = run_probe(build_rig(cfg), writer=writer)
    return {"result": result, "run": read_run(writer.path)}


def test_the_phase_is_off_by_default_and_a_set_turns_it_on():
    assert ProbeSettings().spectroscopy.enabled is False
    assert load_rig_config().probe.spectroscopy.enabled is False
    cfg = load_rig_config(overrides=["probe.spectroscopy.enabled=true", "probe.spectroscopy.periods_s=[4, 0.4]"])
    assert cfg.probe.spectroscopy.enabled and cfg.probe.spectroscopy.periods_s == (4.0, 0.4)


@pytest.mark.parametrize(("overrides", "message"), [
    (["probe.spectroscopy.periods_s=[1, 0.05]"], "probe.spectroscopy.periods_s: 0.05 s at the camera's 60 fps"),
    (["probe.spectroscopy.periods_s=[1, 1]"], "each period once"),
    (["probe.spectroscopy.periods_s=[]"], "at least one period"),
    (["probe.spectroscopy.preload_fraction=0.8", "probe.spectroscopy.amplitude_fraction=0.3"],
     "preload_fraction + amplitude_fraction must be at most 1"),
    (["probe.spectroscopy.cycles=2"], "probe.spectroscopy.cycles: must be >= 3"),
])
def test_bad_spectroscopy_settings_are_refused_naming_the_key(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("+", r"\+")):
        load_rig_config(overrides=["probe.spectroscopy.enabled=true", *overrides])


def test_a_short_period_is_only_refused_when_the_phase_is_on():
    cfg = load_rig_config(overrides=["probe.spectroscopy.periods_s=[0.05]"])
    assert cfg.probe.spectroscopy.periods_s == (0.05,)
    assert SpectroscopySettings(enabled=True, periods_s=(0.05,)).periods_s == (0.05,)  # the rate is the rig's
    with pytest.raises(ConfigError, match="fewer than 5 frames"):
        load_rig_config(overrides=["probe.spectroscopy.periods_s=[0.05]", "probe.spectroscopy.enabled=true"])


def test_the_phase_runs_after_enough_and_before_the_grip_check(probed):
    run, result = probed["run"], probed["result"]
    assert probed["code"] == 0 and result["status"] == "enough"
    seq = {name: [e["seq"] for e in run.of(name)] for name in ("window", "spectroscopy_step", "spectroscopy",
                                                                "grip_check")}
    assert len(seq["spectroscopy_step"]) == 4 and len(seq["spectroscopy"]) == 1
    assert max(seq["window"]) < min(seq["spectroscopy_step"]) < max(seq["spectroscopy_step"]) \
        < seq["spectroscopy"][0] < seq["grip_check"][0]
    last_window = run.of("window")[-1]
    assert last_window["trials"][-1]["action"] == "enough"
    steps = run.of("spectroscopy_step")
    assert [s["period_s"] for s in steps] == [2.0, 1.0, 0.5, 0.2]
    assert all(s["complete"] and s["cycles"] == 3 and s["point"] is not None for s in steps)


def test_every_command_kept_the_limits_and_no_squeeze_went_deeper_than_the_window(probed):
    run, result = probed["run"], probed["result"]
    limits = result["limits"]
    assert limits["respected"] and limits["commands_clamped"] == 0, limits["violations"]
    cfg = load_rig_config(overrides=V1_RIG + ON)
    contact = run.of("contact")[0]["opening_mm"]
    spectro = run.of("spectroscopy")[0]
    window_amplitude = spectro["window_amplitude_mm"]
    assert math.isclose(window_amplitude, run.of("window")[-1]["amplitude_mm"])
    for step in run.of("spectroscopy_step"):
        trace = read_window(run.path, step["file"]).trace
        depth = contact - trace.opening_mm
        assert depth.max() <= window_amplitude + 0.05  # the measured squeeze, with the lag's overshoot
        assert contact - trace.commanded_mm.min() <= window_amplitude + 1e-9
        speed = np.abs(np.diff(trace.commanded_mm) / np.diff(trace.t_s))
        assert speed.max() <= cfg.limits.max_speed_mm_s
        assert step["amplitude_mm"] <= cfg.limits.max_speed_mm_s * step["period_s"] / math.pi


def test_the_records_hold_the_response_and_the_result_too(probed):
    run, result = probed["run"], probed["result"]
    (spectro,) = run.of("spectroscopy")
    assert spectro["complete"] and spectro["effort_unit"] == "N"
    assert spectro["points"] == result["frequency_response"] == run.stop["result"]["frequency_response"]
    assert [p["frequency_hz"] for p in spectro["points"]] == [0.5, 1.0, 2.0, 5.0]
    tangents = [p["loss_tangent"] for p in spectro["points"]]
    assert spectro["loss_tangent"] == pytest.approx(float(np.median(tangents)))
    steps = {s["index"]: s["point"] for s in run.of("spectroscopy_step")}
    assert [steps[k] for k in range(4)] == spectro["points"]  # each step's record holds its own point


def test_storage_and_loss_tangent_match_the_gel_within_ten_percent_over_a_decade(probed):
    run = probed["run"]
    spec = get_object("V1")
    steps = run.of("spectroscopy_step")
    for step in steps:
        point = step["point"]
        truth = spec.complex_stiffness(point["frequency_hz"], step["mean_compression_mm"])
        assert point["storage"] == pytest.approx(truth.real, rel=TOLERANCE), point
        assert point["loss_tangent"] == pytest.approx(truth.imag / truth.real, rel=TOLERANCE), point
    frequencies = [s["point"]["frequency_hz"] for s in steps]
    assert max(frequencies) / min(frequencies) >= 10.0


def test_the_visible_strain_is_measured_from_the_frames_of_each_period(probed):
    """Rigid fingers: 1 mm of squeeze strains the gel's visible width by about 1 / its squeezed width.

    The strain is per mm of the COMMANDED squeeze, so its lag holds the
    gripper's own lag behind its commands, which grows with frequency.
    """
    steps = probed["run"].of("spectroscopy_step")
    points = [s["point"] for s in steps]
    assert all(p["strain_ratio_magnitude"] is not None for p in points), [s["problem"] for s in steps]
    width = get_object("V1").rest_width_mm - steps[0]["mean_compression_mm"]
    assert points[0]["strain_ratio_magnitude"] == pytest.approx(1.0 / width, rel=0.15)
    lags = [p["strain_lag_rad"] for p in points]
    assert all(b > a for a, b in zip(lags, lags[1:])) and abs(lags[0]) < math.radians(10)


def test_the_decision_calls_the_gel_damped_from_its_loss_tangent(probed):
    decision = probed["result"]["decision"]
    tangent = probed["result"]["frequency_response"]
    median = float(np.median([p["loss_tangent"] for p in tangent]))
    truth = float(np.median([get_object("V1").complex_stiffness(f).imag / get_object("V1").complex_stiffness(f).real
                             for f in (0.5, 1.0, 2.0, 5.0)]))
    assert truth > DAMPED_LOSS_TANGENT  # the gel is damped by its physics, not by the measurement
    assert decision["loss_tangent"] == pytest.approx(median) and decision["damped"] is True
    assert "damped, fluid-like" in decision["reason"] and f"{median:.2f}" in decision["reason"]
    assert decision["category"] == "soft"


def test_without_the_phase_the_run_is_unchanged(plain, probed):
    result, run = plain["result"], plain["run"]
    assert result.frequency_response is None and result.to_plain()["frequency_response"] is None
    assert not run.of("spectroscopy") and not run.of("spectroscopy_step")
    assert "loss_tangent" not in result.decision.to_plain() and "damped" not in result.decision.reason
    assert not list(run.path.glob("spectroscopy*")) and not (run.path / FREQUENCY_RESPONSE_PNG).exists()
    # the windows before the phase are the same squeezes with the same findings
    with_phase = probed["result"]["windows"]
    assert to_json(result.windows) == with_phase


def _findings(loss_tangent):
    curve = ForceCurve([0.5, 1.0, 2.0], [0.5, 1.0, 2.5], "N", "windows")
    return assemble_findings(Status.ENOUGH, "enough", contact_mm=50.0, curve=curve, vision=None, snr_threshold=1.0,
                             loss_tangent=loss_tangent)


@pytest.mark.parametrize("tangent", [0.1, DAMPED_LOSS_TANGENT * 0.99, DAMPED_LOSS_TANGENT * 1.01, 1.2])
def test_decide_uses_the_loss_tangent_only_as_documented(tangent):
    settings = DecisionSettings()
    without = decide(_findings(None), settings)
    with_it = decide(_findings(tangent), settings)
    damped = tangent > DAMPED_LOSS_TANGENT
    assert with_it.damped is damped and with_it.to_plain()["loss_tangent"] == tangent
    assert ("damped, fluid-like" in with_it.reason) is damped
    assert with_it.reason.startswith(without.reason)  # the same rules, a note added
    assert (with_it.graspable, with_it.category, with_it.closing_past_contact_mm) == \
        (without.graspable, without.category, without.closing_past_contact_mm)
    assert without.damped is None and "damped" not in without.to_plain()


def test_the_loss_tangent_is_a_feature_only_when_measured():
    assert LOSS_TANGENT_FEATURE not in _findings(None).features
    assert _findings(0.42).features[LOSS_TANGENT_FEATURE] == 0.42
    assert Findings(Status.ENOUGH, "", 50.0).loss_tangent is None


def test_each_step_is_clipped_to_what_the_limits_allow_at_its_speed():
    """The plan: amplitude_fraction x the window's amplitude, capped at each period by the ceiling given."""
    from palpate.policy.loop.probe import amplitude_ceiling
    from palpate.policy.loop.spectroscopy import MIN_STEP_AMPLITUDE_MM, SpectroscopyPhase

    cfg = load_rig_config(overrides=["limits.max_speed_mm_s=4", "probe.spectroscopy.periods_s=[2, 0.5, 0.1]",
                                     "probe.spectroscopy.amplitude_fraction=0.5",
                                     "probe.spectroscopy.preload_fraction=0.5"])
    limits, contact_mm = cfg.limits, 50.0

    def ceiling(period_s):
        return amplitude_ceiling(limits, contact_mm, period_s, 60.0)

    phase = SpectroscopyPhase(None, None, None, None, cfg.probe.spectroscopy, cfg.probe.damage,
                              window_amplitude_mm=2.0, ceiling_mm=ceiling)
    steps = phase.plan()
    assert [s.period_s for s in steps] == [2.0, 0.5, 0.1]
    assert steps[0].amplitude_mm == pytest.approx(1.0)  # 0.5 x 2 mm: the speed allows 2.5 mm at 2 s
    assert steps[1].amplitude_mm == pytest.approx(0.99 * 4 * 0.5 / math.pi)  # pi A / T at most 4 mm/s
    assert all(s.target_amplitude_mm == 1.0 for s in steps) and phase.preload_mm == pytest.approx(1.0)
    for step in steps:
        assert math.pi * step.amplitude_mm / step.period_s <= limits.max_speed_mm_s
    assert steps[2].amplitude_mm == pytest.approx(0.99 * 4 * 0.1 / math.pi)  # 0.126 mm: small, still run
    assert steps[2].amplitude_mm > MIN_STEP_AMPLITUDE_MM


def test_median_loss_tangent_leaves_out_non_finite_points():
    def point(f, tangent):
        return FrequencyPoint(f, complex(1, tangent), 0.0, 1.0, tangent, tangent, 0.0, 0.0, "N")

    response = FrequencyResponse((point(1, 0.2), point(2, math.inf), point(3, 0.4), point(4, 0.5)))
    assert median_loss_tangent(response) == pytest.approx(0.4)
    assert median_loss_tangent(None) is None and median_loss_tangent(FrequencyResponse(())) is None


def test_probe_writes_the_figure_and_analyze_prints_the_table(probed, capsys):
    run = probed["run"]
    png = run.path / FREQUENCY_RESPONSE_PNG
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["analyze", str(run.path)]) == 0
    out = capsys.readouterr().out
    table = out[out.index("frequency response (spectroscopy"):].splitlines()
    assert "truth: the mock world's V1" in table[0]
    rows = [line.split() for line in table[2:6]]
    assert [float(r[0]) for r in rows] == [0.5, 1.0, 2.0, 5.0]
    for row, point in zip(rows, run.of("spectroscopy")[0]["points"]):
        assert float(row[3]) == pytest.approx(point["storage"], rel=1e-3)  # storage column
        truth = get_object("V1").complex_stiffness(point["frequency_hz"])
        assert float(row[-2]) == pytest.approx(truth.real, rel=1e-3)  # the truth column beside it


@pytest.fixture(scope="module")
def page(probed, tmp_path_factory) -> Path:
    """The run's report page, written once."""
    return Path(write_report(probed["run"].path, tmp_path_factory.mktemp("page") / "report.html"))


def test_the_report_page_shows_the_frequency_response(page):
    text = page.read_text(encoding="utf-8")
    section = text[text.index('<section id="frequency-response">'):]
    section = section[: section.index("</section>")]
    assert "Frequency response (spectroscopy)" in section
    assert section.count('<img class="fig" alt="frequency response') == 1
    assert "the mock world&#x27;s V1" in section or "the mock world's V1" in section
    header = section[section.index("<table>"):section.index("</tr>")]
    assert "true storage" in header and "loss tangent" in header
    assert section.count("<tr>") == 1 + 4  # a header and one row per frequency
    summary = text[text.index('<section id="summary">'):text.index('<section id="probe">')]
    assert "loss tangent (spectroscopy)" in summary


def test_the_report_page_loads_in_chromium(page):
    chromium = pytest.importorskip("chromium")
    if chromium.chromium_executable() is None:
        pytest.skip(chromium.MISSING_REASON)
    check = chromium.check_page_in_chromium(page)
    assert check.ok, check.problems
    assert "Frequency response (spectroscopy)" in check.headings
    assert all(i["complete"] and i["naturalWidth"] > 0 and i["decoded"] for i in check.images)
    assert any("frequency response" in (i.get("alt") or "") for i in check.images)


# --------------------------------------------------------------------------- stops and damage


def _during_the_second_step(tmp_path, action):
    """A run in which ``action(rig, stop)`` happens in the middle of the second spectroscopy step."""
    cfg = load_rig_config(overrides=V1_RIG + ON + MECHANICAL + ["probe.spectroscopy.periods_s=[0.5, 1.0]",
                                                                "probe.grip_check.enabled=false",
                                                                "probe.ramp.amplitude_start_mm=1.4"])  # fewer windows
    rig = build_rig(cfg)
    stop = StopRequest()
    writer = RunWriter(tmp_path, "cut")
    camera, frames_into_step = rig.camera, []
    read = camera.read

    def listen(record):
        if record.get("event") == "spectroscopy_step":
            frames_into_step.append(0)  # the next step's frames are counted from here

    def counted_read():
        if frames_into_step:
            frames_into_step[0] += 1
            if frames_into_step[0] == 25:  # 0.42 s into the 1 s squeeze: mid-cycle
                action(rig, stop)
        return read()

    camera.read = counted_read
    writer.listeners.append(listen)
    result = run_probe(rig, writer=writer, stop=stop)
    return result, read_run(writer.path), rig.actuator.actuator


def _stop_during_the_phase(tmp_path, *, times: int):
    """A run whose operator stop (``times`` requests) comes in the middle of the second spectroscopy step."""
    def request(_rig, stop):
        for _ in range(times):
            stop.request("SIGINT")

    return _during_the_second_step(tmp_path, request)


@pytest.mark.parametrize("times", [1, 2], ids=["first-stop-ends-the-cycle", "second-stop-stops-now"])
def test_an_operator_stop_during_the_phase_still_ends_open_with_torque_off(tmp_path, times):
    result, run, gripper = _stop_during_the_phase(tmp_path, times=times)
    assert result.status is Status.OPERATOR_STOP and result.exit_code == 130
    assert run.complete and run.stop["exit_code"] == 130 and "SIGINT" in run.stop["reason"]
    assert not gripper.torque_on and gripper.motor_opening_mm >= result.contact_mm - 1e-6
    steps = run.of("spectroscopy_step")
    assert steps[0]["complete"] and len(steps) == 2 and not steps[1]["complete"]
    assert "operator stop" in steps[1]["cut_short"] and "window" not in steps[1]["cut_short"]
    (spectro,) = run.of("spectroscopy")
    assert spectro["complete"] is False and result.frequency_response is None
    assert spectro["points"] == [steps[0]["point"]]  # what the finished step measured is kept
    assert read_window(run.path, steps[1]["file"]).trace.opening_mm.size  # what it did is on disk
    trace = read_window(run.path, steps[1]["file"]).trace
    centre = result.contact_mm - spectro["preload_mm"]
    if times == 1:  # the first stop finishes the cycle: the cut step ended at its first cycle's end, at rest
        assert trace.commanded_mm[-1] == pytest.approx(centre, abs=1e-6)
        assert trace.t_s[-1] - trace.t_s[0] == pytest.approx(1.0, abs=0.02)
    else:  # the second stops at the next device call: mid-cycle, squeezing
        assert trace.commanded_mm[-1] < centre - 0.05
        assert trace.t_s[-1] - trace.t_s[0] < 0.5
    assert result.limits.respected


def test_an_object_that_fails_during_the_phase_stops_it_at_once(tmp_path):
    """The gel gives way in the second step (the mock world's crush): the next cycle's peak effort collapses."""
    def crush(rig, _stop):
        rig.world._crushed = True  # noqa: SLF001 - the simulated object fails here, as a crushed one does

    result, run, gripper = _during_the_second_step(tmp_path, crush)
    assert result.status is Status.FRAGILE and "crushed" in result.reason
    assert "spectroscopy step 1 (period 1 s)" in result.reason and "window" not in result.reason
    assert not gripper.torque_on and gripper.motor_opening_mm >= result.contact_mm - 1e-6
    steps = run.of("spectroscopy_step")
    assert len(steps) == 2 and not steps[1]["complete"] and "crushed" in steps[1]["cut_short"]
    spectro = run.of("spectroscopy")[0]
    deepest = result.contact_mm - read_window(run.path, steps[1]["file"]).trace.opening_mm.min()
    assert result.decision.category == "fragile" and "damage first seen at" in result.decision.reason
    assert f"{deepest:.2f} mm" in result.decision.reason
    assert deepest <= spectro["window_amplitude_mm"] + 0.05 and result.limits.respected


def test_a_fragile_object_never_gets_the_phase(tmp_path):
    """CLAY takes a set in its windows (stopped at once): the phase never starts."""
    cfg = load_rig_config(overrides=["camera.synthetic.object=CLAY", *ON])
    writer = RunWriter(tmp_path, "fragile")
    result = run_probe(build_rig(cfg), writer=writer)
    run = read_run(writer.path)
    assert result.status is Status.FRAGILE and "permanent set" in result.reason
    assert run.of("window") and not run.of("grip_check")
    assert not run.of("spectroscopy_step") and not run.of("spectroscopy") and result.frequency_response is None


# --------------------------------------------------------------------------- the emulated Dynamixel


def test_the_phase_on_the_emulated_dynamixel_with_the_real_sdk(tmp_path):
    """The XM430 emulator behind the real dynamixel-sdk: effort in mA, positions in 0.078 mm encoder steps.

    The squeeze is 0.5 x the window's (0.7 mm, 9 encoder steps; the default
    0.25 is 4.5 steps and the loss tangent then suffers from the rounding),
    from a preload of 0.5 x.  The truth in mA/mm is the gel's N/mm over the
    emulated motor's N per mA.
    """
    from test_probe_emulators import NEWTON_PER_MA, XM_MECHANICS, _dynamixel_overrides

    from palpate.actuators.base import Lifecycle
    from palpate.mocks.clock import SimulatedClock
    from palpate.mocks.dynamixel_emulator import DynamixelEmulator, EmulatedServo, MotorModel
    from palpate.mocks.world import World

    clock = SimulatedClock()
    world = World(get_object("V1"))
    servo = EmulatedServo(1, 1020, values={"Present Position": 2950}, motor=MotorModel(newton_per_ma=NEWTON_PER_MA))
    with DynamixelEmulator([servo], world=world, mechanics=XM_MECHANICS, clock=clock) as emu:
        cfg = load_rig_config(overrides=_dynamixel_overrides(emu.port, "V1") + ON + MECHANICAL + [
            "probe.grip_check.enabled=false",
            "probe.spectroscopy.amplitude_fraction=0.5", "probe.spectroscopy.preload_fraction=0.5"])
        rig = build_rig(cfg, clock=clock, world=world)
        writer = RunWriter(tmp_path, "dxl-V1")
        result = run_probe(rig, writer=writer)
    assert result.status is Status.ENOUGH, result.reason
    assert result.limits.respected and result.limits.commands_clamped == 0
    assert not servo.torque_on and rig.actuator.lifecycle is Lifecycle.CLOSED
    points = result.frequency_response.points
    assert [p.frequency_hz for p in points] == [0.5, 1.0, 2.0, 5.0] and {p.effort_unit for p in points} == {"mA"}
    spec = get_object("V1")
    for p in points:
        truth = spec.complex_stiffness(p.frequency_hz) / NEWTON_PER_MA  # mA per mm
        assert p.storage == pytest.approx(truth.real, rel=TOLERANCE), p
        assert p.loss_tangent == pytest.approx(truth.imag / truth.real, rel=0.3), p  # encoder steps, servo lag
    run = read_run(writer.path)
    assert run.complete and run.of("spectroscopy")[0]["effort_unit"] == "mA"


def test_a_real_sigint_during_the_phase_opens_turns_torque_off_and_exits_130(tmp_path):
    """``palpate probe`` in a subprocess gets SIGINT once its first spectroscopy step is on disk."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out, truth = tmp_path / "runs", tmp_path / "truth.json"
    runner = Path(__file__).resolve().parent / "probe_runner.py"
    env = {**os.environ, "PALPATE_TRUTH": str(truth)}  # the mock gripper's state when it is closed
    argv = [sys.executable, str(runner), "probe", "--out", str(out),
            *_sets(V1_RIG + ON + MECHANICAL + ["probe.ramp.amplitude_start_mm=1.4",
                                               "probe.spectroscopy.periods_s=[0.5, 2.0]"])]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline and proc.poll() is None:
            records = list(out.glob("*/records.jsonl"))
            if records and '"event": "spectroscopy_step"' in records[0].read_text(encoding="utf-8"):
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the probe ended before the signal"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=90.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    assert "Traceback" not in err.decode(errors="replace")
    run = read_run(next(out.glob("*")))
    assert proc.returncode == 130 == run.stop["exit_code"] and run.stop["status"] == "operator_stop"
    assert "SIGINT" in run.stop["reason"]
    state = json.loads(truth.read_text(encoding="utf-8"))
    assert state["torque_on"] is False
    assert state["motor_opening_mm"] >= run.of("contact")[0]["opening_mm"] - 1e-6
    assert run.of("spectroscopy") and run.of("spectroscopy")[0]["complete"] is False

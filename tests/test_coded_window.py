"""The loop's windows with a coded stimulus (multisine, m-sequence) on the mock rig.

Ground truth: the limits (checked on the recorded commands and readings),
the code's own waveform (the commands must be it), the coded matched filter
run here independently on the stored frames and the stored trace (E and SNR
must be its), and the sine run on the same object (nu must agree).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from palpate.actuators.stimulus_codes import MultisineWaveform, speed_matched_period_s, waveform_from_settings
from palpate.actuators.trace import Trace
from palpate.config import ConfigError
from palpate.perception.coded_filter import coded_analysis
from palpate.perception.pipeline import DEFAULT_ANALYSIS
from palpate.policy.cli.main import main
from palpate.policy.cli.report_replay import loop_recording
from palpate.policy.loop.coded_window import coded_settings
from palpate.policy.loop.probe import run_probe
from palpate.policy.loop.records import RunWriter, read_run
from palpate.policy.loop.recording import read_window
from palpate.policy.loop.rig import WindowSettings, build_rig, load_rig_config
from palpate.policy.loop.window import analyze_window, recording_of_phase

SINE_PERIOD_S = 15 / 60.0  # the mock rig's window: 15 frames at 60 fps
FPS = 60.0


def repetition(kind: str) -> float:
    """The code's speed-matched repetition rounded up to whole frames (the loop's rule), s."""
    return math.ceil(speed_matched_period_s(kind, SINE_PERIOD_S) * FPS - 1e-6) / FPS


@pytest.fixture(scope="module")
def probed(tmp_path_factory):
    out = tmp_path_factory.mktemp("coded_runs")
    cache = {}

    def run(kind: str):
        if kind not in cache:
            # the m-sequence's repetition is 7.5 sine periods: 3 repetitions (the fewest) keep its windows short
            extra = ["probe.window.cycles=3"] if kind == "prbs" else []
            cfg = load_rig_config(overrides=["camera.synthetic.object=F1", f"probe.window.stimulus.kind={kind}",
                                             *extra])
            writer = RunWriter(out, kind)
            result = run_probe(build_rig(cfg), writer=writer)
            cache[kind] = (cfg, result, read_run(writer.path))
        return cache[kind]

    return run


def _windows(run):
    return [(event, read_window(run.path, event["file"])) for event in run.of("window")]


@pytest.mark.parametrize("kind", ["multisine", "prbs"])
def test_a_coded_probe_reaches_enough_with_every_command_within_the_limits(probed, kind):
    cfg, result, run = probed(kind)
    assert result.status == "enough", result.reason
    assert result.converged
    lim = cfg.limits
    contact = run.of("contact")[0]["opening_mm"]
    traces = [read_window(run.path, e["file"]).trace for e in run.events if e.get("file")]
    data = Trace.concatenate(traces)
    assert np.nanmin(data.opening_mm) >= lim.min_opening_mm - lim.fault_margin_mm
    assert contact - np.nanmin(data.opening_mm) <= lim.max_amplitude_mm + lim.fault_margin_mm
    assert np.nanmax(data.effort) <= lim.max_effort
    assert result.limits.respected and result.limits.commands_clamped == 0
    for event, phase in _windows(run):
        t, command = phase.trace.t_s, phase.trace.commanded_mm
        assert np.all(command <= contact + 1e-9) and np.all(contact - command <= event["amplitude_mm"] + 1e-9)
        assert np.max(np.abs(np.diff(command))) <= lim.max_step_mm
        assert np.max(np.abs(np.diff(command)) / np.diff(t)) <= lim.max_speed_mm_s


def test_the_commands_are_the_speed_matched_code_and_the_checks_fall_on_its_repetitions(probed):
    cfg, _, run = probed("multisine")
    contact = run.of("contact")[0]["opening_mm"]
    rep = repetition("multisine")
    assert rep >= speed_matched_period_s("multisine", SINE_PERIOD_S)  # never faster than the sine
    for event, phase in _windows(run):
        assert event["period_s"] == pytest.approx(rep)
        code = MultisineWaveform(contact, event["amplitude_mm"], rep, (1, 2, 3, 5, 7))
        t = phase.trace.t_s
        assert np.allclose(phase.trace.commanded_mm, code.opening_at(t - t[0]), atol=1e-9)
        assert t[-1] - t[0] == pytest.approx(cfg.probe.window.cycles * rep, abs=1e-6)
        assert len(event["peak_effort"]) == cfg.probe.window.cycles  # one damage check per repetition


def _independent_coded(run, event, phase, gain):
    """E (x G^2) and SNR and nu of the coded filter run here on the stored frames and measured openings."""
    fps = 1.0 / float(np.median(np.diff(phase.frame_t)))
    n = int(math.floor(event["cycles"] * event["period_s"] * fps + 1e-6))
    trace = phase.trace
    depth = -np.interp(phase.frame_t[:n], trace.state_t_s, trace.opening_mm)  # contact minus opening, up to a constant
    found = coded_analysis(phase.grey_frames[:n], depth, coded_settings(DEFAULT_ANALYSIS))
    return gain**2 * found.energy, found.snr, found.nu


def test_window_e_snr_and_nu_are_the_coded_filters_on_the_achieved_depth(probed):
    _, result, run = probed("multisine")
    pairs = list(zip(result.windows, _windows(run)))
    assert pairs[-1][0].action == "enough"
    for line, (event, phase) in (pairs[0], pairs[-1]):  # the gentlest window and an accepted one
        trial = event["trials"][-1]
        energy, snr, nu = _independent_coded(run, event, phase, trial["gain"])
        assert line.energy == pytest.approx(energy, rel=1e-5)
        assert line.snr == pytest.approx(snr, rel=1e-5)
        assert (line.nu is None) == (nu is None)
        if nu is not None:
            assert line.nu == pytest.approx(nu, rel=1e-5)
        assert trial["analysis"]["estimator"] == "coded"


def test_raising_g_scales_e_by_g_squared_and_leaves_snr(probed):
    _, _, run = probed("multisine")
    raised = [e for e in run.of("window") if len(e["trials"]) >= 2]
    assert raised
    for event in raised:
        first, last = event["trials"][0], event["trials"][-1]
        ratio = (last["gain"] / first["gain"]) ** 2
        assert last["analysis"]["energy_px2_per_frame2"] == pytest.approx(
            ratio * first["analysis"]["energy_px2_per_frame2"], rel=1e-9)
        assert last["analysis"]["snr"] == pytest.approx(first["analysis"]["snr"], rel=1e-9)


def test_the_still_reference_is_measured_at_the_codes_lines(probed):
    cfg, _, run = probed("multisine")
    (reference,) = run.of("reference")
    phase = read_window(run.path, reference["file"])
    assert phase.clip.stimulus.waveform == "multisine"
    assert reference["period_s"] == pytest.approx(repetition("multisine"))
    fps = 1.0 / float(np.median(np.diff(phase.frame_t)))
    n = int(math.floor(reference["cycles"] * reference["period_s"] * fps + 1e-6))
    nominal = waveform_from_settings("multisine", 2.0, 1.0, reference["period_s"])
    shape = nominal.depth_at(phase.frame_t[:n] - phase.trace.t_s[0])
    still = coded_analysis(phase.grey_frames[:n], shape, coded_settings(DEFAULT_ANALYSIS))
    enough = min(line.energy for line in probed("multisine")[1].windows if line.action == "enough")
    for event in run.of("reference_analysis"):
        assert event["energy"] == pytest.approx(event["gain"] ** 2 * still.energy, abs=1e-12)
        assert event["energy"] * cfg.probe.ramp.null_ratio < enough


def test_nu_of_the_coded_probe_is_near_the_sine_probes(probed):
    coded = probed("multisine")[1].statistics["nu"]
    sine = probed("sine")[1].statistics["nu"]
    assert abs(coded["value"] - sine["value"]) < 0.03, (coded, sine)


def test_the_window_metadata_names_the_code(probed):
    cfg, _, run = probed("multisine")
    event, phase = _windows(run)[0]
    stim = phase.clip.stimulus
    rep = repetition("multisine")
    assert stim.waveform == "multisine" and stim.phase_rad is None
    assert stim.code["harmonics"] == [1, 2, 3, 5, 7] and stim.code["seed"] == 0
    assert stim.code["repetition_s"] == pytest.approx(rep)
    assert stim.code["sine_period_s"] == pytest.approx(SINE_PERIOD_S)
    assert stim.code["frequencies_hz"] == pytest.approx([k / rep for k in (1, 2, 3, 5, 7)])
    fps = phase.clip.fps
    assert phase.clip.period_s == pytest.approx(rep, rel=1e-3)
    assert phase.clip.analysis_frames == math.floor(cfg.probe.window.cycles * phase.clip.period_frames + 1e-6)
    _, sine_phase = _windows(probed("sine")[2])[0]
    assert sine_phase.clip.stimulus.waveform == "raised_cosine" and sine_phase.clip.stimulus.code == {}
    assert fps == pytest.approx(60.0, rel=0.01)


def test_a_stored_coded_window_analysed_again_gives_the_loops_numbers(probed):
    _, _, run = probed("multisine")
    event = run.of("window")[-1]
    trial = event["trials"][-1]
    phase = read_window(run.path, event["file"])
    replayed = loop_recording(run, event)  # the replay's way
    rec = recording_of_phase(phase)  # from the clip metadata alone (palpate analyze)
    assert rec.stimulus == replayed.stimulus and rec.stimulus.kind == "multisine"
    assert rec.period_s == pytest.approx(event["period_s"]) and replayed.period_s == pytest.approx(event["period_s"])
    assert (rec.cycles, rec.amplitude_mm, len(rec.frames)) == (replayed.cycles, replayed.amplitude_mm,
                                                               len(replayed.frames))
    again = analyze_window(rec, trial["gain"], DEFAULT_ANALYSIS)
    assert again.result.energy == pytest.approx(trial["analysis"]["energy_px2_per_frame2"], rel=1e-9)
    assert again.result.nu == pytest.approx(trial["analysis"]["nu"], rel=1e-9)


def test_analyze_and_replay_of_a_coded_run_use_the_coded_filter(probed, capsys):
    """`palpate analyze RUN` and `palpate replay RUN` give the loop's own numbers for a coded window."""
    _, _, run = probed("multisine")
    last = run.of("window")[-1]["trials"][-1]["analysis"]
    assert main(["analyze", str(run.path), "--json"]) == 0
    analysed = json.loads(capsys.readouterr().out)
    assert analysed["estimator"] == "coded" and analysed["reference"].startswith("achieved")
    assert analysed["nu"] == pytest.approx(last["nu"], rel=1e-5)
    assert main(["replay", str(run.path), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    windows = replayed["windows"]
    assert len(windows) == len(run.of("window"))
    # the same analysis again: equal up to float32 summation order (a sine analysis at the repetition would be
    # far off: E 0.003 against 0.05, nu 0.2 against 0.78)
    assert [w["new"]["nu"] for w in windows] == pytest.approx([w["recorded"]["nu"] for w in windows], rel=1e-5)
    assert [w["new"]["energy"] for w in windows] == pytest.approx([w["recorded"]["energy"] for w in windows],
                                                                  rel=1e-5)


def test_analyze_refuses_sine_options_on_a_coded_window(probed, capsys):
    _, _, run = probed("multisine")
    assert main(["analyze", str(run.path), "--center", "60,40"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "coded window (multisine)" in err[0] and "--center" in err[0]


def test_stimulus_settings_default_to_the_sine_and_refuse_another_familys_keys():
    assert WindowSettings().stimulus.kind == "sine"
    with pytest.raises(ConfigError, match="harmonics"):
        load_rig_config(overrides=["probe.window.stimulus.kind=prbs", "probe.window.stimulus.harmonics=[1,2]"])
    with pytest.raises(ConfigError, match="kind"):
        load_rig_config(overrides=["probe.window.stimulus.kind=chirp"])

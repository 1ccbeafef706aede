"""The command line's edges (issue 12): rigs by name, ``config show|copy``, the probe's summary line and live
view, quiet broken pipes, negative numbers, a dry run's own units, and the classifier's training profile.

What it must show: a shipped rig is found by its name wherever a rig is taken and an unknown name lists the
shipped ones; ``config show`` prints the validated settings with their units and ``copy`` never overwrites
without ``--force``; ``probe`` ends with one summary line whose numbers are the run record's, and ``--json``
makes stdout one JSON object; the live table has one row per recorded window, taken from the records; a
listener that fails never stops the records; a closed output pipe ends a command silently with 141 (the
probe with its record's code); ``--axis -0.1,0.99`` is a value; the Dynamixel dry run prints its own 650 mA
and says the 30 N is the mock's; a training profile flags inputs unlike its classes at the stated rate.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from palpate.jsonable import to_plain
from palpate.policy.cli.arguments import rig_file
from palpate.policy.cli.live_view import RerunView, WindowTable, window_row
from palpate.policy.cli.main import EXIT_BROKEN_PIPE, build_parser, main
from palpate.policy.loop.records import RunWriter, read_run
from palpate.policy.loop.rig import load_rig_config
from palpate.policy.loop.shipped_rigs import rig_path, shipped_rig_names

ROOT = Path(__file__).resolve().parents[1]
#: a short mock probe: one window, no grip check
SHORT = ["--set", "probe.max_windows=1", "--set", "probe.grip_check.enabled=false"]


def _only_run(folder: Path):
    runs = [p for p in folder.iterdir() if (p / "records.jsonl").is_file()]
    assert len(runs) == 1
    return read_run(runs[0])


# --------------------------------------------------------------------------- rigs by name, config show|copy


def test_a_rig_by_name_is_the_shipped_file_and_an_unknown_name_lists_the_shipped_ones(tmp_path, capsys):
    assert rig_file("dynamixel_xm430") == rig_path("dynamixel_xm430")
    local = tmp_path / "dynamixel_xm430"  # an existing file is that file, even when it has a shipped rig's name
    local.write_text("name: x\n")
    assert rig_file(str(local)) == local
    for argv in (["probe", "--config", "nope", "--out", str(tmp_path / "runs")],
                 ["tactile", "cooperative", "--rig", "nope"],
                 ["config", "show", "nope"]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "no shipped rig 'nope'" in err[0]
        assert all(name in err[0] for name in shipped_rig_names())
    assert not (tmp_path / "runs").exists()


def test_config_show_prints_every_validated_setting_with_its_unit(capsys):
    assert main(["config", "show", "dynamixel_xm430", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    cfg = load_rig_config(rig_path("dynamixel_xm430"))
    assert shown["config"] == json.loads(json.dumps(to_plain(cfg)))  # defaults included
    assert shown["shipped"] and shown["effort_unit"] == "mA"
    units = shown["units"]
    assert units["limits.max_effort"] == units["decision.lift_effort"] == "mA"
    assert units["limits.max_speed_mm_s"] == "mm/s" and units["limits.min_opening_mm"] == "mm"
    assert units["camera.opencv.fps"] == "Hz" and units["actuator.dynamixel.goal_current_ma"] == "mA"
    assert "probe.window.cycles" not in units  # a count has no unit
    assert main(["config", "show", "dynamixel_xm430", "--set", "limits.max_effort=600"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("shipped rig dynamixel_xm430: ")
    effort = [line for line in lines if line.startswith("limits.max_effort ")]
    assert len(effort) == 1 and effort[0].split()[1:] == ["600", "mA"]


def test_config_show_of_a_bad_file_names_it(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(rig_path("mock").read_text().replace("max_effort: 30.0", "max_effort: -1"))
    assert main(["config", "show", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "max_effort" in err[0]


def test_config_copy_never_overwrites_without_force(tmp_path, capsys):
    shipped = rig_path("dynamixel_xm430").read_text()
    assert main(["config", "copy", "dynamixel_xm430", str(tmp_path)]) == 0
    copy = tmp_path / "dynamixel_xm430.yaml"
    assert copy.read_text() == shipped  # comments kept
    copy.write_text(shipped.replace("/dev/ttyUSB0", "/dev/ttyACM0"))
    capsys.readouterr()
    assert main(["config", "copy", "dynamixel_xm430", str(copy)]) == 2
    assert "exists" in capsys.readouterr().err and "/dev/ttyACM0" in copy.read_text()
    assert main(["config", "copy", "dynamixel_xm430", str(copy), "--force"]) == 0
    assert copy.read_text() == shipped
    assert main(["config", "copy", "nope", str(tmp_path / "x.yaml")]) == 2
    assert not (tmp_path / "x.yaml").exists()


# --------------------------------------------------------------------------- the probe's summary, --json, live table


def test_probe_ends_with_a_summary_line_whose_numbers_are_the_records(tmp_path, capsys):
    code = main(["probe", "--object", "T1", "--out", str(tmp_path), "--set", "probe.grip_check.enabled=false"])
    out = capsys.readouterr().out.strip().splitlines()
    run = _only_run(tmp_path)
    result = run.stop["result"]
    assert code == 0 == run.stop["exit_code"] and "{" not in "".join(out)  # no JSON without --json
    summary = out[-1]
    nu, fit = result["statistics"]["nu"], result["stiffness"]
    decision = result["decision"]
    said = f"{'grasp' if decision['graspable'] else 'do not grasp'} ({decision['category']})"
    assert summary.startswith(f"T1 (simulated): enough; {said}; ") and decision["category"] == "soft"
    assert f"nu {nu['value']:.3f} ± {nu['std']:.3f}" in summary
    assert f"stiffness {fit['stiffness']:.3g} N/mm" in summary
    assert summary.endswith(f"run folder {run.path}")


def test_probe_json_is_the_whole_stdout_and_the_lines_go_to_stderr(tmp_path, capsys):
    code = main(["probe", "--object", "RIGID", "--json", "--out", str(tmp_path), *SHORT])
    captured = capsys.readouterr()
    result = json.loads(captured.out)  # nothing else on stdout
    assert code == 4 == result["exit_code"] and result["status"] == "rigid"
    err = captured.err.strip().splitlines()
    assert "max effort      : 30 N" in captured.err and err[-1].startswith("RIGID (simulated): rigid (")
    assert err[-1].endswith(f"run folder {result['run_dir']}")
    assert "ramp decision" not in captured.err  # no table: stderr is no terminal here and --live was not asked


def test_live_table_has_one_row_per_recorded_window(tmp_path, capsys):
    code = main(["probe", "--object", "C4", "--live", "--out", str(tmp_path), *SHORT])
    captured = capsys.readouterr()
    run = _only_run(tmp_path)
    windows = run.of("window")
    assert code == run.stop["exit_code"] and windows
    err = captured.err.splitlines()
    header = err.index(next(line for line in err if line.split()[:2] == ["window", "A"]))
    rows = err[header + 1: header + 1 + len(windows)]
    assert rows == [window_row(w) for w in windows]
    for row, w in zip(rows, windows):
        cells = row.split()
        assert int(cells[0]) == w["index"] and float(cells[1]) == pytest.approx(w["amplitude_mm"], abs=0.005)
        assert cells[-1] == w["trials"][-1]["action"]
    assert "A mm" not in captured.out and not any(line.startswith("window ") for line in captured.out.splitlines())


def test_window_row_shows_a_missing_nu_and_a_damage_stop():
    record = {"kind": "event", "event": "window", "index": 3, "amplitude_mm": 1.4,
              "trials": [{"gain": 4.0, "action": "raise_amplitude",
                          "analysis": {"energy_px2_per_frame2": 0.0123, "snr": 45.6, "nu": None}}]}
    assert window_row(record).split() == ["3", "1.40", "4", "0.0123", "45.6", "-", "raise_amplitude"]
    damaged = {"kind": "event", "event": "window", "index": 1, "amplitude_mm": 0.25, "damage": "crushed"}
    assert window_row(damaged).endswith("stop: crushed")
    assert window_row({"kind": "event", "event": "ramp"}) is None
    lines: list[str] = []
    table = WindowTable(lines.append)
    table(record)
    table(record)
    assert len(lines) == 3 and lines[0].split()[0] == "window"  # one header


def test_a_failing_listener_is_logged_and_never_stops_the_records(tmp_path, caplog):
    seen: list[dict] = []

    def broken(record: dict) -> None:
        raise RuntimeError("the viewer went away")

    writer = RunWriter(tmp_path, "listeners", clock=lambda: 1.0)
    writer.listeners += [broken, seen.append]
    with caplog.at_level(logging.WARNING, logger="palpate.policy.loop.records"):
        writer.start(config={"a": 1}, seed=0, device={})
        writer.event("window", index=0, amplitude_mm=0.25)
        writer.stop(status="enough", exit_code=0, reason="test")
    writer.close()
    run = read_run(writer.path)
    assert run.complete and [r["kind"] for r in seen] == ["start", "event", "stop"]
    assert seen == [run.start, *run.events, run.stop]  # what a listener sees is what the file holds
    assert sum("the viewer went away" in r.getMessage() for r in caplog.records) == 3


def test_live_rerun_without_the_extra_is_one_line_before_any_run(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # not importable, whatever is installed
    assert main(["probe", "--live", "rerun", "--out", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install palpate[rerun]" in err[0]
    assert main(["probe", "--rerun-save", str(tmp_path / "x.rrd"), "--out", str(tmp_path / "runs")]) == 2
    assert "needs --live rerun" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


class _FakeRerun:
    """Stands in for the rerun SDK's few calls the view makes, keeping what was logged."""

    def __init__(self) -> None:
        self.logged: list[tuple[str, object, dict]] = []
        self.columns: list[tuple[str, np.ndarray, np.ndarray]] = []
        self.saved_to: str | None = None
        self.time: dict = {}
        fake = self

        class RecordingStream:
            def __init__(self, application_id: str) -> None:
                self.application_id = application_id

            def save(self, path: str) -> None:
                fake.saved_to = path

            def spawn(self) -> None:
                raise AssertionError("the view must save, not spawn, when given a file")

            def set_time(self, timeline: str, **value) -> None:
                fake.time[timeline] = next(iter(value.values()))

            def log(self, path: str, item) -> None:
                fake.logged.append((path, item, dict(fake.time)))

            def send_columns(self, path: str, indexes, columns) -> None:
                fake.columns.append((path, np.asarray(indexes[0].values), np.asarray(columns)))

            def flush(self) -> None:
                pass

        class Scalars:
            def __init__(self, value) -> None:
                self.value = value

            @staticmethod
            def columns(scalars):
                return np.asarray(scalars)

        class TimeColumn:
            def __init__(self, name: str, duration) -> None:
                self.values = duration

        self.module = types.SimpleNamespace(
            RecordingStream=RecordingStream, Scalars=Scalars, TimeColumn=TimeColumn,
            Image=lambda array: np.asarray(array), TextLog=lambda text: text)

    def of(self, path: str) -> list:
        return [item for p, item, _ in self.logged if p == path]


def test_the_rerun_view_logs_every_frame_the_magnified_frames_and_the_window_numbers(tmp_path):
    from palpate.policy.loop.probe import run_probe
    from palpate.policy.loop.recording import read_window
    from palpate.policy.loop.shipped_rigs import load_rig

    rig = load_rig("mock", ["camera.synthetic.object=C4", "probe.max_windows=1", "probe.grip_check.enabled=false"])
    fake = _FakeRerun()
    view = RerunView(fake.module, filter_settings=rig.config.analysis.filter, save=tmp_path / "run.rrd")
    writer = RunWriter(tmp_path, "rerun")
    view.attach(writer.path)
    writer.listeners.append(view)
    result = run_probe(rig, writer=writer)
    view.close()
    run = read_run(writer.path)
    phases = run.of("reference") + run.of("window")
    windows = run.of("window")
    assert fake.saved_to == str(tmp_path / "run.rrd") and result.windows
    assert len(fake.of("camera/frames")) == sum(p["frames"] for p in phases)
    assert len(fake.of("camera/magnified")) == sum(w["frames"] for w in windows)  # the reference has no gain
    first = read_window(run.path, windows[0]["file"])
    logged = [f for p, f, t in fake.logged if p == "camera/frames" and t.get("rig_time") in set(first.frame_t)]
    assert logged and np.array_equal(logged[0], np.clip(first.frames[0], 0, 255).astype(np.uint8))
    energies = [w.value for w in fake.of("window/E")]
    assert energies == [w["trials"][-1]["analysis"]["energy_px2_per_frame2"] for w in windows]
    opening = [c for c in fake.columns if c[0] == "trace/opening_mm"]
    rows = sum(np.isfinite(read_window(run.path, e["file"]).trace.opening_mm).sum()
               for e in run.of("approach") + phases)
    assert sum(len(c[2]) for c in opening) == rows
    assert fake.of("log")[-1].startswith(f"{result.status}: ")


# --------------------------------------------------------------------------- the dry run's own numbers


def test_a_dry_run_prints_the_rigs_own_limits_and_says_which_numbers_are_the_mocks(tmp_path, capsys):
    code = main(["probe", "--config", "dynamixel_xm430", "--dry-run", "--out", str(tmp_path), *SHORT])
    out = capsys.readouterr().out
    assert code == 0
    own, mock = out.split("from the mock world (simulated, not your rig):")
    assert "max effort      : 650 mA" in own and "opening range 5..75 mm" in own
    assert "max opening     : 75 mm" in own and "effort cap 600 mA" in own
    assert "30 N" not in own and "max effort 30 N" in mock and "object F1" in mock
    assert "stiffness" in out.splitlines()[-1] and "(simulated)" in out.splitlines()[-1]
    run = _only_run(tmp_path)
    assert run.start["config"]["limits"]["max_speed_mm_s"] == 60.0  # the file's, found by name


def test_a_rig_calibrated_in_newtons_keeps_its_own_effort_numbers_in_a_dry_run():
    from palpate.policy.cli.cmd_probe import dry_run_config

    cfg = load_rig_config(rig_path("dynamixel_xm430"), [
        "actuator.dynamixel.effort_n_per_ma=0.02", "limits.effort_unit=N", "limits.max_effort=13",
        "probe.contact.effort_threshold=0.5", "decision.lift_effort=6"])
    dry = dry_run_config(cfg)
    assert dry.actuator.driver == "mock" and dry.limits == cfg.limits and dry.decision == cfg.decision
    assert dry.probe.contact.effort_threshold == 0.5 and dry.actuator.settings.max_force_n == 13.0


# --------------------------------------------------------------------------- negative numbers


def test_negative_numbers_and_comma_pairs_are_values():
    parser, _ = build_parser()
    args = parser.parse_args(["analyze", "clip.mkv", "--period-frames", "10", "--axis", "-0.1,0.99",
                              "--center", "-3,4", "--json"])
    assert args.axis == (-0.1, 0.99) and args.center == (-3.0, 4.0) and args.json
    args = parser.parse_args(["simulate", "--out", "x", "--tilt-deg", "-1e-3"])
    assert args.tilt_deg == -0.001
    with pytest.raises(SystemExit):  # an unknown option is still refused, not taken as a value
        parser.parse_args(["analyze", "clip.mkv", "--period-frames", "10", "--axis", "-x"])


# --------------------------------------------------------------------------- broken pipes


def _into_a_closed_pipe(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """Run palpate with stdout a pipe whose reader has already gone."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        return subprocess.run([sys.executable, "-m", "palpate.policy.cli.main", *argv], stdout=write_end,
                              stderr=subprocess.PIPE, text=True, timeout=120, cwd=cwd)
    finally:
        os.close(write_end)


def test_a_closed_pipe_ends_a_command_silently(tmp_path):
    clip = tmp_path / "clip"
    assert main(["simulate", "--object", "C2", "--out", str(clip), "--size", "96x64", "--frames", "40",
                 "--period-frames", "10", "--amplitude-mm", "1.0"]) == 0
    video = clip / "video.mkv"
    for argv in (["analyze", str(video), "--period-frames", "10", "--json"], ["config", "show", "mock"]):
        proc = _into_a_closed_pipe(argv, tmp_path)
        assert (proc.returncode, proc.stderr) == (EXIT_BROKEN_PIPE, ""), argv
    proc = _into_a_closed_pipe(["probe", "--object", "RIGID", "--out", str(tmp_path / "runs"), *SHORT], tmp_path)
    assert proc.stderr == "" and proc.returncode == _only_run(tmp_path / "runs").stop["exit_code"] == 4


def test_a_broken_pipe_of_the_command_itself_is_still_an_error(monkeypatch, capsys):
    from palpate.policy.cli import cmd_config

    def broken(args):
        raise BrokenPipeError(32, "Broken pipe (a device's socket)")

    monkeypatch.setattr(cmd_config, "run", broken)
    assert main(["config", "show", "mock"]) == 2  # stdout is fine: this is not the reader going away
    assert "a device's socket" in capsys.readouterr().err


# --------------------------------------------------------------------------- the classifier's training profile


def _gaussian_classes(rng, n_per_class: int, means: np.ndarray, sd: np.ndarray) -> tuple[np.ndarray, list[str]]:
    x = np.vstack([rng.normal(m, sd, (n_per_class, means.shape[1])) for m in means])
    return x, [f"k{i}" for i in range(len(means)) for _ in range(n_per_class)]


def test_a_training_profile_flags_inputs_unlike_every_class_at_the_stated_rate(rng):
    from palpate.policy.trials.training_profile import FEATURE_DISTANCE_QUANTILE, TrainingProfile, check_input

    means = np.array([[0.0, 0.0, 0.0, 0.0], [3.0, 1.0, -2.0, 0.5], [-2.0, 4.0, 1.0, -1.0]])
    sd = np.array([1.0, 0.5, 2.0, 0.1])
    names = ("a", "b", "c", "d")
    x, y = _gaussian_classes(rng, 20, means, sd)
    profile = TrainingProfile.fit(x, y, feature_names=names, classes=("k0", "k1", "k2"), frame_sizes_px=[(64, 48)])
    new, _ = _gaussian_classes(rng, 1000, means, sd)
    flagged = np.mean([not check_input(profile, profile.classes, v).reliable for v in new])
    assert flagged <= 5 * (1 - FEATURE_DISTANCE_QUANTILE)  # 1 in 1000 expected; well below 1 in 200
    far = means[1] + np.array([0.0, 0.0, 0.0, 10 * sd[3]])  # 10 SDs off in the feature with the smallest spread
    check = check_input(profile, profile.classes, far)
    assert not check.reliable and "d is +10" in check.warnings[0] and "(k1)" in check.warnings[0]
    assert check_input(profile, profile.classes, means[0], frame_size_px=(64, 48)).reliable
    other = check_input(profile, profile.classes, means[0], frame_size_px=(128, 96), object_label="paper cup")
    assert len(other.warnings) == 2 and "128x96" in other.warnings[1] and "never saw" in other.warnings[0]
    assert check_input(None, profile.classes, means[0]).notes  # an old model: said unavailable, no warning


def test_a_model_file_keeps_its_profile_and_an_old_one_still_loads(tmp_path, rng):
    from palpate.perception.classification import TrainingSettings, fit_model
    from palpate.perception.errors import InputError
    from palpate.policy.trials.model_file import load_model, load_model_and_profile, save_model
    from palpate.policy.trials.training_profile import TrainingProfile

    means = np.array([[0.2, 0.3], [0.8, 0.6]])
    x, y = _gaussian_classes(rng, 12, means, np.array([0.03, 0.05]))
    names = ("normalized.par_a", "normalized.perp_a")
    model = fit_model(x, y, feature_names=names, settings=TrainingSettings())
    profile = TrainingProfile.fit(x, y, feature_names=names, classes=model.classes, frame_sizes_px=[(640, 480)])
    path = save_model(tmp_path / "with.npz", model, profile=profile)
    loaded, back = load_model_and_profile(path)
    assert back.frame_sizes_px == ((640, 480),) and back.classes == model.classes
    assert np.array_equal(back.within_covariance, profile.within_covariance)
    assert back.largest_training_distance == profile.largest_training_distance
    old = save_model(tmp_path / "old.npz", model)
    assert load_model_and_profile(old)[1] is None and load_model(old).classes == model.classes
    import dataclasses

    bad = dataclasses.replace(profile, within_covariance=-np.eye(2))
    with pytest.raises(InputError, match="not positive definite"):
        load_model(save_model(tmp_path / "bad.npz", model, profile=bad))

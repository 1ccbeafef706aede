"""``palpate probe`` and ``palpate demo`` on the mock rig: live table, final JSON (``--json``), exit codes, dry runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from palpate.policy.cli.main import main
from palpate.policy.loop.records import read_run
from palpate.policy.loop.recording import read_window

ROOT = Path(__file__).resolve().parents[1]


def _final_json(out: str) -> dict:
    lines = out.splitlines()
    start = lines.index("{")
    return json.loads("\n".join(lines[start:]))


def test_probe_prints_a_line_per_window_then_the_result(tmp_path, capsys):
    code = main(["probe", "--object", "RIGID", "--json", "--live", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    result = json.loads(captured.out)  # --json: stdout is the result only
    assert code == 4 and result["status"] == "rigid" and result["exit_code"] == 4
    err = captured.err.splitlines()
    header = next(i for i, line in enumerate(err) if line.split()[:2] == ["window", "A"])
    assert err[header].split() == ["window", "A", "mm", "G", "E", "SNR", "nu", "ramp", "decision"]
    window_lines = err[header + 1: header + 1 + result["windows_used"]]
    assert len(window_lines) == result["windows_used"] == len(result["windows"])
    assert [int(line.split()[0]) for line in window_lines] == [w["window"] for w in result["windows"]]
    assert window_lines[-1].endswith(" rigid")
    assert "max effort      : 30 N" in captured.err  # the limits are printed at the start
    assert {"status", "statistics", "stiffness", "decision", "windows_used", "limits"} <= set(result)
    assert result["limits"]["respected"] and result["decision"]["category"] == "rigid"
    run = read_run(result["run_dir"])
    assert run.complete and run.stop["exit_code"] == 4


def test_fill_level_and_set_reach_the_simulated_object(tmp_path, capsys):
    code = main(["probe", "--json", "--object", "C2", "--fill", "3", "--set", "probe.grip_check.enabled=false",
                 "--out", str(tmp_path)])
    result = _final_json(capsys.readouterr().out)
    run = read_run(result["run_dir"])
    assert run.start["config"]["camera"]["synthetic"]["fill"] == 3
    assert run.start["config"]["probe"]["grip_check"]["enabled"] is False
    assert code == 0 and result["status"] == "enough" and result["grip_check"] is None


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--set", "probe.window.cycles=1"], "--set probe.window.cycles: probe.window.cycles: must be >= 3"),
        (["--object", "NOPE"], "NOPE"),
        (["--fill", "9", "--object", "C2"], "fill"),
        (["--config", "missing.yaml"], "missing.yaml: cannot read config"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    assert main(["probe", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_object_needs_a_synthetic_camera(tmp_path, capsys):
    code = main(["probe", "--config", str(ROOT / "configs/rigs/dynamixel_xm430.yaml"), "--object", "F1",
                 "--out", str(tmp_path)])
    assert code == 2 and "need camera.source synthetic" in capsys.readouterr().err


@pytest.mark.parametrize("rig", ["dynamixel_xm430", "baxter_left"])
def test_dry_run_of_a_real_rig_runs_its_limits_on_the_mock(tmp_path, capsys, rig):
    code = main(["probe", "--json", "--config", str(ROOT / f"configs/rigs/{rig}.yaml"), "--dry-run",
                 "--out", str(tmp_path)])
    result = _final_json(capsys.readouterr().out)
    assert code == 0 and result["dry_run"] == {"ok": True, "commands_clamped": 0}
    run = read_run(result["run_dir"])
    assert run.start["config"]["actuator"]["driver"] == "mock"
    assert run.start["config"]["limits"]["max_speed_mm_s"] == (60.0 if rig.startswith("dyn") else 20.0)


def test_dry_run_catches_a_command_the_limits_would_clamp(tmp_path, capsys):
    code = main(["probe", "--json", "--dry-run", "--set", "probe.contact.close_speed_mm_s=100", "--object", "C4",
                 "--set", "probe.max_windows=1", "--out", str(tmp_path)])
    result = _final_json(capsys.readouterr().out)
    assert code == 8 and not result["dry_run"]["ok"] and result["dry_run"]["commands_clamped"] > 0


def test_demo_probes_soft_rigid_and_fragile(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--objects", "T1", "CLAY"]) == 0
    out = capsys.readouterr().out
    summary = _final_json(out)
    assert summary["T1"]["decision"]["category"] == "soft" and summary["CLAY"]["status"] == "fragile"
    assert out.count("run folder:") == 2 and len(list(tmp_path.glob("*/result.json"))) == 2


def test_a_configured_model_gives_the_class(tmp_path, capsys):
    import numpy as np

    from palpate.perception.classification import TrainingSettings, fit_model
    from palpate.policy.trials.model_file import save_model

    rng = np.random.default_rng(7)
    names = ("normalized.par_a", "normalized.perp_a")
    x = np.vstack([rng.normal(0.2, 0.02, (10, 2)), rng.normal(0.8, 0.05, (10, 2))])
    model = fit_model(x, ["far"] * 10 + ["near"] * 10, feature_names=names, settings=TrainingSettings())
    path = save_model(tmp_path / "model.npz", model)
    code = main(["probe", "--json", "--object", "C4", "--set", f"model={path}",
                 "--set", "probe.grip_check.enabled=false",
                 "--out", str(tmp_path)])
    decision = _final_json(capsys.readouterr().out)["decision"]
    assert code == 0 and decision["source"] == "model" and decision["class"] in ("far", "near")
    assert decision["category"] == "soft"  # the closing and effort rules still apply


def _only_run(tmp_path):
    runs = [p for p in tmp_path.iterdir() if (p / "records.jsonl").is_file()]
    assert len(runs) == 1
    return read_run(runs[0])


def test_a_dry_run_records_the_exit_code_it_ends_with(tmp_path, capsys):
    code = main(["probe", "--json", "--dry-run", "--set", "probe.contact.close_speed_mm_s=100", "--object", "C4",
                 "--set", "probe.max_windows=1", "--out", str(tmp_path)])
    result = _final_json(capsys.readouterr().out)
    assert code == 8 == result["exit_code"] == _only_run(tmp_path).stop["exit_code"]


def test_a_bug_ends_the_command_with_the_exit_code_of_its_record(monkeypatch, tmp_path, capsys):
    from palpate.policy.loop import probe

    def broken(*_args, **_kwargs):
        raise ZeroDivisionError("a bug in the contact search")

    monkeypatch.setattr(probe, "find_contact", broken)
    code = main(["probe", "--out", str(tmp_path)])
    stop = _only_run(tmp_path).stop
    assert code == 1 == stop["exit_code"] and stop["status"] == "error" and "ZeroDivisionError" in stop["reason"]
    assert "this is a bug in palpate" in capsys.readouterr().err


def test_an_unset_max_opening_without_a_start_opening_is_one_config_line_before_any_run(tmp_path, capsys):
    code = main(["probe", "--set", "limits.max_opening_mm=null", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "probe.contact.start_opening_mm is needed" in err[0]
    assert not list(tmp_path.glob("*/records.jsonl")), "refused before a run folder was made"


def test_an_unreachable_contact_threshold_is_refused_before_squeezing(tmp_path, capsys):
    code = main(["probe", "--set", "probe.contact.effort_threshold=1000", "--out", str(tmp_path)])
    capsys.readouterr()
    run = _only_run(tmp_path)
    assert code == 2 == run.stop["exit_code"] and run.stop["status"] == "bad_input"
    assert "limits.max_effort" in run.stop["reason"] and "nothing was squeezed" in run.stop["reason"]
    approach = run.of("approach")[0]
    trace = read_window(run.path, approach["file"]).trace
    table = (run.path / approach["files"]["trace"]).read_text(encoding="utf-8").splitlines()
    assert table[2].split(",") == ["t_s", "commanded_mm", "state_t_s", "opening_mm", "effort"]  # named columns
    assert "effort=N" in table[1]  # with units
    assert trace.opening_mm.min() > 90.0 and trace.effort.max() == 0.0  # never closed on F1
    assert approach["ended"] == run.stop["reason"]

"""``palpate replay``: the recorded windows re-analysed, with the recorded settings and with others.

Ground truth is the run's own records: the loop wrote E, SNR and nu of every
analysis it made (one trial per gain); a replay with the recorded settings
must give them again, and a replay at another of the gains the loop tried
must give what the loop measured at that gain.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import report_runs
from palpate.errors import UserError
from palpate.policy.cli.main import main
from palpate.policy.cli.report_replay import replay_run, replay_settings
from palpate.policy.loop.records import read_run

REL = 1e-9  # the same computation on the same frames: equal to float tolerance


@pytest.fixture(scope="module")
def mock_run() -> Path:
    return report_runs.mock_run()


@pytest.fixture(scope="module")
def recorded(mock_run) -> list[dict]:
    """The window records, each with the ramp events of its analyses (what the loop wrote as it went)."""
    run = read_run(mock_run)
    windows = run.of("window")
    for w in windows:
        w["ramps"] = [r for r in run.of("ramp") if r["window"] == w["index"]]
    assert len(windows) == 2 and all(w["ramps"] for w in windows)
    return windows


def test_the_recorded_settings_give_the_recorded_numbers(mock_run, recorded):
    rows = replay_run(mock_run)
    assert [r.index for r in rows] == [w["index"] for w in recorded]
    for row, window in zip(rows, recorded):
        last = window["ramps"][-1]  # the loop's last analysis of the window
        assert row.problem is None and row.gain == last["gain"] == row.recorded_gain
        assert row.new.energy == pytest.approx(last["energy"], rel=REL)
        assert row.new.snr == pytest.approx(last["snr"], rel=REL)
        nu = window["trials"][-1]["analysis"]["nu"]
        assert (row.new.nu is None) == (nu is None) and (nu is None or row.new.nu == pytest.approx(nu, rel=REL))
        assert row.recorded == row.new or row.recorded.nu is None  # what the table prints as "recorded"


def test_another_gain_gives_what_the_loop_measured_at_that_gain(mock_run, recorded):
    first = recorded[0]["ramps"][0]  # the loop started window 0 at the ramp's first gain and raised it
    assert first["gain"] != recorded[0]["ramps"][-1]["gain"]
    rows = replay_run(mock_run, [f"gain={first['gain']:g}"])
    assert all(r.gain == first["gain"] for r in rows)
    assert rows[0].new.energy == pytest.approx(first["energy"], rel=REL)
    assert rows[0].new.snr == pytest.approx(first["snr"], rel=REL)
    assert rows[0].new.energy < 0.5 * rows[0].recorded.energy  # a lower G, less amplified energy


def test_other_settings_change_the_numbers_as_they_must(mock_run):
    recorded = replay_run(mock_run)
    dis = replay_run(mock_run, ["flow=dis"])
    for a, b in zip(recorded, dis):  # another flow backend measures the same motion differently
        assert b.new.energy != pytest.approx(a.new.energy, rel=1e-3) and b.new.energy > 0
    # without the matched filter the gain amplifies nothing: E does not depend on G any more
    low = replay_run(mock_run, ["apply_filter=false", "gain=2"])
    high = replay_run(mock_run, ["apply_filter=false", "gain=16"])
    for a, b, filtered in zip(low, high, recorded):
        assert a.new.energy == pytest.approx(b.new.energy, rel=REL) and a.new.snr == pytest.approx(b.new.snr, rel=REL)
        assert a.new.energy != pytest.approx(filtered.new.energy, rel=1e-2)


def test_overrides_are_parsed_and_validated(mock_run):
    run = read_run(mock_run)
    chosen = replay_settings(run, ["flow=dis", "gain=20", "estimator=lockin", "filter.max_harmonic=3"])
    assert (chosen.analysis.flow, chosen.gain, chosen.analysis.estimator) == ("dis", 20.0, "lockin")
    assert chosen.analysis.filter.max_harmonic == 3
    assert replay_settings(run).analysis.n_harmonics == run.start["config"]["analysis"]["n_harmonics"]
    for bad, says in (("foo=1", "unknown analysis setting 'foo'"), ("flow=xyz", "must be one of"),
                      ("gain=0", "must be a number > 0"), ("n_harmonics=abc", "expected an integer"),
                      ("filter.nope=1", "filter.nope: unknown key")):
        with pytest.raises(UserError, match=says):
            replay_settings(run, [bad])


def test_the_command_prints_a_table_and_json_and_writes_a_report(mock_run, recorded, tmp_path, capsys):
    assert main(["replay", str(mock_run)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split()[:3] == ["window", "G", "rec"] and len(lines) == 2 + len(recorded)
    page = tmp_path / "replayed.html"
    assert main(["replay", str(mock_run), "--set", "flow=dis", "--json", "--report", str(page)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["overrides"] == ["flow=dis"] and out["settings"]["flow"] == "dis" and out["report"] == str(page)
    assert [w["index"] for w in out["windows"]] == [w["index"] for w in recorded]
    assert out["windows"][0]["recorded"]["energy"] == pytest.approx(recorded[0]["ramps"][-1]["energy"], rel=REL)
    text = page.read_text(encoding="utf-8")
    assert '<section id="replay">' in text and f"{out['windows'][0]['new']['energy']:.4g}" in text


@pytest.mark.parametrize("argv", [["--set", "foo=1"], ["--set", "flow=xyz"], ["--set", "gain"]])
def test_a_bad_setting_is_one_line_and_exit_2(mock_run, capsys, argv):
    assert main(["replay", str(mock_run), *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.strip().splitlines()) == 1
    assert captured.err.startswith("palpate replay: error: --set ")


def test_not_a_run_folder_is_exit_2(tmp_path, capsys):
    assert main(["replay", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err

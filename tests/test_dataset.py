"""Datasets on disk: the generated design, labels, discovery of trials and probe runs, bad folders."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.actuators.trace import Trace
from palpate.mocks.catalogue import load_catalogue
from palpate.policy.cli.main import main
from palpate.config import ConfigError
from palpate.policy.trials.dataset import (
    LABELS_FILE,
    PAPER_OBJECTS,
    GenerationSettings,
    TrialLabels,
    discover_trials,
    draw_conditions,
    generate_dataset,
    load_trial,
    planned_trials,
    read_probe_window,
    write_labels,
)
from palpate.policy.loop.records import RunWriter
from palpate.policy.trials.designs import PAPER_DESIGN, PAPER_VIDEO_COUNT
from palpate.sensing.video_file import read_video

TINY = dict(size=(48, 40), n_frames=40, period_frames=10.0)


def test_paper_design_is_the_papers_59_videos():
    plan = planned_trials(GenerationSettings(design="paper"), load_catalogue())
    per_object = {name: sum(p.object == name for p in plan) for name in PAPER_OBJECTS}
    # Sect. VI-B: 7 fill levels for B1, B2, C3; 5 for C1, C2; 4 for C4; two trials of C1-C3 only;
    # T1 (no container) takes what is left of the 59: 7 videos of one trial
    assert per_object == {"C1": 10, "C2": 10, "C3": 14, "C4": 4, "B1": 7, "B2": 7, "T1": 7}
    assert len(plan) == PAPER_VIDEO_COUNT == 59
    trials = {name: sorted({p.trial for p in plan if p.object == name}) for name in PAPER_OBJECTS}
    assert trials == {"C1": [1, 2], "C2": [1, 2], "C3": [1, 2], "C4": [1], "B1": [1], "B2": [1], "T1": [1]}
    levels = {name: sorted({p.fill_index for p in plan if p.object == name and p.trial == 1}, key=str)
              for name in ("C2", "C4")}
    assert levels == {"C2": [0, 1, 2, 3, 4], "C4": [0, 1, 2, 3]}
    assert [p.take for p in plan if p.object == "T1"] == list(range(1, 8))
    assert len({p.trial_id for p in plan}) == len(plan)
    # the table and the catalogue agree, and the rows add up
    assert sum(row.videos for row in PAPER_DESIGN) == 59
    catalogue = load_catalogue()
    assert all(catalogue[row.object].fill_levels == row.fill_levels for row in PAPER_DESIGN)


def test_balanced_design_repeats_everything():
    plan = planned_trials(GenerationSettings(design="balanced"), load_catalogue())
    per_object = {name: sum(p.object == name for p in plan) for name in PAPER_OBJECTS}
    assert per_object == {"C1": 10, "C2": 10, "C3": 14, "C4": 8, "B1": 14, "B2": 14, "T1": 2}
    assert len(plan) == 72 and all(p.take is None for p in plan)
    three = planned_trials(GenerationSettings(design="balanced", objects=("C4",), trials=3), load_catalogue())
    assert len(three) == 12
    with pytest.raises(ValueError, match="paper design fixes the trials"):
        GenerationSettings(design="paper", trials=3)
    with pytest.raises(ValueError, match="'F1' is not in the paper's design"):
        planned_trials(GenerationSettings(design="paper", objects=("F1",)), load_catalogue())


def test_conditions_vary_per_trial_and_repeat_with_the_seed():
    settings = GenerationSettings()
    a = draw_conditions(settings, "C2_fill1_trial1")
    b = draw_conditions(settings, "C2_fill1_trial2")
    assert a == draw_conditions(settings, "C2_fill1_trial1")
    assert a[0] != b[0] and a[1] != b[1]
    other_seed = draw_conditions(GenerationSettings(seed=1), "C2_fill1_trial1")
    assert other_seed[0] != a[0]
    poses = [draw_conditions(settings, f"B1_fill{i}_trial1")[0] for i in range(7)]
    assert all(abs(p.tilt_deg) <= settings.tilt_range_deg for p in poses)
    assert np.std([p.scale for p in poses]) > 0.02


def test_generate_writes_videos_labels_and_resumes(tmp_path):
    settings = GenerationSettings(objects=("C4", "T1"), trials=1, **TINY)
    folders = generate_dataset(tmp_path, settings)
    assert [f.name for f in folders] == ["C4_fill0_trial1", "C4_fill1_trial1", "C4_fill2_trial1", "C4_fill3_trial1",
                                         "T1_trial1"]
    labels = load_trial(tmp_path / "C4_fill2_trial1").labels  # from the clip's metadata, video.yaml
    assert not (tmp_path / "C4_fill2_trial1" / LABELS_FILE).exists()
    assert (labels.object, labels.fill_index, labels.fill_ml, labels.trial) == ("C4", 2, 188.0, 1)
    assert labels.source == "simulated" and labels.period_frames == 10.0
    assert labels.geometry.roi_xywh is not None and labels.geometry.axis_xy is not None
    video, fps = read_video(tmp_path / "C4_fill2_trial1" / "video.avi")
    assert video.shape == (40, 40, 48) and fps == pytest.approx(60.0)
    t1 = load_trial(tmp_path / "T1_trial1").labels
    assert t1.fill_index is None
    before = (tmp_path / "T1_trial1" / "video.avi").stat().st_mtime_ns
    seen = []
    generate_dataset(tmp_path, settings, progress=lambda d, n, tid, skipped: seen.append(skipped))
    assert seen == [True] * 5
    assert (tmp_path / "T1_trial1" / "video.avi").stat().st_mtime_ns == before
    trials = discover_trials(tmp_path)
    assert [t.trial_id for t in trials] == [f.name for f in folders]


def test_dataset_cli_generate_and_check(tmp_path, capsys):
    out = tmp_path / "ds"
    tiny = ["--size", "48x40", "--frames", "40", "--period-frames", "10"]
    assert main(["dataset", "generate", "--out", str(out), "--objects", "T1,C4", *tiny]) == 0  # the paper's design
    assert main(["dataset", "check", str(out)]) == 0
    assert "11 trials" in capsys.readouterr().out  # T1: 7 takes of one trial; C4: 4 fill levels, one trial
    takes = [t.labels.take for t in discover_trials(out) if t.labels.object == "T1"]
    assert sorted(takes) == list(range(1, 8))
    balanced = tmp_path / "balanced"
    assert main(["dataset", "generate", "--out", str(balanced), "--design", "balanced", "--objects", "T1", *tiny]) == 0
    assert main(["dataset", "check", str(balanced)]) == 0
    assert "2 trials" in capsys.readouterr().out
    assert main(["dataset", "generate", "--out", str(out), "--trials", "3"]) == 2
    assert "--trials applies to --design balanced" in capsys.readouterr().err
    assert main(["dataset", "generate", "--out", str(out), "--objects", "XX"]) == 2
    assert "unknown object 'XX'" in capsys.readouterr().err
    assert main(["dataset", "generate", "--out", str(out), "--size", "48by40"]) == 2


def _labelled_trial(folder, **overrides):
    folder.mkdir(parents=True)
    (folder / "video.avi").write_bytes(b"")
    fields = dict(object="C2", trial=1, period_frames=15.0, fps=60.0, fill_index=0) | overrides
    write_labels(folder, TrialLabels(**fields))


def test_bad_dataset_folders(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        discover_trials(tmp_path / "missing")
    with pytest.raises(ValueError, match="no trials found"):
        discover_trials(tmp_path)
    _labelled_trial(tmp_path / "a")
    _labelled_trial(tmp_path / "b")
    with pytest.raises(ValueError, match="trials a and b both claim object C2, fill 0, trial 1"):
        discover_trials(tmp_path)
    write_labels(tmp_path / "b", TrialLabels(object="C2", trial=1, period_frames=15.0, fps=60.0, fill_index=0, take=2))
    assert len(discover_trials(tmp_path)) == 2  # another take of the same trial is another video
    (tmp_path / "b" / LABELS_FILE).unlink()
    with pytest.raises(ValueError, match="1 folder.* hold a video or run but no labels.yaml: b"):
        discover_trials(tmp_path)
    with pytest.raises(ValueError, match="single trial"):
        discover_trials(tmp_path / "a")


def test_label_file_with_missing_columns(tmp_path):
    folder = tmp_path / "t"
    folder.mkdir()
    (folder / "video.avi").write_bytes(b"")
    (folder / LABELS_FILE).write_text("object: C1\nfps: 60\nperiod_frames: 15\n")
    with pytest.raises(ConfigError, match=r"labels.yaml:1: trial: required key is missing"):
        discover_trials(tmp_path)
    (folder / LABELS_FILE).write_text("object: C1\ntrial: 1\nfps: 60\nperiod_frames: 1.5\n")
    with pytest.raises(ConfigError, match=r"labels.yaml:4: period_frames: must be > 2"):
        discover_trials(tmp_path)
    (folder / LABELS_FILE).write_text("object: C1\ntrial: 1\n")
    with pytest.raises(ConfigError, match="period_frames and fps are required"):
        discover_trials(tmp_path)


def test_several_videos_need_a_name(tmp_path):
    _labelled_trial(tmp_path / "t")
    (tmp_path / "t" / "other.mkv").write_bytes(b"")
    with pytest.raises(ConfigError, match=r"several videos .*other.mkv, video.avi.*name one"):
        discover_trials(tmp_path)


def _probe_run(parent, frames, period_s=0.25, fps=60.0):
    writer = RunWriter(parent, "mock-C2", clock=lambda: 0.0)
    writer.start(config={}, seed=0, device={})
    t = np.arange(frames.shape[0]) / fps
    name = writer.save_arrays("window_000", frames=frames, frame_t=t, frame_index=np.arange(frames.shape[0]),
                              **Trace().to_arrays(), peak_effort=np.zeros(0))
    writer.event("window", index=0, file=name, period_s=period_s,
                 trials=[{"gain": 2.0, "action": "enough", "analysis": {"periodic": True, "nu": 0.5}}])
    writer.stop(status="enough", exit_code=0, reason="test")
    writer.close()
    return writer.path


def test_probe_run_is_a_trial(tmp_path, rng):
    frames = rng.uniform(0, 255, size=(30, 16, 20)).astype(np.float32)
    run = _probe_run(tmp_path / "runs", frames)
    window = read_probe_window(run)
    np.testing.assert_array_equal(window.frames, frames)
    assert window.period_frames == pytest.approx(15.0) and window.fps == pytest.approx(60.0)
    assert window.gain == 2.0 and window.summary["nu"] == 0.5
    with pytest.raises(ValueError, match="hold a video or run but no labels.yaml"):
        discover_trials(tmp_path / "runs")
    write_labels(run, TrialLabels(object="C2", trial=1, fill_index=2))
    (trial,) = discover_trials(tmp_path / "runs")
    assert trial.is_probe_run and trial.video == run and trial.labels.period_frames is None

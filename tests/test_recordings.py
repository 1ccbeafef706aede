"""Recordings: lossless 8-bit video per window, named trace tables, one clip metadata file, old runs still read."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
import yaml

from palpate.actuators.trace import TRACE_COLUMNS, Trace
from palpate.config import ConfigError
from palpate.errors import UserError
from palpate.mocks.photo_squeeze import make_squeeze_clip
from palpate.perception.pipeline import analyze_video
from palpate.policy.cli.cmd_analyze import load_clip, stimulus_period
from palpate.policy.cli.main import main
from palpate.policy.loop import recording
from palpate.policy.loop.probe import run_probe
from palpate.policy.loop.records import RunWriter, read_run
from palpate.policy.loop.recording import read_window, write_recording
from palpate.policy.loop.rig import build_rig, load_rig_config
from palpate.sensing.clip_meta import (
    ClipLabels,
    ClipMeta,
    find_clip_meta,
    meta_path_for,
    read_clip_meta,
    write_clip_meta,
)
from palpate.sensing.video_writer import read_back_uint8, verify_lossless, write_video

FPS = 60.0
PERIOD = 12.0


def _trace(n: int, rng: np.random.Generator) -> Trace:
    t = np.arange(n) / FPS
    rows = np.column_stack([t, 40 - rng.uniform(0, 1, n), t + 0.002, 40 - rng.uniform(0, 1, n),
                            rng.uniform(0, 5, n)])
    rows[3, 3] = np.nan  # an unknown reading
    return Trace(rows)


def _window(folder, name, frames, rng, **meta):
    n = len(frames)
    return write_recording(folder, name, trace=_trace(3 * n, rng), effort_unit="mA",
                           meta=ClipMeta(source="probe", extra={"peak_effort": [1.5, 2.5]}, **meta),
                           frames=frames, frame_t=100.0 + np.arange(n) / FPS, frame_index=np.arange(n) + 7, fps=FPS)


# ------------------------------------------------------------------------------------------ video files


def test_ffv1_colour_and_grey_round_trip_bit_exactly(tmp_path, rng):
    colour = rng.integers(0, 256, size=(6, 30, 42, 3), dtype=np.uint8)
    path = write_video(tmp_path / "c.mkv", colour, 30.0)
    np.testing.assert_array_equal(read_back_uint8(path, colour=True), colour)
    verify_lossless(path, colour)
    tampered = colour.copy()
    tampered[4, 1, 2, 1] ^= 1
    with pytest.raises(OSError, match="frame 4"):
        verify_lossless(path, tampered)
    grey = rng.integers(0, 256, size=(5, 30, 42), dtype=np.uint8)
    np.testing.assert_array_equal(read_back_uint8(write_video(tmp_path / "g.avi", grey, 30.0)), grey)


def test_a_window_reads_back_exactly_grey_and_colour_with_odd_sizes(tmp_path, rng):
    grey = rng.integers(0, 256, size=(9, 31, 45), dtype=np.uint8)  # odd sides: padded for the codec, cropped back
    files = _window(tmp_path, "window_000", list(grey), rng, period_frames=PERIOD, gain=4.0)
    assert set(files) == {"video", "frames", "trace", "meta"} and files["meta"] == "window_000.yaml"
    rec = read_window(tmp_path, files["meta"])
    assert rec.frames.dtype == np.float32 and rec.frames.shape == grey.shape
    np.testing.assert_array_equal(rec.frames, grey)
    np.testing.assert_array_equal(rec.frame_t, 100.0 + np.arange(9) / FPS)  # exact: the table keeps every digit
    np.testing.assert_array_equal(rec.frame_index, np.arange(9) + 7)
    assert rec.clip.period_frames == PERIOD and rec.clip.period_s == pytest.approx(PERIOD / FPS)
    assert rec.clip.gain == 4.0 and rec.clip.fps == FPS and rec.clip.size == (45, 31) and not rec.clip.colour
    np.testing.assert_array_equal(rec.peak_effort, [1.5, 2.5])
    assert rec.effort_unit == "mA"
    for name in ("window_000.mkv", "window_000.trace.csv"):  # any file of the window names it
        np.testing.assert_array_equal(read_window(tmp_path, name).frames, grey)

    colour = rng.integers(0, 256, size=(4, 20, 27, 3), dtype=np.uint8)
    rec = read_window(tmp_path, _window(tmp_path, "window_001", colour, rng)["video"])
    assert rec.frames.dtype == np.uint8 and rec.clip.colour
    np.testing.assert_array_equal(rec.frames, colour)
    expected_grey = colour.astype(np.float32) @ np.array([0.114, 0.587, 0.299], np.float32)
    np.testing.assert_allclose(rec.grey_frames, expected_grey, rtol=1e-6)


def test_float_frames_are_rounded_to_the_nearest_level(tmp_path, rng):
    frames = rng.uniform(-3, 258, size=(4, 16, 16)).astype(np.float32)
    rec = read_window(tmp_path, _window(tmp_path, "w", list(frames), rng)["meta"])
    np.testing.assert_array_equal(rec.frames, np.clip(np.rint(frames), 0, 255))
    inside = (frames > 0.5) & (frames < 254.5)
    assert np.max(np.abs(rec.frames - frames)[inside]) <= 0.5


def test_the_trace_table_names_its_columns_and_units_and_reads_back_exactly(tmp_path, rng):
    trace = _trace(20, rng)
    files = write_recording(tmp_path, "approach", trace=trace, effort_unit="mA", meta=ClipMeta(source="probe"))
    assert set(files) == {"trace", "meta"}
    lines = (tmp_path / files["trace"]).read_text().splitlines()
    assert lines[1] == "# units: t_s=s, commanded_mm=mm, state_t_s=s, opening_mm=mm, effort=mA"
    assert lines[2].split(",") == list(TRACE_COLUMNS)
    back = read_window(tmp_path, files["meta"])
    assert back.frames.shape[0] == 0 and back.effort_unit == "mA"
    for name in TRACE_COLUMNS:
        np.testing.assert_array_equal(back.trace.column(name), trace.column(name))  # NaN included
    # columns are found by name: a table reordered by a spreadsheet reads the same
    header, *rows = [line.split(",") for line in lines[2:]]
    order = list(reversed(range(len(header))))
    text = "\n".join(",".join(r[i] for i in order) for r in [header, *rows])
    again, units = Trace.from_csv(text)
    np.testing.assert_array_equal(again.effort, trace.effort)
    assert units["effort"] == "device unit"
    with pytest.raises(ValueError, match="lacks column.*effort"):
        Trace.from_csv("t_s,commanded_mm,state_t_s,opening_mm\n1,2,3,4\n")


# ------------------------------------------------------------------------------------------ size


def test_a_textured_window_is_at_least_four_times_smaller_than_the_old_npz(tmp_path):
    """The issue's demand, on a photographed block squeezed at 640x480 with camera noise."""
    clip = make_squeeze_clip(size=(480, 640), n_frames=16, period_frames=PERIOD, noise=1.0, seed=3)
    frames = np.clip(np.rint(clip.video), 0, 255).astype(np.uint8)  # what the camera (8-bit model) gives
    n = len(frames)
    trace = Trace([(k / FPS, 40.0, k / FPS, 40.0 - 0.1 * k, 1.0) for k in range(n)])
    old = io.BytesIO()  # what a window was stored as before: frames float32, trace columns, per-frame arrays
    np.savez(old, frames=frames.astype(np.float32), frame_t=np.arange(n) / FPS, frame_index=np.arange(n),
             **trace.to_arrays("trace"), peak_effort=np.ones(2))
    files = write_recording(tmp_path, "window_000", trace=trace, effort_unit="N", meta=ClipMeta(source="probe"),
                            frames=frames, frame_t=np.arange(n) / FPS, frame_index=np.arange(n), fps=FPS)
    new = sum((tmp_path / f).stat().st_size for f in files.values())
    ratio = len(old.getvalue()) / new
    assert ratio >= 4.0, f"only {ratio:.1f}x smaller"
    np.testing.assert_array_equal(read_window(tmp_path, files["meta"]).frames, frames)  # and nothing lost


# ------------------------------------------------------------------------------------------ crash safety


def test_a_failed_save_leaves_no_file_and_no_record_and_the_run_stays_readable(tmp_path, rng, monkeypatch):
    writer = RunWriter(tmp_path, "crash", clock=lambda: 0.0)
    writer.start(config={}, seed=0, device={})
    frames = rng.integers(0, 256, size=(5, 16, 16), dtype=np.uint8)
    files = writer.save_recording("window_000", trace=_trace(10, rng), effort_unit="N", frames=list(frames),
                                  frame_t=np.arange(5) / FPS, frame_index=np.arange(5), fps=FPS)
    writer.event("window", index=0, file=files["meta"], files=files)
    writer.close()

    def broken(path, video):
        raise OSError("disk full")

    monkeypatch.setattr(recording, "verify_lossless", broken)
    with pytest.raises(OSError, match="disk full"):
        writer.save_recording("window_001", trace=_trace(10, rng), effort_unit="N", frames=list(frames),
                              frame_t=np.arange(5) / FPS, frame_index=np.arange(5), fps=FPS)
    names = sorted(p.name for p in writer.path.iterdir())
    assert not [n for n in names if n.startswith(("window_001", ".window_001"))], names  # no partial, no sidecar
    with open(writer.path / "records.jsonl", "a", encoding="utf-8") as fh:
        fh.write('{"kind": "event", "event": "win')  # killed while writing the next record
    run = read_run(writer.path)
    assert run.torn and run.stop is None and [e["file"] for e in run.of("window")] == ["window_000.yaml"]
    np.testing.assert_array_equal(read_window(run.path, run.of("window")[0]["file"]).frames, frames)
    assert run.arrays("window_000.yaml")["frames"].shape == (5, 16, 16)  # the old accessor still answers


def test_old_npz_runs_stay_readable(tmp_path, rng):
    writer = RunWriter(tmp_path, "old", clock=lambda: 0.0)
    writer.close()
    frames = rng.uniform(0, 255, size=(6, 8, 10)).astype(np.float32)
    trace = _trace(12, rng)
    name = writer.save_arrays("window_000", frames=frames, frame_t=np.arange(6) / FPS, frame_index=np.arange(6),
                              **trace.to_arrays("trace"), peak_effort=np.array([3.0]))
    rec = read_window(writer.path, name)
    np.testing.assert_array_equal(rec.frames, frames)  # old float frames are returned as stored
    np.testing.assert_array_equal(rec.trace.effort, trace.effort)
    assert rec.peak_effort.tolist() == [3.0] and rec.clip is None
    with pytest.raises(UserError, match="no metadata file window_009.yaml"):
        read_window(writer.path, "window_009.mkv")


# ------------------------------------------------------------------------------------------ clip metadata


def test_clip_metadata_is_validated_with_file_and_line(tmp_path):
    path = tmp_path / "clip.yaml"
    write_clip_meta(path, ClipMeta(fps=30.0, period_frames=15.0, labels=ClipLabels(object="C2", trial=1)))
    meta = read_clip_meta(path)
    assert meta.period_s == pytest.approx(0.5) and meta.labels.object == "C2"
    assert yaml.safe_load(path.read_text())["palpate_clip"] == 1
    path.write_text("palpate_clip: 1\nfps: 30\nperiod_frames: 15\nperiod_s: 0.7\n")
    with pytest.raises(ConfigError, match=r"clip.yaml:1: .*period_frames 15 disagrees with period_s x fps"):
        read_clip_meta(path)
    path.write_text("palpate_clip: 1\nfps: -3\n")
    with pytest.raises(ConfigError, match=r"clip.yaml:2: fps: must be > 0"):
        read_clip_meta(path)
    path.write_text("palpate_clip: 1\nperiod: 15\n")
    with pytest.raises(ConfigError, match=r"clip.yaml:2: period: unknown key"):
        read_clip_meta(path)


def test_old_meta_and_labels_files_are_read(tmp_path):
    sim = tmp_path / "sim"
    sim.mkdir()
    (sim / "video.mkv").write_bytes(b"")
    (sim / "meta.yaml").write_text(yaml.safe_dump({
        "object": "F2", "period_frames": 16.0, "fps": 60.0, "frames": 243, "size": {"width": 640, "height": 480},
        "amplitude_mm": 0.3, "truth": {"nu_median": 0.9}, "files": {"video": "video.mkv"}, "seed": 4}))
    meta, source = find_clip_meta(sim / "video.mkv")
    assert source.name == "meta.yaml" and meta.source == "simulated"
    assert (meta.period_frames, meta.fps, meta.size, meta.labels.object) == (16.0, 60.0, (640, 480), "F2")
    assert meta.truth["nu_median"] == 0.9 and meta.extra["seed"] == 4
    trial = tmp_path / "trial"
    trial.mkdir()
    (trial / "take.avi").write_bytes(b"")
    (trial / "labels.yaml").write_text("object: C1\ntrial: 2\nperiod_frames: 15.19\nfps: 60\n"
                                       "geometry: {center_xy: [10, 20], roi_xywh: [0, 0, 40, 30]}\n")
    meta, source = find_clip_meta(trial / "take.avi")
    assert source.name == "labels.yaml" and meta.labels.trial == 2 and meta.period_frames == 15.19
    assert meta.geometry.center_xy == (10.0, 20.0) and meta.geometry.roi_xywh == (0, 0, 40, 30)
    assert find_clip_meta(tmp_path / "nothing.mkv") is None
    assert meta_path_for(trial / "take.avi") == trial / "take.yaml"


# ------------------------------------------------------------------------------------------ analyze reads it


@pytest.fixture(scope="module")
def squeeze():
    clip = make_squeeze_clip(size=(96, 128), n_frames=48, period_frames=PERIOD, deflection_px=2.0, seed=1)
    return np.clip(np.rint(clip.video), 0, 255).astype(np.uint8)


def test_analyze_takes_the_period_from_the_metadata_and_an_explicit_one_overrides(tmp_path, squeeze, capsys):
    video = tmp_path / "clip.mkv"
    write_video(video, squeeze, FPS)
    assert main(["analyze", str(video), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "give --period-frames T or --frequency-hz F" in err
    write_clip_meta(meta_path_for(video), ClipMeta(video="clip.mkv", fps=FPS, period_s=PERIOD / FPS))
    assert main(["analyze", str(video), "--json"]) == 0
    from_meta = json.loads(capsys.readouterr().out)
    assert from_meta["period_frames"] == pytest.approx(PERIOD) and from_meta["metadata"].endswith("clip.yaml")
    direct = analyze_video(squeeze.astype(np.float32), PERIOD)
    assert from_meta["nu"] == pytest.approx(direct.nu, rel=1e-9)
    assert main(["analyze", str(video), "--period-frames", "9", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["period_frames"] == 9.0
    assert main(["analyze", str(meta_path_for(video)), "--json"]) == 0  # the metadata file names its video
    assert json.loads(capsys.readouterr().out)["nu"] == from_meta["nu"]


def test_analyze_a_run_window_by_folder_or_file(tmp_path, squeeze, rng, capsys):
    writer = RunWriter(tmp_path, "run", clock=lambda: 0.0)
    writer.start(config={}, seed=0, device={})
    for index, gain in ((0, 2.0), (1, 3.0)):
        files = _window(writer.path, f"window_{index:03d}", list(squeeze), rng, period_frames=PERIOD, gain=gain,
                        analysis_frames=36)
        writer.event("window", index=index, file=files["meta"], files=files, frames=len(squeeze),
                     trials=[{"gain": gain, "action": "enough" if index == 0 else "raise_amplitude"}])
    writer.stop(status="enough", exit_code=0, reason="test")
    writer.close()
    clip = load_clip(writer.path)  # the last accepted window: 0
    assert clip.meta.gain == 2.0 and clip.video.shape[0] == 36 and stimulus_period(clip) == PERIOD
    expected = analyze_video(squeeze[:36].astype(np.float32), PERIOD, gain=2.0)
    assert main(["analyze", str(writer.path / "window_000.mkv"), "--json"]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["nu"] == pytest.approx(expected.nu, rel=1e-9) and answer["gain"] == 2.0
    assert load_clip(writer.path / "window_001.yaml").meta.gain == 3.0
    with pytest.raises(UserError, match="no metadata file window_007.yaml"):
        load_clip(writer.path / "window_007.mkv")


def test_a_probe_window_reanalysed_from_its_files_gives_the_loops_numbers(tmp_path):
    """The loop analyses the 8-bit frames it stores: the recorded window reproduces the run's nu exactly."""
    cfg = load_rig_config(overrides=["camera.synthetic.object=F1", "probe.max_windows=1",
                                     "probe.grip_check.enabled=false"])
    writer = RunWriter(tmp_path, "F1")
    run_probe(build_rig(cfg), writer=writer)
    run = read_run(writer.path)
    (window,) = run.of("window")
    assert set(window["files"]) == {"video", "frames", "trace", "meta"}
    assert all((run.path / f).is_file() for f in window["files"].values())
    assert not list(run.path.glob("*.npz"))
    last = window["trials"][-1]
    clip = load_clip(run.path / window["files"]["video"])
    meta = clip.meta
    assert meta.gain == last["gain"] and meta.period_frames == last["analysis"]["period_frames"]
    result = analyze_video(clip.video, stimulus_period(clip), cfg.analysis, gain=meta.gain,
                           stimulus_phase_rad=meta.stimulus.phase_rad)
    assert math.isclose(result.nu, last["analysis"]["nu"], rel_tol=1e-9)
    assert meta.extra["quantisation"]["camera_dtype"] == "float32"
    assert meta.labels.object == "F1" and meta.source == "probe"  # the simulated scene says what was filmed
    assert meta.stimulus.amplitude_mm == window["amplitude_mm"] and meta.stimulus.cycles == window["cycles"]


def test_analyze_reads_an_old_runs_npz_window_with_the_period_of_its_record(tmp_path, squeeze, capsys):
    writer = RunWriter(tmp_path, "old", clock=lambda: 0.0)
    writer.start(config={}, seed=0, device={})
    n = len(squeeze)
    name = writer.save_arrays("window_000", frames=squeeze.astype(np.float32), frame_t=np.arange(n) / FPS,
                              frame_index=np.arange(n), **Trace().to_arrays(), peak_effort=np.zeros(0))
    writer.event("window", index=0, file=name, period_s=PERIOD / FPS, frames=n,
                 trials=[{"gain": 2.0, "action": "enough"}])
    writer.close()
    clip = load_clip(writer.path)
    assert clip.meta.gain == 2.0 and stimulus_period(clip) == pytest.approx(PERIOD)
    assert main(["analyze", str(writer.path / name), "--json"]) == 0
    answer = json.loads(capsys.readouterr().out)
    expected = analyze_video(squeeze.astype(np.float32), PERIOD, gain=2.0)
    assert answer["nu"] == pytest.approx(expected.nu, rel=1e-9) and answer["period_frames"] == pytest.approx(PERIOD)

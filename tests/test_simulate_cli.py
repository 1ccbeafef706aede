"""``palpate simulate``: outputs, lossless video, bad input, atomic writes."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from palpate.mocks.render import render_clip
from palpate.policy.cli import cmd_simulate
from palpate.mocks.catalogue import get_object
from palpate.policy.cli.main import main
from palpate.sensing.clip_meta import read_clip_meta
from palpate.sensing.video_writer import read_back_uint8, to_uint8, verify_lossless, write_video

SMALL = ["--size", "64x48", "--frames", "12"]


def test_simulate_writes_video_truth_and_meta(tmp_path, capsys) -> None:
    out = tmp_path / "sim"
    code = main(["simulate", "--object", "C2", "--fill", "2", "--amplitude-mm", "1.5", "--period-frames", "5.5",
                 "--noise", "1", "--seed", "4", "--out", str(out), *SMALL])
    assert code == 0
    assert sorted(p.name for p in out.iterdir()) == ["truth.npz", "video.mkv", "video.yaml"]
    assert "wrote" in capsys.readouterr().out
    clip = render_clip(get_object("C2"), fill_index=2, amplitude_mm=1.5, period_frames=5.5, n_frames=12,
                       size=(64, 48), noise_sigma=1.0, seed=4)
    np.testing.assert_array_equal(read_back_uint8(out / "video.mkv"), to_uint8(clip.video))
    with np.load(out / "truth.npz") as truth:
        assert truth["flow"].shape == (11, 48, 64, 2) and truth["flow"].dtype == np.float32
        np.testing.assert_array_equal(truth["flow"], clip.flow)
        np.testing.assert_array_equal(truth["nu"], clip.nu)
        np.testing.assert_array_equal(truth["mask"], clip.mask)
        np.testing.assert_allclose(truth["stimulus_mm"], clip.stimulus_mm)
        np.testing.assert_allclose(truth["center_xy"], [31.5, 23.5])
        np.testing.assert_allclose(truth["axis_xy"], [0.0, 1.0])
        assert float(truth["period_frames"]) == 5.5
    meta = read_clip_meta(out / "video.yaml")  # the one metadata file of the clip
    assert meta.source == "simulated" and meta.video == "video.mkv" and meta.frames == 12
    assert meta.labels.object == "C2" and meta.labels.fill_index == 2 and meta.labels.fill_ml == pytest.approx(188.0)
    assert meta.period_frames == 5.5 and meta.period_s == pytest.approx(5.5 / 60.0) and meta.fps == 60.0
    assert meta.extra["codec"] == "FFV1" and meta.size == (64, 48)
    assert meta.stimulus.amplitude_mm == 1.5 and meta.stimulus.amplitude_is == "compression"
    assert meta.truth["axis_xy"] == [0.0, 1.0] and meta.truth["file"] == "truth.npz"
    assert meta.extra["object_spec"]["fill_bulge_ratio"] == pytest.approx(get_object("C2").fill_bulge_ratio)
    assert yaml.safe_load((out / "video.yaml").read_text())["palpate_clip"] == 1
    assert oct(out.stat().st_mode & 0o777) != oct(0o700)  # an ordinary folder, not mkdtemp's private one


@pytest.mark.parametrize("suffix", [".mkv", ".avi"])
def test_video_writer_is_bit_exact(tmp_path, rng, suffix) -> None:
    video = rng.uniform(-10, 270, size=(5, 30, 42)).astype(np.float32)  # out-of-range values are clipped
    path = write_video(tmp_path / f"v{suffix}", video, 50.0)
    decoded = read_back_uint8(path)
    assert decoded.dtype == np.uint8
    np.testing.assert_array_equal(decoded, np.clip(np.rint(video), 0, 255).astype(np.uint8))
    verify_lossless(path, video)
    with pytest.raises(OSError, match="frame 2"):
        tampered = video.copy()
        tampered[2, 0, 0] += 3
        verify_lossless(path, tampered)
    with pytest.raises(ValueError, match="end in"):
        write_video(tmp_path / "v.mp4", video, 50.0)
    with pytest.raises(ValueError, match="must be even"):  # OpenCV would crop 41 to 40 columns
        write_video(tmp_path / f"odd{suffix}", video[:, :, :41], 50.0)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--object", "X9"], "--object: unknown object 'X9' (known: F1"),
        (["--amplitude-mm", "-0.5"], "--amplitude-mm must be a finite number >= 0"),
        (["--period-frames", "1.5"], "--period-frames must be at least 2 frames"),
        (["--object", "C1", "--fill", "5"], "--fill: object C1 has fill levels 0..4, got 5"),
        (["--object", "F1", "--fill", "0"], "--fill: object F1 is not a container"),
        (["--frames", "1"], "--frames must be at least 2"),
    ],
)
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, args, message) -> None:
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), *SMALL, *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_unwritable_output_folder(tmp_path, capsys) -> None:
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder")
    assert main(["simulate", "--out", str(blocker / "sim"), *SMALL]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot write in" in err and str(blocker) in err and len(err.splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


def test_existing_output_needs_overwrite(tmp_path, capsys) -> None:
    out = tmp_path / "sim"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    assert main(["simulate", "--out", str(out), *SMALL]) == 2
    assert "already exists" in capsys.readouterr().err and (out / "keep.txt").exists()
    assert main(["simulate", "--out", str(out), "--overwrite", *SMALL]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["truth.npz", "video.mkv", "video.yaml"]
    assert [p.name for p in tmp_path.iterdir()] == ["sim"]


def test_failure_midway_leaves_nothing(tmp_path, monkeypatch, capsys) -> None:
    def broken(path, clip):
        (path).write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(cmd_simulate, "write_truth", broken)
    out = tmp_path / "deep" / "er" / "sim"
    assert main(["simulate", "--out", str(out), *SMALL]) == 2
    assert "disk full" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # neither the staging folder nor the created parents remain


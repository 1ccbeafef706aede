"""No silent garbage: bad models, short videos, invented frame rates, bad ROIs and outputs are refused or told.

Each case of issue 13 point 6 that used to end with exit code 0 and a
wrong result: a NaN-coefficient model classifying ``C2 (p = nan)`` (and a
probe reporting that class for foam), a truncated 128-frame video analysed
as 64 frames without a word, a y4m with rate 0 given 25 fps, ROI
``0,0,0,0`` taken as 1x1 px, ``analyze --out FILE`` computing and then
failing, and ``--axis -0.1,0.99`` taken for an option.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import subprocess
import sys

import numpy as np
import pytest

from palpate.perception.classification import TrainingSettings, fit_model
from palpate.perception.errors import InputError
from palpate.policy.cli.main import main
from palpate.policy.trials.model_file import load_model, save_model
from palpate.sensing.errors import VideoFileError
from palpate.sensing.video_file import read_video
from palpate.sensing.video_writer import write_video
from palpate.mocks.catalogue import get_object
from palpate.mocks.render import render_clip

NAMES = ("normalized.par_a", "normalized.perp_a")
PERIOD = 16.0


@pytest.fixture(scope="module")
def model():
    rng = np.random.default_rng(7)
    x = np.vstack([rng.normal(0.2, 0.02, (10, 2)), rng.normal(0.8, 0.05, (10, 2))])
    return fit_model(x, ["C1"] * 10 + ["C2"] * 10, feature_names=NAMES, settings=TrainingSettings())


@pytest.fixture(scope="module")
def squeeze_video(tmp_path_factory):
    """A 128-frame F1 squeeze (8 periods) as a lossless file, and the same file cut in half."""
    folder = tmp_path_factory.mktemp("garbage")
    clip = render_clip(get_object("F1"), amplitude_mm=1.0, period_frames=PERIOD, n_frames=128, size=(96, 64))
    full = write_video(folder / "full.avi", clip.video, fps=30.0)
    data = full.read_bytes()
    truncated = folder / "truncated.avi"
    truncated.write_bytes(data[: len(data) // 2])
    return full, truncated


def _y4m(path, rate: str, n_frames: int = 48, cols: int = 64, rows: int = 48):
    """A grey-ish YUV4MPEG2 file by hand: a text header, then FRAME + Y, U, V planes (4:2:0)."""
    rng = np.random.default_rng(0)
    header = f"YUV4MPEG2 W{cols} H{rows} {rate} Ip A1:1 C420jpeg\n".encode()
    chunks = [header]
    for _ in range(n_frames):
        chunks += [b"FRAME\n", rng.integers(0, 256, cols * rows, dtype=np.uint8).tobytes(),
                   bytes([128]) * (cols * rows // 2)]
    path.write_bytes(b"".join(chunks))
    return path


# --------------------------------------------------------------------------- models


def test_a_model_with_nan_coefficients_is_refused_on_load(model, tmp_path):
    path = save_model(tmp_path / "nan.npz", dataclasses.replace(model, coef=np.full_like(model.coef, np.nan)))
    with pytest.raises(InputError, match=r"nan\.npz: corrupt model: coef holds \d+ NaN or infinite values"):
        load_model(path)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda m: dataclasses.replace(m, intercept=np.array([np.inf])), "intercept holds 1 NaN or infinite value"),
        (lambda m: dataclasses.replace(m, scaler_scale=np.zeros_like(m.scaler_scale)), "scaler_scale must be > 0"),
        (lambda m: dataclasses.replace(m, coef=np.ones((3, m.coef.shape[1]))), "coef has shape"),
        (lambda m: dataclasses.replace(m, pca_components=np.ones((2, 3))), "pca_components has shape"),
        (lambda m: dataclasses.replace(m, classes=("C1", "C1")), "not two or more distinct names"),
        (lambda m: dataclasses.replace(m, feature_names=("a", "a")), "are not distinct"),
        (lambda m: dataclasses.replace(m, kind="svm"), "unknown classifier kind"),
    ],
)
def test_models_with_inconsistent_shapes_or_numbers_are_refused(model, tmp_path, change, message):
    path = save_model(tmp_path / "bad.npz", change(model))
    with pytest.raises(InputError, match=message):
        load_model(path)


def test_unknown_or_missing_header_fields_are_refused(model, tmp_path):
    import palpate.policy.trials.model_file as model_file

    header, arrays = model_file._model_arrays(model)
    for name, edit in (("extra", lambda h: h | {"surprise": 1}),
                       ("missing", lambda h: {k: v for k, v in h.items() if k != "classes"})):
        text = json.dumps(edit(dict(header))).encode()
        path = tmp_path / f"{name}.npz"
        np.savez(path, header_json=np.frombuffer(text, np.uint8), **arrays)
        with pytest.raises(InputError, match="unknown header fields|header field 'classes' is missing"):
            load_model(path)


def test_classify_and_probe_refuse_a_nan_model_before_any_work(model, tmp_path, squeeze_video, capsys):
    path = save_model(tmp_path / "nan.npz", dataclasses.replace(model, coef=np.full_like(model.coef, np.nan)))
    code = main(["classify", str(squeeze_video[0]), "--model", str(path), "--period-frames", str(PERIOD)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "corrupt model: coef" in err[0]
    runs = tmp_path / "runs"
    code = main(["probe", "--object", "F1", "--set", f"model={path}", "--out", str(runs)])
    captured = capsys.readouterr()
    assert code == 2 and "corrupt model: coef" in captured.err
    assert "run folder" not in captured.out and not runs.exists()  # refused before the gripper is built


# --------------------------------------------------------------------------- videos


def test_a_truncated_video_is_a_warning_with_the_counts_or_an_error_when_strict(squeeze_video, caplog):
    full, truncated = squeeze_video
    with caplog.at_level(logging.WARNING, logger="palpate.sensing.video_file"):
        video, _ = read_video(full)
    assert video.shape[0] == 128 and not [r for r in caplog.records if "frames the container lists" in r.message]
    with caplog.at_level(logging.WARNING, logger="palpate.sensing.video_file"):
        short, _ = read_video(truncated)
    assert short.shape[0] < 128
    warned = [r.message for r in caplog.records if "frames the container lists" in r.message]
    assert warned == [f"{truncated}: read {short.shape[0]} of the 128 frames the container lists "
                      "(truncated or damaged file?)"]
    with pytest.raises(VideoFileError, match=rf"read {short.shape[0]} of the 128 frames"):
        read_video(truncated, strict=True)
    assert read_video(truncated, max_frames=10, strict=True)[0].shape[0] == 10  # what was asked for is there


def test_analyze_shows_the_shortfall_and_refuses_it_under_strict(squeeze_video, capsys):
    _, truncated = squeeze_video
    proc = subprocess.run([sys.executable, "-m", "palpate.policy.cli.main", "analyze", str(truncated),
                           "--period-frames", str(PERIOD), "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "of the 128 frames the container lists" in proc.stderr  # the CLI shows warnings
    code = main(["analyze", str(truncated), "--period-frames", str(PERIOD), "--strict"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "of the 128 frames the container lists" in err[-1]


def test_a_y4m_without_a_frame_rate_is_refused_unless_fps_is_given(tmp_path, capsys):
    zero = _y4m(tmp_path / "zero.y4m", "F0:1")
    none = _y4m(tmp_path / "none.y4m", "")
    for path in (zero, none):
        with pytest.raises(VideoFileError, match=rf"{path.name}: the container gives no usable frame rate"):
            read_video(path)
    video, fps = read_video(zero, fps=30.0)
    assert video.shape == (48, 48, 64) and fps == 30.0
    assert read_video(_y4m(tmp_path / "ntsc.y4m", "F30000:1001"))[1] == pytest.approx(29.97, abs=0.01)
    code = main(["analyze", str(zero), "--frequency-hz", "2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "zero.y4m" in err[0] and "--fps" in err[0]


# --------------------------------------------------------------------------- options checked before any work


def _exit_code(argv: list[str]) -> int:
    """main's exit code, also when argparse refuses an option (SystemExit)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


@pytest.mark.parametrize(
    ("roi", "message"),
    [("0,0,0,0", "at least 8 px, got 0x0"), ("-4,0,20,20", "x and y must be >= 0"),
     ("90,60,20,20", "does not fit in the 96x64 px frames"), ("0,0,97,64", "does not fit")],
)
def test_bad_rois_are_refused(squeeze_video, capsys, roi, message):
    code = _exit_code(["analyze", str(squeeze_video[0]), "--period-frames", str(PERIOD), "--roi", roi])
    assert code == 2 and message in capsys.readouterr().err


def test_analyze_out_must_be_a_writable_folder_before_anything_is_computed(squeeze_video, tmp_path, capsys,
                                                                            monkeypatch):
    import palpate.sensing.video_file as video_file

    def must_not_run(*args, **kwargs):
        raise AssertionError("analysed before the output was checked")

    monkeypatch.setattr(video_file, "read_video", must_not_run)  # what cmd_analyze imports when it reads
    existing_file = tmp_path / "figures.png"
    existing_file.write_text("not a folder")
    for out, message in ((existing_file, "exists and is not a folder"),
                         (existing_file / "sub", "is not a folder")):
        code = main(["analyze", str(squeeze_video[0]), "--period-frames", str(PERIOD), "--out", str(out)])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and message in err[0]


def test_negative_numbers_are_values_not_options(squeeze_video, capsys):
    code = main(["analyze", str(squeeze_video[0]), "--period-frames", str(PERIOD), "--json",
                 "--axis", "-0.1,0.99", "--center", "-2,30", "--stimulus-phase", "-1e-3"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0
    ax, ay = summary["axis_xy"]
    assert ax / ay == pytest.approx(-0.1 / 0.99, rel=1e-6) and summary["center_xy"] == pytest.approx([-2, 30])
    assert _exit_code(["analyze", str(squeeze_video[0]), "--period-frames", str(PERIOD), "--axis", "0,0"]) == 2
    assert "--axis must be a direction" in capsys.readouterr().err

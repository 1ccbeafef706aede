"""Camera setup: the listing, the preview (frame, measured rate, mains flicker) and locked settings read back.

The flicker check is tested as a pure function against brightness series
with a known flicker (and without), then end to end through the virtual
camera with a simulated lamp.  Locked settings are tested on the OpenCV
driver twice: on an emulated capture that takes them (and one that refuses
or rounds some), and on a real ``cv2.VideoCapture`` of a small video file,
which can take none of them: each must come back as refused, not assumed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from palpate import drivers
from palpate.clock import MonotonicClock
from palpate.config import ConfigError
from palpate.mocks.capture import EmulatedCapture, moving_pattern
from palpate.mocks.clock import SimulatedClock
from palpate.policy.cli.cmd_cameras import list_cameras, preview
from palpate.policy.cli.main import main
from palpate.policy.loop.rig import build_rig, camera_record, load_rig_config
from palpate.sensing.camera import CameraSource
from palpate.sensing.camera_list import CameraMode, list_video_devices, probe_modes
from palpate.sensing.flicker import (
    DETECTION_RATIO,
    aliased_frequency,
    fill_dropped,
    flicker_advice,
    measure_flicker,
)

RIGS = Path(__file__).resolve().parents[1] / "configs" / "rigs"


# --------------------------------------------------------------------------- flicker numerics


@pytest.mark.parametrize(("light", "fps", "alias"), [
    (100, 60, 20), (120, 60, 0), (100, 30, 10), (120, 30, 0), (120, 50, 20), (100, 50, 0),
    (100, 47, 6), (120, 47, 21), (100, 200, 100), (120, 90, 30),
])
def test_aliased_frequency_of_mains_lamps(light, fps, alias):
    assert aliased_frequency(light, fps) == pytest.approx(alias, abs=1e-9)
    # the definition: sampled at fps, the lamp and its alias are the same sequence of samples
    k = np.arange(50)
    np.testing.assert_allclose(np.cos(2 * np.pi * light * k / fps), np.cos(2 * np.pi * alias * k / fps), atol=1e-6)


def _lamp_series(n, fps, *, amplitude, light_hz, noise=0.05, seed=0, drift=0.004, mean=120.0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    gain = 1 + drift * t + amplitude * np.sin(2 * np.pi * light_hz * t + rng.uniform(0, 2 * np.pi))
    return mean * gain + rng.normal(0, noise, n)


def test_known_flicker_is_found_with_its_amplitude_and_alias():
    series = _lamp_series(120, 60.0, amplitude=0.005, light_hz=100.0)
    report = measure_flicker(series, 60.0)
    fifty = report.at(50)
    assert fifty.present and report.present
    assert fifty.alias_hz == pytest.approx(20.0)
    assert abs(fifty.peak_hz - 20.0) < report.resolution_hz
    assert fifty.amplitude == pytest.approx(0.005, rel=0.1)
    sixty = report.at(60)  # 120 Hz at 60 fps: every frame sees the same phase
    assert not sixty.measurable and sixty.reason == "rate" and not sixty.present


def test_sixty_hz_lamps_are_found_at_a_rate_that_does_not_divide_120():
    report = measure_flicker(_lamp_series(150, 50.0, amplitude=0.003, light_hz=120.0, seed=4), 50.0)
    assert report.at(60).present and report.at(60).alias_hz == pytest.approx(20.0)
    assert not report.at(50).measurable  # 100 Hz at 50 fps aliases to 0 Hz


def test_no_flicker_in_noise_drift_and_slow_exposure_hunting():
    calls = []
    for seed in range(60):
        series = _lamp_series(120, 47.0, amplitude=0.0, light_hz=100.0, noise=0.3, seed=seed, drift=0.02)
        series += 0.8 * np.sin(2 * np.pi * 0.5 * np.arange(120) / 47.0)  # auto-exposure hunting at 0.5 Hz
        report = measure_flicker(series, 47.0)
        assert all(m.measurable for m in report.mains)  # 6 Hz and 21 Hz at 47 fps
        calls.append(report.present)
    assert not any(calls)


def test_a_faint_flicker_near_the_noise_is_called_only_above_the_threshold():
    # amplitude sigma * sqrt(100 / n) is the documented sensitivity: just above it found, far below not
    n, fps, noise = 240, 47.0, 0.5
    above = _lamp_series(n, fps, amplitude=2.0 * noise * math.sqrt(100 / n) / 120.0, light_hz=100.0, noise=noise)
    below = _lamp_series(n, fps, amplitude=0.1 * noise * math.sqrt(100 / n) / 120.0, light_hz=100.0, noise=noise)
    assert measure_flicker(above, fps).at(50).ratio >= DETECTION_RATIO
    assert not measure_flicker(below, fps).at(50).present


def test_dropped_frames_are_filled_and_the_flicker_still_found():
    full = _lamp_series(200, 60.0, amplitude=0.01, light_hz=100.0, seed=2)
    keep = np.ones(200, bool)
    keep[[17, 18, 60, 131, 170]] = False
    indices = np.flatnonzero(keep)
    filled = fill_dropped(indices, full[keep])
    assert filled.shape == (200,)
    np.testing.assert_array_equal(filled[keep], full[keep])
    assert measure_flicker(filled, 60.0).at(50).amplitude == pytest.approx(0.01, rel=0.1)


def test_a_short_series_says_how_many_frames_it_needs():
    short = measure_flicker(_lamp_series(20, 24.0, amplitude=0.02, light_hz=100.0), 24.0).at(50)
    assert not short.measurable and short.reason == "short"
    enough = measure_flicker(_lamp_series(short.frames_needed, 24.0, amplitude=0.02, light_hz=100.0), 24.0).at(50)
    assert enough.measurable and enough.present


def test_advice_names_the_exposure_and_rates_that_remove_the_flicker():
    fifty = flicker_advice(measure_flicker(_lamp_series(120, 60.0, amplitude=0.01, light_hz=100.0), 60.0))
    assert any("FLICKER PRESENT" in line and line.startswith("50 Hz") for line in fifty)
    assert any("multiple of 10 ms" in line and "50, 25, 20 fps" in line for line in fifty)
    sixty = flicker_advice(measure_flicker(_lamp_series(150, 50.0, amplitude=0.01, light_hz=120.0), 50.0))
    assert any("multiple of 8.33 ms" in line and "40, 30, 24 fps" in line for line in sixty)
    clean = flicker_advice(measure_flicker(_lamp_series(120, 47.0, amplitude=0.0, light_hz=100.0), 47.0))
    assert not any("FLICKER" in line or "to remove" in line for line in clean)


def test_bad_series_are_refused():
    with pytest.raises(ValueError, match="at least 16 frames"):
        measure_flicker(np.ones(5), 30.0)
    with pytest.raises(ValueError, match="non-finite"):
        measure_flicker(np.r_[np.ones(20), np.nan], 30.0)
    with pytest.raises(ValueError, match="fps"):
        measure_flicker(np.ones(20), 0.0)


# --------------------------------------------------------------------------- listing


def test_listing_without_devices_is_the_virtual_camera(tmp_path):
    devices = list_cameras(dev_dir=tmp_path, sys_dir=tmp_path)
    assert [d.device for d in devices] == ["synthetic"]
    virtual = devices[0]
    assert virtual.opens and virtual.modes == (CameraMode(None, 128, 96, 60.0),)  # the mock rig's camera


def test_cameras_command_exits_0_and_lists_the_virtual_camera(capsys):
    assert main(["cameras", "--json", "--no-modes"]) == 0
    listing = json.loads(capsys.readouterr().out)
    assert listing["devices"][-1]["device"] == "synthetic"
    assert main(["cameras", "--no-modes"]) == 0
    assert "synthetic" in capsys.readouterr().out


def test_listing_names_nodes_in_order_and_says_why_one_does_not_open(tmp_path):
    dev, sysfs = tmp_path / "dev", tmp_path / "sys"
    dev.mkdir()
    for number, name in ((10, "Cam ten"), (2, "Cam two")):
        (dev / f"video{number}").write_bytes(b"")  # not a V4L2 device: OpenCV cannot open it
        (sysfs / f"video{number}").mkdir(parents=True)
        (sysfs / f"video{number}" / "name").write_text(f"{name}\n")
    (dev / "videox").write_bytes(b"")  # not a video node name
    found = list_video_devices(dev_dir=dev, sys_dir=sysfs)
    assert [(d.device, d.index, d.name, d.opens) for d in found] == [
        (str(dev / "video2"), 2, "Cam two", False), (str(dev / "video10"), 10, "Cam ten", False)]
    assert all("cannot open" in d.note for d in found)


def test_modes_are_what_the_device_reports_not_what_was_asked():
    clock = SimulatedClock()
    capture = EmulatedCapture(clock, fps=30.0)  # takes any size, always reports 30 fps
    modes = probe_modes(capture)
    assert {m.fps for m in modes} == {30.0}
    assert len(modes) == 8 and CameraMode("YUYV", 1920, 1080, 30.0) in modes  # 2 formats x 4 sizes


def test_a_file_reports_its_one_mode(tmp_path):
    path = _write_video(tmp_path / "clip.avi", 5, fps=24.0)
    capture = cv2.VideoCapture(str(path))
    try:
        assert probe_modes(capture) == (CameraMode("MJPG", 128, 96, 24.0),)
    finally:
        capture.release()


# --------------------------------------------------------------------------- preview


def test_preview_of_the_virtual_camera_saves_a_png_and_measures_its_rate(tmp_path):
    out = tmp_path / "frame.png"
    result = preview("synthetic", seconds=1.0, out=out, config="mock", overrides=["camera.synthetic.fps=50"],
                     simulate_flicker=0.0)
    image = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.dtype == np.uint8 and image.shape == (96, 128)
    assert result.size == (128, 96) and result.image == out
    assert result.measured_fps == pytest.approx(50.0, rel=1e-3) and result.requested_fps == 50.0
    assert result.frames == 51 and result.dropped == 0
    assert 60 < image.mean() < 200 and abs(image.mean() - result.mean_brightness) < 30
    assert result.report is not None and result.report.setting("fps").status == "locked"
    assert not result.flicker_present


def test_preview_measures_a_camera_slower_than_asked():
    clock = SimulatedClock()
    capture = EmulatedCapture(clock, fps=25.0, claimed_fps=30.0)  # claims 30, delivers 25
    camera = CameraSource(0, fps=30.0, clock=clock, capture_factory=lambda _d: capture)
    result = preview(camera=camera, seconds=2.0)
    assert result.measured_fps == pytest.approx(25.0, rel=1e-6) and result.claimed_fps == 30.0
    assert any("delivers 25 fps, not the 30 fps asked" in line for line in result.advice)
    # the driver reports the 30 fps asked (so the setting reads as locked): only the time stamps tell
    assert result.report.setting("fps").reported == 30.0
    assert result.report.extra["measured_fps"] == pytest.approx(25.0, rel=1e-6)
    assert any("automatic (not locked): exposure, focus, white balance" in line for line in result.advice)


@pytest.mark.parametrize(("mains", "fps"), [(50.0, 60.0), (60.0, 50.0)])
def test_preview_finds_simulated_flicker_end_to_end(mains, fps):
    result = preview("synthetic", seconds=2.0, config="mock", overrides=[f"camera.synthetic.fps={fps}"],
                     simulate_flicker=0.01, simulate_mains_hz=mains)
    assert result.flicker_present and result.flicker.at(mains).present
    assert result.flicker.at(mains).amplitude == pytest.approx(0.01, rel=0.15)
    assert not result.flicker.at(110.0 - mains).present  # the other mains: aliased to 0 Hz at this rate
    assert result.report.extra["flicker"] == 0.01 and result.report.extra["flicker_hz"] == 2 * mains
    assert any("to remove the" in line for line in result.advice)


def test_the_virtual_camera_has_steady_light_unless_asked():
    result = preview("synthetic", seconds=2.0)
    assert not result.flicker_present and result.report.extra["flicker"] == 0.0
    assert result.flicker.at(50).measurable  # checked (20 Hz at 60 fps), and nothing found


def test_preview_command_of_a_video_file_reports_refused_settings(tmp_path, capsys):
    path = _write_video(tmp_path / "clip.avi", 30, fps=24.0)
    out = tmp_path / "frame.png"
    code = main(["cameras", "--preview", str(path), "--config", "dynamixel_xm430", "--set",
                 "camera.opencv.exposure=100", "--out", str(out), "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["is_file"] and result["frames"] == 30 and result["dropped"] == 0
    assert result["rate_fps"] == pytest.approx(24.0) and result["measured_fps"] is None  # a file has no live rate
    settings = result["camera"]["settings"]
    assert settings["exposure"] == {"requested": 100.0, "reported": -1.0, "status": "refused"}
    assert settings["width"]["reported"] == 128.0 and settings["width"]["status"] == "refused"  # asked 640
    assert cv2.imread(str(out)).shape[:2] == (96, 128)


def test_preview_of_a_missing_device_is_one_line_exit_2(tmp_path, capsys):
    assert main(["cameras", "--preview", str(tmp_path / "none.avi")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such device or file" in err[0]


# --------------------------------------------------------------------------- locked settings


def _write_video(path: Path, n: int, fps: float) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (128, 96))
    assert writer.isOpened(), "OpenCV cannot write MJPG here"
    for i in range(n):
        writer.write(moving_pattern(i, seed=1))
    writer.release()
    return path


def test_locks_are_set_in_order_and_read_back():
    clock = SimulatedClock()
    capture = EmulatedCapture(clock, fps=30.0)
    capture.refuse = {cv2.CAP_PROP_GAIN}
    capture.adjust = {cv2.CAP_PROP_WB_TEMPERATURE: 5000.0}  # takes the request, uses its own step
    camera = CameraSource(0, clock=clock, capture_factory=lambda _d: capture, fourcc="MJPG",
                          exposure=100.0, gain=2.0, focus=30.0, white_balance_k=4600.0)
    camera.open()
    order = [prop for prop, _ in capture.set_calls]
    assert order == [cv2.CAP_PROP_FOURCC, cv2.CAP_PROP_AUTO_EXPOSURE, cv2.CAP_PROP_EXPOSURE, cv2.CAP_PROP_GAIN,
                     cv2.CAP_PROP_AUTOFOCUS, cv2.CAP_PROP_FOCUS, cv2.CAP_PROP_AUTO_WB, cv2.CAP_PROP_WB_TEMPERATURE]
    assert dict(capture.set_calls)[cv2.CAP_PROP_AUTO_EXPOSURE] == 1.0  # V4L2's "manual"
    report = camera.camera_report()
    status = {s.name: s.status for s in report.settings}
    assert status["fourcc"] == status["exposure"] == status["focus"] == "locked"
    assert status["auto_exposure"] == status["autofocus"] == status["auto_white_balance"] == "locked"
    assert status["gain"] == "refused" and status["white_balance_k"] == "differs"
    assert report.setting("white_balance_k").reported == 5000.0 and report.setting("fourcc").reported == "MJPG"
    assert status["fps"] == status["width"] == "free"  # not asked
    assert set(report.refused) == {"gain", "white_balance_k"}
    assert report.backend == "EMULATED"
    camera.close()


def test_locking_nothing_asks_only_what_it_asked_before():
    clock = SimulatedClock()
    capture = EmulatedCapture(clock, fps=30.0)
    camera = CameraSource(0, clock=clock, capture_factory=lambda _d: capture, fps=60.0, size=(128, 96))
    camera.open()
    assert capture.set_calls == [(cv2.CAP_PROP_FRAME_WIDTH, 128.0), (cv2.CAP_PROP_FRAME_HEIGHT, 96.0),
                                 (cv2.CAP_PROP_FPS, 60.0)]
    report = camera.camera_report()
    assert all(s.status == "free" for s in report.settings if s.name not in ("width", "height", "fps"))
    camera.close()


def test_a_real_videocapture_of_a_file_refuses_what_it_cannot_take(tmp_path):
    path = _write_video(tmp_path / "clip.avi", 10, fps=24.0)
    camera = CameraSource(str(path), fps=30.0, size=(128, 96), fourcc="MJPG", exposure=100.0, gain=1.0,
                          focus=10.0, white_balance_k=4000.0, stall_timeout_s=0.2)
    with camera:
        camera.read()
        report = camera.camera_report()
    status = {s.name: s.status for s in report.settings}
    # what the file already is holds; everything else is refused, reported as the file reports it
    assert status["fourcc"] == status["width"] == status["height"] == "locked"
    assert status["fps"] == "refused" and report.setting("fps").reported == pytest.approx(24.0)
    for name in ("auto_exposure", "exposure", "gain", "autofocus", "focus", "auto_white_balance", "white_balance_k"):
        assert status[name] == "refused", name
        assert report.setting(name).requested is not None
    assert report.backend == "FFMPEG" and report.extra["delivered_size"] == [128, 96]
    assert camera.camera_report().to_plain()["refused"] == list(report.refused)  # kept after close


def test_rig_camera_section_locks_reach_the_driver_and_its_record(tmp_path):
    path = _write_video(tmp_path / "clip.avi", 10, fps=24.0)
    cfg = load_rig_config(RIGS / "dynamixel_xm430.yaml", [
        f"camera.opencv.device='{path}'", "camera.opencv.exposure=100", "camera.opencv.fourcc=MJPG",
        "camera.opencv.white_balance_k=4600", "camera.opencv.stall_timeout_s=0.2"])
    camera = drivers.build("camera", "opencv", cfg.camera.settings, drivers.BuildContext(rig=cfg, clock=MonotonicClock()))
    assert camera.locks["exposure"] == 100.0 and camera.locks["fourcc"] == "MJPG"
    camera.open()
    try:
        record = camera_record(camera, "opencv")
    finally:
        camera.close()
    assert record["source"] == "opencv" and record["device"] == str(path)
    assert record["settings"]["exposure"]["status"] == "refused"
    assert {"exposure", "auto_exposure", "white_balance_k", "fps", "width"} <= set(record["refused"])
    assert json.dumps(record)  # plain values for the start record


def test_the_mock_rigs_camera_record_is_the_virtual_cameras_report():
    rig = build_rig(load_rig_config())
    rig.camera.open()
    info = rig.camera_info()
    rig.camera.close()
    assert info["source"] == "synthetic" and info["refused"] == []
    assert info["settings"]["fps"] == {"requested": 60.0, "reported": 60.0, "status": "locked"}
    assert info["extra"]["object"] == "F1"


@pytest.mark.parametrize(("line", "key"), [
    ("    exposur: 100", "camera.opencv.exposur: unknown key"),
    ("    fourcc: MJPEG", "camera.opencv.fourcc: must be four characters"),
    ("    white_balance_k: 20", "camera.opencv.white_balance_k: must be >= 1000"),
])
def test_a_bad_camera_key_is_a_one_line_config_error(tmp_path, line, key):
    text = (RIGS / "dynamixel_xm430.yaml").read_text()
    anchor = "    size: [640, 480]\n"
    assert anchor in text
    path = tmp_path / "rig.yaml"
    path.write_text(text.replace(anchor, anchor + line + "\n", 1))
    lineno = text.split(anchor, 1)[0].count("\n") + 2
    with pytest.raises(ConfigError) as info:
        load_rig_config(path)
    message = str(info.value)
    assert "\n" not in message and f"{path}:{lineno}:" in message and key in message


def test_a_bad_camera_key_ends_the_preview_command_with_exit_2(tmp_path, capsys):
    text = (RIGS / "dynamixel_xm430.yaml").read_text().replace("    size: [640, 480]\n",
                                                               "    size: [640, 480]\n    gain_db: 3\n", 1)
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    assert main(["cameras", "--preview", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "camera.opencv.gain_db: unknown key" in err[0]

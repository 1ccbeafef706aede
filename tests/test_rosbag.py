"""ROS bags written by ``rosbags`` itself are imported and analysed; runs and clips export to bags and back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="the rosbag extra is not installed")

from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from palpate.actuators.trace import Trace  # noqa: E402
from palpate.mocks.catalogue import get_object  # noqa: E402
from palpate.mocks.render import render_clip  # noqa: E402
from palpate.perception.pipeline import analyze_video  # noqa: E402
from palpate.policy.trials.rosbag import export_bag, import_bag  # noqa: E402
from palpate.policy.cli.main import main  # noqa: E402
from palpate.policy.loop.records import RunWriter  # noqa: E402
from palpate.sensing.clip_meta import ClipMeta, meta_path_for, read_clip_meta  # noqa: E402
from palpate.sensing.video_file import read_video  # noqa: E402
from palpate.sensing.video_writer import read_back_uint8  # noqa: E402

TOPIC = "/camera/image_raw"
CAMERA_FPS = 30.0
SQUEEZE_HZ = 2.5  # 12 frames a cycle at 30 fps
T0 = 1_766_000_000.25  # a wall-clock start, s


@pytest.fixture(scope="module")
def squeeze() -> np.ndarray:
    """A synthetic squeeze of the soft foam F1 (palpate simulate's renderer), 8-bit grey."""
    clip = render_clip(get_object("F1"), amplitude_mm=2.5, period_frames=CAMERA_FPS / SQUEEZE_HZ, n_frames=48,
                       size=(96, 72), fps=CAMERA_FPS, noise_sigma=1.0, seed=2)
    return np.clip(np.rint(clip.video), 0, 255).astype(np.uint8)


def _stamps(n: int, rng: np.random.Generator) -> np.ndarray:
    """Header stamps at 30 fps with +-1 ms jitter."""
    return T0 + np.arange(n) / CAMERA_FPS + rng.uniform(-1e-3, 1e-3, n)


def _image(typestore, image: np.ndarray, t: float, encoding: str, ros1: bool):
    types = typestore.types
    ns = int(round(t * 1e9))
    stamp = types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    header = (types["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="cam") if ros1
              else types["std_msgs/msg/Header"](stamp=stamp, frame_id="cam"))
    rows, cols = image.shape[:2]
    channels = 1 if image.ndim == 2 else image.shape[2]
    return types["sensor_msgs/msg/Image"](header=header, height=rows, width=cols, encoding=encoding, is_bigendian=0,
                                          step=cols * channels, data=np.ascontiguousarray(image).reshape(-1))


def _logged_at(t: float) -> int:
    """When the recorder logged a message: in bursts every 0.1 s (so only the header stamps give the rate)."""
    return int(np.ceil(t * 10.0) * 1e8)


def write_ros2_bag(path: Path, frames: np.ndarray, stamps: np.ndarray, storage: StoragePlugin,
                   encoding: str = "mono8") -> None:
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    with Writer2(path, version=9, storage_plugin=storage) as writer:
        image = writer.add_connection(TOPIC, "sensor_msgs/msg/Image", typestore=typestore)
        other = writer.add_connection("/rosout_like", "std_msgs/msg/String", typestore=typestore)
        for frame, t in zip(frames, stamps):
            msg = _image(typestore, frame, float(t), encoding, ros1=False)
            writer.write(image, _logged_at(t), typestore.serialize_cdr(msg, "sensor_msgs/msg/Image"))
        text = typestore.types["std_msgs/msg/String"](data="hello")
        writer.write(other, _logged_at(stamps[0]), typestore.serialize_cdr(text, "std_msgs/msg/String"))


def write_ros1_bag(path: Path, frames: np.ndarray, stamps: np.ndarray, encoding: str) -> None:
    typestore = get_typestore(Stores.ROS1_NOETIC)
    with Writer1(path) as writer:
        image = writer.add_connection(TOPIC, "sensor_msgs/msg/Image", typestore=typestore)
        for frame, t in zip(frames, stamps):
            msg = _image(typestore, frame, float(t), encoding, ros1=True)
            writer.write(image, _logged_at(t), typestore.serialize_ros1(msg, "sensor_msgs/msg/Image"))


@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3], ids=["mcap", "sqlite3"])
def test_a_ros2_bag_is_imported_and_analysed_like_the_clip(tmp_path, squeeze, rng, storage, capsys):
    bag = tmp_path / "bag"
    stamps = _stamps(len(squeeze), rng)
    write_ros2_bag(bag, squeeze, stamps, storage)
    meta = import_bag(bag, TOPIC, tmp_path / "clip.mkv", frequency_hz=SQUEEZE_HZ)
    assert meta.fps == pytest.approx(CAMERA_FPS, rel=2e-4)  # from the header stamps, not the bursty log times
    assert meta.period_frames == pytest.approx(CAMERA_FPS / SQUEEZE_HZ, rel=2e-4) and meta.source == "rosbag"
    assert read_clip_meta(meta_path_for(tmp_path / "clip.mkv")).period_frames == meta.period_frames
    np.testing.assert_array_equal(read_back_uint8(tmp_path / "clip.mkv"), squeeze)  # lossless
    table = (tmp_path / "clip.frames.csv").read_text().splitlines()
    assert float(table[1].split(",")[2]) == pytest.approx(stamps[0], abs=1e-6)

    direct = analyze_video(squeeze.astype(np.float32), CAMERA_FPS / SQUEEZE_HZ)
    assert main(["analyze", str(bag), "--topic", TOPIC, "--frequency-hz", str(SQUEEZE_HZ), "--json"]) == 0
    through_the_bag = json.loads(capsys.readouterr().out)
    assert through_the_bag["nu"] == pytest.approx(direct.nu, abs=1e-4)
    assert through_the_bag["period_frames"] == pytest.approx(CAMERA_FPS / SQUEEZE_HZ, rel=2e-3)
    assert direct.nu > 0.5  # a real squeeze was seen, not noise


def test_a_ros1_colour_bag_keeps_its_colour(tmp_path, squeeze, rng, capsys):
    rgb = np.stack([squeeze, np.roll(squeeze, 3, axis=2), 255 - squeeze], axis=-1)  # three different channels
    bag = tmp_path / "take.bag"
    write_ros1_bag(bag, rgb, _stamps(len(rgb), rng), "rgb8")
    out = tmp_path / "take.mkv"
    assert main(["rosbag", "import", str(bag), "--topic", TOPIC, "--out", str(out), "--period-frames", "12"]) == 0
    assert "from the header stamps" in capsys.readouterr().out
    meta = read_clip_meta(meta_path_for(out))
    assert meta.colour and meta.period_frames == 12.0 and meta.fps == pytest.approx(CAMERA_FPS, rel=2e-3)
    np.testing.assert_array_equal(read_back_uint8(out, colour=True), rgb[..., ::-1])  # stored as BGR, bit-exact
    assert main(["analyze", str(out), "--json"]) == 0  # the period comes from the clip's metadata
    assert json.loads(capsys.readouterr().out)["periodic"] is True


def test_a_run_exports_to_a_bag_with_its_trace_and_comes_back(tmp_path, squeeze):
    writer = RunWriter(tmp_path / "runs", "export", clock=lambda: 0.0)
    writer.start(config={}, seed=0, device={})
    n = len(squeeze)
    frame_t = 50.0 + np.arange(n) / CAMERA_FPS
    trace = Trace([(t, 40.0 - k * 0.01, t + 0.001, 40.0 - k * 0.01 + 0.002, 0.5 + k) for k, t in enumerate(frame_t)])
    files = writer.save_recording("window_000", trace=trace, effort_unit="N",
                                  meta=ClipMeta(source="probe", period_frames=12.0, gain=4.0),
                                  frames=list(squeeze), frame_t=frame_t, frame_index=np.arange(n), fps=CAMERA_FPS)
    writer.event("window", index=0, file=files["meta"], files=files, frames=n)
    writer.stop(status="enough", exit_code=0, reason="test")
    writer.close()
    bag = export_bag(writer.path, tmp_path / "run_bag", storage="sqlite3")
    with AnyReader([bag]) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        assert by_topic[TOPIC].msgtype == "sensor_msgs/msg/Image"
        joints = [reader.deserialize(raw, c.msgtype) for c, _, raw in
                  reader.messages(connections=[by_topic["/gripper/joint_states"]])]
    assert len(joints) == n and joints[0].name == ["gripper"]
    np.testing.assert_allclose([j.position[0] for j in joints], trace.opening_mm * 1e-3)  # m, as ROS has it
    np.testing.assert_allclose([j.effort[0] for j in joints], trace.effort)
    meta = import_bag(bag, TOPIC, tmp_path / "back.mkv")  # no period given: the bag carries the clip's
    assert meta.period_frames == pytest.approx(12.0) and meta.gain == 4.0
    video, fps = read_video(tmp_path / "back.mkv")
    np.testing.assert_array_equal(video, squeeze.astype(np.float32))
    assert fps == pytest.approx(CAMERA_FPS, rel=1e-6)
    assert export_bag(tmp_path / "back.mkv", tmp_path / "clip.bag").is_file()  # a clip exports too (ROS 1)
    again = import_bag(tmp_path / "clip.bag", TOPIC, tmp_path / "again.mkv", period_frames=12.0)
    assert again.frames == n and again.fps == pytest.approx(CAMERA_FPS, rel=1e-6)


def test_bad_bags_and_topics_are_one_line_errors(tmp_path, squeeze, rng, capsys):
    bag = tmp_path / "bag"
    write_ros2_bag(bag, squeeze[:3], _stamps(3, rng), StoragePlugin.MCAP)
    assert main(["rosbag", "import", str(bag), "--topic", "/nope", "--out", str(tmp_path / "c.mkv")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no topic /nope" in err and "/camera/image_raw (sensor_msgs/msg/Image)" in err
    assert main(["rosbag", "import", str(bag), "--topic", "/rosout_like", "--out", str(tmp_path / "c.mkv")]) == 2
    assert "carries std_msgs/msg/String" in capsys.readouterr().err
    assert main(["analyze", str(bag), "--topic", TOPIC]) == 2
    assert "give --period-frames T or --frequency-hz F" in capsys.readouterr().err
    (tmp_path / "junk").mkdir()
    assert main(["rosbag", "import", str(tmp_path / "junk"), "--topic", TOPIC, "--out", str(tmp_path / "d.mkv")]) == 2
    assert "metadata.yaml" in capsys.readouterr().err
    backwards = tmp_path / "backwards"
    write_ros2_bag(backwards, squeeze[:4], T0 - np.arange(4) / CAMERA_FPS, StoragePlugin.MCAP)
    assert main(["rosbag", "import", str(backwards), "--topic", TOPIC, "--out", str(tmp_path / "e.mkv")]) == 2
    assert "do not increase" in capsys.readouterr().err
    assert not (tmp_path / "c.mkv").exists() and not (tmp_path / "e.mkv").exists()


def test_the_rate_comes_from_the_stamps_across_a_dropped_frame():
    from palpate.policy.trials.rosbag import stamp_rate

    stamps = T0 + np.delete(np.arange(20), 7) / CAMERA_FPS  # frame 7 was dropped
    fps, slots = stamp_rate(stamps)
    assert fps == pytest.approx(CAMERA_FPS, rel=1e-6)  # stamps of ~1.8e9 s hold ~0.2 us
    assert slots.tolist() == [k for k in range(20) if k != 7]

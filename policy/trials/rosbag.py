"""ROS bags in and out through ``rosbags`` (no ROS install needed): a run or clip to a bag, a bag's camera topic to a clip.

The command is ``palpate rosbag`` (:mod:`palpate.policy.cli.cmd_rosbag`).

``palpate rosbag export RUN|CLIP OUT`` writes a bag (a ROS 2 bag folder,
MCAP storage by default, or sqlite3; a ROS 1 ``.bag`` when ``OUT`` ends in
``.bag``) with:

* the camera frames as ``sensor_msgs/msg/Image`` on ``--topic`` (default
  ``/camera/image_raw``; ``mono8``, or ``bgr8`` for colour), stamped with
  the capture times (a run: the rig clock; a clip: ``frame / fps``);
* the actuator trace of a run (every phase, in time order) as
  ``sensor_msgs/msg/JointState`` on ``--trace-topic`` (default
  ``/gripper/joint_states``): one joint ``gripper``, position = measured
  opening in m (ROS units), effort in the device's unit; the commanded
  opening on ``<trace-topic>/commanded`` the same way;
* in a ROS 2 bag, the clip metadata (:mod:`palpate.sensing.clip_meta`) of
  the first exported window as the bag's custom data ``palpate.clip``, so
  importing it back knows the stimulus period.

``palpate rosbag import BAG --topic T --out CLIP.mkv`` reads the image
messages of one topic (``sensor_msgs/msg/Image`` in ``mono8``, ``bgr8``,
``rgb8``, ``bgra8``, ``rgba8`` or ``mono16`` (scaled to 8 bits), or
``sensor_msgs/msg/CompressedImage``) from a ROS 2 bag (sqlite3 or MCAP) or
a ROS 1 bag, and writes a lossless FFV1 clip with its metadata
``CLIP.yaml``: fps from the messages' header stamps (:func:`stamp_rate`), the
period from ``--period-frames`` or ``--frequency-hz`` (or the bag's
``palpate.clip`` data), and the stamps in ``CLIP.frames.csv``.
``palpate analyze BAG --topic T`` does the import into a temporary folder
and analyses the clip.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from palpate.actuators.trace import Trace
from palpate.atomic import atomic_write_text
from palpate.errors import UserError
from palpate.policy.loop.records import RECORDS_FILE, read_run
from palpate.policy.loop.recording import read_window
from palpate.sensing.clip_meta import ClipMeta, ClipStimulus, find_clip_meta, meta_path_for, write_clip_meta
from palpate.sensing.video_file import read_video
from palpate.sensing.video_writer import VIDEO_SUFFIXES, pad_to_even, verify_lossless, write_video

__all__ = ["DEFAULT_TOPIC", "DEFAULT_TRACE_TOPIC", "STORAGES", "export_bag", "import_bag", "stamp_rate"]


log = logging.getLogger(__name__)

DEFAULT_TOPIC = "/camera/image_raw"
DEFAULT_TRACE_TOPIC = "/gripper/joint_states"
#: the bag's custom-data key holding a clip's metadata (ROS 2 bags)
CLIP_DATA_KEY = "palpate.clip"
#: the joint named in the JointState messages
JOINT_NAME = "gripper"
#: camera frame id written in the image headers
FRAME_ID = "camera"
#: ROS 2 storage plugins rosbags writes
STORAGES = ("mcap", "sqlite3")
#: message type names
IMAGE, COMPRESSED, JOINT_STATE = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/JointState"


def _rosbags() -> Any:
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise UserError("palpate rosbag needs the rosbags package: pip install 'palpate[rosbag]'") from None
    from rosbags.typesys import Stores, get_typestore

    return Stores, get_typestore


# ------------------------------------------------------------------------------------------------ export


@dataclass(frozen=True)
class ExportedFrames:
    """Frames to export: images (n, rows, cols[, 3]) uint8, stamps (n,) s, and the clip's metadata."""

    images: np.ndarray
    t_s: np.ndarray
    meta: ClipMeta | None


def _stamp(typestore: Any, t_s: float) -> Any:
    Time = typestore.types["builtin_interfaces/msg/Time"]
    ns = int(round(max(t_s, 0.0) * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(typestore: Any, t_s: float, ros1: bool, seq: int) -> Any:
    Header = typestore.types["std_msgs/msg/Header"]
    if ros1:
        return Header(seq=seq, stamp=_stamp(typestore, t_s), frame_id=FRAME_ID)
    return Header(stamp=_stamp(typestore, t_s), frame_id=FRAME_ID)


def _image_msg(typestore: Any, image: np.ndarray, t_s: float, ros1: bool, seq: int) -> Any:
    Image = typestore.types[IMAGE]
    colour = image.ndim == 3
    rows, cols = image.shape[:2]
    return Image(header=_header(typestore, t_s, ros1, seq), height=rows, width=cols,
                 encoding="bgr8" if colour else "mono8", is_bigendian=0, step=cols * (3 if colour else 1),
                 data=np.ascontiguousarray(image, dtype=np.uint8).reshape(-1))


def _joint_msg(typestore: Any, t_s: float, opening_mm: float, effort: float, ros1: bool, seq: int) -> Any:
    JointState = typestore.types[JOINT_STATE]
    return JointState(header=_header(typestore, t_s, ros1, seq), name=[JOINT_NAME],
                      position=np.array([opening_mm * 1e-3], np.float64), velocity=np.zeros(0, np.float64),
                      effort=np.array([effort], np.float64))


def _run_phases(run_dir: Path, window: int | None) -> tuple[ExportedFrames, list[Trace]]:
    run = read_run(run_dir)
    phases = [e for e in run.events if e.get("file") and e.get("event") in (
        "approach", "reference", "window", "grip_check")]
    if window is not None:
        phases = [e for e in phases if e.get("event") == "window" and e.get("index") == window]
        if not phases:
            raise UserError(f"{run_dir}: no window {window} in the run")
    images, stamps, traces, meta = [], [], [], None
    for event in phases:
        rec = read_window(run_dir, event["file"])
        traces.append(rec.trace)
        if rec.frames.shape[0]:
            frames = rec.frames if rec.frames.ndim == 4 else np.clip(np.rint(rec.frames), 0, 255).astype(np.uint8)
            images.extend(frames)
            stamps.extend(rec.frame_t)
            if meta is None and event.get("event") == "window":
                meta = rec.clip
    if not images:
        raise UserError(f"{run_dir}: the run recorded no frames to export")
    shapes = {im.shape for im in images}
    if len(shapes) > 1:
        raise UserError(f"{run_dir}: the run's windows have different frame shapes {sorted(shapes)}")
    return ExportedFrames(np.stack(images), np.asarray(stamps, float), meta), traces


def _clip_frames(clip: Path) -> ExportedFrames:
    found = find_clip_meta(clip)
    meta = found[0] if found else None
    video, fps = read_video(clip, fps=meta.fps if meta is not None and meta.fps else None)
    return ExportedFrames(np.clip(np.rint(video), 0, 255).astype(np.uint8), np.arange(len(video)) / fps, meta)


def export_bag(source: str | Path, out: str | Path, *, topic: str = DEFAULT_TOPIC,
               trace_topic: str = DEFAULT_TRACE_TOPIC, storage: str = "mcap", window: int | None = None) -> Path:
    """Write a run folder or a clip as a ROS bag (ROS 1 when ``out`` ends in ``.bag``, else a ROS 2 bag folder).

    Parameters
    ----------
    source : str or Path
        A ``palpate probe`` run folder or a video clip.
    out : str or Path
        The bag to create (must not exist).
    topic, trace_topic : str
        Image topic; JointState topic of the actuator trace (runs only).
    storage : {"mcap", "sqlite3"}
        ROS 2 storage plugin.
    window : int, optional
        Export only this window of a run (default: every phase).

    Returns
    -------
    Path
        The bag written.
    """
    Stores, get_typestore = _rosbags()
    source, out = Path(source), Path(out)
    if out.exists():
        raise UserError(f"{out}: already exists (a bag is never overwritten)")
    if storage not in STORAGES:
        raise UserError(f"--storage must be one of {', '.join(STORAGES)}, got {storage!r}")
    if source.is_dir() and (source / RECORDS_FILE).is_file():
        frames, traces = _run_phases(source, window)
    elif source.is_file():
        frames, traces = _clip_frames(source), []
    else:
        raise UserError(f"{source}: neither a run folder nor a video file")
    trace = Trace.concatenate(traces)
    ros1 = out.suffix == ".bag"
    typestore = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    serialize = typestore.serialize_ros1 if ros1 else typestore.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(out)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
    messages: list[tuple[int, str, Any]] = []
    for k, (image, t) in enumerate(zip(frames.images, frames.t_s)):
        messages.append((int(round(t * 1e9)), "image", _image_msg(typestore, image, float(t), ros1, k)))
    for k, row in enumerate(trace):
        if math.isfinite(row.state_t_s) and math.isfinite(row.opening_mm):
            messages.append((int(round(row.state_t_s * 1e9)), "measured",
                             _joint_msg(typestore, row.state_t_s, row.opening_mm, row.effort, ros1, k)))
        if math.isfinite(row.t_s) and math.isfinite(row.commanded_mm):
            messages.append((int(round(row.t_s * 1e9)), "commanded",
                             _joint_msg(typestore, row.t_s, row.commanded_mm, math.nan, ros1, k)))
    messages.sort(key=lambda m: (m[0], m[1]))
    with writer:
        types = {"image": IMAGE, "measured": JOINT_STATE, "commanded": JOINT_STATE}
        topics = {"image": topic, "measured": trace_topic, "commanded": f"{trace_topic}/commanded"}
        connections = {kind: writer.add_connection(topics[kind], types[kind], typestore=typestore)
                       for kind in ({"image"} | ({"measured", "commanded"} if len(trace) else set()))}
        for ns, kind, msg in messages:
            if kind in connections:
                writer.write(connections[kind], max(ns, 0), serialize(msg, types[kind]))
        if not ros1 and frames.meta is not None:
            writer.set_custom_data(CLIP_DATA_KEY, yaml.safe_dump(_portable(frames.meta), sort_keys=False))
    log.info("wrote %s: %d frames on %s, %d trace rows", out, len(frames.images), topic, len(trace))
    return out


def _portable(meta: ClipMeta) -> dict[str, Any]:
    """What of a clip's metadata travels in a bag (no file names: the bag is the clip)."""
    from palpate.jsonable import to_json

    plain = to_json(replace(meta, video=None, files={}))
    return {k: v for k, v in plain.items() if k in ("palpate_clip", "source", "fps", "period_frames", "period_s",
                                                    "gain", "stimulus", "labels", "geometry", "truth")}


# ------------------------------------------------------------------------------------------------ import


def _bag_paths(bag: Path) -> list[Path]:
    if bag.is_dir():
        if not (bag / "metadata.yaml").is_file():
            raise UserError(f"{bag}: a ROS 2 bag folder holds metadata.yaml; this one does not")
        return [bag]
    if bag.suffix == ".bag" and bag.is_file():
        return [bag]
    if bag.suffix in (".mcap", ".db3") and (bag.parent / "metadata.yaml").is_file():
        return [bag.parent]
    raise UserError(f"{bag}: not a ROS bag (a ROS 2 bag folder with metadata.yaml, or a ROS 1 .bag file)")


def _decode(msg: Any, msgtype: str, where: str) -> np.ndarray:
    """One image message as uint8 grey (rows, cols) or BGR (rows, cols, 3)."""
    if msgtype == COMPRESSED:
        image = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise UserError(f"{where}: a CompressedImage ({msg.format}) does not decode")
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        if image.ndim == 3 and image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
        return image
    rows, cols, enc = int(msg.height), int(msg.width), str(msg.encoding).lower()
    data = np.asarray(msg.data, dtype=np.uint8)
    channels = {"mono8": 1, "8uc1": 1, "bgr8": 3, "rgb8": 3, "8uc3": 3, "bgra8": 4, "rgba8": 4, "mono16": 2,
                "16uc1": 2}
    if enc not in channels:
        raise UserError(f"{where}: image encoding {msg.encoding!r} not supported "
                        f"(mono8, bgr8, rgb8, bgra8, rgba8, mono16)")
    width = channels[enc]
    step = int(msg.step) or cols * width
    if data.size < rows * step:
        raise UserError(f"{where}: image data holds {data.size} bytes, {rows} rows of {step} need more")
    plane = data[: rows * step].reshape(rows, step)[:, : cols * width]
    if width == 2:
        big = bool(msg.is_bigendian)
        values = plane.reshape(rows, cols, 2).view(">u2" if big else "<u2")[..., 0]
        return (values >> 8).astype(np.uint8)
    image = plane.reshape(rows, cols, width) if width > 1 else plane
    if enc in ("rgb8", "rgba8"):
        image = image[..., 2::-1] if width == 3 else image[..., [2, 1, 0]]
    elif width == 4:
        image = image[..., :3]
    return np.ascontiguousarray(image)


def _bag_clip_meta(paths: list[Path]) -> ClipMeta | None:
    """The period, fps and gain of a palpate clip stored in a ROS 2 bag's custom data, if any."""
    folder = paths[0]
    if not folder.is_dir():
        return None  # ROS 1 bags have no custom data
    try:
        info = yaml.safe_load((folder / "metadata.yaml").read_text(encoding="utf-8"))
        custom = (info.get("rosbag2_bagfile_information") or {}).get("custom_data") or {}
        if CLIP_DATA_KEY not in custom:
            return None
        data = yaml.safe_load(custom[CLIP_DATA_KEY])
        return ClipMeta(**{k: data[k] for k in ("fps", "period_frames", "period_s", "gain") if data.get(k)})
    except (OSError, AttributeError, yaml.YAMLError, TypeError, ValueError) as exc:
        log.warning("%s: bag metadata %s not used (%s)", folder, CLIP_DATA_KEY, exc)
        return None


def stamp_rate(t_s: np.ndarray) -> tuple[float, np.ndarray]:
    """Frame rate from time stamps, Hz, and each frame's slot (frame number counting dropped ones).

    The median interval gives a first rate; each interval is then counted
    in whole frame periods (a gap of two periods is one dropped frame) and a
    line fitted to stamp against slot gives the rate, so stamp jitter
    averages out instead of setting the rate.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Increasing time stamps, s (n >= 2).
    """
    dt = np.diff(t_s)
    step = float(np.median(dt))
    slots = np.concatenate([[0], np.cumsum(np.maximum(1, np.rint(dt / step)))]).astype(np.int64)
    slope = float(np.polyfit(slots.astype(float), t_s - t_s[0], 1)[0])
    return 1.0 / slope, slots


def import_bag(bag: str | Path, topic: str, out: str | Path, *, period_frames: float | None = None,
               frequency_hz: float | None = None, max_frames: int | None = None) -> ClipMeta:
    """Write the images of one topic of a bag as a lossless clip ``out`` with its metadata ``out.yaml``.

    Parameters
    ----------
    bag : str or Path
        A ROS 2 bag folder (sqlite3 or MCAP) or a ROS 1 ``.bag``.
    topic : str
        The image topic (``sensor_msgs/msg/Image`` or ``CompressedImage``).
    out : str or Path
        The clip to write, ``.mkv`` or ``.avi``.
    period_frames, frequency_hz : float, optional
        The stimulus period (frames) or frequency (Hz, converted with the
        stamps' fps); default: the bag's ``palpate.clip`` data, else unknown.
    max_frames : int, optional
        Import at most this many frames.

    Returns
    -------
    ClipMeta
        The metadata written.

    Raises
    ------
    UserError
        ``out`` exists or is not ``.mkv``/``.avi``; not a bag, no such topic, not images, frames of
        changing size, fewer than 2 frames, stamps that do not increase.
    """
    Stores, get_typestore = _rosbags()
    from rosbags.highlevel import AnyReader, AnyReaderError

    bag, out = Path(bag), Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise UserError(f"--out {out}: a clip ends in {' or '.join(VIDEO_SUFFIXES)}")
    if out.exists():
        raise UserError(f"--out {out}: already exists")
    paths = _bag_paths(bag)
    stored = _bag_clip_meta(paths)
    images: list[np.ndarray] = []
    stamps: list[float] = []
    try:
        with AnyReader(paths, default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            connections = [c for c in reader.connections if c.topic == topic]
            if not connections:
                known = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})) or "none"
                raise UserError(f"{bag}: no topic {topic} (topics: {known})")
            msgtype = connections[0].msgtype
            if msgtype not in (IMAGE, COMPRESSED):
                raise UserError(f"{bag}: topic {topic} carries {msgtype}, not {IMAGE} or {COMPRESSED}")
            for connection, timestamp, raw in reader.messages(connections=connections):
                msg = reader.deserialize(raw, connection.msgtype)
                where = f"{bag} {topic} message {len(images)}"
                images.append(_decode(msg, connection.msgtype, where))
                stamp = msg.header.stamp
                t = float(stamp.sec) + 1e-9 * float(stamp.nanosec)
                stamps.append(t if t > 0 else timestamp * 1e-9)  # an unstamped header: the bag's receive time
                if max_frames is not None and len(images) >= max_frames:
                    break
    except AnyReaderError as exc:
        raise UserError(f"{bag}: cannot read the bag ({exc})") from None
    if len(images) < 2:
        raise UserError(f"{bag}: topic {topic} holds {len(images)} image(s); a clip needs at least 2")
    shapes = {im.shape for im in images}
    if len(shapes) > 1:
        raise UserError(f"{bag}: the images of {topic} change size ({', '.join(map(str, sorted(shapes)))})")
    t = np.asarray(stamps, float)
    dt = np.diff(t)
    if not np.all(dt > 0):
        raise UserError(f"{bag}: the header stamps of {topic} do not increase (message {int(np.argmin(dt > 0)) + 1})")
    fps, slots = stamp_rate(t)
    if frequency_hz is not None:
        if not frequency_hz > 0:
            raise UserError(f"--frequency-hz must be > 0, got {frequency_hz}")
        period_frames = fps / frequency_hz
    elif period_frames is None and stored is not None:
        period_frames = stored.stimulus_period_frames
    video = np.stack(images)
    rows, cols = video.shape[1:3]
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(f".{out.stem}.partial{out.suffix}")
    padded = pad_to_even(video)
    try:
        write_video(partial, padded, fps)
        verify_lossless(partial, padded)
        partial.replace(out)
    except ValueError as exc:
        partial.unlink(missing_ok=True)
        raise UserError(f"--out {out}: {exc}") from None
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    frames_name = out.stem + ".frames.csv"
    atomic_write_text(out.with_name(frames_name), "frame,frame_index,frame_t_s\n" + "".join(
        f"{k},{k},{float(v)!r}\n" for k, v in enumerate(t)))
    gaps = int(slots[-1] + 1 - len(t))
    meta = ClipMeta(
        source="rosbag", video=out.name, frames=len(video), fps=fps, size=(int(cols), int(rows)),
        colour=video.ndim == 4, period_frames=period_frames,
        gain=stored.gain if stored is not None else None,
        stimulus=ClipStimulus(waveform="raised_cosine" if period_frames else "unknown"),
        files={"video": out.name, "frames": frames_name, "meta": meta_path_for(out).name},
        extra={"bag": str(bag), "topic": topic, "message_type": msgtype, "first_stamp_s": float(t[0]),
               "last_stamp_s": float(t[-1]), "fps_from": "header stamps (line fitted to stamp vs frame slot)",
               "dropped_frames": gaps, "padded_to_even": (rows % 2, cols % 2) != (0, 0)},
    )
    write_clip_meta(meta_path_for(out), meta)
    return meta.completed()


# ------------------------------------------------------------------------------------------------ command line

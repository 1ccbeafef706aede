"""``palpate rosbag export|import``: ROS bags in and out (:mod:`palpate.policy.trials.rosbag`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from palpate.policy.trials.rosbag import DEFAULT_TOPIC, DEFAULT_TRACE_TOPIC, STORAGES, export_bag, import_bag
from palpate.sensing.clip_meta import meta_path_for


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    exp = sub.add_parser("export", help="write a run folder or a clip as a ROS bag")
    exp.add_argument("source", type=Path, help="a `palpate probe` run folder or a video clip")
    exp.add_argument("out", type=Path, help="the bag: a new folder (ROS 2) or a file ending in .bag (ROS 1)")
    exp.add_argument("--topic", default=DEFAULT_TOPIC, help=f"image topic (default {DEFAULT_TOPIC})")
    exp.add_argument("--trace-topic", default=DEFAULT_TRACE_TOPIC,
                     help=f"JointState topic of the actuator trace (default {DEFAULT_TRACE_TOPIC})")
    exp.add_argument("--storage", choices=STORAGES, default="mcap", help="ROS 2 storage (default mcap)")
    exp.add_argument("--window", type=int, metavar="N", help="export only window N of a run (default: all)")
    imp = sub.add_parser("import", help="write a bag's image topic as a lossless clip with its metadata")
    imp.add_argument("bag", type=Path, help="a ROS 2 bag folder (sqlite3 or MCAP) or a ROS 1 .bag")
    imp.add_argument("--topic", required=True, help="the image topic, e.g. /camera/image_raw")
    imp.add_argument("--out", required=True, type=Path, help="the clip to write (.mkv or .avi)")
    period = imp.add_mutually_exclusive_group()
    period.add_argument("--period-frames", type=float, metavar="T", help="stimulus period, frames")
    period.add_argument("--frequency-hz", type=float, metavar="F", help="stimulus frequency, Hz")
    imp.add_argument("--max-frames", type=int, help="import at most this many frames")


def run(args: argparse.Namespace) -> int:
    if args.action == "export":
        out = export_bag(args.source, args.out, topic=args.topic, trace_topic=args.trace_topic,
                         storage=args.storage, window=args.window)
        print(f"wrote {out}: images on {args.topic}" + ("" if out.suffix == ".bag" else f" ({args.storage})"))
        return 0
    meta = import_bag(args.bag, args.topic, args.out, period_frames=args.period_frames,
                      frequency_hz=args.frequency_hz, max_frames=args.max_frames)
    period = "unknown (give it to analyze)" if meta.period_frames is None else f"{meta.period_frames:.4g} frames"
    print(f"wrote {args.out} and {meta_path_for(args.out).name}: {meta.frames} frames "
          f"{meta.size[0]}x{meta.size[1]} at {meta.fps:.4g} fps (from the header stamps); period {period}")
    return 0

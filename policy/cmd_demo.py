"""``palpate demo``: the embedded default run.

Until the probing loop exists this simulates the default object (the
paper's stiff, low-texture foam F2, squeezed by 0.3 mm every 16 frames
for 243 frames at 640x480, 60 fps) into a temporary folder and prints
what it made.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from palpate.policy import cmd_simulate

HELP = "run the embedded default: simulate a squeeze of foam F2 and print what was made"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="output folder (default: a new temporary folder)")
    parser.add_argument("--frames", type=int, default=243, help="number of frames (default 243)")
    parser.add_argument("--size", type=cmd_simulate.parse_size, default=(640, 480), metavar="WxH",
                        help="frame size (default 640x480)")


def run(args: argparse.Namespace) -> int:
    out = args.out or Path(tempfile.mkdtemp(prefix="palpate-demo-")) / "F2"
    sim_args = argparse.Namespace(
        object="F2", amplitude_mm=0.3, period_frames=16.0, frames=args.frames, out=out, fill=None,
        noise=2.0, seed=0, size=args.size, fps=60.0, tilt_deg=0.0, distractor_period=None,
        drive_stiffness=None, overwrite=False,
    )
    meta = cmd_simulate.simulate(sim_args)
    print("palpate demo: simulated the default object (the probing loop is not wired in yet)")
    for line in cmd_simulate.describe(meta):
        print(line)
    return 0

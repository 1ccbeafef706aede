"""The whole ``palpate analyze`` command on a Table I clip (243 frames of 640x480 FFV1 at 60 fps), in fresh processes.

Writes the clip once (the simulator's F1 foam, as bench/bench_analyze.py;
not timed), then times child processes, each started afresh as a user
would start them:

* start-up: ``palpate --help`` and ``palpate analyze --help`` (the
  interpreter alone, ``python -c pass``, beside them);
* decode alone: ``read_video`` of the clip (its own time, and the child's
  wall time with its imports), and the analysis modules' import alone
  (``import palpate.perception.pipeline``);
* where the decode goes, in one child, interleaved, wall time and CPU
  time of the process (all its threads): FFmpeg's decode alone (``grab``,
  no frame handed over), the BGR path (OpenCV's conversion to BGR, then
  ``to_grey_float`` per frame: how every stream was read before the grey
  path), ``read_video`` with one capture (the grey path before the two
  halves) and ``read_video`` as shipped (a long grey clip in two halves at
  once);
* the whole ``palpate -v analyze CLIP --period-frames T`` with the default
  settings, ``--flow dis`` and ``--estimator lockin``: wall time, its ratio
  to the clip's duration, the analysis stages the command logs, and the
  rest (interpreter, imports and reading the frames, which overlap: the
  command reads in a thread while it imports; the reading thread's own time
  is shown too).

Every child's peak resident memory is its own (``os.wait4``).  Each goal
of issue 16 is printed beside its figure.  The machine is shared: compare
figures of one run.

    .venv/bin/python bench/bench_command.py [--frames 243 --size 640x480 --repeats 3 --keep DIR]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from palpate.mocks.catalogue import get_object
from palpate.mocks.render import render_clip
from palpate.sensing.video_writer import write_video

#: issue 16's goals: the whole command within the clip's duration, its peak memory, a start-up well under 0.5 s
GOAL_X_DURATION = 1.0
GOAL_PEAK_MB = 1600.0
GOAL_STARTUP_S = 0.5
#: what the command logs with -v (policy/cli/cmd_analyze.py)
READ_LINE = re.compile(r"read .*: (\d+) frames of (\d+)x(\d+) px in ([0-9.]+) s")
STAGES_LINE = re.compile(r"analysis stages, s: (.*)")
DECODE_SCRIPT = ("import sys, time\n"
                 "from palpate.sensing.video_file import read_video\n"
                 "start = time.perf_counter()\n"
                 "video, fps = read_video(sys.argv[1])\n"
                 "print(time.perf_counter() - start, video.shape, video.dtype)\n")
#: one child timing, interleaved, FFmpeg's decode alone, the BGR -> grey path and read_video (process CPU s)
SPLIT_SCRIPT = ("import resource, sys, time, cv2, numpy as np\n"
                "import palpate.sensing.video_file as video_file\n"
                "from palpate.sensing.video_file import read_video, to_grey_float\n"
                "def cpu():\n"
                "    r = resource.getrusage(resource.RUSAGE_SELF)\n"
                "    return r.ru_utime + r.ru_stime\n"
                "def one_capture(path):\n"
                "    saved, video_file.MIN_SPLIT_FRAMES = video_file.MIN_SPLIT_FRAMES, 1 << 40\n"
                "    try:\n"
                "        return read_video(path)\n"
                "    finally:\n"
                "        video_file.MIN_SPLIT_FRAMES = saved\n"
                "def grab(path):\n"
                "    capture = cv2.VideoCapture(path)\n"
                "    while capture.grab():\n"
                "        pass\n"
                "def bgr(path):\n"
                "    capture = cv2.VideoCapture(path)\n"
                "    frames = []\n"
                "    while True:\n"
                "        ok, image = capture.read()\n"
                "        if not ok:\n"
                "            return np.stack(frames)\n"
                "        frames.append(to_grey_float(image)[0])\n"
                "ways = {'ffmpeg': grab, 'bgr': bgr, 'one': one_capture, 'halves': read_video}\n"
                "times = {k: ([], []) for k in ways}\n"
                "for _ in range(int(sys.argv[2])):\n"
                "    for name, way in ways.items():\n"
                "        start, wall = cpu(), time.perf_counter()\n"
                "        way(sys.argv[1])\n"
                "        times[name][0].append(time.perf_counter() - wall)\n"
                "        times[name][1].append(cpu() - start)\n"
                "mid = lambda v: sorted(v)[len(v) // 2]\n"
                "print(' '.join(f'{k}={mid(w)},{mid(c)}' for k, (w, c) in times.items()))\n")


@dataclass(frozen=True)
class Child:
    """One finished child process: wall time (s), peak resident memory (MB), exit code, its output."""

    wall_s: float
    peak_mb: float
    code: int
    out: str
    err: str


def run_child(argv: list[str], workdir: Path) -> Child:
    """Run ``argv`` to its end; its own peak RSS comes from ``os.wait4`` (not the largest child so far)."""
    out_path, err_path = workdir / "child.out", workdir / "child.err"
    with open(out_path, "w") as out, open(err_path, "w") as err:
        start = time.perf_counter()
        process = subprocess.Popen(argv, stdout=out, stderr=err, cwd=workdir)
        _, status, usage = os.wait4(process.pid, 0)
        wall = time.perf_counter() - start
    process.returncode = os.waitstatus_to_exitcode(status)  # reaped here: Popen must not wait for it again
    return Child(wall, usage.ru_maxrss / 1024.0, process.returncode, out_path.read_text(), err_path.read_text())


def _checked(child: Child, what: str) -> Child:
    if child.code != 0:
        raise RuntimeError(f"{what} ended with exit code {child.code}:\n{child.err[-2000:]}")
    return child


def _median_wall(argv: list[str], workdir: Path, repeats: int) -> float:
    return statistics.median(_checked(run_child(argv, workdir), " ".join(argv[-2:])).wall_s for _ in range(repeats))


def write_clip(path: Path, frames: int, size: tuple[int, int], fps: float) -> float:
    """Render and write the F1 clip (FFV1); returns its stimulus period in frames."""
    period = frames / 16
    clip = render_clip(get_object("F1"), amplitude_mm=2.0, period_frames=period, n_frames=frames, size=size, fps=fps)
    write_video(path, clip.video, fps)
    return period


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=243)
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--fps", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=3, help="start-up and decode runs (the median is shown)")
    parser.add_argument("--variants", default="default,dis,lockin",
                        help="analyze runs: default (the settings as shipped), dis (--flow dis), lockin "
                             "(--estimator lockin)")
    parser.add_argument("--keep", default=None, help="keep the clip in this folder (reused when it is there)")
    args = parser.parse_args()
    cols, rows = (int(v) for v in args.size.split("x"))
    workdir = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="palpate-bench-command-"))
    workdir.mkdir(parents=True, exist_ok=True)
    palpate = str(Path(sys.executable).with_name("palpate"))
    try:
        clip = workdir / f"clip_{args.frames}x{rows}x{cols}.mkv"
        period = args.frames / 16
        if not clip.is_file():
            period = write_clip(clip, args.frames, (cols, rows), args.fps)
        duration = args.frames / args.fps
        print(f"clip: {clip.name}, {args.frames} frames of {cols}x{rows} FFV1 at {args.fps:g} fps = {duration:.2f} s, "
              f"{clip.stat().st_size / 1e6:.1f} MB; load average " + " ".join(f"{v:.2f}" for v in os.getloadavg()))

        print(f"\n{'start-up (median of ' + str(args.repeats) + ')':<34}{'wall s':>8}{'goal':>8}")
        for label, argv in (("python -c pass (interpreter)", [sys.executable, "-c", "pass"]),
                            ("palpate --help", [palpate, "--help"]),
                            ("palpate analyze --help", [palpate, "analyze", "--help"])):
            goal = "" if "python" in label else f"< {GOAL_STARTUP_S:g}"
            print(f"{label:<34}{_median_wall(argv, workdir, args.repeats):>8.2f}{goal:>8}")

        decodes = [_checked(run_child([sys.executable, "-c", DECODE_SCRIPT, str(clip)], workdir), "decode")
                   for _ in range(args.repeats)]
        decode_s = statistics.median(float(d.out.split()[0]) for d in decodes)
        print(f"\ndecode alone (read_video, median of {args.repeats}): {decode_s:.2f} s "
              f"({1000 * decode_s / args.frames:.1f} ms/frame, {decode_s / duration:.2f}x the clip's duration); "
              f"child with its imports {statistics.median(d.wall_s for d in decodes):.2f} s, "
              f"peak {max(d.peak_mb for d in decodes):.0f} MB")
        split = dict(item.split("=") for item in _checked(run_child(
            [sys.executable, "-c", SPLIT_SCRIPT, str(clip), str(args.repeats)], workdir), "decode split").out.split())
        ways = {"FFmpeg's decode alone (grab)": "ffmpeg", "BGR -> grey path": "bgr",
                "read_video, one capture": "one", "read_video (two halves at once)": "halves"}
        print(f"\n{'where the decode goes (median of ' + str(args.repeats) + ', interleaved)':<50}{'wall s':>8}"
              f"{'CPU s':>8}  (CPU: the process, all its threads)")
        for label, key in ways.items():
            wall_s, cpu_s = (float(v) for v in split[key].split(","))
            print(f"{label:<50}{wall_s:>8.2f}{cpu_s:>8.2f}")
        imports_s = _median_wall([sys.executable, "-c", "import palpate.perception.pipeline"], workdir, args.repeats)
        print(f"import of the analysis alone (python -c 'import palpate.perception.pipeline', median of "
              f"{args.repeats}): {imports_s:.2f} s; one after the other, imports and decode would take "
              f"{imports_s + decode_s:.2f} s")

        options = {"default": [], "dis": ["--flow", "dis"], "lockin": ["--estimator", "lockin"]}
        print(f"\n{'palpate analyze':<18}{'wall s':>8}{'x dur':>7}{'goal':>6}{'rest s':>8}{'(read s)':>9}"
              f"{'analysis s':>11}{'peak MB':>9}{'goal':>6}  stages s")
        for variant in args.variants.split(","):
            argv = [palpate, "-v", "analyze", str(clip), "--period-frames", repr(period), "--json", *options[variant]]
            child = _checked(run_child(argv, workdir), f"analyze {variant}")
            read = READ_LINE.search(child.err)
            stages = STAGES_LINE.search(child.err)
            read_s = float(read.group(4)) if read else float("nan")
            stage_s = {k: float(v) for k, v in (item.split("=") for item in stages.group(1).split())} if stages else {}
            analysis_s = sum(stage_s.values()) if stage_s else float("nan")
            print(f"{variant:<18}{child.wall_s:>8.2f}{child.wall_s / duration:>7.2f}{GOAL_X_DURATION:>6.1f}"
                  f"{child.wall_s - analysis_s:>8.2f}{read_s:>9.2f}{analysis_s:>11.2f}"
                  f"{child.peak_mb:>9.0f}{GOAL_PEAK_MB:>6.0f}  " + " ".join(f"{k}={v:.2f}" for k, v in stage_s.items()))
    finally:
        if not args.keep:
            shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()

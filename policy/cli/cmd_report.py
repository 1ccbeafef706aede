"""``palpate report RUN|CLIP``: one self-contained HTML page of a probe run or of a squeeze clip.

For a run folder: the summary (object, status, decision, nu, stiffness, the
rig and its units), the probe's curves, effort against opening with the
stiffness fit, the grip check, E / SNR / nu per window with the ramp's
thresholds, Figs 5-9 of the analysed window and a magnified clip; a run
killed halfway gets a page that says what is missing.  For a clip (a video
file, or a folder ``palpate simulate`` wrote): its analysis, Figs 5-9 and
the magnified clip.  Figures are embedded, so the page is one file that
opens offline.  The page is built by :mod:`palpate.policy.cli.report_page`.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from palpate.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path, metavar="RUN|CLIP",
                        help="a run folder (records.jsonl) or a video file / clip folder")
    parser.add_argument("--out", type=Path, metavar="PAGE.html",
                        help="the page (default: report.html in the run or clip folder, <name>.report.html "
                             "beside a video file)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="analysis setting for Figs 5-9 and the clip (as `palpate replay --set`), repeatable")
    period = parser.add_mutually_exclusive_group()
    period.add_argument("--period-frames", type=float, metavar="T",
                        help="a clip's stimulus period, frames (default: its clip metadata's)")
    period.add_argument("--frequency-hz", type=float, metavar="F", help="a clip's stimulus frequency, Hz")
    parser.add_argument("--fps", type=float, help="a clip's frame rate, Hz (default: its metadata's or container's)")


def run(args: argparse.Namespace) -> int:
    from palpate.policy.cli.report_page import write_report

    period = args.period_frames
    if period is not None and not (math.isfinite(period) and period >= 2):
        raise UserError(f"--period-frames must be at least 2 frames, got {period}")
    if args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0):
        raise UserError(f"--fps must be > 0, got {args.fps}")
    if args.frequency_hz is not None and not (math.isfinite(args.frequency_hz) and args.frequency_hz > 0):
        raise UserError(f"--frequency-hz must be > 0, got {args.frequency_hz}")
    page = write_report(args.source, args.out, overrides=args.overrides, period_frames=period,
                        frequency_hz=args.frequency_hz, fps=args.fps)
    print(f"report: {page} ({page.stat().st_size / 1e6:.1f} MB)")
    return 0

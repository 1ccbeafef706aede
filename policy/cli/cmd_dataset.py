"""``palpate dataset generate``: the paper's Sect. VI-B design (or a balanced one) from the simulator.

``dataset check``: list a dataset.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter

from palpate.errors import UserError
from palpate.policy.trials.designs import DEFAULT_BALANCED_TRIALS, DEFAULT_DESIGN, DESIGNS, PAPER_VIDEO_COUNT
from palpate.policy.trials.dataset import (
    GenerationSettings,
    discover_trials,
    generate_dataset,
    select_objects,
)
from palpate.policy.cli.arguments import parse_size
from palpate.policy.cli.cmd_batch import ProgressBar


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    gen = sub.add_parser("generate",
                         help="render C1-C4, B1, B2, T1 at all fill levels: the paper's design or a balanced one")
    gen.add_argument("--out", required=True, help="dataset folder (created; complete trials are kept)")
    gen.add_argument("--design", default=DEFAULT_DESIGN, choices=DESIGNS,
                     help=f"'paper' (default): the paper's {PAPER_VIDEO_COUNT} videos, two trials of C1-C3 and one "
                          "of C4, B1, B2, T1 (7 takes); 'balanced': every object in --trials trials")
    gen.add_argument("--objects", default="all", help="'all' (the paper's seven) or a comma list, e.g. C2,T1")
    gen.add_argument("--trials", type=int, default=None,
                     help=f"balanced design: trials per object and fill level (default {DEFAULT_BALANCED_TRIALS})")
    gen.add_argument("--seed", type=int, default=0, help="base seed of pose, lighting and noise (default 0)")
    gen.add_argument("--size", default="640x480", help="frame size WIDTHxHEIGHT in px (default 640x480)")
    gen.add_argument("--frames", type=int, default=243, help="frames per video (default 243, Table I)")
    gen.add_argument("--period-frames", type=float, default=243 / 16,
                     help="stimulus period in frames (default 243/16 = 15.19, Table I)")
    gen.add_argument("--force", action="store_true", help="re-render trials that already exist")
    check = sub.add_parser("check", help="validate a dataset folder and count its trials")
    check.add_argument("dir", help="dataset folder")


def _generate(args: argparse.Namespace) -> int:
    if args.design == "paper" and args.trials is not None:
        raise UserError("--trials applies to --design balanced; the paper design fixes the trials per type "
                        "(two for C1-C3, one for the others)")
    settings = GenerationSettings(
        objects=select_objects(args.objects),
        design=args.design,
        trials=args.trials,
        seed=args.seed,
        size=parse_size(args.size),
        n_frames=args.frames,
        period_frames=args.period_frames,
    )
    bar = ProgressBar("dataset", stream=sys.stderr)
    folders = generate_dataset(args.out, settings, force=args.force, progress=bar.update)
    bar.close()
    print(f"{len(folders)} trials ({args.design} design) in {args.out}")
    return 0


def _check(args: argparse.Namespace) -> int:
    trials = discover_trials(args.dir)
    counts = Counter(t.labels.object for t in trials)
    print(f"{len(trials)} trials in {args.dir}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    return 0


def run(args: argparse.Namespace) -> int:
    return _generate(args) if args.action == "generate" else _check(args)

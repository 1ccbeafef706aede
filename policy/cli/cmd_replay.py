"""``palpate replay RUN``: re-analyse every recorded window of a run, with the recorded or other settings.

Each window is analysed from its recording as the loop did (at its recorded
gain, at the achieved period, with the p, a and ROI the loop held), with
the run's analysis settings and any ``--set KEY=VALUE`` over them: KEY is a
field of AnalysisSettings (``flow``, ``estimator``, ``n_harmonics``,
``filter.max_harmonic`` ...) or ``gain`` (every window at that G).  Prints a
table of the recorded and the new E, SNR and nu per window (``--json``: one
object), and with ``--report PAGE.html`` writes the run's page with the new
settings and the replayed numbers.  The work is
:func:`palpate.policy.cli.report_replay.replay_run`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from palpate.jsonable import to_json, to_plain


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, metavar="RUN", help="a run folder (records.jsonl)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="analysis setting over the recorded ones (a field of AnalysisSettings, or gain), "
                             "repeatable; the value is YAML")
    parser.add_argument("--free-geometry", action="store_true",
                        help="find p, a and the ROI in each window afresh instead of holding the loop's")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--report", type=Path, metavar="PAGE.html",
                        help="also write the run's page with these settings and the replayed numbers")


def _cell(value: float | None, digits: int = 4) -> str:
    return "-" if value is None else f"{value:.{digits}g}"


def run(args: argparse.Namespace) -> int:
    from palpate.policy.cli.report_replay import replay_run, replay_settings
    from palpate.policy.loop.records import read_run

    run_records = read_run(args.run_dir)
    chosen = replay_settings(run_records, args.overrides)  # a bad key: one line, exit 2, before any work
    rows = replay_run(run_records, args.overrides, hold_geometry=not args.free_geometry)
    page = None
    if args.report is not None:
        from palpate.policy.cli.report_page import write_report

        page = write_report(args.run_dir, args.report, overrides=args.overrides, replay=rows)
    if args.json:
        print(json.dumps(to_json({"run": str(run_records.path), "overrides": list(args.overrides),
                                  "gain": chosen.gain, "settings": to_plain(chosen.analysis),
                                  "hold_geometry": not args.free_geometry,
                                  "windows": [r.to_plain() for r in rows],
                                  "report": None if page is None else str(page)})))
        return 0
    given = ", ".join(args.overrides) or "none (the recorded settings)"
    print(f"replay of {run_records.path}: overrides {given}; estimator {chosen.analysis.estimator}, "
          f"flow {chosen.analysis.flow}")
    header = ("window", "G rec", "G now", "E rec", "E now", "SNR rec", "SNR now", "nu rec", "nu now")
    print("  ".join(f"{h:>10s}" for h in header))
    for r in rows:
        rec, new = r.recorded, r.new
        cells = (str(r.index), _cell(r.recorded_gain), _cell(r.gain),
                 _cell(rec and rec.energy), _cell(new and new.energy), _cell(rec and rec.snr), _cell(new and new.snr),
                 _cell(rec and rec.nu, 3), _cell(new and new.nu, 3))
        print("  ".join(f"{c:>10s}" for c in cells) + (f"  ({r.problem})" if r.problem else ""))
    if not rows:
        print("(no recorded window)")
    if page is not None:
        print(f"report: {page}")
    return 0

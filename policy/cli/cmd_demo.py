"""``palpate demo``: the embedded default run -- ``palpate probe`` on the mock rig.

Probes three simulated objects with the shipped mock rig (simulated
gripper, synthetic camera, simulated clock) so the three kinds of answer
show side by side: the soft foam F1, the rigid block and the fragile paper
cup C1.  Each run prints its live lines and its grasp decision; the full
results and run folders go to ``--out`` (default: a new temporary folder).
Exit code 0 when every probe ran to a conclusion (no fault), 1 otherwise;
SIGINT, SIGTERM or SIGHUP stop it as they stop ``palpate probe`` (the probe
under way finishes its cycle and opens, the rest are skipped; twice: stop
now) with exit code 130, which the stopped probe's record holds too.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
from pathlib import Path

from palpate.jsonable import to_json
from palpate.policy.cli.cmd_probe import live_line
from palpate.policy.cli.output import say
from palpate.policy.loop.probe import run_probe
from palpate.policy.loop.shutdown import StopRequest, graded_stop
from palpate.policy.loop.records import RunWriter
from palpate.policy.loop.rig import build_rig, load_rig_config
from palpate.policy.loop.status import Status

DEMO_OBJECTS = ("F1", "RIGID", "C1")
CONCLUSIONS = (Status.ENOUGH, Status.RIGID, Status.FRAGILE)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="parent folder of the run folders (default: a new temporary folder)")
    parser.add_argument("--objects", nargs="+", default=list(DEMO_OBJECTS), metavar="NAME",
                        help=f"catalogue objects to probe (default: {' '.join(DEMO_OBJECTS)})")


def run(args: argparse.Namespace) -> int:
    stop = StopRequest()
    with graded_stop(stop, exit_process=True):
        return _run(args, stop)


def _run(args: argparse.Namespace, stop: StopRequest) -> int:
    out = args.out or Path(tempfile.mkdtemp(prefix="palpate-demo-"))
    if not (getattr(args, "verbose", False) or getattr(args, "debug", False)):
        logging.getLogger("palpate.perception").setLevel(logging.ERROR)
    configs = [load_rig_config(overrides=[f"camera.synthetic.object={name}"]) for name in args.objects]
    say("palpate demo: `palpate probe` on the mock rig (simulated gripper, camera and clock)")
    for line in configs[0].limits.describe():
        say(line)
    summary = {}
    skipped = []
    for name, cfg in zip(args.objects, configs):
        if stop.requested:
            say(f"\n== {name}: skipped (stopped by the operator)")
            skipped.append(name)
            continue
        say(f"\n== {name}: {cfg.camera.settings.object} on rig {cfg.name}")
        rig = build_rig(cfg)
        writer = RunWriter(out, f"demo-{name}")
        result = run_probe(rig, writer=writer, stop=stop, on_window=live_line)
        (writer.path / "result.json").write_text(json.dumps(to_json(result), indent=2) + "\n")
        decision = result.decision
        say(f"status {result.status}: {result.reason}")
        if decision is not None:
            say(f"decision: {decision.category}, graspable {decision.graspable}: {decision.reason}")
        else:
            say("decision: none")
        say(f"run folder: {writer.path}")
        summary[name] = {"status": result.status, "decision": decision}
    say("\n" + json.dumps(to_json(summary), indent=2))
    if skipped or any(s["status"] is Status.OPERATOR_STOP for s in summary.values()):
        return Status.OPERATOR_STOP.exit_code
    return 0 if all(s["status"] in CONCLUSIONS for s in summary.values()) else 1

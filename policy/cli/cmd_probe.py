"""``palpate probe``: the closed loop on a rig, a live table of the windows, then a one-line summary.

The rig is a shipped rig by name (``--config dynamixel_xm430``; ``palpate
config show NAME`` lists its settings) or a rig file.  Standard output gets
the rig's limits, the run folder and, at the end, one summary line (object,
status, decision, nu, stiffness with its unit, run folder); with the
spectroscopy phase (``--set probe.spectroscopy.enabled=true``) the run
folder also gets ``frequency_response.png`` (magnitude and phase of the
complex stiffness against frequency, with a simulated object's truth); ``--json``
prints the whole result as one JSON object instead (and the lines above go
to standard error).  The live table (one line per window: A, G, E, SNR, nu
and what the ramp decided) is printed on standard error when it is a
terminal, or always with ``--live``; ``--live rerun`` also logs frames,
magnified frames, the actuator trace and the per-window numbers to the
rerun viewer (``pip install palpate[rerun]``).

Exit codes: 0 enough (seen, measured, decided); 2 bad input or config;
3 device or camera fault; 4 rigid / not visible; 5 fragile (permanent set
or crush detected, stopped at once); 6 saturated at the smallest
amplitude; 7 no contact; 8 a dry run found a command the limits would
clamp or a measurement beyond them; 130 operator stop.

Stopping: SIGINT (Ctrl+C), SIGTERM (``kill``, ``systemctl stop``, a job
scheduler) and SIGHUP (a closed terminal, a dropped SSH session) are one
graded stop: the first finishes the cycle and opens, the second stops now;
either way the gripper opens to the contact opening or wider, torque goes
off and the stop record is written, and the exit code is 130 whichever
signal it was (the record's exit code is always the process's).  A loop
that does not honour the stop in time is released by a guard thread.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from pathlib import Path
from typing import Any

from palpate.config import ConfigError
from palpate.jsonable import to_json
from palpate.policy.cli.arguments import rig_file
from palpate.policy.cli.live_view import LIVE_MODES, live_listeners, require_live
from palpate.policy.cli.output import say
from palpate.policy.loop.limits_report import dry_run_lines
from palpate.policy.loop.probe import ProbeResult, WindowLine, run_probe
from palpate.policy.loop.shutdown import StopRequest, graded_stop
from palpate.policy.loop.status import Status
from palpate.mocks.scene_config import SyntheticCameraConfig
from palpate.policy.loop.records import RunWriter
from palpate.policy.loop.rig import (
    ActuatorSection,
    CameraSection,
    RigConfig,
    build_rig,
    load_rig_config,
)


_log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = __doc__.split("\n\n", 1)[1]
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--config", default=None, metavar="RIG",
                        help="a shipped rig's name (mock, dynamixel_xm430, ...) or a rig file (default: mock)")
    parser.add_argument("--object", default=None, help="simulated object (synthetic camera only), e.g. C2")
    parser.add_argument("--fill", type=int, default=None, help="fill level of a simulated container")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value (dotted key), repeatable")
    parser.add_argument("--out", type=Path, default=Path("runs"), help="parent folder of run folders")
    parser.add_argument("--dry-run", action="store_true",
                        help="run the loop on the mock rig with this rig's limits and check no command is clamped")
    parser.add_argument("--json", action="store_true",
                        help="print the whole result as one JSON object on stdout (other lines go to stderr)")
    parser.add_argument("--live", nargs="?", const="table", default=None, choices=LIVE_MODES,
                        help="the live view: 'table' (the default of --live: one line per window on stderr, also "
                             "without --live when stderr is a terminal), 'rerun' (the table on a terminal, and the "
                             "rerun viewer: needs pip install palpate[rerun]) or 'off'")
    parser.add_argument("--rerun-save", type=Path, default=None, metavar="FILE.rrd",
                        help="with --live rerun: write the rerun recording to this file instead of opening the viewer")


def _overrides(args: argparse.Namespace) -> list[str]:
    extra = []
    if args.object is not None:
        extra.append(f"camera.synthetic.object={args.object}")
    if args.fill is not None:
        extra.append(f"camera.synthetic.fill={args.fill}")
    return list(args.overrides) + extra


def dry_run_config(cfg: RigConfig, obj: str | None = None, fill: int | None = None) -> RigConfig:
    """This rig's limits, motion and timing on the mock rig (simulated gripper, camera and clock).

    Every limit, amplitude, speed, period and window setting stays this
    rig's own.  Effort is where the two differ: when the rig's effort unit
    is the mock gripper's (N, e.g. a Dynamixel rig calibrated by ``palpate
    calibrate``), its effort limits, thresholds and decision rules are kept
    and the mock's stall force is held to its ``max_effort``; otherwise
    (mA, percent) the effort thresholds, the effort limit and the decision
    rules come from the shipped mock rig, in N.  The scene is the mock's.
    """
    mock = load_rig_config()
    if (cfg.actuator.driver, cfg.camera.source) == (mock.actuator.driver, mock.camera.source):
        return cfg
    low = 0.0 if cfg.limits.min_opening_mm is None else max(0.0, cfg.limits.min_opening_mm - 1.0)
    high = 200.0 if cfg.limits.max_opening_mm is None else cfg.limits.max_opening_mm + 1.0
    gripper = dataclasses.replace(mock.actuator.settings, min_opening_mm=low, max_opening_mm=high,
                                  initial_opening_mm=high - 1.0)
    scene = dataclasses.replace(mock.camera.settings, object=obj or mock.camera.settings.object, fill=fill,
                                fps=cfg.camera.fps)
    same_unit = cfg.limits.effort_unit == mock.limits.effort_unit
    if same_unit:
        if cfg.limits.max_effort is not None:
            gripper = dataclasses.replace(gripper, max_force_n=min(gripper.max_force_n, cfg.limits.max_effort))
        probe, limits, decision = cfg.probe, cfg.limits, cfg.decision
    else:
        probe = dataclasses.replace(
            cfg.probe,
            contact=dataclasses.replace(cfg.probe.contact, effort_threshold=mock.probe.contact.effort_threshold),
            damage=dataclasses.replace(cfg.probe.damage, effort_tolerance=mock.probe.damage.effort_tolerance),
        )
        limits = dataclasses.replace(cfg.limits, effort_unit=mock.limits.effort_unit, max_effort=mock.limits.max_effort)
        decision = mock.decision
    return dataclasses.replace(
        cfg, actuator=ActuatorSection.of(mock.actuator.driver, gripper),
        camera=CameraSection.of(mock.camera.source, scene),
        limits=limits, clock=mock.clock, probe=probe, decision=decision,
    )


def _fmt(value: Any, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def live_line(line: WindowLine) -> None:
    """Print one window as a line on stdout: A, G, E, SNR, nu and the action taken (``palpate demo``)."""
    say(
        f"window {line.window}: A={line.amplitude_mm:.2f} mm G={line.gain:g} "
        f"E={_fmt(line.energy, '.3g')} SNR={_fmt(line.snr, '.3g')} nu={_fmt(line.nu, '.3f')} "
        f"-> {line.action}"
    )


def summary_line(result: ProbeResult, object_label: str, *, dry_run: bool = False) -> str:
    """The one line ``palpate probe`` ends with: object, status, decision, nu, stiffness and run folder.

    Parameters
    ----------
    result : ProbeResult
    object_label : str
        What was probed, e.g. ``"T1 (simulated)"`` or ``"the object on rig dynamixel_xm430"``.
    dry_run : bool
        Say that the efforts and stiffness are the simulated world's.
    """
    status = f"{object_label}: {result.status}"
    if result.status is not Status.ENOUGH and not result.status.is_fault:  # a fault's reason has its own line
        status += f" ({result.reason})"
    parts = [status]
    decision = result.decision
    if decision is None:
        parts.append("no decision")
    else:
        named = f", class {decision.object_class}" if decision.object_class else ""
        parts.append(f"{'grasp' if decision.graspable else 'do not grasp'} ({decision.category}{named})")
    nu = result.statistics.get("nu") or {}
    if nu.get("value") is None:
        parts.append("nu -")
    else:
        spread = f" ± {nu['std']:.3f}" if nu.get("std") is not None else ""
        parts.append(f"nu {nu['value']:.3f}{spread}")
    fit = result.stiffness
    parts.append(f"stiffness {fit.slope:.3g} {fit.unit}{' (simulated)' if dry_run else ''}" if fit is not None
                 else "stiffness -")
    if result.frequency_response is not None:
        from palpate.policy.loop.spectroscopy import median_loss_tangent

        tangent = median_loss_tangent(result.frequency_response)
        damped = decision is not None and decision.damped
        parts.append("loss tangent -" if tangent is None else
                     f"loss tangent {round(tangent, 3) + 0.0:.3f}{' (damped, fluid-like)' if damped else ''}")
    if result.dry_run is not None:
        clamped = result.dry_run.commands_clamped
        parts.append(f"dry run {'ok' if result.dry_run.ok else 'FAILED'} "
                     f"({'?' if clamped is None else clamped} commands clamped)")
    parts.append(f"run folder {result.run_dir}")
    return "; ".join(parts)


def _write_frequency_figure(run_dir: str, *, err: bool) -> None:
    """``frequency_response.png`` in the run folder (a missing ``figures`` extra is said, not raised)."""
    from palpate.errors import PalpateError
    from palpate.policy.cli.report_figures import write_frequency_response_png

    try:
        path = write_frequency_response_png(run_dir)
    except (PalpateError, OSError) as exc:
        say(f"frequency response figure not written: {exc}", err=True)
        return
    if path is not None:
        say(f"frequency response: {path}", err=err)


def _stderr_is_terminal() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced by a stream without one, or closed
        return False


def run(args: argparse.Namespace) -> int:
    stop = StopRequest()
    with graded_stop(stop, exit_process=True):
        return _run(args, stop)


def _run(args: argparse.Namespace, stop: StopRequest) -> int:
    path = rig_file(args.config)
    own = load_rig_config(path, _overrides(args))
    if (args.object is not None or args.fill is not None) and own.camera.source != "synthetic":
        raise ConfigError(f"{path}: --object/--fill choose a simulated object: they need camera.source synthetic")
    cfg = dry_run_config(own, args.object, args.fill) if args.dry_run else own
    rerun = require_live(args.live, args.rerun_save)  # a missing extra is refused before anything is built
    model = None
    if cfg.model is not None:
        from palpate.policy.trials.model_file import load_model

        model_path = Path(cfg.model)
        if not model_path.is_absolute():
            model_path = Path(path).parent / model_path
        model = load_model(model_path)
    if not (getattr(args, "verbose", False) or getattr(args, "debug", False)):
        # each trial's E and SNR are in the live table; perception's per-trial warnings would repeat them
        logging.getLogger("palpate.perception").setLevel(logging.ERROR)
    listeners = live_listeners(args.live, interactive=_stderr_is_terminal(), filter_settings=cfg.analysis.filter,
                               rerun=rerun, rerun_save=args.rerun_save, label=f"palpate probe {cfg.name}")
    rig = build_rig(cfg)
    scene = cfg.camera.settings
    simulated = isinstance(scene, SyntheticCameraConfig)
    label = f"{cfg.name}-{scene.object}" if simulated else cfg.name
    object_label = f"{scene.object} (simulated)" if simulated else f"the object on rig {cfg.name}"
    writer = RunWriter(args.out, label)
    for listener in listeners:
        attach = getattr(listener, "attach", None)
        if attach is not None:
            attach(writer.path)
    writer.listeners.extend(listeners)
    info = args.json  # with --json, stdout holds the JSON object only
    if cfg is not own:
        for line in dry_run_lines(own, cfg, source=str(path)):
            say(line, err=info)
    else:
        for line in cfg.limits.describe():
            say(line, err=info)
    say(f"run folder: {writer.path}", err=info)
    try:
        result = run_probe(rig, writer=writer, stop=stop, model=model, dry_run=args.dry_run)
    finally:
        for listener in listeners:
            close = getattr(listener, "close", None)
            if close is not None:
                close()
    if result.frequency_response is not None and result.run_dir is not None:
        _write_frequency_figure(result.run_dir, err=info)
    if args.json:
        say(json.dumps(to_json(result), indent=2))
    if result.status.is_fault:
        say(f"palpate probe: {result.status}: {result.reason}", err=True)
    say(summary_line(result, object_label, dry_run=cfg is not own), err=info)
    return result.exit_code

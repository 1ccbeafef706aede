"""``palpate jog``: open and close the gripper in small steps from the keyboard, through the limiter.

Keys: ``o`` or ``+`` opens by the step, ``c`` or ``-`` closes by it, ``[``
halves the step and ``]`` doubles it, ``q`` quits (``?`` shows the keys).
On a terminal each key acts at once; from a pipe or a file, one key per
line (so a script can drive it).  After each step the measured opening and
effort are printed.  A step that would leave the rig's opening window is
refused with a message and nothing is sent; every step is ramped through
the limiter at the rig's speed limit.  On the way out (``q``, end of input,
Ctrl+C, a fault) the gripper opens to just inside its widest opening and
torque goes off.  Works with any rig (the mock rig included).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import termios
import tty
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from palpate.actuators.base import Clock
from palpate.policy.cli.cmd_calibrate import StdinReader
from palpate.policy.cli.output import say
from palpate.policy.loop.calibration import RELEASE_INSET_MM, open_gripper
from palpate.policy.loop.contact import move_to, settle
from palpate.policy.loop.rig import load_rig_config
from palpate.policy.loop.shipped_rigs import rig_path
from palpate.policy.loop.shutdown import StopRequest, graded_stop

__all__ = ["JOG_KEYS", "JogStep", "JogResult", "run_jog", "add_arguments", "run"]

#: key -> direction (+1 opens, -1 closes)
JOG_KEYS = {"o": 1, "+": 1, "=": 1, "c": -1, "-": -1}
#: the step's bounds, mm: below a tick or two nothing moves, above this a jog is no longer a jog
MIN_STEP_MM = 0.05
MAX_STEP_MM = 20.0
#: jog speed, mm/s (at most the rig's limit): a step of a few mm takes a fraction of a second
JOG_SPEED_MM_S = 20.0
#: setpoints per second while a step ramps
JOG_RATE_HZ = 50.0
#: a step has arrived within this of its target, mm (about a tick of an XM430 jaw) ...
JOG_TOLERANCE_MM = 0.05
#: ... and is read after this long at rest, s
JOG_SETTLE_S = 0.1
KEYS_HELP = "keys: o/+ open, c/- close, [ smaller step, ] larger step, q quit"


@dataclass
class JogStep:
    """One step: the target and what was measured after it (mm, effort in ``unit``)."""

    target_mm: float
    opening_mm: float
    effort: float
    unit: str


@dataclass
class JogResult:
    """What a jog session did.

    Attributes
    ----------
    steps : list of JogStep
        The steps sent, in order.
    refused : list of float
        Targets (mm) refused because they were outside the limits (nothing sent).
    step_mm : float
        The step at the end.
    safe_state : list of str
        Steps of the release that failed (empty: opened, torque off).
    """

    steps: list[JogStep] = field(default_factory=list)
    refused: list[float] = field(default_factory=list)
    step_mm: float = 1.0
    safe_state: list[str] = field(default_factory=list)


def run_jog(
    rig: str | Path,
    keys: Iterable[str],
    *,
    step_mm: float = 1.0,
    overrides: Iterable[str] = (),
    clock: Clock | None = None,
    stop: StopRequest | None = None,
    say: Callable[[str], None] = lambda _line: None,
) -> JogResult:
    """Jog a rig's gripper by ``keys`` (see :data:`JOG_KEYS`), then open it and turn torque off.

    Parameters
    ----------
    rig : str or Path
        A shipped rig's name or a rig file.
    keys : iterable of str
        One key each (``"o"``, ``"c"``, ``"+"``, ``"-"``, ``"["``, ``"]"``, ``"q"``); the session ends at
        ``q`` or when they run out.
    step_mm : float
        The first step, mm.
    overrides : iterable of str
        ``dotted.key=value`` settings on top of the rig file.
    clock : Clock, optional
        Default: the rig's clock.
    stop : StopRequest, optional
        The graded operator stop; the session attaches to it.
    say : callable
        Receives each line for the operator.

    Returns
    -------
    JogResult
    """
    if not (math.isfinite(step_mm) and MIN_STEP_MM <= step_mm <= MAX_STEP_MM):
        from palpate.errors import UserError

        raise UserError(f"--step-mm {step_mm:g}: must be within {MIN_STEP_MM:g}..{MAX_STEP_MM:g} mm")
    cfg = load_rig_config(rig_path(rig), overrides)
    stop = StopRequest() if stop is None else stop
    session = open_gripper(cfg, clock=clock, stop=stop)
    low, high = cfg.limits.window()
    session.open_to_mm = high - RELEASE_INSET_MM if math.isfinite(high) else None
    speed = min(JOG_SPEED_MM_S, cfg.limits.max_speed_mm_s or JOG_SPEED_MM_S)
    result = JogResult(step_mm=step_mm)
    run = session.attached()
    stop.attach(run)
    try:
        motion = session.motion
        motion.connect()
        motion.enable()
        state = motion.read_state()
        target = state.opening_mm
        say(f"{cfg.name}: opening {state.opening_mm:.2f} mm, effort {state.effort:.3g} {state.effort_unit}; "
            f"step {result.step_mm:g} mm; window {low:g}..{high:g} mm")
        say(KEYS_HELP)
        for key in keys:
            session.check_stop()
            key = key.strip()[:1].lower() if key.strip() else ""
            if not key:
                continue
            if key == "q":
                break
            if key in "[]":
                factor = 0.5 if key == "[" else 2.0
                result.step_mm = min(MAX_STEP_MM, max(MIN_STEP_MM, result.step_mm * factor))
                say(f"step {result.step_mm:g} mm")
                continue
            if key not in JOG_KEYS:
                say(KEYS_HELP)
                continue
            wanted = target + JOG_KEYS[key] * result.step_mm
            if not low <= wanted <= high:
                result.refused.append(wanted)
                say(f"refused: {wanted:.2f} mm is outside the opening window {low:g}..{high:g} mm (limits); "
                    "nothing sent")
                continue
            move_to(motion, session.clock, wanted, speed, JOG_RATE_HZ, tolerance_mm=JOG_TOLERANCE_MM, timeout_s=1.0)
            state = settle(motion, session.clock, JOG_SETTLE_S)[-1]
            target = wanted
            result.steps.append(JogStep(wanted, state.opening_mm, state.effort, state.effort_unit))
            say(f"target {wanted:.2f} mm: opening {state.opening_mm:.2f} mm, effort {state.effort:.3g} "
                f"{state.effort_unit}")
    finally:
        stop.finishing = True
        result.safe_state = session.release("jog") or []
        stop.detach(run)
    for line in result.safe_state:
        say(f"release: {line}")
    return result


@contextlib.contextmanager
def _cbreak(fd: int | None) -> Iterator[bool]:
    """The terminal in cbreak mode (one key at a time, Ctrl+C still a signal) when ``fd`` is a tty."""
    if fd is None or not sys.stdin.isatty():
        yield False
        return
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield True
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _keys(reader: StdinReader, raw: bool) -> Iterator[str]:
    while True:
        key = reader.key() if raw else reader.line()
        if key is None:
            return
        yield key


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = __doc__.split("\n\n", 1)[1]
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--config", required=True, help="the rig: a shipped rig's name or a rig file")
    parser.add_argument("--step-mm", type=float, default=1.0, help="the first step, mm (default 1)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value (dotted key), repeatable")


def run(args: argparse.Namespace) -> int:
    stop = StopRequest()
    with graded_stop(stop, exit_process=True):
        reader = StdinReader(stop)
        with _cbreak(reader.fd) as raw:
            result = run_jog(args.config, _keys(reader, raw), step_mm=args.step_mm, overrides=args.overrides,
                             stop=stop, say=say)
    say(f"palpate jog: {len(result.steps)} step(s), {len(result.refused)} refused; opened, torque off")
    return 0 if not result.safe_state else 3

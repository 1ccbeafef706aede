"""The ``palpate`` command line: one subcommand per module ``cmd_*.py``.

:data:`COMMANDS` lists each command's module and its one-line help; the
module provides ``add_arguments(parser)`` and ``run(args) -> int``.  Only
the module of the command asked for is imported (:func:`requested_command`):
``palpate --help`` imports none, so it needs neither numpy nor OpenCV, and
``palpate analyze`` does not wait for the robot loop's modules.  How an error ends a command follows its family
(:mod:`palpate.errors`): a :class:`~palpate.errors.UserError` (bad config or
input) or an ``OSError`` about a file is one line on stderr and exit code 2;
a :class:`~palpate.errors.DeviceError` (actuator, camera) one line and 3; an
operator stop (or Ctrl+C) 130; a safety stop or no contact its status's
code.  Any other exception is a bug: its traceback, a line saying so and
where to report it, and exit code 1.  ``--debug`` re-raises every error.

A closed output pipe (``palpate analyze clip.mkv --json | head -1``) is not
an error: nothing is printed about it, standard output is pointed at the
null device so the interpreter's last flush cannot fail, and the exit code
is :data:`EXIT_BROKEN_PIPE` (a shell's status for a process ended by
SIGPIPE).  A command that moved hardware (``probe``, ``tactile
cooperative``) prints through :func:`palpate.policy.cli.output.say`, which
carries on without its output, and ends with the exit code of its stop record.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import select
import signal
import sys
import traceback
from collections.abc import Iterable, Sequence
from types import ModuleType
from typing import NamedTuple

from palpate import __version__
from palpate.errors import ISSUES_URL, DeviceError, OperatorStopError, UserError
from palpate.policy.cli.arguments import PalpateArgumentParser
from palpate.policy.loop.status import Status, status_of

EXIT_BAD_INPUT = Status.BAD_INPUT.exit_code
EXIT_DEVICE_FAULT = Status.DEVICE_FAULT.exit_code
EXIT_BUG = Status.ERROR.exit_code
EXIT_OPERATOR_STOP = Status.OPERATOR_STOP.exit_code
#: exit code after the reader of standard output went away: 128 + SIGPIPE, what a shell reports for `yes | head`
EXIT_BROKEN_PIPE = 128 + int(getattr(signal, "SIGPIPE", 13))


class Command(NamedTuple):
    """A subcommand: the module under ``palpate.policy.cli`` implementing it, and its one-line help."""

    module: str
    help: str


#: subcommand name -> its module and help line (kept here so listing the commands imports none of them)
COMMANDS: dict[str, Command] = {
    "demo": Command("cmd_demo", "run the embedded default: probe a soft, a rigid and a fragile object on the mock rig"),
    "simulate": Command("cmd_simulate", "render a synthetic squeeze video with ground-truth flow, p, a, mask and nu"),
    "analyze": Command("cmd_analyze", "analyse a video of a periodic squeeze (or a probe run's window, or a ROS bag's "
                       "camera topic): nu, normalized flow statistics, energy E, SNR"),
    "find-port": Command("cmd_find_port",
                         "list serial ports and the Dynamixel servos answering on them (scans baud rates)"),
    "probe": Command("cmd_probe",
                     "probe an object: contact, gentle-first squeeze windows, statistics and a grasp decision"),
    "dataset": Command("cmd_dataset",
                       "generate a simulated dataset of squeeze videos with labels, or check one on disk"),
    "batch": Command("cmd_batch", "analyse every trial of a dataset into one table of statistics with labels"),
    "train": Command("cmd_train", "train the material classifier and fill regressors on a batch table; "
                     "report and figures"),
    "classify": Command("cmd_classify", "classify a video, a trial folder or a probe run with a trained model "
                        "(class, probabilities, fill)"),
    "tactile": Command("cmd_tactile", "touch: iCub grasp classification, the tactile hole-finder demo, "
                       "cooperative schemas on the mock rig"),
    "view": Command("cmd_view", "live or replayed magnified video with the running E, SNR and nu (streaming lock-in)"),
    "calibrate": Command("cmd_calibrate", "calibrate a Dynamixel rig: jaw stops, a monotone tick->mm map, effort "
                         "in N; writes a calibrated rig file"),
    "jog": Command("cmd_jog", "jog the gripper open and closed in small steps from the keyboard "
                   "(o/c or +/-, [ ] step, q quit)"),
    "cameras": Command("cmd_cameras", "list cameras and their modes; --preview one: save a frame, measure its "
                       "frame rate and mains flicker"),
    "config": Command("cmd_config", "show a rig's validated settings with their units, or copy a shipped rig to edit"),
    "report": Command("cmd_report", "write one self-contained HTML page of a probe run or a squeeze clip "
                      "(figures, Figs 5-9, magnified clip)"),
    "replay": Command("cmd_replay", "re-analyse a recorded run's windows with other analysis settings "
                      "(--set flow=dis, gain=20, ...)"),
    "rosbag": Command("cmd_rosbag", "export a run or clip to a ROS bag, or import a bag's camera topic as a clip "
                      "with metadata"),
}


def command_module(name: str) -> ModuleType:
    """The module implementing the subcommand ``name`` (imported now if it was not)."""
    return importlib.import_module(f"palpate.policy.cli.{COMMANDS[name].module}")


def requested_command(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` asks for: its first word that is not an option; None when that is no command.

    The options before the command (``--debug``, ``-v``, ``--version``,
    ``-h``) take no value, so the first other word is the command's name.
    """
    for word in argv:
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(commands: Iterable[str] | None = None) -> tuple[argparse.ArgumentParser, dict[str, ModuleType]]:
    """The argument parser and the command modules it dispatches to.

    Parameters
    ----------
    commands : iterable of str, optional
        The subcommands whose modules are imported and whose options the
        parser knows (default: all).  The others are listed with their help
        line only: enough for ``palpate --help``, never for running them.

    Returns
    -------
    (ArgumentParser, dict of str to module)
        The parser, and subcommand name -> module for the ``commands`` loaded.
    """
    loaded = COMMANDS.keys() if commands is None else set(commands)
    parser = PalpateArgumentParser(prog="palpate", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"palpate {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and DEBUG logs")
    parser.add_argument("-v", "--verbose", action="store_true", help="INFO logs on stderr")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = {}
    for name, command in COMMANDS.items():
        command_parser = sub.add_parser(name, help=command.help, description=command.help)
        if name in loaded:
            modules[name] = command_module(name)
            modules[name].add_arguments(command_parser)
    return parser, modules


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the process exit code."""
    try:
        return _main(argv)
    except BrokenPipeError:
        if not stdout_is_gone():  # a pipe of the command's own (a device, a worker), not its output
            raise
        return silence_stdout()


def _main(argv: Sequence[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:  # importing a command takes a while: a Ctrl+C meanwhile is an operator stop, not a traceback
        requested = requested_command(argv)
        parser, modules = build_parser(() if requested is None else (requested,))
        args = parser.parse_args(argv)
        if args.command not in modules:  # argparse read another word as the command: parse with them all
            parser, modules = build_parser()
            args = parser.parse_args(argv)
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl+C must not kill the exit path (exit -2)
        print("palpate: stopped by the operator", file=sys.stderr)
        return EXIT_OPERATOR_STOP
    level = logging.DEBUG if args.debug else logging.INFO if args.verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(modules[args.command].run(args) or 0)
    except BrokenPipeError as exc:
        if stdout_is_gone():
            return silence_stdout()
        if args.debug:
            raise
        return report_error(args.command, exc)
    except (Exception, KeyboardInterrupt) as exc:
        if args.debug:
            raise
        return report_error(args.command, exc)


def stdout_is_gone() -> bool:
    """Whether standard output is a pipe whose reader has closed it (the buffered rest cannot be written).

    Flushing fails again when the reader is gone; a pipe with no reader also
    polls as an error on POSIX (so an empty buffer is recognised too).
    """
    try:
        sys.stdout.flush()
    except (BrokenPipeError, ValueError):
        return True
    except OSError:
        return False
    try:
        fd = sys.stdout.fileno()
    except (OSError, ValueError, AttributeError):  # replaced by a stream without a descriptor (a test's capture)
        return False
    if not hasattr(select, "poll"):
        return False
    poller = select.poll()
    poller.register(fd, 0)  # POLLERR and POLLHUP are always reported
    return any(events & select.POLLERR for _, events in poller.poll(0))


def silence_stdout() -> int:
    """Point standard output at the null device (so no later flush fails) and return :data:`EXIT_BROKEN_PIPE`."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass
    return EXIT_BROKEN_PIPE


def report_error(command: str, exc: BaseException) -> int:
    """Print what ended ``command`` on stderr and return the exit code (see the module docstring)."""
    prefix = f"palpate {command}"
    if isinstance(exc, UserError):
        print(f"{prefix}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if isinstance(exc, OSError):  # a file the user named: missing, unreadable, a folder
        print(f"{prefix}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if isinstance(exc, DeviceError):
        print(f"{prefix}: device fault: {exc}", file=sys.stderr)
        return EXIT_DEVICE_FAULT
    if isinstance(exc, (OperatorStopError, KeyboardInterrupt)):
        print(f"{prefix}: stopped by the operator", file=sys.stderr)
        return EXIT_OPERATOR_STOP
    status, reason = status_of(exc)
    if status is not Status.ERROR:
        print(f"{prefix}: {status}: {reason}", file=sys.stderr)
        return status.exit_code
    traceback.print_exception(exc, file=sys.stderr)
    print(f"{prefix}: this is a bug in palpate ({type(exc).__name__}: {exc}), not a problem with your input; "
          f"please report it to {ISSUES_URL}", file=sys.stderr)
    return EXIT_BUG


def console() -> None:
    """The ``palpate`` console script: :func:`main`, then exit with its code, late signals held.

    Freed memory stays in the process (:func:`palpate.heap.keep_freed_memory`):
    an analysis frees and allocates arrays of hundreds of MB stage after
    stage and the loop window after window, and memory handed back to the
    kernel is faulted in again page by page (measured: a second of system
    time per 640x480 analysis).
    """
    from palpate.heap import keep_freed_memory
    from palpate.policy.loop.shutdown import hold_late_signals

    keep_freed_memory()
    try:
        code = main()
    except SystemExit as exc:  # --help, --version and usage errors end the parse here: flush below all the same
        if not (exc.code is None or isinstance(exc.code, int)):
            raise
        code = exc.code or 0
    hold_late_signals()
    try:  # what is still buffered: a reader gone by now is a closed pipe too, not a traceback at exit
        sys.stdout.flush()
    except BrokenPipeError:
        code = silence_stdout() if code == 0 else code
    except OSError:
        pass
    sys.exit(code)


if __name__ == "__main__":
    console()

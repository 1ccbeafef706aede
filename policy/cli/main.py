"""The ``palpate`` command line: one subcommand per module ``cmd_*.py``.

Each command module provides ``HELP`` (one line), ``add_arguments(parser)``
and ``run(args) -> int``.  How an error ends a command follows its family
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
from collections.abc import Sequence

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

#: subcommand name -> module (under palpate.policy.cli) implementing it
COMMANDS = {
    "demo": "cmd_demo",
    "simulate": "cmd_simulate",
    "analyze": "cmd_analyze",
    "find-port": "cmd_find_port",
    "probe": "cmd_probe",
    "dataset": "cmd_dataset",
    "batch": "cmd_batch",
    "train": "cmd_train",
    "classify": "cmd_classify",
    "tactile": "cmd_tactile",
    "view": "cmd_view",
    "calibrate": "cmd_calibrate",
    "jog": "cmd_jog",
    "cameras": "cmd_cameras",
    "config": "cmd_config",
    "report": "cmd_report",
    "replay": "cmd_replay",
    "rosbag": "cmd_rosbag",
}


def _load_commands() -> dict[str, object]:
    return {name: importlib.import_module(f"palpate.policy.cli.{module}") for name, module in COMMANDS.items()}


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, object]]:
    """The argument parser and the command modules it dispatches to."""
    parser = PalpateArgumentParser(prog="palpate", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"palpate {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and DEBUG logs")
    parser.add_argument("-v", "--verbose", action="store_true", help="INFO logs on stderr")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = _load_commands()
    for name, module in modules.items():
        command_parser = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(command_parser)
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
    try:  # importing the commands takes a while: a Ctrl+C meanwhile is an operator stop, not a traceback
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
    """The ``palpate`` console script: :func:`main`, then exit with its code, late signals held."""
    from palpate.policy.loop.shutdown import hold_late_signals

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

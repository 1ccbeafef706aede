"""``palpate calibrate``: measure a Dynamixel gripper's jaw map and effort in N, write a calibrated rig file.

Guided steps on the terminal, answers typed on stdin (one per line, so a
script can pipe them in; an empty line takes the default shown in
brackets):

1. the closed stop, then the open stop: ``--closed-stop auto`` closes (then
   opens) slowly under a low current until the jaws stall; ``--closed-stop
   hand`` turns torque off and you move the jaws by hand.  Type the opening
   measured there with calipers (0 when the jaws touch);
2. ``--points`` positions between the stops: type the opening measured at each;
3. an effort reference (``--reference`` or asked): a spring of known
   stiffness (N/mm; type how much it is squeezed), a known weight (kg, hung
   so that closing lifts it), a force gauge (type its reading in N), or skip.

The calibrated copy goes to ``--out`` (default ``./<rig name>_calibrated.yaml``;
the original file is never overwritten unless ``--out`` names it), with the
date and every measured point; it is loaded back before the command ends.
Every move passes the rig's limiter; on every way out (Ctrl+C included) the
jaws open and torque goes off.  Exit codes: 0 written; 2 bad input or an
answer that does not fit; 3 device fault; 130 operator stop (nothing written).
"""

from __future__ import annotations

import argparse
import os
import select
import sys
from pathlib import Path
from typing import IO

from palpate.errors import OperatorStopError, UserError
from palpate.policy.cli.output import say
from palpate.policy.loop.calibration import CALIBRATION_SPEED_MM_S, DEFAULT_POINTS, Question, run_calibration
from palpate.policy.loop.shutdown import StopRequest, graded_stop

__all__ = ["StdinReader", "add_arguments", "run"]

#: s between two looks at the operator stop while waiting for input
POLL_S = 0.1


class StdinReader:
    """Lines (or single keys) from stdin that give way to the operator stop while waiting.

    On a real file descriptor it waits with ``select`` and raises
    :class:`~palpate.errors.OperatorStopError` as soon as the stop is
    requested (Ctrl+C at a prompt ends the session at once, jaws released);
    on a stream without one (a test's ``StringIO``) it reads plainly.
    """

    def __init__(self, stop: StopRequest, stream: IO[str] | None = None) -> None:
        self.stop = stop
        self.stream = sys.stdin if stream is None else stream
        try:
            self.fd: int | None = self.stream.fileno()
        except (AttributeError, OSError, ValueError):
            self.fd = None
        self._buffer = b""
        self._eof = False

    def _check(self) -> None:
        if self.stop.requested:
            raise OperatorStopError(f"operator stop ({self.stop.describe()})")

    def _fill(self) -> bool:
        """Wait for bytes (polling the stop); False at end of input."""
        assert self.fd is not None
        while True:
            self._check()
            ready, _, _ = select.select([self.fd], [], [], POLL_S)
            if ready:
                chunk = os.read(self.fd, 4096)
                if not chunk:
                    self._eof = True
                    return False
                self._buffer += chunk
                return True

    def line(self) -> str | None:
        """The next line without its newline; None at end of input."""
        self._check()
        if self.fd is None:
            text = self.stream.readline()
            return None if not text else text.rstrip("\r\n")
        while b"\n" not in self._buffer:
            if self._eof or not self._fill():
                if not self._buffer:
                    return None
                rest, self._buffer = self._buffer, b""
                return rest.decode("utf-8", "replace").rstrip("\r")
        head, _, self._buffer = self._buffer.partition(b"\n")
        return head.decode("utf-8", "replace").rstrip("\r")

    def key(self) -> str | None:
        """One character as typed (the terminal in cbreak mode); None at end of input."""
        self._check()
        if self.fd is None:
            char = self.stream.read(1)
            return char or None
        if not self._buffer and (self._eof or not self._fill()):
            return None
        char, self._buffer = self._buffer[:1], self._buffer[1:]
        return char.decode("utf-8", "replace")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = __doc__.split("\n\n", 1)[1]
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--config", required=True, help="the rig: a shipped rig's name or a rig file")
    parser.add_argument("--out", type=Path, default=None,
                        help="the calibrated rig file (default ./<rig name>_calibrated.yaml)")
    parser.add_argument("--closed-stop", choices=("auto", "hand"), default="auto",
                        help="find the stops by closing under a low current (auto) or by hand, torque off")
    parser.add_argument("--points", type=int, default=DEFAULT_POINTS,
                        help=f"measured points between the stops (default {DEFAULT_POINTS})")
    parser.add_argument("--reference", choices=("spring", "weight", "gauge", "skip"), default=None,
                        help="effort reference (default: asked)")
    parser.add_argument("--effort-offset", action="store_true",
                        help="fit an effort offset too (needs two currents or more)")
    parser.add_argument("--speed-mm-s", type=float, default=CALIBRATION_SPEED_MM_S,
                        help=f"speed of the calibration moves, mm/s (default {CALIBRATION_SPEED_MM_S:g})")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value (dotted key), repeatable, e.g. actuator.dynamixel.port=...")


def _operator(reader: StdinReader):
    def answer(question: Question) -> str:
        default = "" if question.default is None or question.default == "" else f" [{question.default}]"
        say(f"{question.text}{default}:")
        line = reader.line()
        if line is None:
            raise UserError(f"stdin ended before the answer to {question.key!r} ({question.text})")
        return line

    return answer


def run(args: argparse.Namespace) -> int:
    stop = StopRequest()
    with graded_stop(stop, exit_process=True):
        result = run_calibration(
            args.config, _operator(StdinReader(stop)), args.out, closed_stop=args.closed_stop, points=args.points,
            reference=args.reference, effort_offset=args.effort_offset, speed_mm_s=args.speed_mm_s,
            overrides=args.overrides, stop=stop, say=say,
        )
    effort = ("effort not calibrated" if result.effort_n_per_ma is None
              else f"effort {result.effort_n_per_ma:.5g} N/mA")
    say(f"palpate calibrate: {result.out_path}: {result.opening_map.describe()}; {effort}")
    return 0

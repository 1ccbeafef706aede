"""``palpate batch DIR``: analyse every trial of a dataset into one CSV table (resumable).

Ctrl+C once: no trial starts any more, the trials in progress finish, the
table of the trials done is written, exit code 130 with one line.  Twice
(or SIGTERM): stop now, the worker processes are ended; every trial's
result already written is kept, so running the batch again finishes it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from typing import TextIO

from palpate.errors import UserError

#: exit code of an operator stop (palpate.policy.loop.status.Status.OPERATOR_STOP)
EXIT_OPERATOR_STOP = 130


class ProgressBar:
    """A one-line progress bar on a text stream (redrawn in place on a terminal).

    Off a terminal (a log file, a pipe) it writes a line at every tenth
    of the work instead, so logs stay short.
    """

    def __init__(self, label: str, stream: TextIO = sys.stderr, width: int = 30):
        self.label = label
        self.stream = stream
        self.width = width
        self.start = time.monotonic()
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self._last_tenth = -1
        self._drawn = False

    def update(self, done: int, total: int, item: str, status: object) -> None:
        """Show ``done`` of ``total``; ``item`` and ``status`` describe the last one."""
        fraction = done / total if total else 1.0
        filled = int(round(self.width * fraction))
        elapsed = time.monotonic() - self.start
        note = status if isinstance(status, str) else ("skipped" if status else "done")
        line = (f"{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {done}/{total} "
                f"{elapsed:5.0f} s  {item} {note}")
        if self.tty:
            self.stream.write("\r\x1b[K" + line)
            self._drawn = True
        elif int(fraction * 10) > self._last_tenth or done == total:
            self._last_tenth = int(fraction * 10)
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the line on a terminal."""
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False


class GradedInterrupt:
    """Ctrl+C once asks to finish (``requested``); twice, or SIGTERM, asks to stop now (``now``).

    The handler only sets the flags: an exception raised from it could land
    inside the process pool's own locking and hang the exit, so the batch
    polls ``now`` and stops at a point of its own.
    """

    def __init__(self) -> None:
        self.requested = False
        self.now = False

    def __call__(self) -> bool:
        return self.requested

    def handle(self, signum: int, frame: object) -> None:
        if signum == signal.SIGINT and not self.requested:
            self.requested = True
            os.write(2, b"\npalpate batch: stopping after the trials in progress "
                        b"(Ctrl+C again to stop now; results written are kept)\n")
            return
        self.requested = self.now = True
        for sig in (signal.SIGINT, signal.SIGTERM):  # the stop is under way: later signals change nothing
            signal.signal(sig, signal.SIG_IGN)


@contextlib.contextmanager
def graded_interrupt() -> Iterator[GradedInterrupt]:
    """Install :class:`GradedInterrupt` for SIGINT and SIGTERM; the previous handlers come back after."""
    interrupt = GradedInterrupt()
    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        yield interrupt
        return
    previous = {sig: signal.signal(sig, interrupt.handle) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield interrupt
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="dataset folder (trial folders with a video and labels.yaml)")
    parser.add_argument("--out", default=None, help="table to write (default DIR/table.csv)")
    parser.add_argument("--force", action="store_true", help="recompute trials already analysed")
    parser.add_argument("--workers", type=int, default=None,
                        help="local worker processes (default: CPU count; 1 = in this process)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="run on this Dask distributed scheduler instead of local processes")
    parser.add_argument("--connect-timeout", type=float, default=10.0,
                        help="seconds to try reaching the scheduler (default 10)")
    parser.add_argument("--config", default=None, help="analysis settings YAML (default: the loop's preset DEFAULT_ANALYSIS)")
    parser.add_argument("--auto-geometry", action="store_true",
                        help="estimate p, a and the ROI even where labels.yaml annotates them")
    parser.add_argument("--parts", default=None, help="per-trial results folder (default <table>.parts)")
    parser.add_argument("--strict", action="store_true",
                        help="reject a trial whose video has fewer frames than its container lists (default: a warning)")


def run(args: argparse.Namespace) -> int:
    from palpate.perception.pipeline import DEFAULT_ANALYSIS, AnalysisSettings
    from palpate.config import load_config
    from palpate.policy.trials.batch import BatchInterrupted, run_batch

    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be >= 1, got {args.workers}")
    settings = load_config(args.config, AnalysisSettings) if args.config else DEFAULT_ANALYSIS
    bar = ProgressBar("batch", stream=sys.stderr)
    try:
        with graded_interrupt() as interrupt:
            summary = run_batch(
                args.dir,
                args.out,
                settings=settings,
                auto_geometry=args.auto_geometry,
                force=args.force,
                workers=args.workers,
                scheduler=args.scheduler,
                connect_timeout_s=args.connect_timeout,
                parts_dir=args.parts,
                progress=bar.update,
                strict=args.strict,
                stop=interrupt,
                stop_now=lambda: interrupt.now,
            )
    except BatchInterrupted as stopped:
        bar.close()
        print(f"palpate batch: stopped by the operator: {stopped.summary.total - stopped.pending} of "
              f"{stopped.summary.total} trials in {stopped.summary.table}, {stopped.pending} not analysed "
              "(run the batch again to finish them)", file=sys.stderr)
        return EXIT_OPERATOR_STOP
    finally:
        bar.close()
    print(f"{summary.table}: {summary.total} trials ({summary.computed} analysed, {summary.skipped} reused, "
          f"{summary.failed} rejected by the analysis)")
    return 0

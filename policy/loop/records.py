"""Run records: a folder per run, written as a stream of records as things happen.

Layout of a run folder::

    <out>/<YYYYmmdd-HHMMSS>-<label>/
        records.jsonl        one JSON object per line, flushed and fsynced
        approach.trace.csv   the contact search's trace (saved whatever ended it) ...
        approach.yaml        ... and its metadata
        reference.*          the still window (jaws held at contact), files as a window's
        window_000.mkv       frames of window 0 (FFV1 lossless, 8-bit grey or colour)
        window_000.frames.csv  frame counter and time stamp of each frame
        window_000.trace.csv   actuator trace (named columns with units)
        window_000.yaml      the window's clip metadata (period, fps, gain, stimulus, files)
        ...
        spectroscopy_00.*    one period of the optional spectroscopy phase, files as a window's ...
        spectroscopy_moves.trace.csv, .yaml   ... and its moves to the preload and back
        grip_check.trace.csv, grip_check.yaml   the grip check's trace

(:mod:`palpate.policy.loop.recording` writes and reads these; runs written
before hold one ``.npz`` per phase instead, still read.)

The first record is ``start`` (resolved config, package versions, git
commit, seed, device model and firmware, limits), then ``event`` records in
the order they happened (the probe writes ``approach`` (the contact
search's file and how it ended), ``contact``, ``reference`` (the
still window), ``reference_analysis`` (one per gain at which a ramp
decision read the still window's E), ``ramp`` (one per gain tried),
``window`` (its file, stimulus, statistics and ramp decisions),
``geometry``, ``statistics_restarted``, with the spectroscopy phase
``spectroscopy_step`` (one per period: its file, amplitude, point) and
``spectroscopy`` (the frequency response, ``FrequencyResponse.as_table()``),
``grip_check``), and last ``stop``
(status, exit code, reason, result) written on every exit path, once,
with the exit code the process ends with (the shutdown guard may write it
from its own thread: writes are serialised).  The files of a phase are written first
(each to a temporary name, then renamed; the metadata last) and the record
names them after (``file``: the metadata file, ``files``: every file by
role), so a record never names a file that is not complete.  A run killed halfway is readable up to its last full
line: :func:`read_run` ignores a torn final line and reports that the stop
record is missing.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import platform
import re
import subprocess
import sys
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from palpate.actuators.trace import Trace
from palpate.errors import UserError
from palpate.atomic import atomic_write_bytes
from palpate.jsonable import to_json
from palpate.policy.loop.recording import LEGACY_SUFFIX, read_window, write_recording
from palpate.sensing.clip_meta import ClipMeta

__all__ = ["RunWriter", "RunRecords", "read_run", "environment_info"]

_log = logging.getLogger(__name__)

RECORDS_FILE = "records.jsonl"
_PACKAGES = ("palpate", "numpy", "scipy", "opencv-python-headless", "filterpy", "dynamixel-sdk", "roslibpy")


def _git_commit(start: Path) -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=start, capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    dirty = ""
    if out.returncode == 0:
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=start, capture_output=True, text=True, timeout=5, check=False,
        )
        dirty = "+dirty" if status.returncode == 0 and status.stdout.strip() else ""
    return out.stdout.strip() + dirty if out.returncode == 0 else "unknown"


def environment_info() -> dict[str, Any]:
    """Python, platform, package versions and the git commit of the palpate source."""
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "packages": versions,
        "git_commit": _git_commit(Path(__file__).resolve().parent),
    }


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "run"


class RunWriter:
    """Writes one run folder; every record is flushed and fsynced when written.

    Parameters
    ----------
    out_dir : path
        Parent folder of run folders (created when missing).
    label : str
        Part of the run folder's name (rig and object).
    clock : callable, optional
        Returns the time stamped on each record (s); default: wall time.

    Raises
    ------
    OSError
        When the folder cannot be created (reported as bad input by the CLI).
    """

    def __init__(self, out_dir: str | Path, label: str, *, clock: Any = None) -> None:
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        parent = Path(out_dir)
        parent.mkdir(parents=True, exist_ok=True)
        base = parent / f"{stamp}-{_slug(label)}"
        path, n = base, 1
        while True:
            try:
                path.mkdir()
                break
            except FileExistsError:
                n += 1
                path = base.with_name(f"{base.name}-{n}")
        self.path = path
        self._clock = clock
        self._file = open(path / RECORDS_FILE, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self._count = 0
        self._lock = threading.RLock()  # the loop and the shutdown guard may both write
        self.stopped = False
        self.exit_code: int | None = None  # of the stop record, once written
        #: called with each record (its JSON form, a dict) after it is on disk; a failing listener is logged, never
        #: raised: a live view must not stop a probe
        self.listeners: list[Callable[[dict[str, Any]], None]] = []

    def _now(self) -> float:
        return float(self._clock()) if self._clock is not None else _dt.datetime.now(_dt.timezone.utc).timestamp()

    def write(self, kind: str, **payload: Any) -> None:
        """Append one record ``{"kind": kind, "seq": n, "t": ..., **payload}`` and flush it to disk.

        Thread-safe: a line is written whole or not at all by one thread at a
        time; nothing is written after the stop record.
        """
        with self._lock:
            if self._file.closed:
                raise ValueError(f"run {self.path} is closed")
            if self.stopped:
                _log.warning("run %s: %s record after the stop record, not written", self.path, kind)
                return
            record = to_json({"kind": kind, "seq": self._count, "t": self._now(), **payload})
            line = json.dumps(record, allow_nan=False)
            self._file.write(line + "\n")
            self._file.flush()
            os.fsync(self._file.fileno())
            self._count += 1
        self._notify(record)

    def _notify(self, record: dict[str, Any]) -> None:
        """Give a written record to every listener; an exception of one is logged and the others still run."""
        for listener in list(self.listeners):
            try:
                listener(record)
            except Exception as exc:  # noqa: BLE001 - a viewer's failure must never end the run
                _log.warning("run %s: listener %r failed on a %s record: %s", self.path, listener,
                             record.get("event", record.get("kind")), exc)
                _log.debug("listener failure", exc_info=True)

    def start(self, *, config: Mapping[str, Any], seed: int | None, device: Mapping[str, Any], **extra: Any) -> None:
        """The start record: resolved config, versions, git commit, seed, device model and firmware."""
        self.write("start", config=config, seed=seed, device=device, environment=environment_info(), **extra)

    def event(self, event: str, **payload: Any) -> None:
        """An ``event`` record (``contact``, ``window``, ``ramp``, ...)."""
        self.write("event", event=event, **payload)

    def save_recording(self, name: str, *, trace: Trace, effort_unit: str, meta: ClipMeta | None = None,
                       frames: Any = (), frame_t: Any = (), frame_index: Any = (),
                       fps: float | None = None) -> dict[str, str]:
        """Write one phase's files completely (see :func:`palpate.policy.loop.recording.write_recording`).

        Returns
        -------
        dict of str
            File names by role; ``["meta"]`` is the one a record's ``file`` names.
        """
        return write_recording(self.path, _slug(name), trace=trace, effort_unit=effort_unit,
                               meta=meta if meta is not None else ClipMeta(source="probe"), frames=frames,
                               frame_t=frame_t, frame_index=frame_index, fps=fps)

    def save_arrays(self, name: str, **arrays: np.ndarray) -> str:
        """Write ``name.npz`` completely (temporary file, then rename); returns the file name.

        The format of runs before :meth:`save_recording` (kept to write test
        fixtures of old runs and for arrays that are not a recorded phase).
        """
        final = self.path / f"{_slug(name)}.npz"
        atomic_write_bytes(final, lambda fh: np.savez(fh, **{k: np.asarray(v) for k, v in arrays.items()}))
        return final.name

    def stop(self, *, status: str, exit_code: int, reason: str, **payload: Any) -> bool:
        """The stop record, written once; returns whether this call wrote it.

        Later calls are ignored with a warning; :attr:`exit_code` keeps the
        exit code of the one written (the process must end with it).
        """
        with self._lock:
            if self.stopped:
                _log.warning("run %s: stop record already written, ignoring %s", self.path, status)
                return False
            self.write("stop", status=status, exit_code=exit_code, reason=reason, **payload)
            self.stopped = True
            self.exit_code = int(exit_code)
            return True

    def close(self) -> None:
        """Close the records file."""
        with self._lock:
            if not self._file.closed:
                self._file.close()


@dataclass
class RunRecords:
    """A run folder as read back.

    Attributes
    ----------
    path : Path
        The run folder.
    start : dict or None
        The start record.
    events : list of dict
        The event records in order.
    stop : dict or None
        The stop record; None when the run was killed before writing it.
    torn : bool
        Whether the last line was incomplete (the process died while writing).
    """

    path: Path
    start: dict[str, Any] | None
    events: list[dict[str, Any]] = field(default_factory=list)
    stop: dict[str, Any] | None = None
    torn: bool = False

    @property
    def complete(self) -> bool:
        """A start record, a stop record and no torn line."""
        return self.start is not None and self.stop is not None and not self.torn

    def of(self, event: str) -> list[dict[str, Any]]:
        """The event records named ``event``."""
        return [e for e in self.events if e.get("event") == event]

    def arrays(self, file_name: str) -> dict[str, np.ndarray]:
        """A phase named in a record as the old ``.npz`` arrays (no pickles are loaded).

        Keys ``frames``, ``frame_t``, ``frame_index``, ``trace.<column>``,
        ``peak_effort``, whatever the phase's format; prefer
        :func:`palpate.policy.loop.recording.read_window`.
        """
        if file_name.endswith(LEGACY_SUFFIX):
            with np.load(self.path / file_name, allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        rec = read_window(self.path, file_name)
        return {"frames": rec.frames, "frame_t": rec.frame_t, "frame_index": rec.frame_index,
                **rec.trace.to_arrays("trace"), "peak_effort": rec.peak_effort}


def read_run(path: str | Path) -> RunRecords:
    """Read a run folder, tolerating a torn last line (a killed run).

    Raises
    ------
    ValueError
        When the folder has no records file or a line other than the last is
        not valid JSON (the file was damaged, not merely cut short).
    """
    path = Path(path)
    try:
        lines = (path / RECORDS_FILE).read_text(encoding="utf-8").split("\n")
    except OSError as exc:
        raise UserError(f"{path}: not a run folder ({exc.strerror or exc})") from None
    if lines and lines[-1] == "":
        lines.pop()
    run = RunRecords(path=path, start=None)
    for number, line in enumerate(lines, start=1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):
                run.torn = True
                break
            raise UserError(f"{path / RECORDS_FILE}:{number}: damaged record") from None
        kind = record.get("kind")
        if kind == "start":
            run.start = record
        elif kind == "stop":
            run.stop = record
        else:
            run.events.append(record)
    return run

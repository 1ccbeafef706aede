"""The live view of ``palpate probe``: listeners of the run records it writes.

A :class:`palpate.policy.loop.records.RunWriter` calls each of its
``listeners`` with every record once it is on disk, so a view sees exactly
what the run folder holds, as it happens, and a failing view is logged and
never stops the probe.  Two views:

- :class:`WindowTable`: a plain terminal table, one line per window as it
  finishes (window, A in mm, G, E in px²/frame², SNR, nu, the ramp's
  decision), printed on standard error.
- :class:`RerunView`: the rerun viewer (package ``rerun-sdk``, the extra
  ``palpate[rerun]``): each window's frames, its magnified frames (the
  matched filter at the window's gain), the actuator trace and the
  per-window numbers, on the rig's clock.  It reads each window back from
  the run folder (:func:`palpate.policy.loop.recording.read_window`) on a
  thread of its own, so the probe's timing does not depend on the viewer.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from palpate.drivers import require_extra
from palpate.errors import UserError
from palpate.policy.cli.output import say

__all__ = ["LIVE_MODES", "WindowTable", "RerunView", "require_live", "live_listeners", "window_row"]

_log = logging.getLogger(__name__)

#: values of ``probe --live``
LIVE_MODES = ("table", "rerun", "off")
#: the extra that installs the rerun viewer's SDK (pyproject: rerun = ["rerun-sdk>=0.23"])
RERUN_EXTRA = "rerun"
#: longest wait at the end of a probe for the viewer to take the last window, s (the run is already complete)
RERUN_DRAIN_S = 30.0
#: columns of the terminal table: title and width
_COLUMNS = (("window", 6), ("A mm", 6), ("G", 5), ("E", 9), ("SNR", 8), ("nu", 6))


def _number(value: Any, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def window_row(record: dict[str, Any]) -> str | None:
    """The table line of a ``window`` record (None for any other record).

    The numbers are those of the window's last analysis (its last gain):
    A (commanded squeeze amplitude, mm), G, E (px²/frame², amplified flow),
    SNR, nu; then what the ramp decided, or the damage that stopped the probe.
    """
    if record.get("kind") != "event" or record.get("event") != "window":
        return None
    trials = record.get("trials") or []
    last = trials[-1] if trials else {}
    analysis = last.get("analysis") or {}
    decision = last.get("action") or ("stop: " + str(record["damage"]) if record.get("damage") else "-")
    cells = (
        _number(record.get("index"), "d"),
        _number(record.get("amplitude_mm"), ".2f"),
        _number(last.get("gain"), "g"),
        _number(analysis.get("energy_px2_per_frame2"), ".3g"),
        _number(analysis.get("snr"), ".3g"),
        _number(analysis.get("nu"), ".3f"),
    )
    return " ".join(f"{c:>{w}}" for c, (_, w) in zip(cells, _COLUMNS)) + f"  {decision}"


class WindowTable:
    """A listener printing one line per finished window (and the contact) on standard error.

    Parameters
    ----------
    write : callable ``(text)``, optional
        Where a line goes (default: standard error, a vanished terminal ignored).
    """

    def __init__(self, write: Callable[[str], None] | None = None) -> None:
        self._write = write if write is not None else (lambda text: say(text, err=True))
        self._header_written = False

    def __call__(self, record: dict[str, Any]) -> None:
        if record.get("kind") == "event" and record.get("event") == "contact":
            self._write(f"contact at {_number(record.get('opening_mm'), '.2f')} mm "
                        f"(effort at rest {_number(record.get('rest_effort'), '.3g')})")
            return
        row = window_row(record)
        if row is None:
            return
        if not self._header_written:
            self._write(" ".join(f"{t:>{w}}" for t, w in _COLUMNS) + "  ramp decision")
            self._header_written = True
        self._write(row)


def require_live(mode: str | None, rerun_save: Path | None = None) -> ModuleType | None:
    """Check a ``--live`` choice before anything runs; the rerun SDK module when ``mode`` is ``rerun``.

    Raises
    ------
    MissingExtraError
        ``--live rerun`` without rerun installed: one line naming ``pip install palpate[rerun]``.
    UserError
        ``--rerun-save`` without ``--live rerun``.
    """
    if rerun_save is not None and mode != "rerun":
        raise UserError("--rerun-save writes the rerun viewer's log: it needs --live rerun")
    if mode != "rerun":
        return None
    return require_extra("rerun", RERUN_EXTRA, "--live rerun")


def live_listeners(mode: str | None, *, interactive: bool, filter_settings: Any = None,
                   rerun: ModuleType | None = None, rerun_save: Path | None = None,
                   label: str = "palpate probe") -> list[Callable]:
    """The listeners ``--live`` asks for, made before the run starts (a viewer that cannot start is refused here).

    A listener with an ``attach(run_dir)`` method must be given the run
    folder before the first record; one with ``close()`` is closed after
    the last.

    Parameters
    ----------
    mode : {None, "table", "rerun", "off"}
        None: the table when standard error is a terminal (``interactive``).
    interactive : bool
        Whether standard error is a terminal.
    filter_settings : FilterSettings, optional
        The rig's matched filter (``analysis.filter``), for the magnified frames.
    rerun : module, optional
        The rerun SDK (:func:`require_live`), for ``mode == "rerun"``.
    rerun_save : path, optional
        Write the rerun log to this ``.rrd`` file instead of opening the viewer.
    label : str
        The recording's name in the viewer.

    Raises
    ------
    UserError
        The rerun viewer cannot be started or its file cannot be written.
    """
    listeners: list[Callable] = []
    if mode == "table" or (mode in (None, "rerun") and interactive):
        listeners.append(WindowTable())
    if mode == "rerun":
        if rerun is None:
            raise ValueError("live_listeners: the rerun view needs the rerun module (require_live)")
        try:
            view = RerunView(rerun, filter_settings=filter_settings, save=rerun_save, label=label)
        except Exception as exc:  # noqa: BLE001 - the SDK's own errors: no viewer binary, no display, a bad path
            how = f"cannot write {rerun_save}" if rerun_save is not None else "cannot start the viewer"
            raise UserError(f"--live rerun: {how} ({type(exc).__name__}: {exc}); "
                            "--rerun-save FILE.rrd writes a file to open later with `rerun FILE.rrd`") from None
        listeners.append(view)
    return listeners


def _as_uint8(frames: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(frames, np.float32), 0.0, 255.0).astype(np.uint8)


class RerunView:
    """A listener logging a run to the rerun viewer as it happens.

    Entities: ``camera/frames`` and ``camera/magnified`` (images, on the
    ``rig_time`` timeline, s), ``trace/opening_mm``, ``trace/commanded_mm``
    and ``trace/effort`` (scalars on ``rig_time``), ``window/A_mm``,
    ``window/G``, ``window/E``, ``window/SNR``, ``window/nu`` (scalars on
    the ``window`` sequence) and ``log`` (the ramp's decisions, the
    contact, the status).

    Parameters
    ----------
    rr : module
        The rerun SDK.
    filter_settings : FilterSettings, optional
        The matched filter of the rig; None: no magnified frames.
    save : path, optional
        Write an ``.rrd`` file instead of opening the viewer.
    label : str
        The recording's application name.

    The run folder the windows are read back from is given by
    :meth:`attach` before the first record.
    """

    def __init__(self, rr: ModuleType, *, filter_settings: Any = None, save: Path | None = None,
                 label: str = "palpate probe") -> None:
        self._rr = rr
        self._run_dir: Path | None = None
        self._filter = filter_settings
        self._stream = rr.RecordingStream(application_id=label.replace(" ", "_"))
        if save is not None:
            self._stream.save(str(save))
        else:
            self._stream.spawn()
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._work, name="rerun-view", daemon=True)
        self._thread.start()

    def attach(self, run_dir: str | Path) -> None:
        """The run folder whose records follow (its windows are read back from it)."""
        self._run_dir = Path(run_dir)

    def __call__(self, record: dict[str, Any]) -> None:
        self._queue.put(record)

    def close(self, timeout_s: float = RERUN_DRAIN_S) -> None:
        """Let the viewer take what is queued (at most ``timeout_s``), then flush the recording."""
        self._queue.put(None)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            _log.warning("the rerun view did not finish within %.0f s; its log may miss the last window", timeout_s)
            return
        try:
            self._stream.flush()
        except Exception as exc:  # noqa: BLE001 - the run is complete; only the view is affected
            _log.warning("the rerun view could not flush its log: %s", exc)

    def _work(self) -> None:
        while True:
            record = self._queue.get()
            if record is None:
                return
            try:
                self._log(record)
            except Exception as exc:  # noqa: BLE001 - a viewer's failure must never end the run
                _log.warning("rerun view: %s record not logged: %s", record.get("event", record.get("kind")), exc)
                _log.debug("rerun view failure", exc_info=True)

    def _text(self, text: str) -> None:
        self._stream.log("log", self._rr.TextLog(text))

    def _log(self, record: dict[str, Any]) -> None:
        kind, event = record.get("kind"), record.get("event")
        if kind == "stop":
            self._text(f"{record.get('status')}: {record.get('reason')}")
        elif event == "contact":
            self._text(f"contact at {_number(record.get('opening_mm'), '.2f')} mm")
        elif event in ("approach", "grip_check") and record.get("file"):
            self._trace(record["file"])
        elif event in ("reference", "window") and record.get("file"):
            self._window(record)

    def _trace(self, file_name: str) -> None:
        from palpate.policy.loop.recording import read_window

        self._log_trace(read_window(self._run_dir, file_name).trace)

    def _log_trace(self, trace: Any) -> None:
        rr = self._rr
        if not len(trace):
            return
        for path, t, values in (("trace/commanded_mm", trace.t_s, trace.commanded_mm),
                                ("trace/opening_mm", trace.state_t_s, trace.opening_mm),
                                ("trace/effort", trace.state_t_s, trace.effort)):
            keep = np.isfinite(t) & np.isfinite(values)
            if keep.any():
                self._stream.send_columns(path, indexes=[rr.TimeColumn("rig_time", duration=t[keep])],
                                          columns=rr.Scalars.columns(scalars=values[keep]))

    def _window(self, record: dict[str, Any]) -> None:
        from palpate.policy.loop.recording import read_window

        rr, stream = self._rr, self._stream
        rec = read_window(self._run_dir, record["file"])
        self._log_trace(rec.trace)
        trials = record.get("trials") or []
        last = trials[-1] if trials else {}
        analysis = last.get("analysis") or {}
        frames = rec.frames
        magnified = None
        period, gain = analysis.get("period_frames"), last.get("gain")
        if self._filter is not None and period and gain and len(frames) > 2:
            from palpate.perception.matched_filter import matched_filter

            magnified = _as_uint8(matched_filter(rec.grey_frames, float(period), self._filter, gain=float(gain)))
        shown = frames if frames.dtype == np.uint8 else _as_uint8(frames)
        for i, t in enumerate(rec.frame_t[: len(shown)]):
            stream.set_time("rig_time", duration=float(t))
            stream.log("camera/frames", rr.Image(shown[i]))
            if magnified is not None:
                stream.log("camera/magnified", rr.Image(magnified[i]))
        index = record.get("index")
        if index is None or index < 0 or not trials:
            return
        stream.set_time("window", sequence=int(index))
        for name, value in (("A_mm", record.get("amplitude_mm")), ("G", gain),
                            ("E", analysis.get("energy_px2_per_frame2")), ("SNR", analysis.get("snr")),
                            ("nu", analysis.get("nu"))):
            if value is not None:
                stream.log(f"window/{name}", rr.Scalars(float(value)))
        stream.log("log", rr.TextLog(f"window {index}: {last.get('action')}: {last.get('reason')}"))

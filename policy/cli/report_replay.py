"""Re-analysing a run's recorded windows as the loop did, with the recorded or other analysis settings.

A window record (``records.jsonl``) names its recording and holds what the
loop found: one trial per gain tried, each with perception's summary.  The
loop analysed a window with :func:`palpate.policy.loop.window.analyze_window`
at the ramp's gain, at the period achieved in the trace, and, once a window
had been accepted, with the centre p, axis a and ROI of that window held
(``axis_source`` ``given``).  :func:`analyse_recorded_window` repeats that from
the recording (read through :func:`palpate.policy.loop.recording.read_window`
only), so with the recorded settings it gives the recorded numbers again, and
with others (``--set flow=dis``) it shows what they change.

Overrides are ``KEY=VALUE`` with KEY a field of
:class:`~palpate.perception.pipeline.AnalysisSettings` (``flow``,
``estimator``, ``filter.max_harmonic``, ...) or ``gain`` (the motion gain G
every window is analysed at instead of its recorded one; ``filter.gain`` is
the same); values are YAML and validated as a config file's are.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from palpate.config import parse_config, parse_override
from palpate.errors import UserError
from palpate.jsonable import to_plain
from palpate.perception.pipeline import DEFAULT_ANALYSIS, AnalysisSettings
from palpate.policy.loop.recording import read_window
from palpate.policy.loop.records import RunRecords, read_run
from palpate.policy.loop.window import WindowAnalysis, WindowRecording, analyze_window, stimulus_fields

__all__ = ["WindowNumbers", "ReplayRow", "ReplayPlan", "replay_settings", "settings_with", "recorded_settings", "window_records",
           "recorded_numbers", "recorded_gain", "held_geometry", "loop_recording", "analyse_recorded_window",
           "replay_run", "GAIN_KEYS"]

#: override keys that set the motion gain G of every window (the loop passes G apart from the settings)
GAIN_KEYS = ("gain", "filter.gain")


@dataclass(frozen=True)
class WindowNumbers:
    """E (px^2/frame^2), SNR and nu of one analysis (None: not measured, e.g. nu of a non-periodic window)."""

    energy: float | None
    snr: float | None
    nu: float | None

    @classmethod
    def of(cls, analysis: WindowAnalysis) -> WindowNumbers:
        r = analysis.result
        return cls(_number(r.energy), _number(r.snr), _number(r.nu))


@dataclass(frozen=True)
class ReplayRow:
    """One window: what the loop recorded and what the replay found.

    Attributes
    ----------
    index : int
        Window number from 0.
    file : str
        Its recording, as the record names it.
    gain : float
        Motion gain G of the replay's analysis.
    recorded_gain : float or None
        G of the loop's last analysis of the window (None: it was never analysed).
    recorded, new : WindowNumbers or None
        The loop's numbers at ``recorded_gain``; the replay's at ``gain`` (None when it failed).
    problem : str or None
        Why the replay could not analyse the window.
    """

    index: int
    file: str
    gain: float
    recorded_gain: float | None
    recorded: WindowNumbers | None
    new: WindowNumbers | None
    problem: str | None = None

    def to_plain(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ReplayPlan:
    """The analysis settings of a replay, the gain override (None: each window's own) and the overrides given."""

    analysis: AnalysisSettings
    gain: float | None
    overrides: tuple[str, ...] = ()


def _number(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def recorded_settings(run: RunRecords) -> AnalysisSettings:
    """The analysis settings of the run's start record (:data:`DEFAULT_ANALYSIS` when it has none)."""
    return replay_settings(run, ()).analysis


def settings_with(base: dict[str, Any] | None, overrides: tuple[str, ...] | list[str] = (), *,
                  source: str = "DEFAULT_ANALYSIS") -> ReplayPlan:
    """Analysis settings from a plain mapping (None: :data:`DEFAULT_ANALYSIS`) with ``overrides`` applied.

    Raises
    ------
    UserError
        One line naming an unknown key or a bad value.
    """
    names = {f.name for f in dataclasses.fields(AnalysisSettings)}
    gain, rest = None, []
    for text in overrides:
        path, value = parse_override(text)  # ConfigError (a UserError): no "=" or an empty key
        key = ".".join(path)
        if key in GAIN_KEYS:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise UserError(f"--set {key}: the motion gain must be a number > 0, got {value!r}")
            gain = float(value)
        elif path[0] not in names:
            raise UserError(f"--set {key}: unknown analysis setting {path[0]!r} "
                            f"(known: gain, {', '.join(sorted(names))})")
        else:
            rest.append(text)
    if base is None:
        base, source = to_plain(DEFAULT_ANALYSIS), "DEFAULT_ANALYSIS"
    analysis = parse_config(yaml.safe_dump(base), AnalysisSettings, source=source, overrides=rest)  # ConfigError
    return ReplayPlan(analysis, gain, tuple(overrides))


def replay_settings(run: RunRecords, overrides: tuple[str, ...] | list[str] = ()) -> ReplayPlan:
    """The run's recorded analysis settings (its start record's) with ``overrides`` applied and validated.

    Raises
    ------
    UserError
        One line naming an unknown key or a bad value.
    """
    recorded = (run.start or {}).get("config", {}).get("analysis")
    return settings_with(recorded, overrides, source=f"{run.path}/records.jsonl: start record: analysis")


def window_records(run: RunRecords) -> list[dict[str, Any]]:
    """The ``window`` event records that name a recording, in order."""
    return [r for r in run.of("window") if r.get("file")]


def _last_trial(record: dict[str, Any]) -> dict[str, Any] | None:
    trials = record.get("trials") or []
    return trials[-1] if trials else None


def recorded_gain(run: RunRecords, record: dict[str, Any]) -> float | None:
    """G of the loop's last analysis of the window: its last trial's, else its last ``ramp`` event's."""
    trial = _last_trial(record)
    if trial is not None:
        return float(trial["gain"])
    ramps = [r for r in run.of("ramp") if r.get("window") == record.get("index")]
    return float(ramps[-1]["gain"]) if ramps else None


def recorded_numbers(record: dict[str, Any]) -> WindowNumbers | None:
    """E, SNR, nu of the loop's last analysis of the window (None: not analysed, e.g. cut short)."""
    trial = _last_trial(record)
    if trial is None or not trial.get("analysis"):
        return None
    a = trial["analysis"]
    return WindowNumbers(_number(a.get("energy_px2_per_frame2")), _number(a.get("snr")), _number(a.get("nu")))


def held_geometry(record: dict[str, Any]) -> dict[str, Any] | None:
    """The p, a and ROI the loop held for this window (None: it found them from the window itself)."""
    trial = _last_trial(record)
    a = (trial or {}).get("analysis") or {}
    if a.get("axis_source") != "given":
        return None
    return {"center_xy": list(a["center_xy"]), "axis_xy": list(a["axis_xy"]), "roi": tuple(a["roi_xywh"])}


def loop_recording(run: RunRecords, record: dict[str, Any]) -> WindowRecording:
    """The loop's :class:`~palpate.policy.loop.window.WindowRecording` of a window record, read from its file."""
    phase = read_window(run.path, record["file"])
    return WindowRecording(
        index=int(record.get("index", 0)),
        amplitude_mm=float(record.get("amplitude_mm") or 0.0),
        period_s=float(record["period_s"]),
        cycles=int(record["cycles"]),
        frames=list(phase.frames),  # as the loop kept them (8-bit, grey or BGR); analyze_window converts
        frame_t=[float(t) for t in phase.frame_t],
        frame_index=[int(i) for i in phase.frame_index],
        trace=phase.trace,
        peak_effort=[float(p) for p in phase.peak_effort],
        complete=bool(record.get("complete", True)),
        **stimulus_fields(phase.clip),  # a coded window is analysed by the coded filter, as the loop did
    )


def analyse_recorded_window(run: RunRecords, record: dict[str, Any], settings: AnalysisSettings, *,
                            gain: float | None = None, hold_geometry: bool = True) -> WindowAnalysis:
    """Analyse a recorded window as the loop did.

    Parameters
    ----------
    run : RunRecords
    record : dict
        Its ``window`` event record.
    settings : AnalysisSettings
    gain : float, optional
        Motion gain G; default the window's recorded one (else ``settings.filter.gain``).
    hold_geometry : bool
        Give p, a and the ROI the loop held for the window (as it did); False finds them afresh.

    Raises
    ------
    UserError
        When the recording cannot be read.
    InputError
        When perception refuses the window (too short).
    """
    rec = loop_recording(run, record)
    if gain is None:
        gain = recorded_gain(run, record)
    if gain is None:
        gain = settings.filter.gain
    geometry = held_geometry(record) if hold_geometry else None
    return analyze_window(rec, gain, settings, geometry=geometry)


def replay_run(run: RunRecords | str | Path, overrides: tuple[str, ...] | list[str] = (), *,
               hold_geometry: bool = True) -> list[ReplayRow]:
    """Re-analyse every recorded window of a run; one :class:`ReplayRow` each.

    Parameters
    ----------
    run : RunRecords or path
        The run (a folder is read with :func:`~palpate.policy.loop.records.read_run`).
    overrides : sequence of str
        ``KEY=VALUE`` analysis settings (see the module docstring); none: the recorded settings.
    hold_geometry : bool
        See :func:`analyse_recorded_window`.

    Raises
    ------
    UserError
        A bad override (before any window is analysed).
    """
    from palpate.perception.errors import InputError

    run = run if isinstance(run, RunRecords) else read_run(run)
    chosen = replay_settings(run, overrides)
    rows = []
    for record in window_records(run):
        own = recorded_gain(run, record)
        gain = chosen.gain if chosen.gain is not None else (own if own is not None else chosen.analysis.filter.gain)
        new, problem = None, None
        try:
            new = WindowNumbers.of(analyse_recorded_window(run, record, chosen.analysis, gain=gain,
                                                           hold_geometry=hold_geometry))
        except (UserError, InputError) as exc:
            problem = str(exc)
        rows.append(ReplayRow(int(record.get("index", -1)), str(record["file"]), float(gain), own,
                              recorded_numbers(record), new, problem))
    return rows

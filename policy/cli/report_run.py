"""What a run's report shows, gathered from its folder: the summary, the phases' traces, the windows.

Everything comes from the records (:func:`palpate.policy.loop.records.read_run`)
and the recordings they name (:func:`palpate.policy.loop.recording.read_window`,
the one reader of a window's frames and trace).  A run killed halfway (no
stop record, a torn last line, a recording that cannot be read) is gathered
as far as it goes, and :attr:`RunReport.warnings` says what is missing.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from typing import Any

from palpate.errors import UserError
from palpate.policy.loop.recording import WindowRecording, read_window
from palpate.policy.loop.records import RunRecords

__all__ = ["Phase", "WindowRow", "RunReport", "gather_run", "effort_unit_of", "fmt", "spectroscopy_record",
           "FrequencyTruth", "frequency_truth", "frequency_rows"]

#: the events whose ``file`` is a recorded phase, in the order a probe writes them (``spectroscopy_step``: one
#: period of the spectroscopy phase; ``spectroscopy``: its moves to the preload and back)
PHASE_EVENTS = ("approach", "reference", "window", "spectroscopy_step", "spectroscopy", "grip_check")

#: points of a truth curve across the measured frequencies (log spaced)
TRUTH_POINTS = 120


@dataclass
class Phase:
    """One recorded phase: ``approach``, ``reference``, ``window_NNN`` or ``grip_check``.

    ``recording`` is None when its file could not be read (``problem`` says why).
    """

    name: str
    event: str
    record: dict[str, Any]
    recording: WindowRecording | None
    problem: str | None = None


@dataclass(frozen=True)
class WindowRow:
    """One analysis of a window by the loop (one ramp trial): its gain and numbers and the ramp's action."""

    window: int
    amplitude_mm: float | None
    gain: float
    energy: float | None
    snr: float | None
    nu: float | None
    action: str
    reason: str
    final: bool  # the window's last trial (the one the window line reports)


@dataclass
class RunReport:
    """A run as its report shows it.

    Attributes
    ----------
    run : RunRecords
    phases : list of Phase
        Every recorded phase in order.
    trials : list of WindowRow
        Every analysis of every window (ramp trials), in order.
    effort_unit : str
        The device's effort unit (``N``, ``mA``, ``%``...), or ``device unit`` when no record says.
    summary : list of (str, str)
        Label, value rows of the summary table.
    warnings : list of str
        What is missing (an incomplete run, unreadable recordings).
    thresholds : dict
        ``energy_threshold`` (px^2/frame^2), ``snr_threshold``, ``null_ratio`` of the ramp (None: not recorded).
    """

    run: RunRecords
    phases: list[Phase] = field(default_factory=list)
    trials: list[WindowRow] = field(default_factory=list)
    effort_unit: str = "device unit"
    summary: list[tuple[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    thresholds: dict[str, float | None] = field(default_factory=dict)

    @property
    def result(self) -> dict[str, Any]:
        """The stop record's result ({} for a run without one)."""
        return (self.run.stop or {}).get("result") or {}

    @property
    def config(self) -> dict[str, Any]:
        """The resolved rig config of the start record ({} without one)."""
        return (self.run.start or {}).get("config") or {}

    @property
    def contact_mm(self) -> float | None:
        """Contact opening, mm (None: no contact recorded)."""
        contacts = self.run.of("contact")
        return _num(contacts[-1].get("opening_mm")) if contacts else None

    @property
    def stiffness(self) -> dict[str, Any] | None:
        """The run's stiffness fit (the stop record's, else the last window's that has one)."""
        if self.result.get("stiffness"):
            return self.result["stiffness"]
        fits = [r["stiffness"] for r in self.run.of("window") if r.get("stiffness")]
        return fits[-1] if fits else None

    @property
    def grip_check(self) -> dict[str, Any] | None:
        """The grip check's record (None: none was made)."""
        checks = self.run.of("grip_check")
        return checks[-1] if checks else None

    def phase(self, name: str) -> Phase | None:
        return next((p for p in self.phases if p.name == name), None)


def _num(value: Any) -> float | None:
    if value is None or isinstance(value, bool):
        return None
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def fmt(value: Any, digits: int = 4) -> str:
    """A number as the report writes it (``-`` for unknown)."""
    number = _num(value)
    if number is None:
        return "-" if value is None or isinstance(value, (int, float)) else str(value)
    return f"{number:.{digits}g}"


def effort_unit_of(run: RunRecords) -> str:
    """The effort unit the records state (decision, limits, a stiffness unit), else ``device unit``."""
    result = (run.stop or {}).get("result") or {}
    for section in ("decision", "limits"):
        unit = (result.get(section) or {}).get("effort_unit")
        if unit:
            return str(unit)
    for record in run.of("window"):
        unit = (record.get("stiffness") or {}).get("unit", "")
        if unit.endswith("/mm"):
            return unit[: -len("/mm")]
    if (run.start or {}).get("effort_unit"):
        return str(run.start["effort_unit"])
    return "device unit"


def _object_of(run: RunRecords) -> str:
    start = run.start or {}
    if start.get("object"):
        return str(start["object"])
    camera = (start.get("config") or {}).get("camera") or {}
    section = camera.get(camera.get("source", ""), {})
    if isinstance(section, dict) and section.get("object"):
        fill = section.get("fill")
        return f"{section['object']} (simulated{'' if fill is None else f', fill {fill}'})"
    return "not recorded"


def _when(t: Any) -> str:
    seconds = _num(t)
    if seconds is None:
        return "-"
    return _dt.datetime.fromtimestamp(seconds, _dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def _trials(run: RunRecords) -> list[WindowRow]:
    rows = []
    amplitude = {r.get("index"): _num(r.get("amplitude_mm")) for r in run.of("window")}
    ramps = run.of("ramp")
    for k, ramp in enumerate(ramps):
        window = int(ramp.get("window", -1))
        last = k == len(ramps) - 1 or int(ramps[k + 1].get("window", -1)) != window
        rows.append(WindowRow(window, _num(ramp.get("amplitude_mm", amplitude.get(window))), float(ramp["gain"]),
                              _num(ramp.get("energy")), _num(ramp.get("snr")), None, str(ramp.get("action", "")),
                              str(ramp.get("reason", "")), last))
    nus = {}  # nu of each (window, gain) from the window records' trials (ramp events do not carry it)
    for record in run.of("window"):
        for trial in record.get("trials") or []:
            nus[(record.get("index"), float(trial["gain"]))] = _num((trial.get("analysis") or {}).get("nu"))
    return [WindowRow(r.window, r.amplitude_mm, r.gain, r.energy, r.snr, nus.get((r.window, r.gain)), r.action,
                      r.reason, r.final) for r in rows]


def _summary(report: RunReport) -> list[tuple[str, str]]:
    run, result, cfg = report.run, report.result, report.config
    start = run.start or {}
    device = start.get("device") or result.get("device") or {}
    actuator = cfg.get("actuator") or {}
    rows = [("object", _object_of(run)),
            ("rig", f"{cfg.get('name', '-')} (driver {actuator.get('driver', '-')}; device "
                    f"{device.get('model', '-')}, firmware {device.get('firmware', '-')}, "
                    f"serial {device.get('serial', '-')})"),
            ("started", _when(start.get("t")))]
    stop = run.stop
    if stop is None:
        rows.append(("status", "incomplete: no stop record (the run was killed or is still running)"))
    else:
        rows += [("status", f"{stop.get('status')} (exit code {stop.get('exit_code')})"),
                 ("reason", str(stop.get("reason", "")))]
    dry = result.get("dry_run")
    if dry:
        rows.append(("dry run", f"the rig's limits on the mock world: {'passed' if dry.get('ok') else 'failed'} "
                                f"({dry.get('commands_clamped')} commands clamped); the efforts and the object "
                                "are the mock world's"))
    decision = result.get("decision")
    if decision:
        closing = decision.get("closing_past_contact_mm")
        rows.append(("decision", f"{decision.get('category')}: "
                                 f"{'graspable' if decision.get('graspable') else 'not graspable'}"
                                 + (f", close {fmt(closing)} mm past contact" if closing is not None else "")
                                 + f" (source {decision.get('source')}); {decision.get('reason', '')}"))
    else:
        rows.append(("decision", "none recorded"))
    stats = (result.get("statistics") or {}).get("nu")
    if stats:
        rows.append(("ν (cycle-averaged)", f"{fmt(stats.get('value'), 3)} ± {fmt(stats.get('std'), 2)} over "
                                           f"{stats.get('windows')} windows"
                                           + ("" if result.get("converged") else " (not converged)")))
    else:
        final = [t for t in report.trials if t.final and t.nu is not None]
        rows.append(("ν (cycle-averaged)", f"{fmt(final[-1].nu, 3)} (last window; no tracked estimate)"
                     if final else "not measured"))
    fit = report.stiffness
    rows.append(("stiffness", f"{fmt(fit.get('stiffness'))} {fit.get('unit')} (r² {fmt(fit.get('r2'), 3)}, "
                              f"{fit.get('samples')} samples over {fmt(fit.get('compression_range_mm'), 3)} mm)"
                 if fit else "not measured"))
    spectro = spectroscopy_record(run)
    if spectro is not None:
        points = spectro.get("points") or []
        band = (f"{fmt(min(p['frequency_hz'] for p in points), 3)}-{fmt(max(p['frequency_hz'] for p in points), 3)} Hz"
                if points else "no frequency measured")
        rows.append(("loss tangent (spectroscopy)",
                     f"{fmt(spectro.get('loss_tangent'), 3)} (median of {len(points)} frequencies, {band})"
                     + ("" if spectro.get("complete", True) else "; the phase was cut short")))
    rows.append(("contact opening", f"{fmt(report.contact_mm)} mm" if report.contact_mm is not None else "not found"))
    rows.append(("windows", str(len(run.of("window")))))
    rows.append(("units", f"openings in mm (larger is more open), effort in {report.effort_unit}, time in s on "
                          "the rig clock from the first recorded setpoint, E in px²/frame² of the amplified flow"))
    limits = start.get("limits")
    if limits:
        rows.append(("safety limits", "; ".join(line.strip() for line in limits[1:]) if len(limits) > 1
                     else str(limits[0])))
    env = start.get("environment") or {}
    if env:
        rows.append(("software", f"palpate {env.get('packages', {}).get('palpate', '-')}, "
                                 f"git {env.get('git_commit', '-')}, Python {env.get('python', '-')}"))
    rows.append(("run folder", str(run.path)))
    return rows


def gather_run(run: RunRecords) -> RunReport:
    """Everything the report of ``run`` shows (recordings read; nothing analysed).

    Unreadable recordings are kept as phases with a ``problem`` (and a
    warning), never raised: a damaged run still gets its page.
    """
    report = RunReport(run=run, effort_unit=effort_unit_of(run))
    if run.start is None:
        report.warnings.append("no start record: the run ended before it connected to the rig")
    if run.stop is None:
        report.warnings.append("this run is incomplete: it has no stop record (the process was killed, or is "
                               "still running); everything up to its last full record is shown")
    if run.torn:
        report.warnings.append("the last line of records.jsonl is torn (the process died while writing it); "
                               "it is left out")
    for record in run.events:
        event = record.get("event")
        if event not in PHASE_EVENTS or not record.get("file"):
            continue
        name = str(record["file"]).rsplit(".", 1)[0]
        try:
            recording, problem = read_window(run.path, record["file"]), None
        except UserError as exc:
            recording, problem = None, str(exc)
            report.warnings.append(f"recording {record['file']} cannot be read: {exc}")
        report.phases.append(Phase(name, event, record, recording, problem))
    if report.effort_unit == "device unit":  # a killed run: the recordings may say what the records do not
        units = [getattr(p.recording, "effort_unit", None) for p in report.phases if p.recording is not None]
        report.effort_unit = next((str(u) for u in units if u), report.effort_unit)
    report.trials = _trials(run)
    ramp = (report.config.get("probe") or {}).get("ramp") or {}
    report.thresholds = {k: _num(ramp.get(k)) for k in ("energy_threshold", "snr_threshold", "null_ratio")}
    report.summary = _summary(report)
    return report


# ------------------------------------------------------------------------------------------ spectroscopy
def spectroscopy_record(run: RunRecords) -> dict[str, Any] | None:
    """The run's ``spectroscopy`` event (its frequency response), None when the phase did not run."""
    records = run.of("spectroscopy")
    return records[-1] if records else None


@dataclass(frozen=True)
class FrequencyTruth:
    """The simulated object's complex stiffness (the mock world's truth) across the measured frequencies.

    Attributes
    ----------
    object_name : str
        The catalogue object the simulated camera filmed and the mock squeezed.
    frequency_hz : ndarray, shape (m,)
        Hz, log spaced over the measured band.
    stiffness : ndarray of complex, shape (m,)
        ``ObjectSpec.complex_stiffness`` at the measured mean compression, N/mm.
    through_fingers : ndarray of complex, shape (m,), or None
        The same in series with the mock gripper's finger compliance (what the
        gripper's own position sensor sees), N/mm; None with rigid fingers.
    finger_stiffness_n_per_mm : float or None
    compression_mm : float
        Mean compression the truth is taken at, mm.
    """

    object_name: str
    frequency_hz: Any
    stiffness: Any
    through_fingers: Any
    finger_stiffness_n_per_mm: float | None
    compression_mm: float

    def at(self, frequency_hz: float, *, through_fingers: bool = False) -> complex:
        """The truth at one frequency (N/mm), the fingers' compliance included or not."""
        from palpate.mocks.catalogue import get_object

        k = get_object(self.object_name).complex_stiffness(frequency_hz, self.compression_mm)
        if through_fingers and self.finger_stiffness_n_per_mm is not None:
            k = 1.0 / (1.0 / k + 1.0 / self.finger_stiffness_n_per_mm)
        return complex(k)


def _simulated_object(run: RunRecords) -> str | None:
    """The catalogue object of a simulated run (synthetic camera, no fill level); None otherwise."""
    camera = ((run.start or {}).get("config") or {}).get("camera") or {}
    section = camera.get(camera.get("source", ""), {})
    if camera.get("source") != "synthetic" or not isinstance(section, dict) or not section.get("object"):
        return None
    if section.get("fill") is not None:  # the truth is the empty object's (ObjectSpec.complex_stiffness)
        return None
    return str(section["object"])


def frequency_truth(run: RunRecords, record: dict[str, Any] | None = None) -> FrequencyTruth | None:
    """The simulated object's truth for the run's frequency response; None for a real object (or no response).

    The object is the one the start record's ``camera.synthetic`` names (the
    mock world is made from it); its complex stiffness is taken at the
    steps' mean measured compression (the tangent of a nonlinear spring),
    and, when the rig's gripper is the mock with compliant fingers
    (``actuator.mock.jaw_stiffness_n_per_mm``), also in series with them.
    """
    import numpy as np

    record = spectroscopy_record(run) if record is None else record
    name = _simulated_object(run)
    points = (record or {}).get("points") or []
    if name is None or not points:
        return None
    from palpate.errors import UserError
    from palpate.mocks.catalogue import get_object

    try:
        spec = get_object(name)
    except UserError:
        return None
    frequencies = [float(p["frequency_hz"]) for p in points if _num(p.get("frequency_hz"))]
    compressions = [_num(s.get("mean_compression_mm")) for s in record.get("steps") or []]
    compressions = [c for c in compressions if c is not None and c > 0]
    x0 = float(np.mean(compressions)) if compressions else 1.0
    grid = np.geomspace(min(frequencies) / 1.5, max(frequencies) * 1.5, TRUTH_POINTS)
    stiffness = np.array([spec.complex_stiffness(float(f), x0) for f in grid])
    actuator = ((run.start or {}).get("config") or {}).get("actuator") or {}
    fingers = _num((actuator.get("mock") or {}).get("jaw_stiffness_n_per_mm")) \
        if actuator.get("driver") == "mock" else None
    through = None if fingers is None else 1.0 / (1.0 / stiffness + 1.0 / fingers)
    return FrequencyTruth(name, grid, stiffness, through, fingers, x0)


def frequency_rows(record: dict[str, Any], truth: FrequencyTruth | None = None) -> tuple[list[str], list[list[str]]]:
    """The frequency response as a table: header and one row per point (``palpate report`` and ``analyze``).

    With a truth, the storage and loss tangent the mock world had at each
    frequency (through the fingers when they are compliant) stand beside the measured ones.
    """
    unit = record.get("effort_unit") or "effort unit"
    header = ["f (Hz)", f"|K| ({unit}/mm)", "phase (deg)", f"storage ({unit}/mm)", f"loss ({unit}/mm)",
              "loss tangent", f"damping ({unit} s/mm)", "|strain| per mm (1/mm)", "strain lag (deg)"]
    if truth is not None:
        header += [f"true storage ({unit}/mm)", "true loss tangent"]
    rows = []
    for p in record.get("points") or []:
        phase = _num(p.get("stiffness_phase_rad"))
        lag = _num(p.get("strain_lag_rad"))
        row = [fmt(p.get("frequency_hz"), 3), fmt(p.get("stiffness_magnitude")), fmt(None if phase is None
                                                                                        else math.degrees(phase), 3),
               fmt(p.get("storage")), fmt(p.get("loss")),
               f"{fmt(p.get('loss_tangent'), 3)} ± {fmt(p.get('loss_tangent_std'), 2)}", fmt(p.get("damping")),
               fmt(p.get("strain_ratio_magnitude")), fmt(None if lag is None else math.degrees(lag), 3)]
        if truth is not None:
            k = truth.at(float(p["frequency_hz"]), through_fingers=truth.finger_stiffness_n_per_mm is not None)
            row += [fmt(k.real), fmt(k.imag / k.real if k.real else None, 3)]
        rows.append(row)
    return header, rows

"""Figures of one probe for its report, as PNG bytes: the probe's curves, the stiffness fit, the grip check,
E / SNR / nu per window, the frequency response of the spectroscopy phase.

Drawn with matplotlib's object API (no pyplot state), extra ``figures``.
Each function returns None when the run has nothing to draw (no trace, no
grip check...); the page says so instead of showing an empty plot.
"""

from __future__ import annotations

import io
import math

import numpy as np

from pathlib import Path

from palpate.atomic import atomic_write_bytes
from palpate.drivers import require_extra
from palpate.policy.cli.report_run import FrequencyTruth, RunReport, frequency_truth, spectroscopy_record
from palpate.policy.loop.records import RunRecords, read_run

__all__ = ["probe_curves_png", "stiffness_png", "grip_check_png", "windows_png", "frequency_response_png",
           "write_frequency_response_png", "FREQUENCY_RESPONSE_PNG", "DPI"]

#: the frequency-response figure's file name in a run folder (``palpate probe`` writes it)
FREQUENCY_RESPONSE_PNG = "frequency_response.png"

#: resolution of the embedded figures: sharp on a laptop screen, ~50-100 kB a figure
DPI = 90
_PHASE_COLOURS = {"approach": "0.85", "reference": "#cfe3f5", "window": "#fde7c8", "grip_check": "#e3d4f0",
                  "spectroscopy_step": "#d5efd5", "spectroscopy": "#eef7ee"}


def _figure(width_in: float, height_in: float, rows: int = 1, cols: int = 1, **kwargs):
    require_extra("matplotlib", "figures", "report figures")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False, **kwargs)
    return fig, axes


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def _traces(report: RunReport):
    """(phase, trace) of every readable phase that has rows."""
    return [(p, p.recording.trace) for p in report.phases if p.recording is not None and len(p.recording.trace)]


def _joined(columns: list[np.ndarray]) -> np.ndarray:
    """Arrays end to end with a NaN between them (one line per series, broken between phases)."""
    parts = []
    for column in columns:
        parts += [column, np.array([np.nan])]
    return np.concatenate(parts) if parts else np.zeros(0)


def probe_curves_png(report: RunReport, events: tuple[str, ...] | None = None, title: str | None = None) -> bytes | None:
    """Commanded and measured opening, and effort, against time (phases shaded and named).

    Parameters
    ----------
    report : RunReport
    events : tuple of str, optional
        Only the phases of these events (e.g. ``("reference", "window")`` for a close-up); default all.
    title : str, optional
    """
    traces = [(p, t) for p, t in _traces(report) if events is None or p.event in events]
    if not traces:
        return None
    t0 = min(float(np.nanmin(t.t_s)) for _, t in traces if np.isfinite(t.t_s).any()) if any(
        np.isfinite(t.t_s).any() for _, t in traces) else 0.0
    fig, axes = _figure(10, 5.2, 2, 1, sharex=True)
    opening, effort = axes[0, 0], axes[1, 0]
    t_cmd = _joined([t.t_s - t0 for _, t in traces])
    t_meas = _joined([t.state_t_s - t0 for _, t in traces])
    opening.plot(t_cmd, _joined([t.commanded_mm for _, t in traces]), color="C0", lw=0.9, ls="--", label="commanded")
    opening.plot(t_meas, _joined([t.opening_mm for _, t in traces]), color="C1", lw=1.0, label="measured")
    effort.plot(t_meas, _joined([t.effort for _, t in traces]), color="C3", lw=1.0, label="measured")
    spans = []
    for phase, trace in traces:
        times = np.concatenate([trace.t_s, trace.state_t_s]) - t0
        times = times[np.isfinite(times)]
        if times.size:
            spans.append((phase, float(times.min()), float(times.max())))
    total = max((b for _, _, b in spans), default=1.0) - min((a for _, a, _ in spans), default=0.0)
    for phase, a, b in spans:
        for ax in (opening, effort):
            ax.axvspan(a, b, color=_PHASE_COLOURS.get(phase.event, "0.9"), alpha=0.6, lw=0)
        label = (phase.name.replace("window_", "w").replace("grip_check", "grip").replace("reference", "ref")
                 .replace("spectroscopy_moves", "preload").replace("spectroscopy_", "s"))
        if phase.event == "spectroscopy":  # the moves span the whole phase: its shade is the steps' background
            continue
        narrow = (b - a) < 0.06 * max(total, 1e-9)  # a short phase's name stands upright so names do not overlap
        opening.text(0.5 * (a + b), 1.01, label, transform=opening.get_xaxis_transform(), ha="center", va="bottom",
                     fontsize=7, rotation=90 if narrow else 0)
    if report.contact_mm is not None:
        opening.axhline(report.contact_mm, color="0.4", lw=0.7, ls=":", label=f"contact {report.contact_mm:.2f} mm")
    opening.set_ylabel("opening (mm)")
    opening.legend(loc="lower left", fontsize=8)
    effort.set_ylabel(f"effort ({report.effort_unit})")
    effort.set_xlabel("time (s, rig clock)")
    spectro = any(p.event.startswith("spectroscopy") for p, _ in traces)
    fig.suptitle(title or "The whole probe: approach, reference, windows, "
                 + ("spectroscopy (s), " if spectro else "") + "grip check (shaded)", fontsize=10)
    return _png(fig)


def stiffness_png(report: RunReport) -> bytes | None:
    """Effort against measured opening in the windows, with the stiffness line the run reports."""
    windows = [p for p in report.phases if p.event == "window" and p.recording is not None and len(p.recording.trace)]
    fit, contact = report.stiffness, report.contact_mm
    if not windows:
        return None
    fig, axes = _figure(7, 4.4)
    ax = axes[0, 0]
    for k, phase in enumerate(windows):
        trace = phase.recording.trace
        ax.plot(trace.opening_mm, trace.effort, ".", ms=3, color=f"C{k % 10}", alpha=0.7, label=phase.name)
    if fit and contact is not None and _finite(fit.get("stiffness")) and _finite(fit.get("offset")):
        depth = float(fit.get("compression_range_mm") or 0.0)
        deepest = max((contact - float(np.nanmin(p.recording.trace.opening_mm)) for p in windows
                       if np.isfinite(p.recording.trace.opening_mm).any()), default=depth)
        compression = np.linspace(0.0, max(depth, deepest, 1e-3), 50)
        ax.plot(contact - compression, fit["stiffness"] * compression + fit["offset"], color="k", lw=1.5,
                label=f"fit: {fit['stiffness']:.4g} {fit.get('unit', '')} (r² {fit.get('r2', math.nan) or math.nan:.3f})")
    if contact is not None:
        ax.axvline(contact, color="0.4", lw=0.7, ls=":", label="contact")
    ax.invert_xaxis()  # closing runs to the right: compression grows left to right
    ax.set_xlabel("measured opening (mm; closing to the right)")
    ax.set_ylabel(f"effort ({report.effort_unit})")
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title("Effort against opening in the windows, and the stiffness fit", fontsize=10)
    return _png(fig)


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def grip_check_png(report: RunReport) -> bytes | None:
    """The grip check's presses (peak and rest effort against closing past contact) and its trace."""
    check = report.grip_check
    if check is None:
        return None
    closing = np.asarray([np.nan if v is None else v for v in check.get("closing_mm") or []], float)
    peak = np.asarray([np.nan if v is None else v for v in check.get("peak_effort") or []], float)
    rest = np.asarray([np.nan if v is None else v for v in check.get("rest_effort") or []], float)
    fig, axes = _figure(10, 4, 1, 2)
    left, right = axes[0, 0], axes[0, 1]
    if closing.size:
        left.plot(closing, peak, "o-", color="C3", ms=4, label="peak effort of the press")
        left.plot(closing[: rest.size], rest[: closing.size], "s", color="C2", ms=3, label="rest effort after it")
    proof = check.get("proof_effort")
    if _finite(proof):
        left.axhline(proof, color="k", ls="--", lw=1, label=f"proof effort {proof:.3g} {report.effort_unit}")
    safe = check.get("safe_closing_mm")
    if _finite(safe) and safe > 0:
        left.axvline(safe, color="C2", ls=":", lw=1, label=f"safe closing {safe:.3g} mm")
    if check.get("damage_kind"):
        left.plot(closing[-1:], peak[-1:], "X", color="k", ms=10, label=f"damage: {check['damage_kind']}")
    left.set_xlabel("closing past contact (mm)")
    left.set_ylabel(f"effort ({report.effort_unit})")
    left.legend(fontsize=7)
    left.set_title(f"presses (ended by {check.get('ended_by')})", fontsize=9)
    phase = report.phase("grip_check")
    if phase is not None and phase.recording is not None and len(phase.recording.trace):
        trace = phase.recording.trace
        t = trace.state_t_s - float(np.nanmin(trace.t_s))
        right.plot(t, trace.opening_mm, color="C1", lw=1, label="measured opening")
        right.plot(trace.t_s - float(np.nanmin(trace.t_s)), trace.commanded_mm, color="C0", lw=0.8, ls="--",
                   label="commanded opening")
        right.set_ylabel("opening (mm)")
        twin = right.twinx()
        twin.plot(t, trace.effort, color="C3", lw=0.8, label="effort")
        twin.set_ylabel(f"effort ({report.effort_unit})")
        right.legend(fontsize=7, loc="lower left")
        right.set_xlabel("time from the check's start (s)")
        right.set_title("trace", fontsize=9)
    else:
        right.set_axis_off()
        right.text(0.5, 0.5, "no trace recorded", ha="center", va="center", transform=right.transAxes)
    fig.suptitle("Grip check: pressing deeper until the proof effort, the closing limit or damage", fontsize=10)
    return _png(fig)


def windows_png(report: RunReport) -> bytes | None:
    """E, SNR and nu of every analysis of every window (by gain), with the ramp's thresholds."""
    trials = report.trials
    if not trials:
        return None
    x = np.arange(len(trials))
    labels = [f"w{t.window}\nG={t.gain:g}" for t in trials]
    fig, axes = _figure(max(6.0, 0.55 * len(trials) + 2), 6.6, 3, 1, sharex=True)
    energy_ax, snr_ax, nu_ax = axes[:, 0]
    final = np.array([t.final for t in trials])

    def series(values, ax, name, threshold=None, log=True):
        y = np.array([np.nan if v is None else v for v in values], float)
        ax.plot(x, y, "-", color="0.7", lw=0.8)
        ax.plot(x[~final], y[~final], "o", color="C0", ms=4, label="raised G after this analysis")
        ax.plot(x[final], y[final], "o", color="C1", ms=6, label="the window's result")
        if threshold is not None:
            ax.axhline(threshold, color="C3", ls="--", lw=1, label=f"threshold {threshold:g}")
        if log and np.any(y > 0):
            ax.set_yscale("log")
        ax.set_ylabel(name)

    th = report.thresholds
    series([t.energy for t in trials], energy_ax, "E (px²/frame²)", th.get("energy_threshold"))
    series([t.snr for t in trials], snr_ax, "SNR", th.get("snr_threshold"))
    series([t.nu for t in trials], nu_ax, "ν", None, log=False)
    nu_ax.set_ylim(0, 1)
    energy_ax.legend(fontsize=7, loc="best")
    nu_ax.set_xticks(x, labels, fontsize=7)
    null = th.get("null_ratio")
    fig.suptitle("Per window and gain: E, SNR and ν" + (f" (E must also exceed {null:g}× the still reference's)"
                                                      if null else ""), fontsize=10)
    return _png(fig)


def _column(points: list[dict], key: str) -> np.ndarray:
    return np.array([np.nan if p.get(key) is None else float(p[key]) for p in points], float)


def frequency_response_png(run: RunRecords, *, truth: FrequencyTruth | None = None) -> bytes | None:
    """Magnitude and phase of the complex stiffness (and of the visible strain) against frequency.

    Log frequency axis; the measured points with their standard deviations,
    and, for a simulated object, the mock world's truth (the object alone,
    and through the mock's compliant fingers when they are: what the
    gripper's position sensor sees).  The phase panel marks the loss
    tangent above which the decision calls an object damped.  None when the
    run has no spectroscopy record with points.

    Parameters
    ----------
    run : RunRecords
    truth : FrequencyTruth, optional
        Default: :func:`~palpate.policy.cli.report_run.frequency_truth` of the run.
    """
    from palpate.policy.loop.decision import DAMPED_LOSS_TANGENT

    record = spectroscopy_record(run)
    points = [p for p in (record or {}).get("points") or [] if p.get("frequency_hz")]
    if not points:
        return None
    truth = frequency_truth(run, record) if truth is None else truth
    unit = record.get("effort_unit") or "effort unit"
    f = _column(points, "frequency_hz")
    fig, axes = _figure(8, 6.2, 2, 1, sharex=True)
    mag, phase = axes[0, 0], axes[1, 0]
    mag.errorbar(f, _column(points, "stiffness_magnitude"), yerr=_column(points, "stiffness_std"), fmt="o",
                 color="C0", ms=6, capsize=3, label="|K*| measured (effort / measured compression)")
    phase.plot(f, np.degrees(_column(points, "stiffness_phase_rad")), "o", color="C0", ms=6,
               label="phase of K* (effort ahead of compression)")
    if truth is not None:
        ft = np.asarray(truth.frequency_hz, float)
        k = np.asarray(truth.stiffness, complex)
        mag.plot(ft, np.abs(k), "-", color="k", lw=1.2, label=f"truth: {truth.object_name} alone")
        phase.plot(ft, np.degrees(np.angle(k)), "-", color="k", lw=1.2, label=f"truth: {truth.object_name} alone")
        if truth.through_fingers is not None:
            kf = np.asarray(truth.through_fingers, complex)
            seen = f"truth through the fingers ({truth.finger_stiffness_n_per_mm:g} N/mm in series)"
            mag.plot(ft, np.abs(kf), "--", color="0.35", lw=1.2, label=seen)
            phase.plot(ft, np.degrees(np.angle(kf)), "--", color="0.35", lw=1.2, label=seen)
    strain = _column(points, "strain_ratio_magnitude")
    handles = []
    if np.isfinite(strain).any():
        twin = mag.twinx()
        handles = twin.plot(f, strain, "s", color="C2", ms=5, label="|visible strain| per mm of commanded squeeze")
        twin.set_ylabel("visible strain per mm (1/mm)", color="C2")
        twin.tick_params(axis="y", colors="C2")
        lag = _column(points, "strain_lag_rad")
        phase.plot(f, np.degrees(lag), "s", color="C2", ms=5,
                   label="visible strain's lag behind the commanded squeeze (the gripper's own lag included)")
    damped = math.degrees(math.atan(DAMPED_LOSS_TANGENT))
    phase.axhline(damped, color="C3", ls=":", lw=1,
                  label=f"damped above: loss tangent {DAMPED_LOSS_TANGENT:g} ({damped:.1f}°)")
    from matplotlib.ticker import FuncFormatter

    mag.set_xscale("log")
    plain = FuncFormatter(lambda value, _pos: f"{value:g}")
    phase.xaxis.set_major_formatter(plain)
    phase.xaxis.set_minor_formatter(plain)
    phase.tick_params(axis="x", which="minor", labelsize=7)
    mag.set_ylabel(f"|K*| ({unit}/mm)")
    own, labels = mag.get_legend_handles_labels()
    mag.legend(own + handles, labels + [h.get_label() for h in handles], fontsize=7, loc="center right")
    phase.set_ylabel("phase (degrees)")
    phase.set_xlabel("frequency (Hz, log)")
    phase.legend(fontsize=7, loc="best")
    median = record.get("loss_tangent")
    obj = f"{truth.object_name} (simulated)" if truth is not None else "the object"
    fig.suptitle(f"Frequency response of {obj}: complex stiffness"
                 + (f", median loss tangent {median:.3g}" if isinstance(median, (int, float)) else ""), fontsize=10)
    return _png(fig)


def write_frequency_response_png(run_dir: str | Path, out_dir: str | Path | None = None) -> Path | None:
    """Write :data:`FREQUENCY_RESPONSE_PNG` of a run folder (into ``out_dir``, default the run folder).

    Returns
    -------
    Path or None
        The file written; None when the run has no frequency response.
    """
    png = frequency_response_png(read_run(run_dir))
    if png is None:
        return None
    path = Path(out_dir if out_dir is not None else run_dir) / FREQUENCY_RESPONSE_PNG
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, lambda fh: fh.write(png))
    return path

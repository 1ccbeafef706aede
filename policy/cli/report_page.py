"""``palpate report``'s page: one self-contained HTML file for a run or a clip.

Self-contained: the figures are PNG data URIs, the style sheet and the few
lines of script that play the magnified clip are inline, and nothing is
fetched (no fonts, scripts or images from elsewhere), so the file can be
mailed, archived with the run, or opened offline.

A run's page: the summary (object, status, decision, nu, stiffness, the rig
and its units), the probe's curves, effort against opening with the
stiffness fit, the grip check, E / SNR / nu per window with the ramp's
thresholds, the frequency response of the spectroscopy phase (when the run
had one: magnitude and phase against frequency, a simulated object's
truth beside it, and its table), Figs 5-9 of the analysed window (the last one the ramp
accepted, re-analysed from its recording as the loop did, see
:mod:`palpate.policy.cli.report_replay`) and its magnified clip.  A run
killed halfway gets the same page as far as its records go, headed by what
is missing.  A clip's page: its analysis, Figs 5-9 and the magnified clip.
"""

from __future__ import annotations

import base64
import html
import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from palpate import __version__
from palpate.atomic import atomic_write_text
from palpate.errors import UserError
from palpate.perception.errors import InputError
from palpate.perception.pipeline import AnalysisResult, analyze_video
from palpate.policy.cli import report_figures as figures
from palpate.policy.cli.report_clip import ClipFrames, magnified_clip
from palpate.policy.cli.report_replay import (
    ReplayRow,
    ReplayPlan,
    analyse_recorded_window,
    recorded_gain,
    replay_settings,
    settings_with,
    window_records,
)
from palpate.policy.cli.report_run import (
    RunReport,
    fmt,
    frequency_rows,
    frequency_truth,
    gather_run,
    spectroscopy_record,
)
from palpate.policy.loop.records import RECORDS_FILE, RunRecords, read_run
from palpate.sensing.clip_meta import ClipMeta, find_clip_meta, is_clip_meta

__all__ = ["write_report", "run_page", "clip_page", "is_run_folder", "default_page_path", "analysed_window",
           "analysed_windows"]

log = logging.getLogger(__name__)

#: the video a clip folder holds (``palpate simulate`` writes ``video.mkv``)
CLIP_VIDEO_NAMES = ("video.mkv", "video.avi", "video.mp4")
#: name of the page written into a run or clip folder when no --out is given
PAGE_NAME = "report.html"

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:0 auto;max-width:1100px;padding:1em 2em;
color:#222;line-height:1.4}
h1{font-size:1.5em;margin-bottom:.2em}h2{border-bottom:1px solid #ccc;margin-top:1.8em;font-size:1.2em}
table{border-collapse:collapse;margin:.5em 0;font-size:.92em}td,th{border:1px solid #ddd;padding:.25em .6em;
text-align:left;vertical-align:top}th{background:#f4f4f4}td.num{text-align:right;font-variant-numeric:tabular-nums}
.warn{background:#fff3cd;border:1px solid #e0c36a;padding:.6em 1em;margin:.8em 0}
.warn.bad{background:#fde2e1;border-color:#e08a84}
img.fig{max-width:100%;height:auto;display:block;margin:.5em 0}
.clip{display:inline-block;cursor:pointer;border:1px solid #999;background:#000;line-height:0}
.clip img{image-rendering:pixelated;width:var(--w);height:auto}
.clip img[hidden]{display:none}
.note{color:#555;font-size:.9em}nav a{margin-right:1em}
"""

_CLIP_JS = """
"use strict";
for (const clip of document.querySelectorAll(".clip")) {
  const frames = [...clip.querySelectorAll("img")];
  let k = 0, timer = null;
  const show = (i) => { frames[k].hidden = true; k = i; frames[k].hidden = false; clip.dataset.frame = String(k); };
  const play = () => { timer = setInterval(() => show((k + 1) % frames.length), Number(clip.dataset.interval)); };
  frames.forEach((f, i) => { f.hidden = i !== 0; });
  clip.dataset.frame = "0";
  clip.addEventListener("click", () => { if (timer === null) { play(); } else { clearInterval(timer); timer = null; } });
  play();
}
"""


# ------------------------------------------------------------------------------------------ html pieces
def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _figure(png: bytes | None, alt: str, missing: str) -> str:
    if png is None:
        return f'<p class="note">{_e(missing)}</p>'
    return f'<img class="fig" alt="{_e(alt)}" src="{_data_uri(png)}">'


def _table(rows: Sequence[tuple[str, str]]) -> str:
    body = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _grid(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(
        f'<td class="num">{_e(v)}</td>' if isinstance(v, (int, float)) or _looks_numeric(v) else f"<td>{_e(v)}</td>"
        for v in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _looks_numeric(value: Any) -> bool:
    try:
        float(str(value))
    except ValueError:
        return str(value) == "-"
    return True


def _section(anchor: str, title: str, body: str) -> str:
    return f'<section id="{_e(anchor)}"><h2>{_e(title)}</h2>{body}</section>'


def _clip_html(clip: ClipFrames | None, why_not: str) -> str:
    if clip is None:
        return f'<p class="note">{_e(why_not)}</p>'
    width, height = clip.size
    shown = max(width, min(2 * width, 800))  # small frames are shown enlarged (pixelated, not blurred)
    imgs = "".join(f'<img alt="clip frame {k}" width="{width}" height="{height}"{" hidden" if k else ""} '
                   f'src="{_data_uri(png)}">' for k, png in enumerate(clip.png))  # without script: frame 0 stays
    return (f'<div class="clip" style="--w:{shown}px" data-interval="{clip.interval_ms:.1f}" '
            f'data-frames="{len(clip.png)}" title="click to pause or play">{imgs}</div>'
            f'<p class="note">Left: the recorded frames. Right: the same frames after the matched filter at '
            f'G = {clip.gain:g} (the periodic motion at the stimulus harmonics amplified), on one grey scale. '
            f'{len(clip.png)} frames, {1000.0 / clip.interval_ms:.3g} frames/s; click to pause. Lossless PNG '
            f'frames played by a few lines of script: every browser decodes them, and no codec blurs the '
            f'sub-pixel motion.</p>')


def _page(title: str, warnings: Sequence[str], sections: Sequence[tuple[str, str, str]]) -> str:
    nav = "".join(f'<a href="#{_e(a)}">{_e(t)}</a>' for a, t, _ in sections)
    warn = "".join(f'<div class="warn bad"><strong>Incomplete:</strong> {_e(w)}</div>' for w in warnings)
    body = "".join(_section(a, t, b) for a, t, b in sections)
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f'<meta name="generator" content="palpate {_e(__version__)}"><title>{_e(title)}</title>'
            f'<style>{_CSS}</style></head><body><h1>{_e(title)}</h1>{warn}<nav>{nav}</nav>{body}'
            f'<p class="note">Written by palpate {_e(__version__)}. Self-contained: figures and clip frames are '
            f'embedded; nothing is fetched.</p><script>{_CLIP_JS}</script></body></html>\n')


def _analysis_rows(result: AnalysisResult, period_source: str | None = None) -> list[tuple[str, str]]:
    s = result.summary()
    rows = [("periodic", "yes" if s["periodic"] else "no (ν not reported)"),
            ("ν (cycle-averaged)", fmt(s["nu"], 4)), ("ν per frame (paper, eq. 7)", fmt(s["nu_per_frame"], 4)),
            ("E (px²/frame²)", fmt(s["energy_px2_per_frame2"])), ("E / G²", fmt(s["energy_per_unit_gain2"])),
            ("SNR", fmt(s["snr"])),
            ("|V| (px/frame), amplified and / G", f"{fmt(s['abs_flow_px_per_frame'])}, "
                                                 f"{fmt(s['abs_flow_per_unit_gain_px_per_frame'])}"),
            ("normalized (cycle-averaged)", ", ".join(f"{k} {fmt(v, 3)}"
                                                      for k, v in s["normalized_cycle_averaged"].items())),
            ("p (x, y px), a", f"({fmt(s['center_xy'][0])}, {fmt(s['center_xy'][1])}), "
                               f"({fmt(s['axis_xy'][0], 3)}, {fmt(s['axis_xy'][1], 3)}) ({s['axis_source']})"),
            ("ROI (x, y, w, h px)", ", ".join(str(v) for v in s["roi_xywh"])),
            ("period (frames)", fmt(s["period_frames"]) + (f" ({period_source})" if period_source else "")),
            ("gain G", fmt(s["gain"])), ("frames used", str(s["frames_used"])),
            ("estimator, flow", f"{s['estimator']}, {s['flow_method']} (analysis scale {fmt(s['analysis_scale'])})")]
    if s["note"]:
        rows.append(("note", s["note"]))
    return rows


def _figs_5_9(result: AnalysisResult, settings_filter: Any) -> str:
    from palpate.policy.cli.figures_analysis import render_analysis_figures

    return "".join(_figure(png, f"{name}", "") for name, png in render_analysis_figures(result, settings_filter))


# ------------------------------------------------------------------------------------------ a run
def analysed_windows(run: RunRecords) -> list[dict[str, Any]]:
    """Window records in the order Figs 5-9 prefer them: accepted by the ramp, then analysed, then any; latest first."""
    records = window_records(run)
    accepted = [r for r in records if (r.get("trials") or [{}])[-1].get("action") == "enough"]
    analysed = [r for r in records if r.get("trials") and r not in accepted]
    rest = [r for r in records if r not in accepted and r not in analysed]
    return accepted[::-1] + analysed[::-1] + rest[::-1]


def analysed_window(run: RunRecords) -> dict[str, Any] | None:
    """The window record Figs 5-9 show when its recording reads: the last the ramp accepted, else the last
    analysed, else the last."""
    preferred = analysed_windows(run)
    return preferred[0] if preferred else None


def _windows_table(report: RunReport) -> str:
    rows = [(t.window, fmt(t.amplitude_mm, 3), fmt(t.gain), fmt(t.energy), fmt(t.snr), fmt(t.nu, 3),
             t.action, t.reason)
            for t in report.trials]
    return _grid(("window", "A (mm)", "G", "E (px²/frame²)", "SNR", "ν", "ramp", "why"), rows)


def _replay_section(rows: Sequence[ReplayRow], chosen: ReplayPlan) -> str:
    def num(n, attr, digits=4):
        return fmt(getattr(n, attr), digits) if n is not None else "-"

    table = _grid(("window", "G recorded", "G now", "E recorded", "E now", "SNR recorded", "SNR now",
                   "ν recorded", "ν now", "problem"),
                  [(r.index, fmt(r.recorded_gain), fmt(r.gain), num(r.recorded, "energy"), num(r.new, "energy"),
                    num(r.recorded, "snr"), num(r.new, "snr"), num(r.recorded, "nu", 3), num(r.new, "nu", 3),
                    r.problem or "") for r in rows])
    given = ", ".join(chosen.overrides) or "none (the recorded settings)"
    return (f"<p>Every recorded window re-analysed with the overrides <code>{_e(given)}</code> "
            f"(estimator {_e(chosen.analysis.estimator)}, flow {_e(chosen.analysis.flow)}); "
            f"Figs 5-9 and the clip above use the same settings.</p>{table}")


def run_page(run: RunRecords | str | Path, *, overrides: Sequence[str] = (),
             replay: Sequence[ReplayRow] | None = None) -> str:
    """The HTML page of a run folder.

    Parameters
    ----------
    run : RunRecords or path
    overrides : sequence of str
        ``KEY=VALUE`` analysis settings for Figs 5-9 and the clip (see
        :mod:`palpate.policy.cli.report_replay`); none: the recorded ones.
    replay : sequence of ReplayRow, optional
        Replayed numbers to show beside the recorded ones (``palpate replay --report``).

    Raises
    ------
    UserError
        Not a run folder, or a bad override.
    """
    run = run if isinstance(run, RunRecords) else read_run(run)
    chosen = replay_settings(run, overrides)
    report = gather_run(run)
    sections = [("summary", "Summary", _table(report.summary))]
    close_up = figures.probe_curves_png(report, ("reference", "window"),
                                        "Close-up: the still reference and the squeeze windows")
    sections.append(("probe", "Probe curves", _figure(figures.probe_curves_png(report), "probe curves",
                                                      "No trace was recorded.")
                     + ("" if close_up is None else _figure(close_up, "probe curves of the windows", ""))))
    sections.append(("stiffness", "Effort against opening, stiffness", _figure(
        figures.stiffness_png(report), "effort against opening with the stiffness fit",
        "No window trace to fit (the run ended before its first window).")))
    grip = report.grip_check
    grip_text = "" if grip is None else _table([
        ("ended by", str(grip.get("ended_by"))), ("proof effort", f"{fmt(grip.get('proof_effort'))} "
                                                                  f"{report.effort_unit}"),
        ("presses", str(len(grip.get("closing_mm") or []))),
        ("safe closing past contact", f"{fmt(grip.get('safe_closing_mm'))} mm"),
        ("damage", str(grip.get("damage_reason") or "none seen"))])
    sections.append(("grip-check", "Grip check", grip_text + _figure(
        figures.grip_check_png(report), "grip check", "No grip check was made in this run.")))
    th = report.thresholds
    sections.append(("windows", "E, SNR and ν per window", _figure(
        figures.windows_png(report), "E, SNR and nu per window", "No window was analysed.")
        + f'<p class="note">The ramp accepts a window when E ≥ {fmt(th.get("energy_threshold"))} px²/frame², '
          f'SNR ≥ {fmt(th.get("snr_threshold"))}, the motion is periodic and E is at least '
          f'{fmt(th.get("null_ratio"))}× the still reference\'s at the same G.</p>' + _windows_table(report)))
    spectro = spectroscopy_record(run)
    if spectro is not None:
        sections.append(("frequency-response", "Frequency response (spectroscopy)", _frequency_section(run, spectro)))
    analysis_html, clip_html = _analysed_sections(run, chosen)
    sections.append(("analysis", "Figs 5-9 of the analysed window", analysis_html))
    sections.append(("clip", "Magnified clip", clip_html))
    if replay is not None:
        sections.append(("replay", "Replay", _replay_section(replay, chosen)))
    files = sorted(p.name for p in run.path.iterdir() if p.is_file())
    sections.append(("files", "Records and files", _table([
        ("records", f"{RECORDS_FILE}: start {'yes' if run.start else 'no'}, {len(run.events)} events, stop "
                    f"{'yes' if run.stop else 'no'}{', last line torn' if run.torn else ''}"),
        ("files", ", ".join(files))])))
    return _page(f"palpate report: {run.path.name}", report.warnings, sections)


def _frequency_section(run: RunRecords, record: dict[str, Any]) -> str:
    """The spectroscopy phase: its figure, its table and each step's problem."""
    truth = frequency_truth(run, record)
    header, rows = frequency_rows(record, truth)
    steps = record.get("steps") or []
    problems = "".join(f'<p class="note">Period {fmt(s.get("period_s"), 3)} s: {_e(s["problem"])}</p>'
                       for s in steps if s.get("problem"))
    if not record.get("points"):
        about = ""
    elif truth is None:
        about = "No truth is drawn: the object is not a simulated catalogue object (or is a filled container)."
    else:
        about = (f"Truth: the mock world's {_e(truth.object_name)} at its mean compression "
                 f"{fmt(truth.compression_mm, 3)} mm"
                 + ("" if truth.finger_stiffness_n_per_mm is None else
                    f", alone and through the mock's {fmt(truth.finger_stiffness_n_per_mm)} N/mm fingers (what the "
                    "gripper's position sensor measures; the table's truth columns are the latter)") + ".")
    intro = (f'<p>After "enough": {len(steps)} period{"" if len(steps) == 1 else "s"} of '
             f'{_e(record.get("cycles"))} cycles each, squeezing '
             f'{fmt(record.get("amplitude_fraction"), 3)} × the accepted window\'s amplitude below a preload of '
             f'{fmt(record.get("preload_mm"), 3)} mm past contact; effort against measured compression by a '
             f'lock-in at each frequency (the first cycle left out). {about}</p>')
    figure = _figure(figures.frequency_response_png(run, truth=truth), "frequency response: magnitude and phase",
                     "No frequency was measured (see the notes below).")
    if not record.get("complete", True):
        intro += '<div class="warn">The phase was cut short: only the steps recorded before the stop.</div>'
    return intro + figure + _grid(header, rows) + problems


def _analysed_sections(run: RunRecords, chosen: ReplayPlan) -> tuple[str, str]:
    candidates = analysed_windows(run)
    if not candidates:
        why = "No window was recorded, so there is nothing to analyse."
        return f'<p class="note">{why}</p>', f'<p class="note">{why}</p>'
    failures = []
    for record in candidates:  # the preferred window, else the next one whose recording can be analysed
        try:
            analysis = analyse_recorded_window(run, record, chosen.analysis, gain=chosen.gain)
            break
        except (UserError, InputError) as exc:
            failures.append(f"{record['file']} could not be analysed: {exc}")
    else:
        why = "; ".join(failures)
        return f'<p class="note">{_e(why)}</p>', f'<p class="note">{_e(why)}</p>'
    own = recorded_gain(run, record)
    skipped = "".join(f'<p class="note">{_e(f)}</p>' for f in failures)
    intro = (f"{skipped}<p>Window {_e(record.get('index'))} ({_e(record['file'])}, A = "
             f"{fmt(record.get('amplitude_mm'), 3)} mm), re-analysed from its recording at G = "
             f"{fmt(analysis.result.gain)}{'' if chosen.gain is None else f' (recorded at G = {fmt(own)})'} with "
             f"{'the recorded settings' if not chosen.overrides else _e(', '.join(chosen.overrides))}; period from "
             f"the {_e(analysis.period_source)}.</p>")
    body = intro + _table(_analysis_rows(analysis.result)) + _figs_5_9(analysis.result, chosen.analysis.filter)
    fps = _recording_fps(analysis.result, record)
    return body, _clip_html(magnified_clip(analysis.result, fps, chosen.analysis.filter), "")


def _recording_fps(result: AnalysisResult, record: dict[str, Any]) -> float | None:
    period_s, frames = record.get("period_s"), result.period_frames
    if period_s and frames and math.isfinite(frames):
        return frames / float(period_s)
    return None


# ------------------------------------------------------------------------------------------ a clip
def _clip_source(path: Path) -> tuple[Path, ClipMeta | None, Path | None]:
    """The video of a clip (a video file, its metadata file, or a folder holding one clip) and its metadata."""
    candidates = [path]
    if path.is_dir():
        candidates = sorted(p for p in path.iterdir() if p.is_file() and is_clip_meta(p))
        candidates += [path / n for n in CLIP_VIDEO_NAMES if (path / n).is_file()]
        if not candidates:
            raise UserError(f"{path}: neither a run folder ({RECORDS_FILE}) nor a clip folder (a clip's "
                            f"metadata .yaml or {', '.join(CLIP_VIDEO_NAMES)})")
    for candidate in candidates:
        found = find_clip_meta(candidate)  # ConfigError: a metadata file that is invalid
        if found is not None:
            meta, meta_path = found
            if candidate == meta_path:  # the metadata file itself: its video is beside it
                if not meta.video:
                    raise UserError(f"{meta_path}: a phase without video (nothing to analyse)")
                return meta_path.parent / meta.video, meta, meta_path
            return candidate, meta, meta_path
    return candidates[0], None, None


def clip_page(clip: str | Path, *, period_frames: float | None = None, frequency_hz: float | None = None,
              fps: float | None = None, overrides: Sequence[str] = ()) -> str:
    """The HTML page of a clip: its analysis, Figs 5-9 and the magnified clip.

    Parameters
    ----------
    clip : str or Path
        A video file, its metadata file (:mod:`palpate.sensing.clip_meta`), or a folder holding one clip
        (``palpate simulate``'s).
    period_frames : float, optional
        Stimulus period, frames; default the metadata's.
    frequency_hz : float, optional
        Stimulus frequency instead, Hz (the period is the frame rate over it).
    fps : float, optional
        Frame rate, Hz; default the metadata's, else the container's.
    overrides : sequence of str
        ``KEY=VALUE`` analysis settings over :data:`~palpate.perception.pipeline.DEFAULT_ANALYSIS`
        (``gain``: G; default the metadata's, else the settings').

    Raises
    ------
    UserError
        No period known, an unreadable video or metadata, a bad override.
    """
    from palpate.sensing.video_file import read_video

    video_path, meta, meta_path = _clip_source(Path(clip))
    chosen = settings_with(None, overrides)
    if fps is None and meta is not None and meta.fps is not None:
        fps = float(meta.fps)
    source = "given"
    if period_frames is None and frequency_hz is None:
        known = None if meta is None else meta.stimulus_period_frames
        if known is None:
            raise UserError(f"{clip}: the stimulus period is unknown: give --period-frames or --frequency-hz "
                            "(no clip metadata with the period beside it)")
        period_frames, source = float(known), f"from {meta_path.name}"
    video, fps = read_video(video_path, fps=fps)
    if meta is not None and meta.analysis_frames is not None:
        video = video[: meta.analysis_frames]
    if period_frames is None:
        period_frames, source = fps / float(frequency_hz), f"{fps:g} fps / {frequency_hz:g} Hz"
    gain = chosen.gain if chosen.gain is not None else (meta.gain if meta is not None and meta.gain else None)
    geometry = {} if meta is None else {
        "center_xy": meta.geometry.center_xy, "axis_xy": meta.geometry.axis_xy, "roi": meta.geometry.roi_xywh}
    phase = None if meta is None else meta.stimulus.phase_rad
    result = analyze_video(video, period_frames, chosen.analysis, gain=gain, stimulus_phase_rad=phase, **geometry)
    rows = [("video", str(video_path)), ("frames", f"{video.shape[0]} of {video.shape[2]}×{video.shape[1]} px"),
            ("frame rate", f"{fmt(fps)} Hz"), ("metadata", str(meta_path) if meta_path else "none"),
            ("settings", ", ".join(overrides) or "DEFAULT_ANALYSIS (the probing loop's preset)")]
    if meta is not None:
        if meta.labels.object:
            rows.insert(1, ("object", f"{meta.labels.object} ({meta.source})"))
        if meta.stimulus.amplitude_mm is not None:
            rows.append(("stimulus", f"A = {fmt(meta.stimulus.amplitude_mm, 3)} mm "
                                     f"({meta.stimulus.amplitude_is or 'as given'}), {meta.stimulus.waveform}"))
        if meta.truth.get("nu_median") is not None:
            rows.append(("truth: ν (median over frames)", fmt(meta.truth["nu_median"], 4)))
    sections = [("summary", "Clip", _table(rows)),
                ("analysis", "Analysis", _table(_analysis_rows(result, source))),
                ("figures", "Figs 5-9", _figs_5_9(result, chosen.analysis.filter)),
                ("clip", "Magnified clip", _clip_html(magnified_clip(result, fps, chosen.analysis.filter), ""))]
    return _page(f"palpate report: {video_path.name}", [], sections)


# ------------------------------------------------------------------------------------------ writing
def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def is_run_folder(path: str | Path) -> bool:
    """Whether ``path`` is a run folder (holds ``records.jsonl``)."""
    return (Path(path) / RECORDS_FILE).is_file()


def default_page_path(source: str | Path) -> Path:
    """Where the page goes without ``--out``: ``report.html`` in a run or clip folder, ``<name>.report.html``
    beside a clip file."""
    source = Path(source)
    return source / PAGE_NAME if source.is_dir() else source.with_name(f"{source.stem}.report.html")


def write_report(source: str | Path, out: str | Path | None = None, *, overrides: Sequence[str] = (),
                 replay: Sequence[ReplayRow] | None = None, period_frames: float | None = None,
                 frequency_hz: float | None = None, fps: float | None = None) -> Path:
    """Write the page of a run folder or a clip; returns its path.

    Parameters
    ----------
    source : str or Path
        A run folder (``records.jsonl``), a video file, or a clip folder.
    out : str or Path, optional
        The page; default :func:`default_page_path`.
    overrides, replay
        See :func:`run_page` (runs) and :func:`clip_page` (clips, ``overrides`` only).
    period_frames, frequency_hz, fps
        A clip's period or stimulus frequency, and frame rate (see :func:`clip_page`); ignored for a run.

    Raises
    ------
    UserError
        A source that is neither, a clip without a known period, a bad override.
    """
    source = Path(source)
    if not source.exists():
        raise UserError(f"{source}: no such run folder or clip")
    if is_run_folder(source):
        text = run_page(source, overrides=overrides, replay=replay)
    else:
        text = clip_page(source, period_frames=period_frames, frequency_hz=frequency_hz, fps=fps,
                         overrides=overrides)
    page = Path(out) if out is not None else default_page_path(source)
    if page.is_dir():
        raise UserError(f"--out {page}: is a folder; give the page's file name")
    if not page.parent.is_dir():
        raise UserError(f"--out {page}: the folder {page.parent} does not exist")
    atomic_write_text(page, text)
    page.chmod(0o666 & ~_umask())  # an ordinary file to share, not the temporary file's private mode
    log.info("report written to %s (%d kB)", page, len(text) // 1024)
    return page

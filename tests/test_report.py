"""``palpate report``: one self-contained page of a run (also of a killed one) or of a clip.

The pages are parsed here, every embedded PNG decoded, and their numbers
compared with the records they come from; ``tests/test_report_browser.py``
opens them in headless Chromium.
"""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
import time
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest

import report_runs
from palpate.policy.cli.main import main
from palpate.policy.cli.report_clip import CLIP_CYCLES, MIN_SHOWN_GAIN
from palpate.policy.cli.report_page import write_report
from palpate.policy.cli.report_run import fmt
from palpate.policy.loop.records import read_run

ROOT = Path(__file__).resolve().parents[1]
RUNNER = ROOT / "tests" / "probe_runner.py"
WAIT_S = 90.0  # a loaded machine takes ~20 s to record a window in a subprocess; the run normally takes ~5 s

#: the sections of a run's page, in order
RUN_SECTIONS = ["Summary", "Probe curves", "Effort against opening, stiffness", "Grip check",
                "E, SNR and ν per window", "Figs 5-9 of the analysed window", "Magnified clip", "Records and files"]


class Page(HTMLParser):
    """The parts of a report page the tests read: headings, images, table rows, warnings, external references."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.headings: list[str] = []
        self.images: list[dict[str, str]] = []
        self.rows: list[list[str]] = []
        self.warnings: list[str] = []
        self.external: list[str] = []
        self.clips: list[dict[str, str]] = []
        self._text: list[str] | None = None
        self._row: list[str] | None = None
        self._tag_stack: list[str] = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for key in ("src", "href"):
            value = a.get(key) or ""
            if value and not value.startswith(("data:", "#")):
                self.external.append(f"{tag} {key}={value[:60]}")
        if tag == "link":
            self.external.append(f"link {a}")
        if tag == "img":
            self.images.append(a)
        elif tag == "div" and "clip" in (a.get("class") or "").split():
            self.clips.append(a)
        elif tag == "tr":
            self._row = []
        elif tag in ("td", "th", "h2") or (tag == "div" and "warn" in (a.get("class") or "")):
            self._text = []
        self._tag_stack.append(tag)

    def handle_endtag(self, tag):
        text = "".join(self._text).strip() if self._text is not None else None
        if tag == "h2" and text is not None:
            self.headings.append(text)
            self._text = None
        elif tag in ("td", "th") and text is not None and self._row is not None:
            self._row.append(text)
            self._text = None
        elif tag == "div" and self._text is not None:
            self.warnings.append(text)
            self._text = None
        elif tag == "tr" and self._row is not None:
            self.rows.append(self._row)
            self._row = None

    def handle_data(self, data):
        if self._text is not None:
            self._text.append(data)

    def row(self, label: str) -> str:
        """The value of the two-cell table row headed ``label``."""
        found = [r[1] for r in self.rows if len(r) == 2 and r[0] == label]
        assert found, f"no row {label!r} in {[r[0] for r in self.rows if r]}"
        return found[0]


def decode_png(src: str) -> np.ndarray:
    """The image of a ``data:image/png;base64,...`` URI (fails the test when it is not a PNG)."""
    prefix = "data:image/png;base64,"
    assert src.startswith(prefix), src[:40]
    data = base64.b64decode(src[len(prefix):], validate=True)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.size > 0
    return image


@pytest.fixture(scope="module")
def mock_run() -> Path:
    return report_runs.mock_run()


@pytest.fixture(scope="module")
def run_page() -> tuple[Path, Page]:
    page = report_runs.run_page()  # written by `palpate report RUN --out PAGE`
    return page, Page(page.read_text(encoding="utf-8"))


def test_a_run_page_has_every_section_and_only_embedded_images(run_page):
    path, page = run_page
    assert page.headings == RUN_SECTIONS
    assert not page.external, page.external  # nothing is fetched: no URL, no style sheet, no script file
    assert page.images and all(decode_png(img["src"]).ndim in (2, 3) for img in page.images)
    figures = [img for img in page.images if not img.get("alt", "").startswith("clip frame")]
    # probe, close-up, stiffness, grip check, windows, Figs 5-9
    assert [img["alt"] for img in figures[5:]] == [f"fig{k}_{n}.png" for k, n in
                                                   zip(range(5, 10), ("flow", "slice", "fields", "running", "nu"))]
    assert len(figures) == 10
    assert not page.warnings  # a complete run has no "incomplete" banner


def test_the_summary_and_the_window_table_say_what_the_records_say(mock_run, run_page):
    _, page = run_page
    run = read_run(mock_run)
    result = run.stop["result"]
    assert page.row("status") == f"{run.stop['status']} (exit code {run.stop['exit_code']})"
    assert page.row("decision").startswith(f"{result['decision']['category']}: graspable")
    nu = result["statistics"]["nu"]
    assert page.row("ν (cycle-averaged)").startswith(f"{fmt(nu['value'], 3)} ± {fmt(nu['std'], 2)}")
    assert page.row("stiffness").startswith(f"{fmt(result['stiffness']['stiffness'])} N/mm")
    assert "effort in N" in page.row("units") and page.row("object") == "F1 (simulated)"
    # one table row per analysis the loop made (ramp events), with its gain, E and SNR
    table = [r for r in page.rows if len(r) == 8 and r[0] != "window"]
    ramps = run.of("ramp")
    assert [(int(r[0]), r[2], r[3], r[4], r[6]) for r in table] == [
        (e["window"], fmt(e["gain"]), fmt(e["energy"]), fmt(e["snr"]), e["action"]) for e in ramps]


def test_the_clip_shows_whole_cycles_and_its_right_half_is_magnified(mock_run, run_page):
    _, page = run_page
    (clip,) = page.clips
    frames = [decode_png(img["src"]) for img in page.images if img.get("alt", "").startswith("clip frame")]
    assert len(frames) == int(clip["data-frames"]) >= 2 and float(clip["data-interval"]) > 0
    window = [w for w in read_run(mock_run).of("window") if w["trials"][-1]["action"] == "enough"][-1]
    period = window["trials"][-1]["analysis"]["period_frames"]
    assert len(frames) == round(CLIP_CYCLES * period)
    video = np.stack(frames).astype(np.float32)
    half = video.shape[2] // 2
    raw_motion, magnified_motion = video[:, :, :half].std(axis=0).mean(), video[:, :, half:].std(axis=0).mean()
    # the matched filter at G >= 4 amplifies the periodic squeeze: the right half changes far more over time
    assert window["trials"][-1]["gain"] >= MIN_SHOWN_GAIN and magnified_motion > 1.5 * raw_motion


def _kill_a_probe_after_its_first_window(out: Path) -> Path:
    """Run a probe in a subprocess, stall its camera in window 1, SIGKILL it: a run with no stop record."""
    env = dict(os.environ, PALPATE_STALL_AT="150")  # reads 1-61: reference, 62-122: window 0; stalls in window 1
    proc = subprocess.Popen([sys.executable, str(RUNNER), "probe", "--object", "F1", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            runs = [p for p in out.iterdir() if p.is_dir()] if out.exists() else []
            if runs and (runs[0] / "records.jsonl").is_file():
                records = [json.loads(line) for line in (runs[0] / "records.jsonl").read_text().splitlines()
                           if line.endswith("}")]
                if any(r.get("event") == "window" for r in records):
                    break
            time.sleep(0.1)
        else:
            pytest.fail(f"the probe recorded no window within {WAIT_S} s")
    finally:
        proc.send_signal(signal.SIGKILL)  # the probe this test started, by its id
        proc.wait(timeout=10)
    return runs[0]


def test_a_killed_run_gets_a_page_that_says_it_is_incomplete(tmp_path):
    run_dir = _kill_a_probe_after_its_first_window(tmp_path / "runs")
    with open(run_dir / "records.jsonl", "a", encoding="utf-8") as fh:
        fh.write('{"kind": "event", "event": "ramp", "win')  # as if it died while writing a line
    run = read_run(run_dir)
    assert run.stop is None and run.torn and run.of("window")
    page_path = write_report(run_dir, tmp_path / "killed.html")
    page = Page(page_path.read_text(encoding="utf-8"))
    assert any("no stop record" in w for w in page.warnings) and any("torn" in w for w in page.warnings)
    assert page.row("status").startswith("incomplete")
    assert page.headings == RUN_SECTIONS  # the same sections, as far as the records go
    assert all(decode_png(img["src"]).size for img in page.images)
    alts = [img["alt"] for img in page.images]
    assert "probe curves" in alts and "grip check" not in alts  # it never reached the grip check
    assert "No grip check was made" in page_path.read_text(encoding="utf-8")
    assert "fig9_nu.png" in alts  # window 0 was recorded, so it is analysed


def test_a_run_killed_before_its_first_window_still_gets_a_page(mock_run, tmp_path):
    run_dir = tmp_path / "early"
    run_dir.mkdir()
    lines = (mock_run / "records.jsonl").read_text(encoding="utf-8").splitlines()
    kept = [line for line in lines if json.loads(line).get("event") not in
            ("reference", "reference_analysis", "ramp", "window", "geometry", "statistics_restarted", "grip_check")
            and json.loads(line)["kind"] != "stop"]
    (run_dir / "records.jsonl").write_text("\n".join(kept) + "\n", encoding="utf-8")
    approach = next(json.loads(line) for line in kept if json.loads(line).get("event") == "approach")
    for name in approach.get("files", {}).values() or [approach["file"]]:
        (run_dir / name).write_bytes((mock_run / name).read_bytes())
    page_path = write_report(run_dir)
    assert page_path == run_dir / "report.html"
    text = page_path.read_text(encoding="utf-8")
    page = Page(text)
    assert page.row("status").startswith("incomplete") and page.row("windows") == "0"
    assert "No window was recorded" in text and [img["alt"] for img in page.images] == ["probe curves"]


@pytest.fixture(scope="module")
def clip_folder(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("clips") / "f2"
    assert main(["simulate", "--object", "F2", "--size", "128x96", "--frames", "64", "--out", str(out)]) == 0
    return out


def test_a_clip_page_has_the_analysis_figs_5_to_9_and_the_clip(clip_folder, tmp_path, capsys):
    page_path = tmp_path / "clip.html"
    assert main(["report", str(clip_folder), "--out", str(page_path)]) == 0
    assert capsys.readouterr().out.startswith(f"report: {page_path}")
    page = Page(page_path.read_text(encoding="utf-8"))
    assert page.headings == ["Clip", "Analysis", "Figs 5-9", "Magnified clip"] and not page.external
    assert all(decode_png(img["src"]).size for img in page.images)
    assert sum(img["alt"].startswith("fig") for img in page.images) == 5
    assert page.row("period (frames)").startswith("16 (from ")  # simulate's period, read from the clip metadata
    assert page.row("object") == "F2 (simulated)" and page.row("periodic") == "yes"
    frames = [img for img in page.images if img["alt"].startswith("clip frame")]
    assert len(frames) == CLIP_CYCLES * 16


def test_a_clip_without_a_known_period_is_one_line_and_exit_2(clip_folder, tmp_path, capsys):
    bare = tmp_path / "bare.mkv"
    bare.write_bytes((clip_folder / "video.mkv").read_bytes())
    assert main(["report", str(bare)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--period-frames" in err and not (tmp_path / "bare.report.html").exists()
    assert main(["report", str(bare), "--period-frames", "16", "--set", "nonsense=1"]) == 2
    assert "nonsense" in capsys.readouterr().err  # (the browser test writes this clip's page with --period-frames)


def test_the_clips_right_half_is_the_matched_filter_of_the_analysed_frames():
    """The right half is the filtered video's first frames (synthesised for the clip only) at the analysis's gain,
    or at MIN_SHOWN_GAIN when that is lower, on the raw half's grey scale: the whole filtered video's numbers."""
    from palpate.mocks.catalogue import get_object
    from palpate.mocks.render import render_clip
    from palpate.perception.matched_filter import matched_filter
    from palpate.perception.pipeline import DEFAULT_ANALYSIS, analyze_video
    from palpate.policy.cli.report_clip import GREY_PERCENTILES, magnified_clip

    period = 12.5
    clip = render_clip(get_object("F1"), amplitude_mm=1.0, period_frames=period, n_frames=100, size=(96, 64))
    for gain, shown in ((8.0, 8.0), (1.0, MIN_SHOWN_GAIN)):
        result = analyze_video(clip.video, period, gain=gain)
        frames = magnified_clip(result, settings_filter=DEFAULT_ANALYSIS.filter)
        assert frames.gain == shown and len(frames.png) == round(CLIP_CYCLES * period)
        whole = matched_filter(result.prepared, period, DEFAULT_ANALYSIS.filter, gain=shown)
        lo, hi = np.percentile(result.video[: len(frames.png)], GREY_PERCENTILES)
        expected = np.clip((whole[: len(frames.png)] - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)
        right = np.stack([cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)[:, 96:]
                          for png in frames.png])
        difference = np.abs(right.astype(np.int16) - expected)
        assert difference.max() <= 1 and np.mean(difference == 0) > 0.99  # a level flips only at float32 rounding
        assert np.abs(whole - result.prepared).max() > 5.0  # the filtered half is not the raw one: this can fail

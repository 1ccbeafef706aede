"""``palpate report``'s pages in headless Chromium: they load, every image decodes, the clip plays, nothing errs.

The browser is the one ``make chromium`` unpacks (``tools/fetch_chromium.py``);
``tests/chromium.py`` drives it over the DevTools protocol.  A deliberately
broken page proves the check fails when a page is broken.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import report_runs
from chromium import MISSING_REASON, check_page_in_chromium, chromium_executable
from palpate.policy.cli.main import main

pytestmark = pytest.mark.skipif(chromium_executable() is None, reason=MISSING_REASON)


@pytest.fixture(scope="module")
def run_page() -> Path:
    return report_runs.run_page()


def test_a_run_page_loads_decodes_and_plays_without_errors(run_page):
    check = check_page_in_chromium(run_page)
    assert check.ok, check.problems
    assert check.loaded and check.title.startswith("palpate report: ")
    assert check.headings[:3] == ["Summary", "Probe curves", "Effort against opening, stiffness"]
    assert len(check.images) == run_page.read_text(encoding="utf-8").count("<img ")
    assert all(i["complete"] and i["naturalWidth"] > 0 and i["decoded"] for i in check.images)
    (clip,) = check.clips
    assert clip["frames"] >= 2 and clip["decodedFrames"] == clip["frames"]
    assert len(clip["shown"]) >= 2  # the frame shown changed while it was watched


def test_a_broken_page_fails_the_check(run_page, tmp_path):
    text = run_page.read_text(encoding="utf-8")
    first = re.search(r'src="data:image/png;base64,[^"]+"', text)
    text = text[: first.start()] + 'src="data:image/png;base64,bm90IGEgcG5n"' + text[first.end():]  # "not a png"
    text = text.replace("<script>", '<script>console.error("deliberate console error");'
                                    'throw new Error("deliberate failure");</script><script>', 1)
    text = re.sub(r"<script>\s*\"use strict\";.*?</script>", "", text, flags=re.S)  # the clip's player is gone
    broken = tmp_path / "broken.html"
    broken.write_text(text, encoding="utf-8")
    check = check_page_in_chromium(broken)
    assert not check.ok
    problems = "\n".join(check.problems)
    assert len(check.broken_images) == 1 and "image not decoded" in problems
    assert any("deliberate failure" in e for e in check.exceptions)
    assert any("deliberate console error" in e for e in check.console_errors)
    assert "did not animate" in problems


def test_a_bare_video_page_loads_clean(tmp_path):
    clip = tmp_path / "clip"
    assert main(["simulate", "--object", "C2", "--size", "96x96", "--frames", "48", "--out", str(clip)]) == 0
    video = tmp_path / "bare.mkv"  # a video without metadata: the period is given
    video.write_bytes((clip / "video.mkv").read_bytes())
    assert main(["report", str(video), "--period-frames", "16"]) == 0
    page = Path(tmp_path / "bare.report.html")
    check = check_page_in_chromium(page)
    assert check.ok, check.problems
    assert check.headings == ["Clip", "Analysis", "Figs 5-9", "Magnified clip"] and len(check.clips) == 1
    assert "16 (given)" in page.read_text(encoding="utf-8")

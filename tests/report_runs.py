"""One mock-rig run and its report page, made once per test session (not a test module).

``tests/test_report.py``, ``tests/test_replay.py`` and
``tests/test_report_browser.py`` read the same run (a probe of F1 on the mock
rig through the command line, two windows and the grip check) and the same
page (written by ``palpate report``), so the suite probes and renders once.
Nothing may change them: a test that needs a damaged run copies it.
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

from palpate.policy.cli.main import main

#: two windows: window 0 accepted at G = 16 after G = 1 and 4, window 1 asks for a larger amplitude; then the grip check
PROBE_ARGS = ("probe", "--object", "F1", "--set", "probe.max_windows=2")


@functools.cache
def mock_run() -> Path:
    """The run folder (made on first use, removed when the session ends)."""
    out = Path(tempfile.mkdtemp(prefix="palpate-report-tests-"))
    atexit.register(shutil.rmtree, out, True)
    assert main([*PROBE_ARGS, "--out", str(out / "runs")]) == 0
    (run,) = [p for p in (out / "runs").iterdir() if p.is_dir()]
    return run


@functools.cache
def run_page() -> Path:
    """The run's page, written by ``palpate report RUN --out PAGE`` beside the run folder."""
    page = mock_run().parent.parent / "run.html"
    assert main(["report", str(mock_run()), "--out", str(page)]) == 0
    return page

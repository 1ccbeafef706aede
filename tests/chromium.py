"""Open a page in headless Chromium over the DevTools protocol and say what is broken (not a test module).

``check_page_in_chromium(page)`` starts the browser that ``make chromium``
(``tools/fetch_chromium.py``) unpacks into ``.venv/chromium/``, opens the
page by ``file://``, waits for its load event, and returns a
:class:`PageCheck`: every ``<img>`` (``complete``, ``naturalWidth``,
``decode()``), every console error, uncaught exception and error log entry,
and what each animated clip (``.clip`` with ``data-frame``) showed while it
was watched.  The browser runs in its own process group in a temporary
profile and is killed, group and all, whatever happens.

The protocol goes over a WebSocket (the ``websockets`` test extra) on a
loopback port the browser picks itself (``--remote-debugging-port=0``; it
writes the port to ``DevToolsActivePort`` in its profile).  ``--dump-dom``
hangs with this build, so it is not used.
"""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: where ``make chromium`` unpacks the browser (``PALPATE_CHROMIUM_DIR`` overrides)
CHROMIUM_DIR = Path(os.environ.get("PALPATE_CHROMIUM_DIR", ROOT / ".venv" / "chromium"))
#: the browser must serve the protocol within this long (it starts in ~1 s here)
START_TIMEOUT_S = 20.0
#: how long a clip is watched for frame changes, s (a clip shows >= 8 frames a second)
WATCH_S = 0.8

__all__ = ["PageCheck", "chromium_executable", "check_page_in_chromium", "MISSING_REASON"]

MISSING_REASON = f"headless Chromium is not installed in {CHROMIUM_DIR}: run `make chromium`"

#: run in the page once it has loaded: images, their decoding, and the clips watched for WATCH_S
_PROBE_JS = """
(async (watchMs) => {
  const imgs = [...document.images];
  const decoded = await Promise.allSettled(imgs.map(i => i.decode()));
  const images = imgs.map((img, k) => ({
    src: (img.getAttribute('src') || '').slice(0, 48),
    complete: img.complete, naturalWidth: img.naturalWidth, naturalHeight: img.naturalHeight,
    decoded: decoded[k].status === 'fulfilled',
    alt: img.alt || '',
  }));
  const clips = [...document.querySelectorAll('.clip')];
  const seen = clips.map(() => new Set());
  const t0 = performance.now();
  while (performance.now() - t0 < watchMs) {
    clips.forEach((c, k) => seen[k].add(c.dataset.frame));
    await new Promise(r => setTimeout(r, 40));
  }
  const clipInfo = clips.map((c, k) => {
    const frames = [...c.querySelectorAll('img')];
    return {frames: frames.length,
            decodedFrames: frames.filter(f => f.complete && f.naturalWidth > 0).length,
            shown: [...seen[k]].filter(v => v !== undefined)};
  });
  return {title: document.title, images, clips: clipInfo,
          headings: [...document.querySelectorAll('h2')].map(h => h.textContent.trim())};
})(%d)
"""


@dataclass
class PageCheck:
    """What the browser saw of a page.

    Attributes
    ----------
    loaded : bool
        The load event fired.
    title : str
    headings : list of str
        The ``<h2>`` texts, in order.
    images : list of dict
        Per ``<img>``: ``src`` (first 48 characters), ``complete``,
        ``naturalWidth``, ``naturalHeight``, ``decoded``, ``alt``.
    clips : list of dict
        Per ``.clip``: ``frames``, ``decodedFrames``, ``shown`` (the
        distinct ``data-frame`` values seen while watched).
    console_errors, exceptions, log_errors : list of str
        ``console.error`` calls, uncaught exceptions, error log entries.
    """

    loaded: bool = False
    title: str = ""
    headings: list[str] = field(default_factory=list)
    images: list[dict[str, Any]] = field(default_factory=list)
    clips: list[dict[str, Any]] = field(default_factory=list)
    console_errors: list[str] = field(default_factory=list)
    exceptions: list[str] = field(default_factory=list)
    log_errors: list[str] = field(default_factory=list)

    @property
    def broken_images(self) -> list[dict[str, Any]]:
        """Images that did not load or decode."""
        return [i for i in self.images if not (i["complete"] and i["naturalWidth"] > 0 and i["decoded"])]

    @property
    def problems(self) -> list[str]:
        """Everything wrong with the page, one line each (empty: the page is fine)."""
        out = [] if self.loaded else ["the load event never fired"]
        out += [f"image not decoded: {i['alt'] or i['src']}" for i in self.broken_images]
        out += [f"console error: {m}" for m in self.console_errors]
        out += [f"uncaught exception: {m}" for m in self.exceptions]
        out += [f"error logged: {m}" for m in self.log_errors]
        for k, clip in enumerate(self.clips):
            if clip["frames"] < 2 or clip["decodedFrames"] != clip["frames"]:
                out.append(f"clip {k}: {clip['decodedFrames']} of {clip['frames']} frames decoded")
            if len(clip["shown"]) < 2:
                out.append(f"clip {k}: did not animate (frames shown: {clip['shown']})")
        return out

    @property
    def ok(self) -> bool:
        return not self.problems


def chromium_executable() -> Path | None:
    """The unpacked browser, or None when ``make chromium`` has not run."""
    exe = CHROMIUM_DIR / "chromium"
    return exe if (CHROMIUM_DIR / "INSTALLED").is_file() and os.access(exe, os.X_OK) else None


class _Cdp:
    """A minimal DevTools client: numbered commands, events kept in order."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.events: list[dict[str, Any]] = []
        self._next = 0

    def _read(self, deadline: float) -> dict[str, Any]:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError("no answer from the browser in time")
        return json.loads(self.ws.recv(timeout=remaining))

    def send(self, method: str, params: dict[str, Any] | None = None, session: str | None = None,
             timeout_s: float = 15.0) -> dict[str, Any]:
        self._next += 1
        message: dict[str, Any] = {"id": self._next, "method": method, "params": params or {}}
        if session is not None:
            message["sessionId"] = session
        self.ws.send(json.dumps(message))
        deadline = time.monotonic() + timeout_s
        while True:
            reply = self._read(deadline)
            if reply.get("id") == self._next:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def wait_for(self, method: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        if any(e.get("method") == method for e in self.events):
            return True
        while True:
            try:
                event = self._read(deadline)
            except TimeoutError:
                return False
            self.events.append(event)
            if event.get("method") == method:
                return True



def _start(exe: Path, profile: Path) -> tuple[subprocess.Popen, str]:
    env = dict(os.environ, HOME=str(profile), FONTCONFIG_FILE=str(CHROMIUM_DIR / "fonts.conf"),
               LD_LIBRARY_PATH=f"{CHROMIUM_DIR / 'lib' / 'lib'}:{CHROMIUM_DIR / 'lib'}")
    log = open(profile / "chromium.log", "wb")  # noqa: SIM115 - closed below, the browser keeps its copy
    try:
        proc = subprocess.Popen(
            [str(exe), "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-zygote",
             "--disable-extensions", "--disable-background-networking", "--disable-component-update",
             "--remote-debugging-port=0", f"--user-data-dir={profile / 'data'}", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env, start_new_session=True,
        )
    finally:
        log.close()
    active = profile / "data" / "DevToolsActivePort"
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"chromium exited with {proc.returncode}: "
                               f"{(profile / 'chromium.log').read_text(errors='replace')[-500:]}")
        lines = active.read_text().split("\n") if active.is_file() else []
        if len(lines) >= 2 and lines[0].strip().isdigit() and lines[1].strip():
            return proc, f"ws://127.0.0.1:{lines[0].strip()}{lines[1].strip()}"
        time.sleep(0.05)
    _stop(proc)
    raise TimeoutError(f"chromium served no DevTools port within {START_TIMEOUT_S} s")


def _stop(proc: subprocess.Popen) -> None:
    """Kill what is left of the browser's process group (it was started as its own session), then reap it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # the group of the browser this module started, by its id
    except (ProcessLookupError, PermissionError):
        pass
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)


def _text_of(args: list[dict[str, Any]]) -> str:
    return " ".join(str(a.get("value", a.get("description", a.get("type", "")))) for a in args)


def check_page_in_chromium(page: str | Path, *, timeout_s: float = 15.0, watch_s: float = WATCH_S,
                           screenshot: str | Path | None = None) -> PageCheck:
    """Open ``page`` in headless Chromium and report what it saw (see :class:`PageCheck`).

    Parameters
    ----------
    page : str or Path
        An HTML file.
    timeout_s : float
        Longest wait for the load event and for each protocol answer, s.
    watch_s : float
        How long the clips are watched, s.
    screenshot : str or Path, optional
        Also save the whole page as a PNG there (to look at it).

    Raises
    ------
    FileNotFoundError
        When the browser is not installed (run ``make chromium``).
    RuntimeError, TimeoutError
        When the browser does not start or answer.
    """
    exe = chromium_executable()
    if exe is None:
        raise FileNotFoundError(MISSING_REASON)
    url = Path(page).resolve().as_uri()
    from websockets.sync.client import connect

    with tempfile.TemporaryDirectory(prefix="palpate-chromium-") as tmp:
        proc, ws_url = _start(exe, Path(tmp))
        try:
            with connect(ws_url, max_size=None, proxy=None, open_timeout=START_TIMEOUT_S, compression=None) as ws:
                cdp = _Cdp(ws)
                try:
                    return _check(cdp, url, timeout_s, watch_s, screenshot)
                finally:
                    try:
                        cdp.send("Browser.close", timeout_s=2.0)
                        proc.wait(timeout=3.0)
                    except Exception:  # noqa: BLE001 - the browser is killed next anyway
                        pass
        finally:
            _stop(proc)


def _check(cdp: _Cdp, url: str, timeout_s: float, watch_s: float, screenshot: str | Path | None) -> PageCheck:
    target = cdp.send("Target.createTarget", {"url": "about:blank"})["targetId"]
    session = cdp.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
    for domain in ("Runtime", "Log", "Page"):
        cdp.send(f"{domain}.enable", session=session)
    cdp.send("Page.navigate", {"url": url}, session=session)
    check = PageCheck(loaded=cdp.wait_for("Page.loadEventFired", timeout_s))
    if check.loaded:
        probe = cdp.send("Runtime.evaluate", {"expression": _PROBE_JS % int(watch_s * 1000),
                                              "awaitPromise": True, "returnByValue": True},
                         session=session, timeout_s=timeout_s + watch_s)
        if "exceptionDetails" in probe:
            raise RuntimeError(f"the page probe failed: {probe['exceptionDetails']}")
        value = probe["result"]["value"]
        check.title, check.images, check.clips = value["title"], value["images"], value["clips"]
        check.headings = value["headings"]
        if screenshot is not None:
            shot = cdp.send("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True},
                            session=session, timeout_s=timeout_s)
            Path(screenshot).write_bytes(base64.b64decode(shot["data"]))
    for event in cdp.events:
        method, params = event.get("method"), event.get("params", {})
        if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            check.console_errors.append(_text_of(params.get("args", [])))
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            check.exceptions.append(details.get("exception", {}).get("description") or details.get("text", ""))
        elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            check.log_errors.append(params["entry"].get("text", ""))
    return check

"""Open a report in headless Chromium over the DevTools protocol: screenshot, timing, network, page data.

Used by ``terrafollow report --png`` (a picture of the report for slides or a README), by the
browser test and by the report benchmark. Chromium is started with every network path closed
(a proxy on a refused port, host resolution off), so a report that tried to fetch anything would
fail visibly; every request the page makes is still recorded (``Network.requestWillBeSent``).
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from terrafollow.errors import ConfigurationError

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")
READY_EXPRESSION = "Boolean(window.terrafollowReport && window.terrafollowReport.ready)"


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome executable on PATH, or None."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass(frozen=True)
class Rendered:
    """What the page did: ``png`` full-page screenshot; ``requests`` every URL it requested (the
    document itself included); ``ready_s`` wall time from navigation to all figures drawn;
    ``drawn_ms`` the page's own ``performance.now()`` then; ``value`` the result of ``expression``;
    ``css_width`` the viewport width in CSS pixels (the screenshot is ``scale`` times larger)."""

    png: bytes
    requests: tuple[str, ...]
    ready_s: float
    drawn_ms: float
    value: Any
    css_width: int
    scale: float


class _DevTools:
    def __init__(self, ws_url: str, timeout_s: float) -> None:
        import websocket  # websocket-client

        self._ws = websocket.create_connection(ws_url, timeout=timeout_s, suppress_origin=True)
        self._next = 0
        self.events: list[dict[str, Any]] = []

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self._next += 1
        ident = self._next
        self._ws.send(json.dumps({"id": ident, "method": method, "params": params}))
        while True:
            msg = json.loads(self._ws.recv())
            if msg.get("id") == ident:
                if "error" in msg:
                    raise RuntimeError(f"DevTools {method}: {msg['error']}")
                return msg.get("result", {})
            if "method" in msg:
                self.events.append(msg)

    def evaluate(self, expression: str) -> Any:
        res = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in res:
            raise RuntimeError(f"page script failed: {res['exceptionDetails'].get('text')} in {expression[:80]!r}")
        return res.get("result", {}).get("value")

    def close(self) -> None:
        self._ws.close()


def _devtools_url(profile: Path, proc: subprocess.Popen, timeout_s: float) -> str:
    """The page target's websocket URL, once Chromium has written its DevToolsActivePort file."""
    port_file = profile / "DevToolsActivePort"
    deadline = time.monotonic() + timeout_s
    while not port_file.exists() or not port_file.read_text().strip():
        if proc.poll() is not None:
            raise ConfigurationError(f"chromium exited with code {proc.returncode} before opening DevTools")
        if time.monotonic() > deadline:
            raise ConfigurationError("chromium did not open its DevTools port in time")
        time.sleep(0.05)
    port = int(port_file.read_text().split()[0])
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # local, never through a proxy
    while True:
        with opener.open(f"http://127.0.0.1:{port}/json/list", timeout=timeout_s) as resp:
            targets = json.loads(resp.read())
        pages = [t for t in targets if t.get("type") == "page"]
        if pages:
            return pages[0]["webSocketDebuggerUrl"]
        if time.monotonic() > deadline:
            raise ConfigurationError("chromium opened no page target")
        time.sleep(0.05)


def render(html_path: str | Path, *, width: int = 1400, height: int = 900, scale: float = 1.0,
           expression: str | None = None, full_page: bool = True, timeout_s: float = 60.0,
           chromium: str | None = None) -> Rendered:
    """Load ``html_path`` in headless Chromium, wait until every figure is drawn, and return what
    happened (see :class:`Rendered`). Raises ``ConfigurationError`` without Chromium."""
    exe = chromium or find_chromium()
    if exe is None:
        raise ConfigurationError("no Chromium found on PATH (Debian: apt-get install chromium)")
    url = Path(html_path).resolve().as_uri()
    with tempfile.TemporaryDirectory(prefix="terrafollow-chromium-", ignore_cleanup_errors=True) as profile:
        proc = subprocess.Popen(
            [exe, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--hide-scrollbars",
             "--remote-debugging-port=0", "--remote-allow-origins=*", f"--user-data-dir={profile}",
             "--no-first-run", "--no-default-browser-check", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--disable-extensions", "--mute-audio",
             "--proxy-server=127.0.0.1:9", "--host-resolver-rules=MAP * ~NOTFOUND", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            tools = _DevTools(_devtools_url(Path(profile), proc, timeout_s), timeout_s)
            try:
                return _load(tools, url, width, height, scale, expression, full_page, timeout_s)
            finally:
                tools.close()
        finally:
            _stop(proc)


def _stop(proc: subprocess.Popen) -> None:
    """End the Chromium started here and its helper processes (its own process group)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=10)
            return
        except subprocess.TimeoutExpired:
            continue


def _load(tools: _DevTools, url: str, width: int, height: int, scale: float, expression: str | None,
          full_page: bool, timeout_s: float) -> Rendered:
    tools.call("Network.enable")
    tools.call("Page.enable")
    tools.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=scale, mobile=False)
    start = time.perf_counter()
    tools.call("Page.navigate", url=url)
    while not tools.evaluate(READY_EXPRESSION):
        if time.perf_counter() - start > timeout_s:
            raise RuntimeError(f"{url}: the report's figures were not drawn within {timeout_s:g} s")
        time.sleep(0.02)
    ready_s = time.perf_counter() - start
    drawn_ms = float(tools.evaluate("window.terrafollowReport.drawnMs"))
    value = tools.evaluate(expression) if expression else None
    if full_page:
        page_h = int(tools.evaluate("Math.ceil(document.documentElement.scrollHeight)"))
        tools.call("Emulation.setDeviceMetricsOverride", width=width, height=page_h, deviceScaleFactor=scale,
                   mobile=False)
        time.sleep(0.3)
    shot = tools.call("Page.captureScreenshot", format="png", captureBeyondViewport=full_page)
    requests = tuple(e["params"]["request"]["url"] for e in tools.events if e.get("method") == "Network.requestWillBeSent")
    return Rendered(png=base64.b64decode(shot["data"]), requests=requests, ready_s=ready_s, drawn_ms=drawn_ms,
                    value=value, css_width=width, scale=scale)

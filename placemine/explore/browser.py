"""Headless Chromium through the DevTools protocol: load a page offline, collect what went wrong.

Used by the explorer's tests and benchmark to check pages as a user's browser renders them:
console errors, uncaught exceptions, every request the page made (anything but ``file:`` and
``data:`` is a network request, which the explorer must never make), load time and screenshots.

Needs Debian's ``chromium`` (or any Chromium/Chrome binary) and the ``websocket-client``
package; :func:`find_chromium` returns None where there is no browser so callers can skip.
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")

# Flags for a quiet, offline, reproducible browser: no first-run, no background traffic, no
# component or safe-browsing updates, and every host name unresolvable (so even a request that
# slipped past the offline emulation could not leave the machine). SwiftShader renders WebGL
# on the CPU: plotly's 3D view needs WebGL and CI machines have no GPU.
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-extensions", "--disable-default-apps", "--metrics-recording-only",
    "--disable-features=Translate,MediaRouter,OptimizationHints", "--mute-audio",
    "--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--enable-webgl",
    "--ignore-gpu-blocklist", "--host-resolver-rules=MAP * ~NOTFOUND",
    "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
)


class BrowserError(RuntimeError):
    """The browser could not be started or did not answer."""


def find_chromium() -> str | None:
    """Path of a Chromium binary (``PLACEMINE_CHROMIUM`` first), or None."""
    env = os.environ.get("PLACEMINE_CHROMIUM")
    if env:
        return env if os.access(env, os.X_OK) else None
    for name in CHROMIUM_NAMES:
        p = shutil.which(name)
        if p:
            return p
    return None


class Page:
    """One tab driven over its DevTools websocket; events are kept for inspection."""

    def __init__(self, ws_url: str, timeout_s: float):
        import websocket  # websocket-client

        self._ws = websocket.create_connection(ws_url, timeout=timeout_s, suppress_origin=True)
        self._ids = itertools.count(1)
        self.timeout_s = timeout_s
        self.events: list[dict] = []

    def close(self) -> None:
        self._ws.close()

    def send(self, method: str, **params) -> dict:
        """Call a DevTools method and wait for its answer (events meanwhile are recorded)."""
        mid = next(self._ids)
        self._ws.send(json.dumps({"id": mid, "method": method, "params": params}))
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            msg = json.loads(self._ws.recv())
            if msg.get("id") == mid:
                if "error" in msg:
                    raise BrowserError(f"{method}: {msg['error'].get('message')}")
                return msg.get("result", {})
            if "method" in msg:
                self.events.append(msg)
        raise BrowserError(f"{method}: no answer in {self.timeout_s} s")

    def wait_event(self, method: str, timeout_s: float | None = None) -> dict:
        """Wait for the next event named ``method`` (events already seen count)."""
        for ev in self.events:
            if ev["method"] == method and not ev.get("_taken"):
                ev["_taken"] = True
                return ev
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while time.monotonic() < deadline:
            self._ws.settimeout(max(deadline - time.monotonic(), 0.01))
            try:
                msg = json.loads(self._ws.recv())
            except Exception as e:  # noqa: BLE001 - websocket timeout
                raise BrowserError(f"no {method} in time") from e
            finally:
                self._ws.settimeout(self.timeout_s)
            if "method" in msg:
                self.events.append(msg)
                if msg["method"] == method:
                    msg["_taken"] = True
                    return msg
        raise BrowserError(f"no {method} in time")

    def evaluate(self, expression: str, await_promise: bool = False):
        """Value of a JavaScript expression (JSON-serialisable results only)."""
        r = self.send("Runtime.evaluate", expression=expression, returnByValue=True,
                      awaitPromise=await_promise)
        if "exceptionDetails" in r:
            raise BrowserError(f"JavaScript error: {r['exceptionDetails'].get('text')} "
                               f"{r['exceptionDetails'].get('exception', {}).get('description', '')}")
        return r.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout_s: float = 30.0, poll_s: float = 0.05):
        """Poll until ``expression`` is truthy; returns its value."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            v = self.evaluate(expression)
            if v:
                return v
            time.sleep(poll_s)
        raise BrowserError(f"timed out waiting for {expression}")

    def element_rect(self, element_id: str, in_page: bool = True) -> dict:
        """The element's box, scrolled to the viewport's middle first: ``{x, y, width, height}``
        in CSS pixels of the page (a screenshot's clip) or, ``in_page=False``, of the viewport
        (where mouse events land)."""
        eid = json.dumps(element_id)
        self.evaluate(f"document.getElementById({eid}).scrollIntoView({{block: 'center'}})")
        r = self.evaluate(f"(() => {{ const r = document.getElementById({eid}).getBoundingClientRect();"
                          f"const p = {'true' if in_page else 'false'};"
                          "return {x: r.x + (p ? window.scrollX : 0), y: r.y + (p ? window.scrollY : 0),"
                          "width: r.width, height: r.height}; })()")
        return {k: float(v) for k, v in r.items()}

    def screenshot(self, path: str | os.PathLike, clip: dict | None = None) -> Path:
        """Save a PNG of the viewport (or of ``clip`` {x, y, width, height} in CSS pixels)."""
        params: dict = {"format": "png"}
        if clip:
            # a clip below the fold (a notebook's later figure) is drawn, not cut to the viewport
            params["clip"] = {**clip, "scale": 1}
            params["captureBeyondViewport"] = True
        data = self.send("Page.captureScreenshot", **params)["data"]
        p = Path(path)
        p.write_bytes(base64.b64decode(data))
        return p

    # --- what went wrong ---------------------------------------------------------------------
    def console_errors(self) -> list[str]:
        """Console errors, uncaught exceptions and browser log errors, as text lines."""
        out = []
        for ev in self.events:
            m, p = ev["method"], ev.get("params", {})
            if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append("console: " + " ".join(str(a.get("value", a.get("description", "")))
                                                  for a in p.get("args", [])))
            elif m == "Runtime.exceptionThrown":
                d = p.get("exceptionDetails", {})
                out.append("exception: " + str(d.get("exception", {}).get("description") or d.get("text")))
            elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                e = p["entry"]
                out.append(f"log: {e.get('text')} {e.get('url', '')}".strip())
        return out

    def requested_urls(self) -> list[str]:
        """Every URL the page asked for."""
        return [ev["params"]["request"]["url"] for ev in self.events
                if ev["method"] == "Network.requestWillBeSent"]

    def network_requests(self) -> list[str]:
        """Requested URLs that are not local files or inline data: network requests."""
        return [u for u in self.requested_urls() if not u.startswith(("file:", "data:", "blob:", "about:"))]

    def dialogs(self) -> list[str]:
        """Messages of alert/confirm/prompt dialogs the page opened (an injected script would)."""
        return [ev["params"].get("message", "") for ev in self.events
                if ev["method"] == "Page.javascriptDialogOpening"]


class Chromium:
    """A headless Chromium with a fresh profile; ``open(url)`` gives a :class:`Page`.

    ``width``, ``height`` are the window's size in CSS pixels (what a screenshot shows); the
    caller says them (the tests and benchmarks pick theirs).

    Examples
    --------
    >>> with Chromium(width=1400, height=1000) as browser:     # doctest: +SKIP
    ...     page, seconds = browser.open_offline("file:///tmp/out/index.html", "window.ready")
    """

    def __init__(self, executable: str | None = None, *, width: int, height: int, timeout_s: float = 60.0):
        self.executable = executable or find_chromium()
        if not self.executable:
            raise BrowserError("no chromium binary found (install Debian's `chromium` package)")
        self.width, self.height, self.timeout_s = width, height, timeout_s
        self._proc: subprocess.Popen | None = None
        self._profile: str | None = None
        self._pages: list[Page] = []

    def __enter__(self) -> Chromium:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        self._profile = tempfile.mkdtemp(prefix="placemine-chromium-")
        args = [self.executable, *CHROMIUM_FLAGS, f"--user-data-dir={self._profile}",
                f"--window-size={self.width},{self.height}", "about:blank"]
        self._proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                      stdin=subprocess.DEVNULL)
        port_file = Path(self._profile) / "DevToolsActivePort"
        deadline = time.monotonic() + self.timeout_s
        while not (port_file.is_file() and port_file.read_text().count("\n") >= 1):
            if self._proc.poll() is not None:
                raise BrowserError(f"{self.executable} exited with code {self._proc.returncode}")
            if time.monotonic() > deadline:
                self.stop()
                raise BrowserError(f"{self.executable} did not open its DevTools port")
            time.sleep(0.05)
        self.port = int(port_file.read_text().splitlines()[0])

    def stop(self) -> None:
        for p in self._pages:
            try:
                p.close()
            except Exception:  # noqa: BLE001 - closing a dead socket
                pass
        self._pages.clear()
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(10)
        self._proc = None
        if self._profile:
            shutil.rmtree(self._profile, ignore_errors=True)
            self._profile = None

    def new_page(self) -> Page:
        """A new tab with console, log, network and page events enabled, offline."""
        import urllib.request

        req = urllib.request.Request(f"http://127.0.0.1:{self.port}/json/new?about:blank", method="PUT")
        with urllib.request.urlopen(req, timeout=self.timeout_s) as r:
            target = json.loads(r.read())
        targets = [target]
        page = Page(targets[0]["webSocketDebuggerUrl"], self.timeout_s)
        self._pages.append(page)
        for domain in ("Page", "Runtime", "Log", "Network"):
            page.send(f"{domain}.enable")
        page.send("Network.emulateNetworkConditions", offline=True, latency=0,
                  downloadThroughput=-1, uploadThroughput=-1)
        page.send("Emulation.setDeviceMetricsOverride", width=self.width, height=self.height,
                  deviceScaleFactor=1, mobile=False)
        return page

    def cpu_seconds(self) -> float | None:
        """CPU time (user + system) used so far by the browser and all its child processes
        (Linux /proc; None elsewhere). Differences of it measure a page's work independently of
        how busy the machine is."""
        if self._proc is None or not Path("/proc").is_dir():
            return None
        tick = os.sysconf("SC_CLK_TCK")
        children: dict[int, list[int]] = {}
        stats: dict[int, float] = {}
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                f = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            pid, ppid = int(d.name), int(f[1])
            children.setdefault(ppid, []).append(pid)
            stats[pid] = (int(f[11]) + int(f[12])) / tick
        total, todo = 0.0, [self._proc.pid]
        while todo:
            pid = todo.pop()
            total += stats.get(pid, 0.0)
            todo += children.get(pid, [])
        return total

    def open_offline(self, url: str, ready_expression: str = "document.readyState === 'complete'",
                     timeout_s: float | None = None) -> tuple[Page, float]:
        """Load ``url`` with the network off and wait for ``ready_expression``.

        Returns
        -------
        page : Page
        seconds : float, from navigation to ``ready_expression`` being true
        """
        page = self.new_page()
        t0 = time.perf_counter()
        page.send("Page.navigate", url=url)
        page.wait_event("Page.loadEventFired", timeout_s or self.timeout_s)
        page.wait_for(ready_expression, timeout_s or self.timeout_s)
        return page, time.perf_counter() - t0

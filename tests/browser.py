"""Headless Chromium for tests, driven over the Chrome DevTools Protocol (CDP).

The browser is Debian's ``chromium`` package (``scripts/setup.sh`` installs it with apt);
nothing downloads a browser build of its own. CDP runs over a pipe
(``--remote-debugging-pipe``: the browser reads NUL-terminated JSON commands on fd 3 and
writes replies and events on fd 4), so there is no debugging port, no websocket client and
nothing to clean up but the process and its throw-away profile.

Every page is kept off the network: host names other than ``localhost`` resolve to nothing
(a test may still serve on the loopback addresses), and the requests a page made are
recorded in `Page.requests` so that a test can assert that it loaded nothing from outside.

    from tests.browser import Browser, require_chromium

    with Browser(require_chromium()) as browser:
        page = browser.new_page(width=1280, height=900)
        page.goto(Path("report.html").resolve().as_uri())
        rows = page.evaluate("document.querySelectorAll('tbody tr').length")
        png = page.screenshot(clip=page.bounding_box("#plots"))
        assert distinct_pixel_fraction(png) > 0.05

WebGL pages (a web viewer): Debian's Chromium 156 gives a WebGL2 context that draws even
with ``--disable-gpu`` (software rendering); builds that refuse one without a GPU get it
with ``extra_args=WEBGL_ARGS`` (SwiftShader explicitly).
"""

from __future__ import annotations

import base64
import io
import json
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

# The flags every test browser gets: headless, no sandbox (root in CI), and nothing that
# talks to the outside (background updates, sync, QUIC, component downloads).
CHROMIUM_FLAGS: tuple[str, ...] = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
    "--mute-audio",
    "--force-color-profile=srgb",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE localhost",
)

# Software WebGL (SwiftShader through ANGLE) for pages that draw with WebGL.
WEBGL_ARGS: tuple[str, ...] = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader")

_CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


class BrowserError(RuntimeError):
    """The browser died, timed out or answered a command with an error."""


def find_chromium() -> str | None:
    """The Chromium executable: ``$ARIADNE_CHROMIUM``, else the first candidate on PATH."""
    env = os.environ.get("ARIADNE_CHROMIUM")
    if env:
        return env if shutil.which(env) else None
    for name in _CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


def require_chromium() -> str:
    """The Chromium executable, or skip the calling test with the reason.

    In CI (``CI`` set) a missing browser is a failure, not a skip: ``scripts/setup.sh``
    installs it, so its absence means the setup is broken and the test would silently
    stop testing anything.
    """
    import pytest

    path = find_chromium()
    if path is not None:
        return path
    reason = (
        "no Chromium found (looked for $ARIADNE_CHROMIUM, "
        + ", ".join(_CANDIDATES)
        + "); scripts/setup.sh installs Debian's 'chromium' with apt"
    )
    if os.environ.get("CI"):
        pytest.fail(reason + " - in CI it must be there")
    pytest.skip(reason)


class Browser:
    """One headless Chromium process; use as a context manager.

    :param executable: path of the browser (see `find_chromium`).
    :param extra_args: more command-line flags (e.g. `WEBGL_ARGS`).
    :param timeout_s: default wall-clock limit of one command or wait.
    """

    def __init__(
        self, executable: str, *, extra_args: Sequence[str] = (), timeout_s: float = 60.0
    ) -> None:
        self.timeout_s = timeout_s
        self.events: list[dict[str, Any]] = []
        self._next_id = 0
        self._buffer = b""
        self._profile = Path(tempfile.mkdtemp(prefix="ariadne-chromium-"))
        self._stderr_path = self._profile / "stderr.log"
        to_browser_r, to_browser_w = os.pipe()
        from_browser_r, from_browser_w = os.pipe()

        def child_fds() -> None:  # runs in the child between fork and exec
            a, b = os.dup(to_browser_r), os.dup(from_browser_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        args = [
            executable,
            *CHROMIUM_FLAGS,
            *extra_args,
            f"--user-data-dir={self._profile / 'profile'}",
            "--remote-debugging-pipe",
            "about:blank",
        ]
        with self._stderr_path.open("wb") as err:
            try:
                self._proc = subprocess.Popen(
                    args,
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=err,
                    preexec_fn=child_fds,
                    pass_fds=(3, 4),
                    start_new_session=True,  # its own process group: close() ends all of it
                )
            finally:
                os.close(to_browser_r)
                os.close(from_browser_w)
        self._write_fd = to_browser_w
        self._read_fd = from_browser_r
        self.version = self.call("Browser.getVersion")["product"]

    # --- protocol ---------------------------------------------------------------------
    def call(
        self,
        method: str,
        params: dict[str, Any] | None = None,
        session_id: str | None = None,
        timeout_s: float | None = None,
    ) -> dict[str, Any]:
        """Send one CDP command and return its ``result``; events received meanwhile are
        appended to `events`."""
        self._next_id += 1
        msg_id = self._next_id
        msg: dict[str, Any] = {"id": msg_id, "method": method, "params": params or {}}
        if session_id is not None:
            msg["sessionId"] = session_id
        data = json.dumps(msg).encode() + b"\0"
        try:
            while data:
                data = data[os.write(self._write_fd, data) :]
        except BrokenPipeError:
            raise BrowserError(f"{method}: the browser has exited{self._stderr_tail()}") from None
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while True:
            reply = self._receive(deadline, method)
            if reply.get("id") == msg_id:
                if "error" in reply:
                    raise BrowserError(f"{method}: {reply['error'].get('message', reply['error'])}")
                result: dict[str, Any] = reply.get("result", {})
                return result
            if "method" in reply:
                self.events.append(reply)

    def wait_event(
        self,
        method: str,
        session_id: str | None = None,
        since: int = 0,
        timeout_s: float | None = None,
    ) -> dict[str, Any]:
        """The first event ``method`` (of ``session_id``) at index ``since`` or later in
        `events`, reading more from the browser until it arrives."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        index = since
        while True:
            while index < len(self.events):
                ev = self.events[index]
                index += 1
                if ev.get("method") == method and (
                    session_id is None or ev.get("sessionId") == session_id
                ):
                    return ev
            msg = self._receive(deadline, method)
            if "method" in msg:
                self.events.append(msg)

    def _receive(self, deadline: float, what: str) -> dict[str, Any]:
        while b"\0" not in self._buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise BrowserError(f"{what}: no answer from the browser in time")
            ready, _, _ = select.select([self._read_fd], [], [], remaining)
            if not ready:
                continue
            chunk = os.read(self._read_fd, 1 << 20)
            if not chunk:
                raise BrowserError(f"{what}: the browser has exited{self._stderr_tail()}")
            self._buffer += chunk
        raw, self._buffer = self._buffer.split(b"\0", 1)
        msg: dict[str, Any] = json.loads(raw)
        return msg

    def _stderr_tail(self) -> str:
        try:
            lines = self._stderr_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return (": " + " | ".join(lines[-5:])) if lines else ""

    # --- pages ------------------------------------------------------------------------
    def new_page(self, width: int = 1280, height: int = 900, scale: float = 1.0) -> Page:
        """A new tab of ``width`` x ``height`` CSS pixels (``scale`` device pixels each)."""
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"
        ]
        page = Page(self, target, session)
        for domain in ("Page", "Runtime", "Network", "Log"):
            self.call(f"{domain}.enable", session_id=session)
        self.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": width, "height": height, "deviceScaleFactor": scale, "mobile": False},
            session_id=session,
        )
        return page

    # --- lifetime ---------------------------------------------------------------------
    def close(self) -> None:
        """Ask the browser to exit, then end its process group; remove the profile."""
        if self._proc.poll() is None:
            try:
                self.call("Browser.close", timeout_s=5.0)
            except BrowserError:
                pass
            try:
                self._proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                pass
        try:  # helpers (GPU, renderer, zygote) share its process group
            os.killpg(self._proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self._proc.wait()
        for fd in (self._write_fd, self._read_fd):
            try:
                os.close(fd)
            except OSError:
                pass
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Page:
    """One tab, attached through its own CDP session."""

    def __init__(self, browser: Browser, target_id: str, session_id: str) -> None:
        self.browser = browser
        self.target_id = target_id
        self.session_id = session_id

    def call(self, method: str, params: dict[str, Any] | None = None) -> dict[str, Any]:
        return self.browser.call(method, params, session_id=self.session_id)

    def _events(self, method: str) -> list[dict[str, Any]]:
        return [
            e["params"]
            for e in self.browser.events
            if e.get("method") == method and e.get("sessionId") == self.session_id
        ]

    def goto(self, url: str, timeout_s: float | None = None) -> None:
        """Navigate and wait for the load event; a failed navigation raises."""
        since = len(self.browser.events)
        nav = self.call("Page.navigate", {"url": url})
        if nav.get("errorText"):
            raise BrowserError(f"{url}: {nav['errorText']}")
        self.browser.wait_event("Page.loadEventFired", self.session_id, since, timeout_s)

    def evaluate(self, expression: str, await_promise: bool = False) -> Any:
        """The value of a JavaScript expression (JSON-serialisable results only)."""
        res = self.call(
            "Runtime.evaluate",
            {"expression": expression, "returnByValue": True, "awaitPromise": await_promise},
        )
        if "exceptionDetails" in res:
            details = res["exceptionDetails"]
            text = details.get("exception", {}).get("description") or details.get("text")
            raise BrowserError(f"evaluate({expression!r}): {text}")
        return res["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float = 30.0, poll_s: float = 0.1) -> Any:
        """Poll a JavaScript expression until it is truthy; return its value."""
        deadline = time.monotonic() + timeout_s
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() >= deadline:
                raise BrowserError(f"waited {timeout_s:g} s for {expression!r}")
            time.sleep(poll_s)

    def bounding_box(self, selector: str) -> dict[str, float]:
        """Page coordinates (CSS pixels) of the first element matching ``selector``."""
        box = self.evaluate(
            "(() => { const e = document.querySelector(" + json.dumps(selector) + ");"
            " if (!e) return null; const r = e.getBoundingClientRect();"
            " return {x: r.left + window.scrollX, y: r.top + window.scrollY,"
            " width: r.width, height: r.height}; })()"
        )
        if box is None:
            raise BrowserError(f"no element matches {selector!r}")
        return dict(box)

    def screenshot(self, clip: dict[str, float] | None = None, full_page: bool = False) -> bytes:
        """A PNG of the viewport, of ``clip`` (page coordinates, e.g. a `bounding_box`)
        or of the whole page."""
        params: dict[str, Any] = {"format": "png", "captureBeyondViewport": full_page}
        if clip is not None:
            params["clip"] = {**clip, "scale": 1}
            params["captureBeyondViewport"] = True
        elif full_page:
            size = self.evaluate(
                "({width: document.documentElement.scrollWidth,"
                " height: document.documentElement.scrollHeight})"
            )
            params["clip"] = {"x": 0, "y": 0, **size, "scale": 1}
        return base64.b64decode(self.call("Page.captureScreenshot", params)["data"])

    @property
    def requests(self) -> list[str]:
        """URLs of every request the page made (including data: URLs)."""
        return [p["request"]["url"] for p in self._events("Network.requestWillBeSent")]

    @property
    def errors(self) -> list[str]:
        """Uncaught exceptions, console errors and browser log errors of the page."""
        out = [
            p["exceptionDetails"].get("exception", {}).get("description")
            or p["exceptionDetails"].get("text", "")
            for p in self._events("Runtime.exceptionThrown")
        ]
        out += [
            " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", []))
            for p in self._events("Runtime.consoleAPICalled")
            if p.get("type") == "error"
        ]
        out += [
            p["entry"].get("text", "")
            for p in self._events("Log.entryAdded")
            if p["entry"].get("level") == "error"
        ]
        return out


def png_pixels(png: bytes) -> np.ndarray:
    """A PNG as an ``(H, W, 3)`` uint8 RGB array."""
    from PIL import Image

    with Image.open(io.BytesIO(png)) as img:
        return np.asarray(img.convert("RGB"))


def distinct_pixel_fraction(png: bytes, tolerance: int = 24) -> float:
    """Fraction of pixels whose colour differs from the image's most common colour (the
    background) by more than ``tolerance`` in any channel: 0.0 for a blank image."""
    px = png_pixels(png).reshape(-1, 3).astype(np.int16)
    if len(px) == 0:
        return 0.0
    colours, counts = np.unique(px, axis=0, return_counts=True)
    background = colours[np.argmax(counts)]
    return float(np.mean(np.any(np.abs(px - background) > tolerance, axis=1)))

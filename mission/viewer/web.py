"""Rerun's web viewer for a recording, served on this machine (``ariadne view DIR --web``).

The ``rerun`` command-line program shipped in ``rerun-sdk`` hosts both the web viewer
(HTTP) and a Rerun relay (gRPC) that serves the ``.rrd`` to it: ``rerun FILE --serve-web
--web-viewer-port P --port G --bind 127.0.0.1``. Loopback only; nothing is fetched from
outside (the viewer's assets are in the wheel).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from perception.errors import InputError


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def rerun_cli() -> list[str]:
    """The ``rerun`` program of the installed SDK (beside this Python, or on PATH)."""
    here = Path(sys.executable).with_name("rerun")
    if here.is_file():
        return [str(here)]
    found = shutil.which("rerun")
    if found:
        return [found]
    return [sys.executable, "-m", "rerun"]


@dataclass
class WebViewer:
    """A running web viewer: open `url` in a browser; `close` stops it."""

    process: subprocess.Popen[bytes]
    web_port: int
    grpc_port: int
    host: str = "localhost"

    @property
    def url(self) -> str:
        relay = f"rerun+http://{self.host}:{self.grpc_port}/relay"
        return f"http://{self.host}:{self.web_port}/?url={urllib.parse.quote(relay, safe='')}"

    def close(self) -> None:
        # The `rerun` entry point is a Python wrapper that execs nothing: it starts the
        # viewer binary as its child. Stopping the wrapper alone orphans the binary (and
        # its ports), so the viewer runs in its own process group and the group is stopped.
        try:
            pgid = os.getpgid(self.process.pid)
        except ProcessLookupError:
            return
        for sig, wait_s in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 10.0)):
            try:
                os.killpg(pgid, sig)
            except ProcessLookupError:
                break
            try:
                self.process.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                continue
            # the wrapper is gone; make sure nothing of its group outlives it
            try:
                os.killpg(pgid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            break

    def __enter__(self) -> WebViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve_web_viewer(
    rrd: Path | str,
    web_port: int | None = None,
    grpc_port: int | None = None,
    timeout_s: float = 60.0,
) -> WebViewer:
    """Serve ``rrd`` with Rerun's web viewer on loopback; returns once the page answers.

    :raises InputError: no such file. :raises RuntimeError: the viewer did not come up.
    """
    path = Path(rrd)
    if not path.is_file():
        raise InputError(f"{path}: no such recording file")
    web_port = web_port or free_port()
    grpc_port = grpc_port or free_port()
    cmd = [
        *rerun_cli(),
        str(path),
        "--serve-web",
        "--bind",
        "127.0.0.1",
        "--web-viewer-port",
        str(web_port),
        "--port",
        str(grpc_port),
    ]
    err_log = tempfile.TemporaryFile()  # never a pipe: a full pipe would block the viewer
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_log, start_new_session=True)
    viewer = WebViewer(proc, web_port, grpc_port)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            err_log.seek(0)
            err = err_log.read().decode(errors="replace")[-2000:]
            raise RuntimeError(f"rerun web viewer exited ({proc.returncode}): {err}")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=2) as r:
                if r.status == 200:
                    return viewer
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.2)
    viewer.close()
    raise RuntimeError(f"rerun web viewer did not answer on port {web_port} in {timeout_s:.0f} s")

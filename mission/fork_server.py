"""Campaign missions forked from a warmed-up server process (issue 19: reuse, isolated).

Starting a mission process costs seconds before its first tick (imports of Open3D, GTSAM,
scipy, py_trees; loading the numba kernels from their cache). A campaign pays that once:
a `multiprocessing` fork server imports everything and loads the kernels
(:mod:`mission.fork_server_preload`), and every mission is a *fresh fork* of that server.
Isolation is that of a process per mission: a mission that crashes, hangs or leaks
affects no other (each is its own process, killed at its time limit), and no mission
sees state left by another (each starts from the pristine server image, never from a
process that already ran a mission).

The server is single-threaded when it forks (BLAS, OpenMP and numba pinned to one thread,
as the campaign pins every mission; nothing in the preload starts a thread), so forking
it is safe.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import sys
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

#: one thread per mission, as `mission.campaign` gives its mission processes
SINGLE_THREAD_ENV = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMBA_NUM_THREADS",
)

_lock = threading.Lock()
_context: Any = None


@dataclass(slots=True)
class Finished:
    """A mission process's end: exit code (None = killed at the time limit), its output."""

    exit_code: int | None
    stdout: str
    stderr: str


def _get_context() -> Any:
    """The fork-server context, its server preloading the mission modules (started on the
    first mission; the environment it inherits pins every library to one thread)."""
    global _context
    with _lock:
        if _context is None:
            for var in SINGLE_THREAD_ENV:
                os.environ.setdefault(var, "1")
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload(["mission.fork_server_preload"])
            _context = ctx
        return _context


def _child(argv: list[str], out_path: str, err_path: str) -> None:
    """In the forked process: the mission CLI with stdout/stderr (also the C level) to files."""
    out = os.open(out_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    err = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.dup2(out, 1)
    os.dup2(err, 2)
    sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
    sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
    from mission.cli import main

    code = main(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(code)


def run_forked(argv: list[str], timeout_s: float) -> Finished:
    """Run ``ariadne ARGV`` (e.g. ``["run", "--world", "office", ..., "--json"]``) in a
    process forked from the server; wait up to ``timeout_s`` (then kill it)."""
    ctx = _get_context()
    with tempfile.TemporaryDirectory(prefix="ariadne-mission-") as tmp:
        out_path, err_path = str(Path(tmp) / "stdout"), str(Path(tmp) / "stderr")
        proc = ctx.Process(target=_child, args=(list(argv), out_path, err_path), daemon=False)
        with _lock:  # one fork request at a time
            proc.start()
        proc.join(timeout_s)
        code: int | None = proc.exitcode
        if proc.is_alive():
            proc.kill()
            proc.join()
            code = None
        stdout = Path(out_path).read_text(errors="replace") if Path(out_path).exists() else ""
        stderr = Path(err_path).read_text(errors="replace") if Path(err_path).exists() else ""
    return Finished(code, stdout, stderr)

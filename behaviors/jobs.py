"""Long computations off the tick thread: a small job runner owned by the executive.

A leaf whose work takes more than a few milliseconds (a path-local consistency check, A*
home, frontier selection on a big map) does not compute inside ``update()``: it takes what
the job needs from the world model on the tick thread (immutable snapshots), submits a
function of them and returns RUNNING until the result is there (py_trees' "Action
Behaviour" guidance: the behaviour itself should not be doing the work). DESIGN.md "Long
work" (issue 18).

- **threads**: jobs run on a worker thread (the compiled kernels release the GIL), so the
  tick, the controller and the e-stop never wait for them;
- **lockstep** (the simulator): a job runs when it is submitted and its result is visible
  ``delay_ticks`` executive ticks later (0: within the submitting tick, exactly as if the
  leaf had computed it itself), so a seed still fixes the mission.

Cancellation is cooperative: :meth:`Job.cancel` sets the job's :class:`CancelToken`; a job
checks it between its stages (:meth:`CancelToken.check` raises :class:`JobCancelled`). A
cancelled job's result is never delivered, even when it finishes later ("late result
dropped"). A job that raises delivers the exception: the leaf turns it into FAILURE with
the reason.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Generic, Literal, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")
JobMode = Literal["threads", "lockstep"]


class JobCancelled(Exception):
    """The job was cancelled (raised by :meth:`CancelToken.check` and :meth:`Job.result`)."""


class CancelToken:
    """Set by :meth:`Job.cancel`; the job's function checks it between its stages."""

    def __init__(self) -> None:
        self._event = threading.Event()

    @property
    def cancelled(self) -> bool:
        return self._event.is_set()

    def cancel(self) -> None:
        self._event.set()

    def check(self) -> None:
        """:raises JobCancelled: the job was cancelled (stop working, nothing to return)."""
        if self._event.is_set():
            raise JobCancelled("cancelled")


class JobState(enum.Enum):
    PENDING = "pending"  # submitted, not started (threads) / result not yet due (lockstep)
    RUNNING = "running"  # on a worker thread
    DONE = "done"  # finished with a result
    FAILED = "failed"  # finished with an exception
    CANCELLED = "cancelled"  # cancelled: no result is ever delivered


class Job(Generic[T]):
    """One submitted computation. The tick thread polls :meth:`done`, then :meth:`result`.

    :param name: what it computes (feedback, logs).
    :param submitted_s: wall time of the submission (``time.monotonic``), s.
    """

    def __init__(self, name: str, due_tick: int | None = None) -> None:
        self.name = name
        self.token = CancelToken()
        self.submitted_s = time.monotonic()
        self.finished_s: float | None = None
        self._due_tick = due_tick  # lockstep: visible from this executive tick on
        self._runner_tick: Callable[[], int] = lambda: 0
        self._lock = threading.Lock()
        self._state = JobState.PENDING
        self._value: T | None = None
        self._error: BaseException | None = None

    # --- the worker side ------------------------------------------------------------------
    def _run(self, fn: Callable[[CancelToken], T]) -> None:
        with self._lock:
            if self._state is JobState.CANCELLED:  # cancelled before it started
                self.finished_s = time.monotonic()
                return
            self._state = JobState.RUNNING
        try:
            value = fn(self.token)
        except JobCancelled:
            self._finish(JobState.CANCELLED, None, None)
        except BaseException as exc:  # delivered to the leaf, which fails with the reason
            self._finish(JobState.FAILED, None, exc)
        else:
            self._finish(JobState.DONE, value, None)

    def _finish(self, state: JobState, value: T | None, error: BaseException | None) -> None:
        with self._lock:
            self.finished_s = time.monotonic()
            if self._state is JobState.CANCELLED or self.token.cancelled:
                self._state = JobState.CANCELLED  # a late result is dropped, never applied
                if state is not JobState.CANCELLED:
                    log.debug("job %s: late result dropped (cancelled)", self.name)
                return
            self._state, self._value, self._error = state, value, error

    # --- the tick side --------------------------------------------------------------------
    @property
    def state(self) -> JobState:
        with self._lock:
            state = self._state
        if state in (JobState.DONE, JobState.FAILED) and not self._due():
            return JobState.PENDING
        return state

    def _due(self) -> bool:
        return self._due_tick is None or self._runner_tick() >= self._due_tick

    def done(self) -> bool:
        """The result (or the exception) is there, or the job was cancelled."""
        return self.state in (JobState.DONE, JobState.FAILED, JobState.CANCELLED)

    def result(self) -> T:
        """The job's value. :raises: the job's exception; `JobCancelled` if cancelled;
        `RuntimeError` if not done yet."""
        state = self.state
        if state is JobState.CANCELLED:
            raise JobCancelled(f"{self.name}: cancelled")
        if state is JobState.FAILED:
            assert self._error is not None
            raise self._error
        if state is not JobState.DONE:
            raise RuntimeError(f"{self.name}: not done (poll done() first)")
        return self._value  # type: ignore[return-value]  # T, set with DONE

    def cancel(self) -> None:
        """Ask the job to stop; its result, if it still comes, is dropped."""
        self.token.cancel()
        with self._lock:
            if self._state is not JobState.CANCELLED:
                self._state = JobState.CANCELLED
                self._value = None
                self._error = None

    def elapsed_s(self) -> float:
        """Wall time since submission (until it finished), s."""
        end = self.finished_s if self.finished_s is not None else time.monotonic()
        return end - self.submitted_s


class JobRunner:
    """Runs leaves' jobs: on worker threads (``threads``) or at submission with the result
    due ``delay_ticks`` ticks later (``lockstep``). The executive calls :meth:`advance`
    once per tick before ticking the tree and :meth:`shutdown` at the end.

    :param workers: worker threads (``threads``); jobs beyond them queue in order.
    """

    def __init__(self, mode: JobMode = "lockstep", delay_ticks: int = 0, workers: int = 1) -> None:
        if delay_ticks < 0:
            raise ValueError(f"delay_ticks must be >= 0, got {delay_ticks}")
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.mode: JobMode = mode
        self.delay_ticks = int(delay_ticks)
        self.tick = 0
        self._workers = int(workers)
        self._pool: ThreadPoolExecutor | None = None
        self._jobs: list[Job[object]] = []
        self.submitted = 0
        self.cancelled = 0

    def advance(self) -> None:
        """One executive tick passed (lockstep results come due by ticks)."""
        self.tick += 1
        self._jobs = [j for j in self._jobs if not j.done()]

    def submit(self, name: str, fn: Callable[[CancelToken], T]) -> Job[T]:
        """Run ``fn(token)`` as a job; its inputs must be snapshots (the world model keeps
        changing on the tick thread while a threaded job runs)."""
        self.submitted += 1
        if self.mode == "lockstep":
            job: Job[T] = Job(name, due_tick=self.tick + self.delay_ticks)
            job._runner_tick = lambda: self.tick
            job._run(fn)
        else:
            job = Job(name)
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self._workers, thread_name_prefix="ariadne-job")
            self._pool.submit(job._run, fn)
        self._jobs.append(job)  # type: ignore[arg-type]
        return job

    def cancel(self, job: Job[T]) -> None:
        """Cancel ``job`` (idempotent); counts cancellations of unfinished jobs."""
        if not job.done():
            self.cancelled += 1
        job.cancel()

    def active(self) -> list[Job[object]]:
        """Jobs not yet delivered (running, queued or not yet due)."""
        return [j for j in self._jobs if not j.done()]

    def shutdown(self) -> None:
        """Cancel every unfinished job and stop the workers (does not wait for a job that
        is inside a compiled kernel; its result is dropped)."""
        for job in self._jobs:
            self.cancel(job)
        self._jobs = []
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

"""Decorators that run on the mission clock (lock-step simulation runs faster than real time).

- `RateLimit`: tick the child at most once per period, like Nav2's ``RateController``; a
  child still RUNNING keeps being ticked. Between ticks the decorator reports
  ``when_skipped`` (by default the child's last result), so a periodic check can sit in a
  parallel next to the work it watches.
- `MissionTimeout`: py_trees' ``Timeout`` measured on the mission clock instead of
  ``time.monotonic()`` (which would make a simulated 60 s timeout last 60 wall seconds).

Both read the clock from the ``/mission`` blackboard key (`MissionContext.now()`).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Literal

import py_trees
from py_trees.common import Access, Status
from pydantic import Field, model_validator

from behaviors.base import absolute_key
from behaviors.context import MissionContext
from behaviors.params import BehaviourParams


class RateLimitParams(BehaviourParams):
    period_s: float | None = Field(None, gt=0, description="tick the child at most this often, s")
    hz: float | None = Field(None, gt=0, description="or at most this rate, Hz")
    when_skipped: Literal["last", "success", "failure", "running"] = Field(
        "last", description="status between ticks of the child"
    )

    @model_validator(mode="after")
    def _one_of(self) -> RateLimitParams:
        if (self.period_s is None) == (self.hz is None):
            raise ValueError("give exactly one of period_s or hz")
        return self

    @property
    def period(self) -> float:
        return self.period_s if self.period_s is not None else 1.0 / float(self.hz or 1.0)


class _MissionClockDecorator(py_trees.decorators.Decorator):
    def __init__(
        self, name: str, child: py_trees.behaviour.Behaviour, remap: Mapping[str, str] | None
    ) -> None:
        super().__init__(name=name, child=child)
        self.bb = self.attach_blackboard_client(name=name)
        target = (remap or {}).get("mission")
        self.bb.register_key(
            "mission", access=Access.READ, remap_to=absolute_key(target) if target else None
        )

    def now(self) -> float:
        mission: MissionContext = self.bb.get("mission")
        return mission.now()


_SKIPPED = {"success": Status.SUCCESS, "failure": Status.FAILURE, "running": Status.RUNNING}


class RateLimit(_MissionClockDecorator):
    """Tick the child at most once per ``period_s`` of mission time (Nav2 RateController).

    The first tick after the decorator is (re-)entered ticks the child at once. A RUNNING
    child is ticked every tick until it finishes; the period counts from its completion.
    Reads ``mission`` (clock). Returns the child's status when it was ticked, otherwise
    ``when_skipped`` ("last": the child's last result, SUCCESS before any).
    """

    def __init__(
        self,
        name: str,
        child: py_trees.behaviour.Behaviour,
        params: RateLimitParams,
        remap: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(name=name, child=child, remap=remap)
        self.params = params
        self.period_s = params.period
        self._last_done_s: float | None = None
        self._last_result = Status.SUCCESS

    def tick(self) -> Iterator[py_trees.behaviour.Behaviour]:
        if self.status != Status.RUNNING:
            self.initialise()
        now = self.now()
        due = (
            self._last_done_s is None
            or self.decorated.status == Status.RUNNING
            or now - self._last_done_s >= self.period_s - 1e-9  # float clock sums
        )
        if due:
            yield from self.decorated.tick()
            child = self.decorated.status
            if child != Status.RUNNING:
                self._last_done_s = now
                self._last_result = child
            new_status = child
            self.feedback_message = f"ticked child: {child.value}"
        else:
            skip = self.params.when_skipped
            new_status = self._last_result if skip == "last" else _SKIPPED[skip]
            left = self.period_s - (now - (self._last_done_s or now))
            self.feedback_message = f"next tick of the child in {left:.1f} s"
        if new_status != Status.RUNNING:
            self.stop(new_status)
        self.status = new_status
        yield self

    def stop(self, new_status: Status) -> None:
        if new_status == Status.INVALID:
            # re-entered later: tick the child at once again (Nav2 resets on halt)
            self._last_done_s = None
            self._last_result = Status.SUCCESS
        super().stop(new_status)

    def update(self) -> Status:  # pragma: no cover - tick() is overridden
        return self.status


class TimeoutParams(BehaviourParams):
    duration_s: float = Field(..., gt=0, description="mission-time limit of the child, s")


class MissionTimeout(_MissionClockDecorator):
    """FAILURE (and the child stopped) when the child runs longer than ``duration_s``.

    Reads ``mission`` (clock). Otherwise reflects the child's status.
    """

    def __init__(
        self,
        name: str,
        child: py_trees.behaviour.Behaviour,
        params: TimeoutParams,
        remap: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(name=name, child=child, remap=remap)
        self.params = params
        self.duration_s = params.duration_s
        self.finish_s = 0.0

    def initialise(self) -> None:
        self.finish_s = self.now() + self.duration_s
        self.feedback_message = ""

    def update(self) -> Status:
        now = self.now()
        child = self.decorated.status
        if child == Status.RUNNING and now > self.finish_s:
            self.feedback_message = f"timed out after {self.duration_s:.1f} s"
            self.decorated.stop(Status.INVALID)
            return Status.FAILURE
        if child == Status.RUNNING:
            self.feedback_message = f"{self.finish_s - now:.1f} s left"
        else:
            self.feedback_message = "child finished before the timeout"
        return child

"""Condition leaves: instantaneous checks that return SUCCESS or FAILURE, never RUNNING."""

from __future__ import annotations

import math
from typing import Any, Literal

from py_trees.common import Status
from pydantic import Field

from behaviors.base import AriadneBehaviour, P
from behaviors.params import BehaviourParams, NoParams
from behaviors.registry import register


class Condition(AriadneBehaviour[P]):
    """Base of the condition leaves (``IS_CONDITION``: never RUNNING, no motion)."""

    IS_CONDITION = True


class IsHomeParams(BehaviourParams):
    tolerance_m: float | None = Field(
        None, gt=0, description="distance to the start, m (default executive.home_tolerance_m)"
    )


@register
class IsHome(Condition[IsHomeParams]):
    """Is the robot at its start pose?

    Reads ``world`` (SLAM pose), ``mission`` (start pose; the rewinder's corrected pose
    while rewinding), ``config`` (``executive.home_tolerance_m``).
    SUCCESS when the estimated position is within ``tolerance_m`` of the start; FAILURE
    otherwise.
    """

    kind = "IsHome"
    Params = IsHomeParams
    READS = ("world", "mission", "config")

    def update(self) -> Status:
        p = self.params
        tol = p.tolerance_m or self.config.executive.home_tolerance_m
        d = self.mission.distance_home_m(self.world)
        if d <= tol:
            return self.succeed(f"home: {d:.2f} m from the start (<= {tol:.2f} m)")
        return self.fail(f"not home: {d:.2f} m from the start")


class MissionTimeExceededParams(BehaviourParams):
    budget: Literal["explore", "mission"] = Field(
        "explore",
        description="which budget: executive.explore_time_s or executive.mission_time_limit_s",
    )
    limit_s: float | None = Field(None, gt=0, description="explicit limit, s (overrides budget)")


@register
class MissionTimeExceeded(Condition[MissionTimeExceededParams]):
    """Has the mission clock passed a time budget?

    Reads ``mission`` (clock, start time) and ``config`` (``executive.explore_time_s`` /
    ``executive.mission_time_limit_s``). SUCCESS when the time since the mission started
    is at least the limit; FAILURE before.
    """

    kind = "MissionTimeExceeded"
    Params = MissionTimeExceededParams
    READS = ("mission", "config")

    def update(self) -> Status:
        p = self.params
        ex = self.config.executive
        limit = p.limit_s or (
            ex.explore_time_s if p.budget == "explore" else ex.mission_time_limit_s
        )
        t = self.mission.elapsed_s()
        if t >= limit:
            return self.succeed(f"{p.budget} budget spent: {t:.1f} s >= {limit:.1f} s")
        return self.fail(f"{limit - t:.1f} s of the {p.budget} budget left")


class TurnBackDueParams(BehaviourParams):
    margin: float = Field(
        1.2,
        ge=1.0,
        description="the rewind estimate is multiplied by this (37 measured rewinds took"
        " 0.96-1.09x the estimate; rewind.pace_drive_factor)",
    )
    reserve_s: float = Field(30.0, ge=0, description="time kept back on top of the estimate, s")
    period_s: float = Field(
        5.0, gt=0, description="re-estimate at most this often, s (mission time)"
    )
    battery_reserve: float = Field(
        0.1,
        ge=0,
        lt=1,
        description="with a battery reading: the charge to arrive home with, fraction; the"
        " battery's time left is the charge above it over the drain rate measured so far",
    )
    battery_min_s: float = Field(
        60.0,
        gt=0,
        description="measure the drain rate over at least this long before trusting it, s",
    )


@register
class TurnBackDue(Condition[TurnBackDueParams]):
    """Is it time to turn back, so that a rewind home still fits the mission's time?

    Reads ``world.rewind_keyframes()`` (the way back), ``mission`` (clock) and ``config``
    (``executive.mission_time_limit_s``; ``rewind.pace_drive_factor`` /
    ``pace_s_per_rad_in_place``; the top speed of ``controller`` and ``robot``).
    SUCCESS when the time since the start, plus the estimated rewind of the recorded
    trajectory (`planning.rewind.estimate_rewind`) times ``margin``, plus ``reserve_s``,
    reaches the mission's time limit; FAILURE before. Writes the event ``turn_back`` (the
    estimate) when it first succeeds.

    With a battery reading (``mission.observation.extras["battery_fraction"]``) the time
    left is also bounded by the battery: the charge above ``battery_reserve`` over the
    mean drain rate since the first reading (once ``battery_min_s`` of it is measured).

    The rewind is the default tree's slowest way home (1.0-1.5x the exploration's time in
    the measured missions, which revisit places) and its fallback whenever the map fails:
    budgeting for it keeps every way home inside the limit. Put it next to
    `MissionTimeExceeded` in the exploration's selector.
    """

    kind = "TurnBackDue"
    Params = TurnBackDueParams
    READS = ("world", "mission", "config")

    # per-instance state once assigned; these class defaults stand in until then, so the
    # leaf also works unset-up (ticked alone in a test)
    _next_s = -math.inf  # mission time of the next re-estimate, s
    _estimate: Any = None  # the last `planning.rewind.RewindEstimate`
    _logged = False
    _battery0: tuple[float, float] | None = None  # (t s, charge) of the first reading

    def _battery_left_s(self, t: float) -> float | None:
        """Seconds until the battery reaches ``battery_reserve`` at the drain rate measured
        since its first reading; None without a reading or before the rate is known."""
        p = self.params
        obs = self.mission.observation
        level = None if obs is None else obs.extras.get("battery_fraction")
        if level is None or not math.isfinite(float(level)):
            return None
        level = float(level)
        if self._battery0 is None:
            self._battery0 = (t, level)
            return None
        t0, level0 = self._battery0
        if t - t0 < p.battery_min_s:
            return None
        rate = (level0 - level) / (t - t0)  # fraction per second
        if rate <= 0.0:
            return math.inf  # charging, or a reading that does not move
        return max(0.0, (level - p.battery_reserve) / rate)

    def update(self) -> Status:
        from planning.rewind import estimate_rewind

        p = self.params
        t = self.mission.elapsed_s()
        left = self.config.executive.mission_time_limit_s - t
        limited_by = "time limit"
        battery_s = self._battery_left_s(t)
        if battery_s is not None and battery_s < left:
            left, limited_by = battery_s, "battery"
        refresh = self._estimate is None or t >= self._next_s
        if refresh:
            cfg = self.config
            v_max = min(cfg.controller.max_linear_mps, cfg.robot.max_linear_mps)
            self._estimate = estimate_rewind(self.world.rewind_keyframes(), cfg.rewind, v_max)
        est = self._estimate
        needed = p.margin * est.duration_s + p.reserve_s
        if refresh:
            # the estimate grows by up to 1 s a second of driving: near the turn-back a
            # stale one would turn back late, so it is renewed every second there
            close = left - needed < 4.0 * p.period_s
            self._next_s = t + (min(1.0, p.period_s) if close else p.period_s)
        by = "the battery" if limited_by == "battery" else "the mission's time limit"
        if needed >= left:
            if not self._logged:
                self._logged = True
                self.mission.log(
                    "turn_back",
                    elapsed_s=round(t, 1),
                    left_s=round(left, 1),
                    needed_s=round(needed, 1),
                    margin=p.margin,
                    reserve_s=p.reserve_s,
                    limited_by=limited_by,
                    rewind=est.to_dict(),
                )
            return self.succeed(
                f"turn back: a rewind of {est.waypoints} waypoints ({est.distance_m:.0f} m,"
                f" {est.turn_in_place_rad:.0f} rad of turns on the spot) needs {needed:.0f} s,"
                f" {left:.0f} s left by {by}"
            )
        return self.fail(f"{left - needed:.0f} s of exploration left before turning back (by {by})")


class BatteryBelowParams(BehaviourParams):
    fraction: float = Field(0.3, ge=0, le=1, description="threshold, fraction of full charge")


@register
class BatteryBelow(Condition[BatteryBelowParams]):
    """Is the battery below a threshold?

    Reads ``mission.observation.extras["battery_fraction"]`` (the robot's last reading).
    SUCCESS when the charge is below ``fraction``; FAILURE when above or when the robot
    reports no battery level.
    """

    kind = "BatteryBelow"
    Params = BatteryBelowParams
    READS = ("mission",)

    def update(self) -> Status:
        p = self.params
        obs = self.mission.observation
        level = None if obs is None else obs.extras.get("battery_fraction")
        if level is None or not math.isfinite(float(level)):
            return self.fail("no battery reading")
        if float(level) < p.fraction:
            return self.succeed(f"battery low: {float(level):.0%} < {p.fraction:.0%}")
        return self.fail(f"battery {float(level):.0%}")


@register
class ExplorationComplete(Condition[NoParams]):
    """Is there nothing left to explore?

    Reads ``mission.exploration_complete`` (set by `Explore` when no reachable frontier is
    left) and ``mission.exploration_ended`` (set by the executive for a resumed mission,
    whose exploration ended before the process died). SUCCESS if either is set; FAILURE
    otherwise.
    """

    kind = "ExplorationComplete"
    Params = NoParams
    READS = ("mission",)

    def update(self) -> Status:
        m = self.mission
        if m.exploration_ended:
            return self.succeed("exploration ended earlier (resumed mission)")
        if m.exploration_complete:
            return self.succeed("no reachable frontier left")
        return self.fail("frontiers left to explore")


@register
class ExplorationStuck(Condition[NoParams]):
    """Did exploration end because the robot is stuck rather than done?

    Reads ``mission.exploration_outcome`` (set by `Explore`: ``"stuck"`` when no frontier
    is reachable because the map cuts the robot off, even after backing out along its
    trajectory). SUCCESS when stuck; FAILURE otherwise (exploring, complete, or ended by
    something else). A tree can branch on it, e.g. to rewind home at once: a map that
    encloses the robot is a poor map to plan home on.
    """

    kind = "ExplorationStuck"
    Params = NoParams
    READS = ("mission",)

    def update(self) -> Status:
        if self.mission.exploration_outcome == "stuck":
            return self.succeed("exploration ended stuck")
        return self.fail(
            f"exploration not stuck ({self.mission.exploration_outcome or 'no outcome'})"
        )


class PathHomeConsistentParams(BehaviourParams):
    max_age_s: float | None = Field(
        None, gt=0, description="FAILURE if the last check is older than this, s"
    )


@register
class PathHomeConsistent(Condition[PathHomeConsistentParams]):
    """Did the last path-local consistency check find the way home consistent?

    Reads ``mission.consistency_checks`` (written by `CheckPathConsistency`).
    SUCCESS when the latest check exists, is consistent and (with ``max_age_s``) recent
    enough; FAILURE otherwise (no check yet counts as not known to be consistent).
    """

    kind = "PathHomeConsistent"
    Params = PathHomeConsistentParams
    READS = ("mission",)

    def update(self) -> Status:
        p = self.params
        last = self.mission.last_consistency
        if last is None:
            return self.fail("no consistency check yet")
        age = self.mission.now() - last.t
        if p.max_age_s is not None and age > p.max_age_s:
            return self.fail(f"last check is {age:.1f} s old (> {p.max_age_s:.1f} s)")
        if last.consistent:
            return self.succeed(f"path home consistent ({last.scans} scans, {age:.1f} s ago)")
        return self.fail(f"path home INCONSISTENT ({last.scans} scans, {age:.1f} s ago)")

"""Frontier exploration leaf (Yamauchi 1997 / explore_lite, via `planning.frontiers`)."""

from __future__ import annotations

import math
from typing import Any

from py_trees.common import Status
from pydantic import Field

from behaviors.base import AriadneBehaviour
from behaviors.maps import costmap_for, plan_xy
from behaviors.params import BehaviourParams
from behaviors.registry import register
from perception.errors import PerceptionError
from planning.errors import PlanningError


class ExploreParams(BehaviourParams):
    replan_period_s: float | None = Field(
        None, gt=0, description="re-select the frontier this often, s (planning.replan_period_s)"
    )
    no_goal_timeout_s: float = Field(
        15.0, gt=0, description="FAILURE after this long without a reachable frontier, s"
    )
    min_time_s: float = Field(
        10.0, ge=0, description="'no frontier' means complete only after exploring this long, s"
    )


@register
class Explore(AriadneBehaviour[ExploreParams]):
    """Drive to frontiers until nothing is left to explore.

    Reads ``world`` (``obstacle_grid()``, ``grid()``, ``pose()``, ``map_version``),
    ``config`` (planning, controller, robot), ``mission`` (clock, tick period); writes
    ``mission.exploration_complete``; commands ``robot``.
    RUNNING while exploring; SUCCESS when the frontier explorer reports exploration
    complete; FAILURE when no frontier has been reachable for ``no_goal_timeout_s``.
    ``terminate()`` stops the robot (the frontier blacklist survives re-entry).
    """

    kind = "Explore"
    Params = ExploreParams
    READS = ("robot", "world", "config")
    WRITES = ("mission",)

    def setup(self, **kwargs: Any) -> None:
        self._explorer: Any = None
        self._started_s: float | None = None

    def initialise(self) -> None:
        from planning.controller import PathFollower
        from planning.frontiers import FrontierExplorer

        cfg = self.config
        if getattr(self, "_explorer", None) is None:
            self._explorer = FrontierExplorer(cfg.planning)
        self._follower = PathFollower(cfg.controller, cfg.robot)
        self._goal: tuple[float, float] | None = None
        self._last_plan_s = -math.inf
        self._no_goal_since: float | None = None
        self._goals = 0
        if getattr(self, "_started_s", None) is None:
            self._started_s = self.mission.now()

    def _select_goal(self, now: float, xy: tuple[float, float]) -> tuple[float, float] | None:
        cfg = self.config
        try:
            costmap = costmap_for(self.world, cfg, self.mission)
            grid = self.world.grid()
        except (PlanningError, PerceptionError):  # no map yet (first ticks)
            return None
        goal = self._explorer.next_goal(grid, costmap, xy, now)
        if goal is None:
            return None
        try:
            result = plan_xy(costmap, xy, goal)
        except PlanningError as exc:
            self._explorer.mark_unreachable(goal)
            self.mission.log("explore_goal_unreachable", x=goal[0], y=goal[1], reason=str(exc))
            return None
        self._follower.set_path(result.path_xy)
        return (float(goal[0]), float(goal[1]))

    def update(self) -> Status:
        p = self.params
        mission = self.mission
        now = mission.now()
        pose = self.world.pose()
        xy = (pose.x, pose.y)
        period = p.replan_period_s or self.config.planning.replan_period_s
        if self._goal is None or self._follower.done or now - self._last_plan_s >= period:
            self._last_plan_s = now
            goal = self._select_goal(now, xy)
            if goal != self._goal and goal is not None:
                self._goals += 1
                mission.log("explore_goal", x=goal[0], y=goal[1])
            self._goal = goal
        if self._goal is None:
            self.robot.stop()
            explored_s = now - (self._started_s if self._started_s is not None else now)
            if self._explorer.complete and explored_s >= p.min_time_s:
                mission.exploration_complete = True
                return self.succeed("exploration complete: no frontier left")
            if self._no_goal_since is None:
                self._no_goal_since = now
            if now - self._no_goal_since > p.no_goal_timeout_s:
                return self.fail(f"no reachable frontier for {p.no_goal_timeout_s:.0f} s")
            return self.running("no reachable frontier yet; waiting for the map")
        self._no_goal_since = None
        v, w = self._follower.compute(pose, mission.dt_s)
        self.robot.command(v, w)
        return self.running(
            f"exploring: frontier ({self._goal[0]:.1f}, {self._goal[1]:.1f}), goal #{self._goals}"
        )

    def terminate(self, new_status: Status) -> None:
        self.stop_robot()

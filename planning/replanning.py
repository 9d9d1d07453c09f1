"""Replan only when a map update invalidates the current plan (depth-camera paper III-D).

"In case of a map update, it checks whether the previous plan is still valid and replans
the path only if necessary." `Replanner` holds the current plan to one goal and, on every
`update`, checks the *remaining* part of the path (from the vertex nearest the robot) on
the new costmap; it replans when that part is blocked (an obstacle within the bare robot
radius: plans are made with radius + ``safety_margin_m``, so the margin is a hysteresis
against replanning on sensor noise), when the robot has left the path, or when there is
no plan yet. Each replan is counted with its reason.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from planning.astar import PlanResult, plan
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.paths import path_is_valid

__all__ = ["ReplanEvent", "Replanner"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ReplanEvent:
    """One (re)plan: why, from where, how long the new path is (m)."""

    reason: str  # "initial" | "path blocked" | "off path" | "forced"
    robot_xy: tuple[float, float]
    length_m: float
    map_version: int | None


class Replanner:
    """Keep a plan to ``goal_xy`` valid across map updates.

    :param config: planning parameters (``replan_off_path_m``).
    :param planner: the planning function (default `planning.astar.plan`).
    """

    def __init__(
        self,
        config: PlanningConfig | None = None,
        planner: Callable[[Costmap, ArrayLike, ArrayLike], PlanResult] = plan,
    ) -> None:
        self.config = config if config is not None else PlanningConfig.model_validate({})
        self._planner = planner
        self.goal_xy: tuple[float, float] | None = None
        self.plan: PlanResult | None = None
        self.replans = 0  # plans after the initial one for the current goal
        self.checks = 0
        self.last_reason: str | None = None
        self.events: list[ReplanEvent] = []
        self._map_version: int | None = None

    def set_goal(self, goal_xy: ArrayLike) -> None:
        """New goal: forget the plan and the replan count."""
        g = np.asarray(goal_xy, dtype=np.float64).reshape(2)
        self.goal_xy = (float(g[0]), float(g[1]))
        self.plan = None
        self.replans = 0
        self.last_reason = None
        self.events = []
        self._map_version = None

    @property
    def path_xy(self) -> np.ndarray | None:
        return None if self.plan is None else self.plan.path_xy

    def update(
        self,
        costmap: Costmap,
        robot_xy: ArrayLike,
        map_version: int | None = None,
        force: bool = False,
    ) -> bool:
        """Check the plan against the (possibly updated) costmap; replan if needed.

        :param map_version: when given and equal to the version of the last check, the map
            is unchanged and only the off-path test runs.
        :returns: True if a new plan was made (``self.plan`` changed).
        :raises PlanningError / PlanningInputError: from the planner; the old plan is
            dropped so a caller never follows an invalid path.
        """
        if self.goal_xy is None:
            raise ValueError("Replanner.update called before set_goal")
        xy = np.asarray(robot_xy, dtype=np.float64).reshape(2)
        reason: str | None = None
        if self.plan is None:
            reason = "initial"
        elif force:
            reason = "forced"
        else:
            path = self.plan.path_xy
            d = np.hypot(path[:, 0] - xy[0], path[:, 1] - xy[1])
            i = int(np.argmin(d))
            if d[i] > self.config.replan_off_path_m:
                reason = "off path"
            elif map_version is None or map_version != self._map_version:
                self.checks += 1
                # depth-camera paper III-D: is the previous plan still valid? Valid means
                # the bare robot radius is clear; new plans keep radius + safety margin, so
                # a plan is not dropped for obstacle cells that merely shift by noise.
                if not path_is_valid(
                    path, costmap, start_index=i, clearance_m=costmap.robot_radius_m
                ):
                    reason = "path blocked"
        self._map_version = map_version
        if reason is None:
            return False
        try:
            new = self._planner(costmap, xy, self.goal_xy)
        except Exception:
            self.plan = None
            raise
        if reason != "initial":
            self.replans += 1
        self.plan = new
        self.last_reason = reason
        self.events.append(
            ReplanEvent(reason, (float(xy[0]), float(xy[1])), new.length_m, map_version)
        )
        log.info("plan (%s): %.2f m to %s", reason, new.length_m, self.goal_xy)
        return True

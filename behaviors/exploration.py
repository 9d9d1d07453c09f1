"""Frontier exploration leaf (Yamauchi 1997 / explore_lite, via `planning.frontiers`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from py_trees.common import Status
from pydantic import Field

from behaviors.base import AriadneBehaviour
from behaviors.drive import drive
from behaviors.maps import clearance_for, costmap_for, plan_xy, trajectory_xy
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
    recovery_attempts: int = Field(
        2,
        ge=0,
        description="when the map cuts the robot off: back-outs along the recorded trajectory"
        " tried before the exploration ends as stuck",
    )


@register
class Explore(AriadneBehaviour[ExploreParams]):
    """Drive to frontiers until nothing is left to explore, or the robot is stuck.

    Reads ``world`` (``obstacle_grid()``, ``grid()``, ``pose()``, ``map_version``,
    ``keyframes``), ``config`` (planning, controller, robot), ``mission`` (clock, tick
    period, ``start_pose``); writes ``mission.exploration_complete`` and
    ``mission.exploration_outcome`` (``"complete"`` / ``"stuck"``), events
    ``explore_goal``, ``explore_goal_unreachable``, ``explore_recovery``,
    ``exploration_complete``, ``exploration_stuck`` (on levels also
    ``explore_vanished_frontier`` and ``explore_other_level``, `_other_levels`); commands
    ``robot``.

    Reachability, goals and plans all use the one footprint model (`planning.footprint`):
    the robot fits where its physical disc does, the safety margin only costs. A robot
    the map puts in collision (the map moved under it) explores from where backing out
    along its trajectory takes it, and drives that back-out first (`planning.retreat`).

    RUNNING while exploring; SUCCESS (``complete``) when no frontier is reachable and the
    robot's reachable free space connects to home; FAILURE (``stuck``) when none is
    reachable because the map cuts the robot off, after ``recovery_attempts`` back-outs
    towards where the map connects to home; FAILURE when no frontier has been reachable
    for ``no_goal_timeout_s`` for another reason (e.g. no usable map). The feedback says
    which. ``terminate()`` stops the robot (the frontier blacklist survives re-entry).
    """

    kind = "Explore"
    Params = ExploreParams
    READS = ("robot", "world", "config")
    WRITES = ("mission",)

    def setup(self, **kwargs: Any) -> None:
        from planning.level_frontiers import LevelFrontierMemory

        self._explorer: Any = None
        self._started_s: float | None = None
        self._recoveries = 0
        # worlds with height: frontiers of the other levels (planning.level_frontiers)
        self._level_memory = LevelFrontierMemory()
        self._level_target: tuple[float, float] | None = None
        self._level_deadline_s = math.inf

    def initialise(self) -> None:
        from planning.controller import PathFollower
        from planning.footprint import Footprint
        from planning.frontiers import FrontierExplorer

        cfg = self.config
        if getattr(self, "_explorer", None) is None:
            self._explorer = FrontierExplorer(cfg.planning)
            self._recoveries = 0
        self._follower = PathFollower(cfg.controller, cfg.robot, Footprint.of(cfg))
        self._goal: tuple[float, float] | None = None
        self._last_plan_s = -math.inf
        self._no_goal_since: float | None = None
        self._goals = 0
        self._backing_out = False
        self._stuck_reason: str | None = None
        if getattr(self, "_started_s", None) is None:
            self._started_s = self.mission.now()

    # --- goal selection -----------------------------------------------------------------
    def _origin(self, costmap: Any, xy: tuple[float, float]) -> tuple[float, float] | None:
        """Where reachability is measured from: the robot, or, when the map puts it in
        collision, where backing out along its trajectory ends (None: cannot back out)."""
        from planning.retreat import RetreatError, retreat_path

        if not bool(costmap.in_collision_xy([xy])[0]):
            self._stuck_reason = None
            return xy
        traj = trajectory_xy(self.world, costmap.config.retreat_max_m + 1.0)
        try:
            path = retreat_path(costmap, xy, traj, max_length_m=costmap.config.retreat_max_m)
        except RetreatError as exc:
            d = float(costmap.clearance_xy([xy])[0])
            self._stuck_reason = (
                f"in collision on the map ({costmap.footprint.describe(d)}) and cannot back"
                f" out: {exc}"
            )
            return None
        self._stuck_reason = None
        return float(path[-1, 0]), float(path[-1, 1])

    def _select_goal(self, now: float, xy: tuple[float, float]) -> tuple[float, float] | None:
        cfg = self.config
        try:
            costmap = costmap_for(self.world, cfg, self.mission)
            grid = self.world.grid()
        except (PlanningError, PerceptionError):  # no map yet (first ticks)
            return None
        origin = self._origin(costmap, xy)
        if origin is None:
            return None
        home = self.mission.start_pose
        levels = getattr(self.world, "levels", None) is not None
        if levels:  # the blacklist of the level shown (planning.level_frontiers)
            project = getattr(self.world, "level_projection", None)
            proj = None if project is None else project()
            self._level_memory.own_blacklist(
                self._explorer.blacklist,
                float(self.world.pose3().z),
                None if proj is None else proj.floor_at,
            )
        # on levels progress counts along the path (to another level it winds round); a
        # frontier receding ahead of the robot is progress everywhere (`next_goal`)
        along = None
        if levels and self._follower.path_xy is not None and not self._follower.done:
            along = float(self._follower.remaining_m)
        # on levels _other_levels reads every frontier; flat worlds only the goal chosen
        self._explorer.near_goal_only = not levels
        goal = self._explorer.next_goal(
            grid, costmap, origin, now, (home.x, home.y), goal_path_m=along
        )
        if levels:
            goal = self._other_levels(goal, costmap, origin, now)
        if goal is None:
            return None
        try:
            retreat = trajectory_xy(self.world, costmap.config.retreat_max_m + 1.0)
            result = plan_xy(costmap, xy, goal, retreat)
        except PlanningError as exc:
            self._explorer.mark_unreachable(goal)
            self.mission.log("explore_goal_unreachable", x=goal[0], y=goal[1], reason=str(exc))
            return None
        if result.retreat_m > 0:
            self.mission.log(
                "explore_recovery", kind="back out of collision", length_m=result.retreat_m
            )
        self._follower.set_path(result.path_xy)
        return (float(goal[0]), float(goal[1]))

    def _other_levels(
        self, goal: tuple[float, float] | None, costmap: Any, xy: tuple[float, float], now: float
    ) -> tuple[float, float] | None:
        """On levels: remember this level's frontiers; when it has none left, the nearest
        reachable frontier of this level that vanished far from the robot, else the
        nearest reachable remembered frontier of another level (`planning.level_frontiers`).

        A target is given up when reached, when no plan reaches it, when it lies within
        the blacklist radius of a blacklisted goal, or after a deadline (twice the progress
        timeout plus the plan's length at a quarter of the follower's speed, s)."""
        cfg = self.config.planning
        memory = self._level_memory
        z = float(self.world.pose3().z)
        memory.band_m = float(getattr(self.config.consistency, "level_band_m", memory.band_m))
        explorer = self._explorer
        blacklisted = getattr(explorer, "_is_blacklisted", lambda f: False)
        memory.remember([f for f in explorer.frontiers if not blacklisted(f)], z, robot_xy=xy)
        target = self._level_target
        if target is not None and (
            math.dist(target, xy) <= cfg.frontier_goal_reached_m or now > self._level_deadline_s
        ):
            memory.forget(target)  # there (or given up): this level's map says what is left
            self._level_target = None
        if goal is not None or not explorer.complete:
            return goal

        def given_up(g: tuple[float, float]) -> bool:
            r = cfg.frontier_blacklist_radius_m
            return any(math.dist(g, b) <= r for b in explorer.blacklist)

        vanished = memory.vanished_on(xy, z)
        for f in [*vanished, *memory.others(xy, z)]:
            if given_up(f.xy):
                memory.forget(f.xy, radius_m=0.01)
                continue
            try:
                plan = plan_xy(costmap, xy, f.xy)
            except PlanningError:
                memory.forget(f.xy, radius_m=0.01)
                continue
            if f.xy != self._level_target:
                length = float(np.hypot(*np.diff(plan.path_xy, axis=0).T).sum())
                speed = 0.25 * self.config.controller.max_linear_mps
                self._level_deadline_s = (
                    now + 2.0 * cfg.frontier_progress_timeout_s + length / speed
                )
                kind = "explore_vanished_frontier" if f in vanished else "explore_other_level"
                self.mission.log(kind, x=f.xy[0], y=f.xy[1], z=f.z_m, path_m=round(length, 2))
            self._level_target = f.xy
            explorer.complete = False
            return f.xy
        return None

    # --- recovery -----------------------------------------------------------------------
    def _start_back_out(self, xy: tuple[float, float]) -> str | None:
        """Back out along the trajectory to where the map connects to home; the reason it
        cannot, or None when the back-out started (or turned out unneeded)."""
        from planning.astar import connected_to
        from planning.retreat import RetreatError, retreat_path

        try:
            costmap = costmap_for(self.world, self.config, self.mission)
            home = self.mission.start_pose
            target = connected_to(costmap, (home.x, home.y))
            rc, inside = costmap.cells_of([xy])
            if inside[0] and target[rc[0, 0], rc[0, 1]]:
                self._last_plan_s = -math.inf  # connected after all (the map changed)
                return None
            max_m = costmap.config.retreat_max_m
            path = retreat_path(
                costmap,
                xy,
                trajectory_xy(self.world, max_m + 1.0),
                target,
                max_length_m=max_m,
                beyond_m=2.0 * self.config.controller.goal_tolerance_m,
            )
        except (PlanningError, PerceptionError, RetreatError) as exc:
            return f"cannot back out: {exc}"
        self._follower.set_path(path)
        self._backing_out = True
        length = float(np.hypot(*np.diff(path, axis=0).T).sum())
        self.mission.log(
            "explore_recovery",
            kind="back out towards home",
            length_m=length,
            attempt=self._recoveries,
        )
        return None

    def _stuck(self, mission: Any, reason: str) -> Status:
        mission.exploration_outcome = "stuck"
        mission.log("exploration_stuck", reason=reason, recoveries=self._recoveries)
        return self.fail(f"exploration stuck: {reason}")

    # --- tick ---------------------------------------------------------------------------
    def update(self) -> Status:
        p = self.params
        mission = self.mission
        now = mission.now()
        pose = self.world.pose()
        xy = (pose.x, pose.y)
        if self._backing_out:
            if not self._follower.done:
                v, w = self._follower.compute(pose, mission.dt_s, self._clearance(xy))
                drive(self.robot, mission, self.config, v, w)
                return self.running(
                    f"stuck: backing out along the trajectory ({self._follower.remaining_m:.1f} m)"
                )
            self._backing_out = False
            self._goal, self._last_plan_s = None, -math.inf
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
            explorer = self._explorer
            if explorer.stuck or self._stuck_reason is not None:
                reason = self._stuck_reason or explorer.feedback.removeprefix("exploration stuck: ")
                if self._recoveries >= p.recovery_attempts:
                    return self._stuck(mission, reason)
                self._recoveries += 1
                why = self._start_back_out(xy)
                if why is not None:
                    return self._stuck(mission, f"{reason}; {why}")
                return self.running(f"stuck ({reason}): backing out, attempt {self._recoveries}")
            explored_s = now - (self._started_s if self._started_s is not None else now)
            if explorer.complete and explored_s >= p.min_time_s:
                mission.exploration_complete = True
                mission.exploration_outcome = "complete"
                mission.log("exploration_complete", reason=explorer.feedback)
                return self.succeed(f"exploration complete: no frontier left ({explorer.feedback})")
            if self._no_goal_since is None:
                self._no_goal_since = now
            if now - self._no_goal_since > p.no_goal_timeout_s:
                return self.fail(f"no reachable frontier for {p.no_goal_timeout_s:.0f} s")
            return self.running("no reachable frontier yet; waiting for the map")
        self._no_goal_since = None
        v, w = self._follower.compute(pose, mission.dt_s, self._clearance(xy))
        drive(self.robot, mission, self.config, v, w)
        return self.running(
            f"exploring: frontier ({self._goal[0]:.1f}, {self._goal[1]:.1f}), goal #{self._goals}"
        )

    def _clearance(self, xy: tuple[float, float]) -> float | None:
        """The robot's clearance on the current costmap, m (None without a map)."""
        try:
            return clearance_for(self.world, self.config, self.mission, xy)
        except (PlanningError, PerceptionError):
            return None

    def terminate(self, new_status: Status) -> None:
        self._backing_out = False
        self.stop_robot()

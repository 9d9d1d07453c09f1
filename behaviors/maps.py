"""Map helpers shared by the navigation leaves: one costmap per map version, one footprint,
one planner (with the recovery of a start the map rules out)."""

from __future__ import annotations

from typing import Any

import numpy as np

from behaviors.context import MissionContext


def cached_costmap(mission: MissionContext, version: int) -> Any | None:
    """The costmap of map ``version`` if one was built already (``mission.cache``)."""
    cached = mission.cache.get("costmap")
    if cached is not None and cached[0] == version:
        return cached[1]
    return None


def store_costmap(mission: MissionContext, version: int, costmap: Any) -> None:
    """Keep ``costmap`` as the one of map ``version`` (never replacing a newer one)."""
    cached = mission.cache.get("costmap")
    if cached is None or cached[0] <= version:
        mission.cache["costmap"] = (version, costmap)


def build_costmap(grid: Any, config: Any, previous: Any | None = None) -> Any:
    """`planning.costmap.Costmap` of an obstacle grid for the configured robot (pure: a job
    may run it off the tick thread). ``previous``: the costmap of an earlier map version,
    whose distance transform is repaired instead of computed again (the same costmap)."""
    from planning.costmap import Costmap

    return Costmap.from_grid(grid, config.robot.radius_m, config.planning, previous=previous)


def costmap_for(world: Any, config: Any, mission: MissionContext) -> Any:
    """`planning.costmap.Costmap` of ``world.obstacle_grid()``, cached per ``map_version``.

    The distance transform is the expensive part (depth-camera paper III-D); Explore,
    PlanPathHome and FollowPath share one per map version through ``mission.cache``. Its
    footprint (`planning.footprint.Footprint.of(config)`) is the one every leaf uses.
    """
    version = int(world.map_version)
    costmap = cached_costmap(mission, version)
    if costmap is None:
        cached = mission.cache.get("costmap")  # an older version's: repaired, not redone
        previous = cached[1] if cached is not None and cached[0] < version else None
        costmap = build_costmap(world.obstacle_grid(), config, previous)
        store_costmap(mission, version, costmap)
    return costmap


def clearance_for(
    world: Any, config: Any, mission: MissionContext, xy: tuple[float, float]
) -> float:
    """``costmap_for(world, config, mission).clearance_xy([xy])[0]``, m, without building a
    costmap for a map version that has none: a leaf reading the robot's clearance every tick
    would otherwise pay a whole-grid distance transform for every new keyframe, while the
    costmap itself is needed only when it replans. Raises what :func:`costmap_for` raises.
    """
    version = int(world.map_version)
    costmap = cached_costmap(mission, version)
    if costmap is not None:
        return float(costmap.clearance_xy([xy])[0])
    cached = mission.cache.get("clearance_probe")
    if cached is not None and cached[0] == version:
        probe = cached[1]
    else:
        from planning.costmap import ClearanceProbe

        probe = ClearanceProbe.from_grid(
            world.obstacle_grid(), config.robot.radius_m, config.planning
        )
        mission.cache["clearance_probe"] = (version, probe)
    return float(probe.clearance_xy(xy))


def trajectory_xy(world: Any, max_length_m: float) -> np.ndarray:
    """(N, 2) the recorded trajectory's last ``max_length_m`` (plus one pose), oldest
    first: keyframe positions at their current SLAM estimate (map frame).

    This is the way back `planning.retreat` backs out along: the robot drove it.
    """
    kfs = world.keyframes
    pts: list[tuple[float, float]] = []
    total = 0.0
    for i in range(len(kfs) - 1, -1, -1):
        p = kfs[i].T_map_base
        if pts:
            total += float(np.hypot(p.x - pts[-1][0], p.y - pts[-1][1]))
        pts.append((float(p.x), float(p.y)))
        if total > max_length_m:
            break
    return np.asarray(pts[::-1], dtype=np.float64).reshape(-1, 2)


def plan_xy(
    costmap: Any,
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    retreat_xy: np.ndarray | None = None,
) -> Any:
    """A* plan (`planning.astar.plan`); raises `planning.errors.PlanningError`.

    With ``retreat_xy`` (:func:`trajectory_xy`), a start the map rules out (in collision, or
    cut off from the goal) backs out along the recorded trajectory first
    (`planning.retreat`; the plan's ``retreat_m`` says how far), never "unreachable" only
    because the map moved under the robot. Pure: a job may run it off the tick thread.
    """
    from planning.astar import plan

    return plan(costmap, start_xy, goal_xy, retreat_xy=retreat_xy)


def planner_for(world: Any) -> Any:
    """A ``(costmap, start, goal) -> PlanResult`` planner for `planning.replanning.Replanner`
    that recovers like :func:`plan_xy` (the trajectory read at each call, on the tick)."""

    def planner(costmap: Any, start_xy: Any, goal_xy: Any) -> Any:
        s = np.asarray(start_xy, dtype=float).reshape(2)
        g = np.asarray(goal_xy, dtype=float).reshape(2)
        traj = trajectory_xy(world, costmap.config.retreat_max_m + 1.0)
        return plan_xy(costmap, (float(s[0]), float(s[1])), (float(g[0]), float(g[1])), traj)

    return planner

"""Map helpers shared by the navigation leaves (one costmap per map version)."""

from __future__ import annotations

from typing import Any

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


def build_costmap(grid: Any, config: Any) -> Any:
    """`planning.costmap.Costmap` of an obstacle grid for the configured robot (pure: a job
    may run it off the tick thread)."""
    from planning.costmap import Costmap

    return Costmap.from_grid(grid, config.robot.radius_m, config.planning)


def costmap_for(world: Any, config: Any, mission: MissionContext) -> Any:
    """`planning.costmap.Costmap` of ``world.obstacle_grid()``, cached per ``map_version``.

    The distance transform is the expensive part (depth-camera paper III-D); Explore,
    PlanPathHome and FollowPath share one per map version through ``mission.cache``.
    """
    version = int(world.map_version)
    costmap = cached_costmap(mission, version)
    if costmap is None:
        costmap = build_costmap(world.obstacle_grid(), config)
        store_costmap(mission, version, costmap)
    return costmap


def plan_xy(costmap: Any, start_xy: tuple[float, float], goal_xy: tuple[float, float]) -> Any:
    """A* plan (`planning.astar.plan`); raises `planning.errors.PlanningError`."""
    from planning.astar import plan

    return plan(costmap, start_xy, goal_xy)

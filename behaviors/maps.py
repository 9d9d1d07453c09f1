"""Map helpers shared by the navigation leaves (one costmap per map version)."""

from __future__ import annotations

from typing import Any

from behaviors.context import MissionContext


def costmap_for(world: Any, config: Any, mission: MissionContext) -> Any:
    """`planning.costmap.Costmap` of ``world.obstacle_grid()``, cached per ``map_version``.

    The distance transform is the expensive part (depth-camera paper III-D); Explore,
    PlanPathHome and FollowPath share one per map version through ``mission.cache``.
    """
    from planning.costmap import Costmap

    version = int(world.map_version)
    cached = mission.cache.get("costmap")
    if cached is not None and cached[0] == version:
        return cached[1]
    costmap = Costmap.from_grid(world.obstacle_grid(), config.robot.radius_m, config.planning)
    mission.cache["costmap"] = (version, costmap)
    return costmap


def plan_xy(costmap: Any, start_xy: tuple[float, float], goal_xy: tuple[float, float]) -> Any:
    """A* plan (`planning.astar.plan`); raises `planning.errors.PlanningError`."""
    from planning.astar import plan

    return plan(costmap, start_xy, goal_xy)

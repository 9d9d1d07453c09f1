"""Parameter models of planning and control; composed by `mission.config.AriadneConfig`."""

from __future__ import annotations

import math

from pydantic import Field

from perception.config import StrictModel


class PlanningConfig(StrictModel):
    """Costmap, A* and frontier exploration (depth-camera paper III-D; Yamauchi 1997)."""

    unknown_traversable: bool = False
    clearance_weight: float = Field(1.0, ge=0, description="extra cost near obstacles")
    clearance_distance_m: float = Field(0.5, ge=0, description="no extra cost beyond this")
    safety_margin_m: float = Field(0.05, ge=0, description="added to the robot radius")
    frontier_min_size_m: float = Field(0.5, ge=0)
    frontier_distance_weight: float = Field(1.0, ge=0)
    frontier_size_weight: float = Field(0.5, ge=0)
    frontier_progress_timeout_s: float = Field(20.0, gt=0)
    replan_period_s: float = Field(1.0, gt=0)


class ControllerConfig(StrictModel):
    """Pure-pursuit path follower for a tracked robot, forwards or backwards."""

    lookahead_m: float = Field(0.5, gt=0)
    max_linear_mps: float = Field(0.4, gt=0)
    max_angular_radps: float = Field(1.0, gt=0)
    turn_in_place_rad: float = Field(math.radians(45.0), gt=0)
    goal_tolerance_m: float = Field(0.15, gt=0)
    goal_tolerance_rad: float = Field(math.radians(15.0), gt=0)


class RewindConfig(StrictModel):
    """Trajectory rewind (homing paper III-C)."""

    waypoint_distance_m: float = Field(1.0, gt=0, description="subsample every this distance")
    waypoint_angle_rad: float = Field(math.radians(10.0), gt=0, description="or this rotation")
    d_max_m: float = Field(0.3, gt=0, description="home when within this of p0 (paper: 1 m)")
    use_icp: bool = True
    drive_backwards: bool = True
    waypoint_tolerance_m: float = Field(0.1, gt=0)

"""Frontier exploration trials: the mission's own ``Explore`` leaf drives the simulator,
mapping either at the ground-truth pose (planning measured on its own) or with the
WorldModel's SLAM in the loop; ground truth is recorded for evaluation."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mission.trials.common import (
    coverage,
    grid_in_start_frame,
    reachable_free,
    run_tree,
    sim_config,
)
from perception.evaluation import AbsoluteError, absolute_trajectory_error
from perception.geometry import Pose2, poses_to_array
from perception.grid import GridMap
from perception.observation import Observation


class GroundTruthWorld:
    """A world model that maps the lidar at the simulator's true pose (start frame): no SLAM,
    so a trial measures planning and control alone. ``pose()`` is the ground truth;
    ``obstacle_grid()`` / ``grid()`` the occupancy grid; ``map_version`` counts scans."""

    def __init__(self, robot: Any, resolution_m: float, max_range_m: float) -> None:
        from perception.occupancy import OccupancyGrid2D

        self.robot = robot
        self.occupancy = OccupancyGrid2D(resolution_m, max_range_m=max_range_m)
        self.map_version = 0
        self.keyframes: list[Any] = []
        self._grid: tuple[int, GridMap] | None = None

    def update(self, obs: Observation) -> None:
        if obs.scan is not None:
            self.occupancy.insert_scan(self.robot.ground_truth(), obs.scan)
            self.map_version += 1

    def pose(self) -> Pose2:
        pose: Pose2 = self.robot.ground_truth()
        return pose

    def grid(self) -> GridMap:
        if self._grid is None or self._grid[0] != self.map_version:
            self._grid = (self.map_version, self.occupancy.to_gridmap())
        return self._grid[1]

    def obstacle_grid(self) -> GridMap:
        return self.grid()

    def inject_false_loop_closure(self, offset_m: float) -> None:
        raise NotImplementedError("a ground-truth map has no loop closures to break")


def _explore_tree(replan_period_s: float) -> str:
    return f"Explore: {{replan_period_s: {replan_period_s}}}"


@dataclass
class ExploreReport:
    coverage_over_time: list[tuple[float, float]] = field(default_factory=list)
    complete: bool = False
    sim_time_s: float = 0.0
    final_coverage: float = 0.0
    collisions: int = 0
    distance_m: float = 0.0
    goals: int = 0
    blacklisted: int = 0
    wall_time_s: float = 0.0


def run_exploration(
    world: str | Any = "office",
    seed: int = 1,
    max_time_s: float = 1500.0,
    resolution_m: float = 0.1,
    tick_s: float = 0.1,
    replan_period_s: float = 1.0,
    sample_period_s: float = 10.0,
    depth: bool = False,
) -> ExploreReport:
    """Frontier exploration (the ``Explore`` leaf) with the lidar, mapping at the true pose,
    until exploration is complete or ``max_time_s``; coverage of the reachable free space
    every ``sample_period_s``. ``world``: a generator name or a ``World``."""
    from mission.hardware.sim.robot import SimRobot

    t_wall = time.perf_counter()
    name = world if isinstance(world, str) else "office"
    cfg = sim_config(name, seed, depth=depth, executive={"tick_hz": 1.0 / tick_s})
    robot = SimRobot(cfg) if isinstance(world, str) else SimRobot(cfg, world)
    truth = grid_in_start_frame(robot.world.grid, robot.world.start)
    target = reachable_free(truth, (0.0, 0.0))
    wm = GroundTruthWorld(robot, resolution_m, cfg.sensors.lidar.max_range_m)
    report = ExploreReport()
    next_sample = [0.0]

    def sample(t: float, obs: Observation) -> None:
        if t >= next_sample[0]:
            next_sample[0] = t + sample_period_s
            report.coverage_over_time.append((t, coverage(wm.grid(), truth, target)))

    from py_trees.common import Status

    run = run_tree(cfg, _explore_tree(replan_period_s), robot, wm, max_time_s, on_tick=sample)
    report.complete = run.status == Status.SUCCESS
    report.sim_time_s = run.sim_time_s
    report.final_coverage = coverage(wm.grid(), truth, target)
    report.coverage_over_time.append((run.sim_time_s, report.final_coverage))
    report.collisions = int(robot.collisions)
    report.distance_m = float(robot.distance_travelled_m)
    report.goals = run.events["explore_goal"]
    report.blacklisted = run.events["explore_goal_unreachable"]
    report.wall_time_s = time.perf_counter() - t_wall
    robot.close()
    return report


@dataclass
class SlamRun:
    """A SLAM-in-the-loop exploration: per tick the estimate, truth and odometry (N, 3)."""

    stamps_s: np.ndarray
    estimate: np.ndarray  # (N, 3) WorldModel.pose() per tick
    truth: np.ndarray  # (N, 3) ground truth per tick, start frame
    odometry: np.ndarray  # (N, 3)
    keyframes: int
    loop_closures_accepted: int
    loop_closures_rejected: int
    fault_time_s: float | None
    wall_time_s: float
    distance_m: float
    collisions: int
    world: Any = None
    grid: Any = None
    extras: dict[str, Any] = field(default_factory=dict)

    def error(self, t0: float = -math.inf, t1: float = math.inf) -> AbsoluteError:
        m = (self.stamps_s >= t0) & (self.stamps_s < t1)
        return absolute_trajectory_error(self.estimate[m], self.truth[m])


def run_slam_exploration(
    world: str = "catacomb",
    seed: int = 1,
    duration_s: float = 120.0,
    fault_at_s: float | None = None,
    fault_offset_m: float = 1.0,
    tick_s: float = 0.1,
    replan_period_s: float = 2.0,
    storage_dir: Path | None = None,
    config_overrides: dict[str, Any] | None = None,
) -> SlamRun:
    """Explore ``world`` for ``duration_s`` simulated seconds with SLAM in the loop: the
    ``Explore`` leaf on the SLAM estimate and map; a false loop closure of
    ``fault_offset_m`` at ``fault_at_s`` (homing paper IV) when given."""
    from mission.faults import FaultSpec
    from mission.hardware.sim.robot import SimRobot
    from perception.world_model import WorldModel

    t_wall = time.perf_counter()
    sections = {"executive": {"tick_hz": 1.0 / tick_s}, **(config_overrides or {})}
    cfg = sim_config(world, seed, **sections)
    robot = SimRobot(cfg)
    wm = WorldModel(cfg, storage_dir=storage_dir, rng=np.random.default_rng(seed))
    stamps: list[float] = []
    est: list[Pose2] = []
    gt: list[Pose2] = []
    odo: list[Pose2] = []

    def record(t: float, obs: Observation) -> None:
        stamps.append(t)
        est.append(wm.pose())
        gt.append(robot.ground_truth())
        odo.append(obs.T_odom_base)

    faults = (
        [] if fault_at_s is None else [FaultSpec("false-loop-closure", fault_at_s, fault_offset_m)]
    )
    run = run_tree(cfg, _explore_tree(replan_period_s), robot, wm, duration_s, faults, record)
    st = wm.slam.stats
    out = SlamRun(
        stamps_s=np.array(stamps),
        estimate=poses_to_array(est),
        truth=poses_to_array(gt),
        odometry=poses_to_array(odo),
        keyframes=len(wm.slam),
        loop_closures_accepted=st.loop_closures_accepted,
        loop_closures_rejected=st.loop_closures_rejected,
        fault_time_s=fault_at_s
        if fault_at_s is not None and run.sim_time_s >= fault_at_s
        else None,
        wall_time_s=time.perf_counter() - t_wall,
        distance_m=float(robot.distance_travelled_m),
        collisions=int(robot.collisions),
        world=robot.world,
        grid=wm.grid(),
        extras={
            "world_model": wm,
            "keyframe_time_s": wm.stats.keyframe_time_s,
            "grid_time_s": wm.stats.grid_time_s,
            "grid_rebuilds": wm.stats.grid_rebuilds,
        },
    )
    robot.close()
    return out

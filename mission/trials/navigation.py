"""Navigation trials on the simulator without a tree: MCL tracking on a random tour of the
true map, and replanning around an obstacle that appears on the path (depth-camera paper
III-D / IV-C)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.trials.common import grid_in_start_frame, sim_config
from perception.geometry import Pose2
from perception.grid import GridMap
from planning.astar import plan
from planning.controller import PathFollower
from planning.costmap import Costmap, _extra_mask
from planning.errors import PlanningError
from planning.replanning import Replanner


@dataclass
class MclReport:
    errors_m: NDArray[np.float64]
    odometry_errors_m: NDArray[np.float64]
    sim_time_s: float
    distance_m: float
    collisions: int
    updates: int
    wall_time_s: float

    @property
    def mean_m(self) -> float:
        return float(self.errors_m.mean())

    @property
    def std_m(self) -> float:
        return float(self.errors_m.std())


def tour_goals(
    truth: GridMap, cm: Costmap, n: int, rng: np.random.Generator
) -> list[tuple[float, float]]:
    """``n`` random traversable goals reachable from the start (0, 0)."""
    from planning.frontiers import distance_field

    d = distance_field(cm, (0.0, 0.0))
    cells = np.argwhere(np.isfinite(d) & (cm.distance_m > 0.6))
    pick = cells[rng.choice(len(cells), n, replace=False)]
    return [(float(p[0]), float(p[1])) for p in truth.cell_to_world(pick)]


def run_mcl_drive(
    world: str = "office",
    seed: int = 1,
    duration_s: float = 300.0,
    tick_s: float = 0.1,
    particles: int = 500,
    model: str = "raycast",
    goals_seed: int = 0,
    lidar_beams: int | None = None,
) -> MclReport:
    """Drive a random tour for ``duration_s`` controlled by the MCL estimate in the true map.

    ``lidar_beams=0`` localizes from the depth cameras alone (the paper's setting)."""
    from mission.hardware.sim.robot import SimRobot
    from perception.localization import MonteCarloLocalizer

    t_wall = time.perf_counter()
    loc: dict[str, Any] = {"particles": particles, "model": model}
    if lidar_beams is not None:
        loc["lidar_beams"] = lidar_beams
    cfg = sim_config(world, seed, localization=loc)
    robot = SimRobot(cfg)
    truth = grid_in_start_frame(robot.world.grid, robot.world.start)
    cm = Costmap.from_grid(truth, cfg.robot.radius_m, cfg.planning)
    rng = np.random.default_rng(goals_seed)
    goals = tour_goals(truth, cm, 40, rng)
    mcl = MonteCarloLocalizer(cfg.localization, np.random.default_rng(seed))
    mcl.reset(truth, robot.ground_truth(), (0.05, 0.05, 0.02))
    follower = PathFollower(cfg.controller, cfg.robot)
    errs, odo = [], []
    t = 0.0
    k = 0
    odom0: Pose2 | None = None
    est = robot.ground_truth()
    while t < duration_s:
        obs = robot.read()
        if odom0 is None:
            odom0 = obs.T_odom_base
        est = mcl.step(obs)
        true = robot.ground_truth()
        errs.append(est.distance_to(true))
        odo.append((odom0.inverse() @ obs.T_odom_base).distance_to(true))
        if follower.path_xy is None or follower.done:
            for _ in range(len(goals)):
                goal = goals[k % len(goals)]
                k += 1
                try:
                    follower.set_path(plan(cm, (est.x, est.y), goal).path_xy)
                    break
                except PlanningError:
                    continue
        v, w = follower.compute(est, tick_s)
        robot.command(v, w)
        robot.step(tick_s)
        t += tick_s
    robot.stop()
    report = MclReport(
        np.array(errs),
        np.array(odo),
        t,
        float(robot.distance_travelled_m),
        int(robot.collisions),
        mcl.updates,
        time.perf_counter() - t_wall,
    )
    robot.close()
    return report


@dataclass
class ReplanReport:
    reached: bool
    replans: int
    reasons: list[str]
    collisions: int
    sim_time_s: float
    initial_length_m: float
    final_length_m: float
    min_clearance_to_box_m: float


def run_dynamic_obstacle(
    world: str = "office",
    seed: int = 1,
    goal_xy: tuple[float, float] = (8.6, 9.0),
    obstacle_at_m: float = 12.0,
    obstacle_half_size_m: float = 0.3,
    appear_s: float = 2.0,
    tick_s: float = 0.1,
    max_time_s: float = 120.0,
) -> ReplanReport:
    """Follow an A* path on the static map; a box appears on the path; replan on the
    static map + a live lidar obstacle layer (depth-camera paper III-D / IV-C, Fig. 6)."""
    from mission.hardware.sim.robot import SimRobot
    from perception.occupancy import OccupancyGrid2D

    cfg = sim_config(world, seed, depth=False)
    robot = SimRobot(cfg)
    start = robot.world.start
    truth = grid_in_start_frame(robot.world.grid, start)
    live = OccupancyGrid2D(truth.resolution_m, max_range_m=cfg.sensors.lidar.max_range_m)
    replanner = Replanner(cfg.planning)
    replanner.set_goal(goal_xy)
    follower = PathFollower(cfg.controller, cfg.robot)
    cm = Costmap.from_grid(truth, cfg.robot.radius_m, cfg.planning)
    away_from_walls = cm.distance_m > 1.0 * truth.resolution_m
    replanner.update(cm, (0.0, 0.0), 0)
    assert replanner.plan is not None
    initial_length = replanner.plan.length_m
    follower.set_path(replanner.plan.path_xy)
    path = replanner.plan.path_xy
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    box_start = path[int(np.searchsorted(s, obstacle_at_m))]
    box_world = start.transform_points(box_start[None, :])[0]
    placed = False
    version = 0
    last_occ: NDArray[np.bool_] | None = None
    t = 0.0
    min_clear = math.inf
    while t < max_time_s and not follower.done:
        if not placed and t >= appear_s:
            robot.add_obstacle(float(box_world[0]), float(box_world[1]), obstacle_half_size_m)
            placed = True
        obs = robot.read()
        pose = robot.ground_truth()
        if placed:
            d = np.hypot(pose.x - box_start[0], pose.y - box_start[1])
            min_clear = min(min_clear, float(d) - obstacle_half_size_m)
        if obs.scan is not None:
            live.insert_scan(pose, obs.scan)
            # obstacles the static map does not have; hits within a cell of a static wall
            # are that wall seen again (range noise), not a change of the world
            seen = _extra_mask(truth, live.to_gridmap(), cfg.planning.occupied_threshold)
            new_obstacles = seen & away_from_walls
            if last_occ is None or (new_obstacles != last_occ).any():
                version += 1  # the obstacle map changed: check the plan (III-D)
                last_occ = new_obstacles
                cm = Costmap.from_grid(
                    truth, cfg.robot.radius_m, cfg.planning, extra_obstacles=new_obstacles
                )
        if replanner.update(cm, (pose.x, pose.y), version):
            assert replanner.plan is not None
            follower.set_path(replanner.plan.path_xy)
        v, w = follower.compute(pose, tick_s)
        robot.command(v, w)
        robot.step(tick_s)
        t += tick_s
    end = robot.ground_truth()
    report = ReplanReport(
        reached=follower.done and math.hypot(end.x - goal_xy[0], end.y - goal_xy[1]) <= 0.3,
        replans=replanner.replans,
        reasons=[e.reason for e in replanner.events],
        collisions=int(robot.collisions),
        sim_time_s=t,
        initial_length_m=initial_length,
        final_length_m=replanner.plan.length_m if replanner.plan else math.nan,
        min_clearance_to_box_m=min_clear,
    )
    robot.close()
    return report

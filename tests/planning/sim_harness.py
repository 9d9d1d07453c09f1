"""Minimal navigation loops on the simulator for the planning acceptance tests and scripts.

They drive `mission.hardware.sim.SimRobot` directly (no behaviour tree) so each planning
component is measured on its own: frontier exploration, MCL tracking, replanning around a
dynamic obstacle. Ground truth is used only for evaluation, and — where a test isolates
planning from SLAM — for mapping (``pose_source="ground_truth"``; the executive's own runs
use the WorldModel).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perception.geometry import Pose2
from perception.grid import GridMap
from planning.astar import plan
from planning.controller import PathFollower
from planning.costmap import Costmap, _extra_mask
from planning.errors import PlanningError
from planning.frontiers import FrontierExplorer
from planning.replanning import Replanner


def sim_config(world: str = "office", seed: int = 1, depth: bool = True, **sections: Any) -> Any:
    """An AriadneConfig for the simulator; ``depth=False`` drops the depth cameras."""
    from mission.config import load_config

    overrides: dict[str, Any] = {"simulator": {"world": world, "seed": seed}}
    if not depth:
        overrides["sensors"] = {"depth_cameras": []}
    for key, value in sections.items():
        overrides.setdefault(key, {}).update(value)
    return load_config(environ={}, overrides=overrides)


def grid_in_start_frame(grid: GridMap, start: Pose2) -> GridMap:
    """Express a world-frame grid in the start frame (nearest-neighbour resampling; exact
    when the start heading is 0, a pure shift of the origin)."""
    if abs(start.theta) < 1e-12:
        ox, oy = grid.origin_xy
        return GridMap(grid.data.copy(), grid.resolution_m, (ox - start.x, oy - start.y))
    res = grid.resolution_m
    x0, y0 = grid.origin_xy
    corners = np.array(
        [
            [x0, y0],
            [x0 + grid.width_m, y0],
            [x0, y0 + grid.height_m],
            [x0 + grid.width_m, y0 + grid.height_m],
        ]
    )
    c = start.inverse().transform_points(corners)
    lo = np.floor(c.min(axis=0) / res) * res
    hi = np.ceil(c.max(axis=0) / res) * res
    w, h = round(float(hi[0] - lo[0]) / res), round(float(hi[1] - lo[1]) / res)
    out = GridMap(np.full((h, w), -1, dtype=np.int8), res, (float(lo[0]), float(lo[1])))
    rc = np.indices((h, w)).reshape(2, -1).T
    world_xy = start.transform_points(out.cell_to_world(rc))
    src = grid.world_to_cell(world_xy)
    ok = grid.in_bounds(src)
    out.data[rc[ok, 0], rc[ok, 1]] = grid.data[src[ok, 0], src[ok, 1]]
    return out


def reachable_free(grid: GridMap, xy: tuple[float, float]) -> NDArray[np.bool_]:
    """Free cells in the 8-connected free component containing ``xy``."""
    from scipy import ndimage

    free = grid.free()
    labels, _ = ndimage.label(free, structure=np.ones((3, 3), dtype=bool))
    r, c = grid.world_to_cell(np.array([xy]))[0]
    return labels == labels[r, c]


def coverage(built: GridMap, truth: GridMap, mask: NDArray[np.bool_]) -> float:
    """Fraction of ``mask`` cells of ``truth`` that are known free in ``built``."""
    centres = truth.cell_to_world(np.argwhere(mask))
    rc = built.world_to_cell(centres)
    ok = built.in_bounds(rc)
    known = np.zeros(len(rc), dtype=bool)
    known[ok] = built.data[rc[ok, 0], rc[ok, 1]] == 0
    return float(known.mean()) if len(known) else 0.0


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


def mini_office() -> Any:
    """A small office (16 x 10 m at 0.1 m): a corridor, three rooms with doors, one of them
    through another, for exploration tests that must finish in seconds."""
    from mission.hardware.sim.world import World

    free = np.zeros((100, 160), dtype=bool)

    def rect(x0: float, y0: float, x1: float, y1: float) -> None:
        free[round(y0 * 10) : round(y1 * 10), round(x0 * 10) : round(x1 * 10)] = True

    rect(1.0, 1.0, 15.0, 3.2)  # corridor
    for x0 in (1.0, 5.7, 10.4):  # rooms north of the corridor, 0.2 m walls
        rect(x0, 3.4, x0 + 4.5, 8.6)
        rect(x0 + 1.5, 3.1, x0 + 2.7, 3.5)  # 1.2 m door
    rect(5.4, 6.0, 5.8, 7.2)  # inner door between the first two rooms
    data = np.where(free, 0, 100).astype(np.int8)
    return World("mini_office", GridMap(data, 0.1), 2.0, Pose2(2.0, 2.1, 0.0), 0, "test")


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
    """Frontier exploration with the lidar, mapping at the ground-truth pose."""
    from mission.hardware.sim.robot import SimRobot
    from perception.occupancy import OccupancyGrid2D

    t_wall = time.perf_counter()
    if isinstance(world, str):
        cfg = sim_config(world, seed, depth=depth)
        robot = SimRobot(cfg)
    else:
        cfg = sim_config("office", seed, depth=depth)
        robot = SimRobot(cfg, world)
    truth = grid_in_start_frame(robot.world.grid, robot.world.start)
    target = reachable_free(truth, (0.0, 0.0))
    occ = OccupancyGrid2D(resolution_m, max_range_m=cfg.sensors.lidar.max_range_m)
    explorer = FrontierExplorer(cfg.planning)
    follower = PathFollower(cfg.controller, cfg.robot)
    report = ExploreReport()
    t = 0.0
    last_plan = -math.inf
    last_sample = -math.inf
    have_goal = False
    grid = occ.to_gridmap()
    while t < max_time_s:
        obs = robot.read()
        pose = robot.ground_truth()
        if obs.scan is not None:
            occ.insert_scan(pose, obs.scan)
        if t - last_plan >= replan_period_s or follower.done or not have_goal:
            last_plan = t
            grid = occ.to_gridmap()
            cm = Costmap.from_grid(grid, cfg.robot.radius_m, cfg.planning)
            goal = explorer.next_goal(grid, cm, (pose.x, pose.y), t)
            have_goal = False
            if goal is not None:
                try:
                    res = plan(cm, (pose.x, pose.y), goal)
                    follower.set_path(res.path_xy)
                    have_goal = True
                except PlanningError:
                    explorer.mark_unreachable(goal)
            elif explorer.complete:
                break
        if t - last_sample >= sample_period_s:
            last_sample = t
            report.coverage_over_time.append((t, coverage(grid, truth, target)))
        v, w = follower.compute(pose, tick_s) if have_goal else (0.0, 0.0)
        robot.command(v, w)
        robot.step(tick_s)
        t += tick_s
    robot.stop()
    grid = occ.to_gridmap()
    report.complete = explorer.complete
    report.sim_time_s = t
    report.final_coverage = coverage(grid, truth, target)
    report.coverage_over_time.append((t, report.final_coverage))
    report.collisions = int(robot.collisions)
    report.distance_m = float(robot.distance_travelled_m)
    report.goals = explorer.goals_chosen
    report.blacklisted = len(explorer.blacklist)
    report.wall_time_s = time.perf_counter() - t_wall
    robot.close()
    return report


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
    return [tuple(map(float, p)) for p in truth.cell_to_world(pick)]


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

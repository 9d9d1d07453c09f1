"""Frontier exploration in the simulator with the WorldModel's SLAM in the loop.

The robot is driven on the SLAM estimate (``WorldModel.pose()``) and plans on the SLAM
map (``WorldModel.obstacle_grid()``); ground truth (``SimRobot.ground_truth()``, start frame)
is used only for evaluation. Used by the suite (short runs) and by
``scripts/slam_sim_eval.py`` (10-minute runs, plots).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from perception.evaluation import absolute_trajectory_error
from perception.geometry import Pose2, poses_to_array


@dataclass
class SlamRun:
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

    def error(self, t0: float = -math.inf, t1: float = math.inf):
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
    """Explore ``world`` for ``duration_s`` simulated seconds with SLAM in the loop."""
    from mission.config import load_config
    from mission.hardware.sim.robot import SimRobot
    from perception.world_model import WorldModel
    from planning.astar import plan
    from planning.controller import PathFollower
    from planning.costmap import Costmap
    from planning.errors import PlanningError
    from planning.frontiers import FrontierExplorer

    t_wall = time.perf_counter()
    overrides: dict[str, Any] = {"simulator": {"world": world, "seed": seed}}
    for k, v in (config_overrides or {}).items():
        overrides.setdefault(k, {}).update(v)
    cfg = load_config(environ={}, overrides=overrides)
    robot = SimRobot(cfg)
    wm = WorldModel(cfg, storage_dir=storage_dir, rng=np.random.default_rng(seed))
    explorer = FrontierExplorer(cfg.planning)
    follower = PathFollower(cfg.controller, cfg.robot)
    stamps, est, gt, odo = [], [], [], []
    t = 0.0
    last_plan = -math.inf
    have_goal = False
    faulted = False
    while t < duration_s:
        obs = robot.read()
        wm.update(obs)
        if fault_at_s is not None and not faulted and t >= fault_at_s and len(wm.slam) > 2:
            wm.inject_false_loop_closure(fault_offset_m)
            faulted = True
        pose = wm.pose()
        stamps.append(t)
        est.append(pose)
        gt.append(robot.ground_truth())
        odo.append(obs.T_odom_base)
        if t - last_plan >= replan_period_s or follower.done or not have_goal:
            last_plan = t
            grid = wm.obstacle_grid()
            cm = Costmap.from_grid(grid, cfg.robot.radius_m, cfg.planning)
            goal = explorer.next_goal(grid, cm, (pose.x, pose.y), t)
            have_goal = False
            if goal is not None:
                try:
                    follower.set_path(plan(cm, (pose.x, pose.y), goal).path_xy)
                    have_goal = True
                except PlanningError:
                    explorer.mark_unreachable(goal)
        v, w = follower.compute(pose, tick_s) if have_goal else (0.0, 0.3)
        robot.command(v, w)
        robot.step(tick_s)
        t += tick_s
    robot.stop()
    st = wm.slam.stats
    run = SlamRun(
        stamps_s=np.array(stamps),
        estimate=poses_to_array(est),
        truth=poses_to_array(gt),
        odometry=poses_to_array(odo),
        keyframes=len(wm.slam),
        loop_closures_accepted=st.loop_closures_accepted,
        loop_closures_rejected=st.loop_closures_rejected,
        fault_time_s=fault_at_s if faulted else None,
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
    return run


def start_pose(world) -> Pose2:
    return world.start

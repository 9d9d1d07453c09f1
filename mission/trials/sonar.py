"""The sonar office trial (issue 7): a synchro-drive robot with only its sonar ring, driven
around the office loop and back into the known bottom corridor by a path follower fed with
the ground truth (like the paper's human-steered robot); estimation sees only odometry and
sonar. Keyframe scans (every 0.5 m) merge the sonar rings of +-6 readings around them by raw
odometry (single 24-beam rings are too sparse for the consistency test; the paper, too, does
not trust single sonar scans), so all variants test the same scans at different poses."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mission.config import load_config
from perception.config import MapMatchingConfig
from perception.geometry import Pose2
from perception.observation import LaserScan
from perception.odometry import OdometryCalibration

A, B = 0.01, 0.6
# world-frame waypoints: bottom corridor east, up, top corridor west, down, bottom corridor
# east again (re-entering the mapped area), up again
WAYPOINTS = [(37.0, 14.0), (37.0, 27.0), (11.0, 27.0), (11.0, 14.0), (37.0, 14.0), (37.0, 27.0)]


# sonar rings: a 6 m temporary window (single 24-beam rings are sparse), a search window that
# grows with 3 % of the travel since the last full correction up to 1.5 m (the calibrated
# loop drifts up to ~1.4 m before the robot re-enters the bottom corridor, but right after a
# correction a wide window snaps to a door a period along the corridor), and a rotation
# only when it beats dtheta = 0 by 5 % (the sonar heading profile is flat)
# the shipped sonar preset (the file a user gives with --config)
def sonar_matching(configs_dir: Path) -> MapMatchingConfig:
    """The shipped sonar map-matching preset (``configs/sonar-map-matching.yaml``, the file
    a user gives with --config) from the repository's ``configs_dir``."""
    return load_config(configs_dir / "sonar-map-matching.yaml", environ={}).map_matching


# as `ariadne calibrate` fits it (~2 % off the simulator's A, B)
CALIBRATION = OdometryCalibration(0.98 * A, B + 0.02)


def drive_office_loop(seed: int) -> tuple[list[Pose2], list[LaserScan | None], list[Pose2]]:
    from mission.config import AriadneConfig
    from mission.hardware.sim.robot import SimRobot
    from mission.hardware.sim.world import load_world
    from planning.astar import plan_on_grid
    from planning.controller import PathFollower

    cfg = AriadneConfig()
    cfg.robot.drive = "synchro"
    cfg.robot.synchro_curvature_amplitude_per_m = A
    cfg.robot.synchro_curvature_phase_rad = B
    # the default synchro noise profile (NoiseConfig.synchro_*_factor) is the paper's:
    # rotation is measured well, the arcs dominate the heading error
    cfg.simulator.seed = seed
    cfg.sensors.depth_cameras = []
    cfg.sensors.lidar.enabled = False
    cfg.sensors.sonar.enabled = True
    world = load_world("office", 1)
    robot = SimRobot(cfg, world)
    T_start_world = world.start.inverse()
    follower = PathFollower(cfg.controller, cfg.robot)
    odom: list[Pose2] = []
    sonar: list[LaserScan | None] = []
    truth: list[Pose2] = []
    dt = cfg.simulator.dt_s
    for gx, gy in WAYPOINTS:
        here = robot.true_pose_world
        path = plan_on_grid(world.grid, (here.x, here.y), (gx, gy), cfg.robot.radius_m + 0.1)
        follower.set_path(T_start_world.transform_points(path.path_xy))
        for _ in range(20000):
            v, w = follower.compute(robot.ground_truth(), dt)
            if follower.done:
                break
            robot.command(v, w)
            robot.step(dt)
            obs = robot.read()
            odom.append(obs.T_odom_base)
            sonar.append(obs.sonar)
            truth.append(robot.ground_truth())
    if robot.collisions:
        raise RuntimeError(f"office loop seed {seed}: {robot.collisions} collisions")
    return odom, sonar, truth


def keyframe_scans(
    odom: list[Pose2], sonar: list[LaserScan | None], step_m: float = 0.5, span: int = 6
) -> tuple[list[int], list[LaserScan]]:
    """Keyframe step indices and their merged sonar scans (keyframe frame, 4-degree bins)."""
    ring_steps = [i for i, s in enumerate(sonar) if s is not None]
    keys = [0]
    for k in range(1, len(ring_steps)):
        if odom[ring_steps[k]].distance_to(odom[ring_steps[keys[-1]]]) >= step_m:
            keys.append(k)
    edges = np.linspace(-math.pi, math.pi, 91)
    out = []
    for k in keys:
        base = odom[ring_steps[k]]
        pts = []
        for j in range(max(0, k - span), min(len(ring_steps), k + span + 1)):
            scan = sonar[ring_steps[j]]
            p = scan.points() if scan is not None else np.zeros((0, 2))
            if len(p):
                pts.append(base.between(odom[ring_steps[j]]).transform_points(p))
        P = np.concatenate(pts) if pts else np.zeros((0, 2))
        b = np.clip(np.digitize(np.arctan2(P[:, 1], P[:, 0]), edges) - 1, 0, 89)
        r = np.full(90, np.inf)
        np.minimum.at(r, b, np.hypot(P[:, 0], P[:, 1]))
        out.append(LaserScan(0.5 * (edges[:-1] + edges[1:]), r, 0.15, 5.0))
    return [ring_steps[k] for k in keys], out

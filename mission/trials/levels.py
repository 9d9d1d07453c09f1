"""Trials on worlds with height: 6D Monte Carlo localization on a loop of the upper level
(depth-camera paper IV-A, Scenario 3: "the robot walked two circles on the top level")."""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.trials.common import sim_config
from perception.geometry import FloatArray, Pose2, Pose3


def sample_mesh(
    vertices: FloatArray, triangles: NDArray[np.int64], spacing_m: float, seed: int = 0
) -> tuple[FloatArray, FloatArray]:
    """Points uniformly on a triangle mesh (about one per ``spacing_m`` squared) and the
    triangles' unit normals (right-handed winding), (N, 3) each."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    keep = area > 1e-12
    a, b, c, cross, area = a[keep], b[keep], c[keep], cross[keep], area[keep]
    normal = cross / (2.0 * area[:, None])
    rng = np.random.default_rng(seed)
    n = np.floor(area / spacing_m**2 + rng.random(len(area))).astype(np.int64)
    n = np.maximum(n, 1)
    idx = np.repeat(np.arange(len(area)), n)
    u, w = rng.random(len(idx)), rng.random(len(idx))
    flip = u + w > 1.0
    u[flip], w[flip] = 1.0 - u[flip], 1.0 - w[flip]
    pts = a[idx] + u[:, None] * (b[idx] - a[idx]) + w[:, None] * (c[idx] - a[idx])
    return pts, normal[idx]


def reference_level_map(world: Any, config: Any, z0_m: float) -> Any:
    """The world's true geometry as a `perception.levels.LevelMap` in the start frame (the
    paper's CAD model converted to an OctoMap; `LevelMap.insert_model`)."""
    from perception.levels import LevelMap

    verts, tris = world.terrain.mesh_arrays()
    pts, normals = sample_mesh(verts, tris, 0.5 * config.mapping.octomap_resolution_m)
    s = world.start
    xy = s.inverse().transform_points(pts[:, :2])
    R = Pose2(0.0, 0.0, -s.theta)
    nxy = R.transform_points(normals[:, :2])
    lm = LevelMap(config.mapping)
    lm.insert_model(np.column_stack([xy, pts[:, 2] - z0_m]), np.column_stack([nxy, normals[:, 2]]))
    return lm


@dataclass
class LevelMclReport:
    """Errors of 6D MCL against ground truth on the upper loop (every 0.1 s tick there)."""

    errors_m: FloatArray  # planar (x, y), as the paper reports
    z_errors_m: FloatArray
    roll_errors_rad: FloatArray
    pitch_errors_rad: FloatArray
    odometry_errors_m: FloatArray
    distance_m: float
    collisions: int
    updates: int
    laps: int
    wall_time_s: float
    cpu_time_s: float
    upper_level_s: float = 0.0
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def mean_m(self) -> float:
        return float(self.errors_m.mean())

    def summary(self) -> dict[str, Any]:
        deg = math.degrees
        return {
            "mean_m": round(self.mean_m, 4),
            "std_m": round(float(self.errors_m.std()), 4),
            "max_m": round(float(self.errors_m.max()), 4),
            "z_mean_abs_m": round(float(np.abs(self.z_errors_m).mean()), 4),
            "roll_mean_abs_deg": round(deg(float(np.abs(self.roll_errors_rad).mean())), 3),
            "pitch_mean_abs_deg": round(deg(float(np.abs(self.pitch_errors_rad).mean())), 3),
            "odometry_final_m": round(float(self.odometry_errors_m[-1]), 3),
            "distance_m": round(self.distance_m, 1),
            "collisions": self.collisions,
            "updates": self.updates,
            "laps": self.laps,
            "wall_time_s": round(self.wall_time_s, 1),
            "cpu_time_s": round(self.cpu_time_s, 1),
        }


def run_mcl_upper_loop(
    seed: int = 1,
    laps: int = 2,
    particles: int = 500,
    beams: int = 100,
    lidar_beams: int = 60,
    tick_s: float = 0.1,
    world: str = "levels",
) -> LevelMclReport:
    """Drive up the ramp and ``laps`` times around the upper loop, steered by the 6D MCL
    estimate in the world's true 3D model (initialised at the true start pose, as the
    paper); errors are recorded on the upper level (the loop)."""
    from mission.hardware.sim.robot import SimRobot
    from perception.localization3d import MonteCarloLocalizer3D
    from planning.controller import PathFollower

    t_wall, t_cpu = time.perf_counter(), time.process_time()
    cfg = sim_config(
        world,
        seed,
        localization={"particles": particles, "beams": beams, "lidar_beams": lidar_beams},
    )
    robot = SimRobot(cfg)
    w = robot.world
    s = w.start
    z0 = robot.true_pose3_world().z
    ref = reference_level_map(w, cfg, z0)
    cam = np.array([0.0, 0.0, cfg.sensors.depth_cameras[0].height_m])
    mcl = MonteCarloLocalizer3D(
        cfg.localization, np.random.default_rng(seed), cam, cfg.sensors.lidar.height_m
    )
    mcl.reset(ref, robot.ground_truth3())

    def to_map(points: list[list[float]]) -> FloatArray:
        """World polyline -> start frame, a point every 0.25 m (the follower projects on
        the segments near its current one: long straight segments are split)."""
        p = s.inverse().transform_points(np.asarray(points, dtype=np.float64))
        out = [p[:1]]
        for a, b in itertools.pairwise(p):
            n = max(1, int(np.ceil(np.hypot(*(b - a)) / 0.25)))
            out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
        return np.vstack(out)

    up = to_map(w.features["route_up"])
    loop = to_map(w.features["upper_loop"])[:-2]  # a lap ends 0.5 m before it starts
    legs = [up] + [loop] * laps
    follower = PathFollower(cfg.controller, cfg.robot)
    errs: list[float] = []
    zs: list[float] = []
    rolls: list[float] = []
    pitches: list[float] = []
    odo: list[float] = []
    odom0: Pose2 | None = None
    leg = -1
    done = 0
    t_up = 0.0
    limit_s = 600.0 + 200.0 * laps
    t = 0.0
    while t < limit_s:
        obs = robot.read()
        if odom0 is None:
            odom0 = obs.T_odom_base
        est: Pose3 = mcl.step3(obs)
        if leg < 0 or follower.done:
            leg += 1
            if leg >= len(legs):
                break
            done = max(leg - 1, 0)
            follower.set_path(legs[leg])
        if leg >= 1 and robot.level == 1:
            gt = robot.ground_truth3()
            errs.append(math.hypot(est.x - gt.x, est.y - gt.y))
            zs.append(est.z - gt.z)
            rolls.append(est.roll - gt.roll)
            pitches.append(est.pitch - gt.pitch)
            odo.append((odom0.inverse() @ obs.T_odom_base).distance_to(robot.ground_truth()))
            t_up += tick_s
        v, om = follower.compute(est.planar, tick_s)
        robot.command(v, om)
        robot.step(tick_s)
        t += tick_s
    robot.stop()
    report = LevelMclReport(
        np.array(errs),
        np.array(zs),
        np.array(rolls),
        np.array(pitches),
        np.array(odo),
        float(robot.distance_travelled_m),
        int(robot.collisions),
        int(mcl.updates),
        done if leg < len(legs) else laps,
        time.perf_counter() - t_wall,
        time.process_time() - t_cpu,
        t_up,
    )
    robot.close()
    return report

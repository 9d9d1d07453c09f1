"""Open-loop drives of the simulator (``ariadne sim drive``) and their recordings."""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mission.config import AriadneConfig
from mission.hardware.sim.robot import SimRobot
from mission.hardware.sim.world import World, load_world
from perception.errors import InputError
from perception.geometry import Pose2, normalize_angle


@dataclass(frozen=True, slots=True)
class DriveSegment:
    linear_mps: float
    angular_radps: float
    duration_s: float


@dataclass(slots=True)
class DriveResult:
    """Outcome of an open-loop drive; poses in the start frame, errors odometry vs truth."""

    world: str
    seed: int
    duration_s: float
    distance_m: float
    odometry_error_m: float
    heading_error_rad: float
    collisions: int
    final_odometry: tuple[float, float, float]
    final_ground_truth: tuple[float, float, float]
    clouds: int = 0
    scans: int = 0
    wall_time_s: float = 0.0
    record_dir: str | None = None
    extras: dict[str, float] = field(default_factory=dict)


def parse_commands(text: str) -> list[DriveSegment]:
    """``"v,w,seconds;v,w,seconds;..."`` (m/s, rad/s, s) -> segments.

    :raises InputError: one line naming the bad segment.
    """
    segments = []
    parts = [p for p in text.split(";") if p.strip()]
    if not parts:
        raise InputError("--commands: empty; expected 'v,w,seconds;...'")
    for i, part in enumerate(parts, start=1):
        fields = [f.strip() for f in part.split(",")]
        if len(fields) != 3:
            raise InputError(
                f"--commands: segment {i} '{part.strip()}': expected 3 numbers 'v,w,seconds'"
            )
        try:
            v, w, s = (float(f) for f in fields)
        except ValueError:
            raise InputError(f"--commands: segment {i} '{part.strip()}': not a number") from None
        if not all(math.isfinite(x) for x in (v, w, s)) or s < 0:
            raise InputError(
                f"--commands: segment {i} '{part.strip()}': values must be finite, seconds >= 0"
            )
        segments.append(DriveSegment(v, w, s))
    return segments


def _tum_line(stamp: float, p: Pose2) -> str:
    # TUM: stamp x y z qx qy qz qw (yaw-only quaternion).
    return (
        f"{stamp:.6f} {p.x:.6f} {p.y:.6f} 0.000000 0.000000 0.000000 "
        f"{math.sin(p.theta / 2):.9f} {math.cos(p.theta / 2):.9f}\n"
    )


def _write_pcd(path: Path, points: np.ndarray) -> None:
    import open3d as o3d

    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor.from_numpy(np.ascontiguousarray(points, np.float32))
    o3d.t.io.write_point_cloud(str(path), pcd)  # type: ignore[arg-type]


def drive(
    config: AriadneConfig,
    segments: list[DriveSegment],
    world: World | None = None,
    record_dir: Path | None = None,
    tick_s: float = 0.1,
) -> DriveResult:
    """Drive ``segments`` open-loop at ``tick_s`` control ticks and compare odometry to truth.

    With ``record_dir``: ``odometry.tum``, ``ground_truth.tum`` (start frame, one line per
    tick) and ``clouds/<index:06d>.pcd`` (base frame, at the depth rate) + ``clouds/index.jsonl``.
    Sensors are only cast when recording (odometry does not depend on them).
    """
    t_wall = time.perf_counter()
    if world is None:
        world = load_world(config.simulator.world, config.simulator.seed)
    robot = SimRobot(config, world)
    odo_f = gt_f = idx_f = None
    clouds = scans = 0
    if record_dir is not None:
        record_dir = Path(record_dir)
        (record_dir / "clouds").mkdir(parents=True, exist_ok=True)
        odo_f = (record_dir / "odometry.tum").open("w")
        gt_f = (record_dir / "ground_truth.tum").open("w")
        idx_f = (record_dir / "clouds" / "index.jsonl").open("w")

    def record() -> None:
        nonlocal clouds, scans
        if odo_f is None or gt_f is None or idx_f is None:
            return
        obs = robot.read()
        odo_f.write(_tum_line(obs.stamp_s, obs.T_odom_base))
        gt_f.write(_tum_line(obs.stamp_s, robot.ground_truth()))
        if obs.scan is not None:
            scans += 1
        if obs.cloud_base is not None and record_dir is not None:
            name = f"{clouds:06d}.pcd"
            _write_pcd(record_dir / "clouds" / name, obs.cloud_base)
            o = obs.T_odom_base
            idx_f.write(
                json.dumps(
                    {
                        "id": clouds,
                        "stamp_s": obs.stamp_s,
                        "file": name,
                        "odom": [o.x, o.y, o.theta],
                    }
                )
                + "\n"
            )
            clouds += 1

    try:
        record()
        for seg in segments:
            robot.command(seg.linear_mps, seg.angular_radps)
            n = round(seg.duration_s / tick_s)
            rest = seg.duration_s - n * tick_s
            for _ in range(n):
                robot.step(tick_s)
                record()
            if rest > 1e-9:
                robot.step(rest)
                record()
        robot.stop()
    finally:
        for f in (odo_f, gt_f, idx_f):
            if f is not None:
                f.close()
    odo, gt = robot.odometry(), robot.ground_truth()
    return DriveResult(
        world=world.name,
        seed=robot.seed,
        duration_s=round(robot.clock.now(), 6),
        distance_m=float(robot.distance_travelled_m),
        odometry_error_m=odo.distance_to(gt),
        heading_error_rad=abs(normalize_angle(odo.theta - gt.theta)),
        collisions=robot.collisions,
        final_odometry=(odo.x, odo.y, odo.theta),
        final_ground_truth=(gt.x, gt.y, gt.theta),
        clouds=clouds,
        scans=scans,
        wall_time_s=time.perf_counter() - t_wall,
        record_dir=str(record_dir) if record_dir is not None else None,
    )

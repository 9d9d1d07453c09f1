"""The kinematic simulator: determinism, collisions, sensors, faults, resume, obstacles."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mission.config import AriadneConfig, load_config
from mission.hardware.base import Robot
from mission.hardware.sim.robot import SimRobot
from mission.hardware.sim.world import World
from perception.geometry import Pose2
from perception.grid import FREE, OCCUPIED, GridMap


def box_world(width_m: float = 10.0, height_m: float = 6.0, start: Pose2 | None = None) -> World:
    """A walled rectangle: free interior [0.1, width-0.1] x [0.1, height-0.1] (0.1 m cells)."""
    h, w = round(height_m / 0.1), round(width_m / 0.1)
    data = np.full((h, w), OCCUPIED, dtype=np.int8)
    data[1:-1, 1:-1] = FREE
    return World("box", GridMap(data, 0.1, (0.0, 0.0)), 2.0, start or Pose2(2.0, 3.0, 0.0))


def cfg(**sim: object) -> AriadneConfig:
    c = load_config(None, environ={})
    if sim:
        c = c.model_copy(update={"simulator": c.simulator.model_copy(update=sim)})
    return c


def quiet(c: AriadneConfig) -> AriadneConfig:
    """No odometry noise at all (for geometric assertions)."""
    noise = c.simulator.noise.model_copy(
        update=dict(
            slip_linear_sigma=0,
            slip_angular_sigma=0,
            heading_sigma=0,
            curvature_bias_per_m=0,
            scale_bias=0,
        )
    )
    return c.model_copy(update={"simulator": c.simulator.model_copy(update={"noise": noise})})


def run(robot: SimRobot, plan: list[tuple[float, float, float]], tick: float = 0.1) -> list:
    out = []
    for v, w, secs in plan:
        robot.command(v, w)
        for _ in range(round(secs / tick)):
            robot.step(tick)
            out.append(robot.read())
    return out


def test_protocol_and_determinism() -> None:
    world = box_world(12.0, 8.0, Pose2(2.0, 4.0, 0.0))
    a, b = SimRobot(cfg(seed=5), world), SimRobot(cfg(seed=5), world)
    assert isinstance(a, Robot)
    plan = [(0.4, 0.1, 2.0), (0.0, -0.6, 1.0)]
    oa, ob = run(a, plan), run(b, plan)
    for x, y in zip(oa, ob, strict=True):
        assert x.T_odom_base == y.T_odom_base
        if x.cloud_base is not None or y.cloud_base is not None:
            assert np.array_equal(x.cloud_base, y.cloud_base)
        if x.scan is not None:
            assert np.array_equal(x.scan.ranges_m, y.scan.ranges_m)
    assert (
        sum(o.cloud_base is not None for o in oa) == 7
    )  # 2 Hz: t = 0.1 (first read), 0.5, ..., 3.0
    assert sum(o.scan is not None for o in oa) == 30  # 10 Hz
    c = SimRobot(cfg(seed=6), world)
    oc = run(c, plan)
    assert oc[-1].T_odom_base == oa[-1].T_odom_base  # same commands: same odometry ...
    assert c.true_pose_world != a.true_pose_world  # ... but different slip


def test_odometry_vs_ground_truth_frames() -> None:
    world = box_world(12.0, 8.0, Pose2(2.0, 4.0, 0.5))
    r = SimRobot(quiet(cfg()), world)
    run(r, [(0.5, 0.0, 4.0)])
    odo, gt = r.odometry(), r.ground_truth()
    assert odo.x == pytest.approx(gt.x, abs=1e-9) and odo.y == pytest.approx(gt.y, abs=1e-9)
    assert gt.x == pytest.approx(0.5 * 4.0 - 0.5 * 0.5**2 / 1.0, abs=1e-6)  # accel 1 m/s^2
    assert r.true_pose_world.x == pytest.approx(2.0 + gt.x * math.cos(0.5), abs=1e-9)


def test_collision_stops_and_counts() -> None:
    r = SimRobot(cfg(), box_world(6.0, 4.0, Pose2(2.0, 2.0, 0.0)))
    run(r, [(0.5, 0.0, 12.0)])
    assert r.collisions == 1
    assert r.true_pose_world.x < 5.9 - 0.3 + 1e-6  # never inside the wall
    assert r.true_pose_world.x > 5.9 - 0.3 - 0.15  # stopped at it
    run(r, [(-0.3, 0.0, 2.0), (0.5, 0.0, 4.0)])  # back off and hit it again
    assert r.collisions == 2


def test_lidar_and_depth_geometry() -> None:
    r = SimRobot(quiet(cfg()), box_world(10.0, 6.0, Pose2(2.0, 3.0, 0.0)))
    obs = r.read()
    scan = obs.scan
    assert scan is not None
    ahead = np.argmin(np.abs(scan.angles_rad))
    assert scan.ranges_m[ahead] == pytest.approx(7.9, abs=0.05)  # wall face x = 9.9
    left = np.argmin(np.abs(scan.angles_rad - math.pi / 2))
    assert scan.ranges_m[left] == pytest.approx(2.9, abs=0.05)
    cloud = obs.cloud_base
    assert cloud is not None and cloud.shape[1] == 3 and len(cloud) > 10000
    rng = np.hypot(cloud[:, 0], cloud[:, 1])
    bearing = np.arctan2(cloud[:, 1], cloud[:, 0])
    assert np.all(np.abs(bearing) <= math.radians(16 + 29) + 1e-6)
    assert cloud[:, 0].min() > 0.3 and rng.max() < 4.6 / math.cos(math.radians(30)) + 0.1
    floor = cloud[cloud[:, 2] < 0.05]
    assert len(floor) > 1000 and np.abs(floor[:, 2]).max() < 0.05  # z = height above floor
    # Side walls at y = +-2.9 m from the robot: wall points are there and upright.
    wall = cloud[cloud[:, 2] > 0.2]
    assert np.abs(np.abs(wall[:, 1]).max() - 2.9) < 0.1
    assert r.read().cloud_base is None  # not due again in the same instant


def test_sonar_echo_and_specular_miss() -> None:
    c = cfg()
    c = c.model_copy(
        update={
            "sensors": c.sensors.model_copy(
                update={
                    "sonar": c.sensors.sonar.model_copy(
                        update={"enabled": True, "noise_sigma_m": 0.0}
                    )
                }
            )
        }
    )
    r = SimRobot(c, box_world(10.0, 6.0, Pose2(7.0, 3.0, 0.0)))
    sonar = r.read().sonar
    assert sonar is not None and len(sonar.ranges_m) == 24
    assert sonar.ranges_m[0] == pytest.approx(2.9, abs=0.05)  # ahead: x = 9.9
    assert sonar.ranges_m[6] == pytest.approx(2.9, abs=0.05)  # left: y = 5.9
    # 1 m below the north wall (y = 5.9), east wall 7.9 m away: transducer 1 (bearing 15 deg, cone 7.5-22.5 deg)
    # meets it 3.9 m away at 67-83 deg incidence, beyond 60 deg: specular miss, no echo.
    r2 = SimRobot(c, box_world(10.0, 6.0, Pose2(2.0, 4.9, 0.0)))
    s2 = r2.read().sonar
    assert s2 is not None
    assert math.isinf(s2.ranges_m[1])
    assert s2.ranges_m[12] == pytest.approx(1.9, abs=0.05)  # west wall, normal incidence
    assert s2.ranges_m[6] == pytest.approx(1.0, abs=0.05)  # north wall, normal incidence


def test_sensor_dropout_and_slip_burst() -> None:
    world = box_world(60.0, 8.0, Pose2(2.0, 4.0, 0.0))
    r = SimRobot(cfg(faults=["sensor-dropout@1.0:2.0"]), world)
    obs = run(r, [(0.3, 0.0, 4.0)])
    during = [o for o in obs if 1.0 <= o.stamp_s < 3.0 - 1e-9]
    after = [o for o in obs if o.stamp_s >= 3.0 - 1e-9]
    assert during and all(o.scan is None and o.cloud_base is None for o in during)
    assert any(o.scan is not None for o in after) and any(o.cloud_base is not None for o in after)

    def heading_err(faults: list[str], seed: int) -> float:
        rr = SimRobot(cfg(seed=seed, faults=faults), world)
        rr.command(0.5, 0.0)
        for _ in range(200):
            rr.step(0.1)  # no reads: the motion noise does not depend on the sensors
        return abs(rr.ground_truth().theta - rr.odometry().theta)

    calm = [heading_err([], s) for s in range(4)]
    burst = [heading_err(["slip-burst@5:10"], s) for s in range(4)]
    assert np.mean(burst) > 2.0 * np.mean(calm)


def test_state_round_trip_resumes_exactly() -> None:
    world = box_world(20.0, 10.0, Pose2(3.0, 5.0, 0.0))
    c = cfg(seed=3, dynamic_obstacles=[(15.0, 5.0, 1.0)])
    a = SimRobot(c, world)
    run(a, [(0.4, 0.2, 3.0)])
    state = json.loads(json.dumps(a.get_state()))
    b = SimRobot(c, world)
    b.set_state(state)
    assert b.obstacles == a.obstacles and len(a.obstacles) == 1
    plan = [(0.4, -0.3, 2.0), (0.5, 0.0, 2.0)]
    oa, ob = run(a, plan), run(b, plan)
    assert a.true_pose_world == b.true_pose_world
    assert oa[-1].T_odom_base == ob[-1].T_odom_base
    for x, y in zip(oa, ob, strict=True):
        assert (x.cloud_base is None) == (y.cloud_base is None)
        if x.cloud_base is not None:
            assert np.array_equal(x.cloud_base, y.cloud_base)


def test_dynamic_obstacle_blocks_and_is_seen() -> None:
    world = box_world(14.0, 6.0, Pose2(2.0, 3.0, 0.0))
    r = SimRobot(quiet(cfg(dynamic_obstacles=[(6.0, 3.0, 1.0)])), world)
    scan = r.read().scan
    ahead = np.argmin(np.abs(scan.angles_rad))
    assert scan.ranges_m[ahead] == pytest.approx(11.9, abs=0.1) or np.isinf(scan.ranges_m[ahead])
    scan = run(r, [(0.0, 0.0, 1.0)])[-1].scan  # at t = 1 s, when the obstacle appeared
    assert scan.ranges_m[ahead] == pytest.approx(6.0 - 0.3 - 2.0, abs=0.1)
    r.add_obstacle(2.0, 1.0, 0.2)  # also via the API
    assert r.grid.occupied()[10, 20]
    run(r, [(0.5, 0.0, 12.0)])
    assert r.collisions == 1 and r.true_pose_world.x < 6.0 - 0.3 - 0.3 + 0.05
    assert world.grid.data[30, 60] == FREE  # the world's ground truth is untouched


def test_battery_fraction() -> None:
    c = cfg()
    c = c.model_copy(
        update={"executive": c.executive.model_copy(update={"battery_capacity_s": 100.0})}
    )
    r = SimRobot(c, box_world())
    assert r.read().extras["battery_fraction"] == 1.0
    r.step(25.0)
    assert r.read().extras["battery_fraction"] == pytest.approx(0.75)


def test_noise_profile_50m() -> None:
    # 50 m straight in an open hall; figures over 20 seeds are in the report (1-5 %, ~3.4 deg).
    data = np.zeros((300, 800), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = OCCUPIED
    world = World("hall", GridMap(data, 0.1), 2.0, Pose2(5.0, 15.0, 0.0))
    pos, head = [], []
    for seed in range(6):
        r = SimRobot(cfg(seed=seed), world)
        r.command(0.5, 0.0)
        r.step(101.0)
        pos.append(r.odometry().distance_to(r.ground_truth()) / r.distance_travelled_m)
        head.append(abs(r.odometry().theta - r.ground_truth().theta))
    assert 0.01 <= float(np.median(pos)) <= 0.05
    assert math.radians(1.5) <= float(np.median(head)) <= math.radians(10.0)


def test_synchro_drive_arc_curvature() -> None:
    c = quiet(cfg())
    c = c.model_copy(update={"robot": c.robot.model_copy(update={"drive": "synchro"})})
    a_per_m, b_rad = c.robot.synchro_curvature_amplitude_per_m, c.robot.synchro_curvature_phase_rad
    world = box_world(40.0, 40.0, Pose2(5.0, 20.0, 0.0))
    r = SimRobot(c, world)
    r.command(0.5, 0.0)
    r.step(41.0)  # ~20 m "straight"
    d = r.distance_travelled_m
    assert r.odometry().theta == 0.0  # odometry believes it went straight
    assert r.ground_truth().theta == pytest.approx(a_per_m * math.sin(b_rad) * d, rel=1e-6)
    # Turn the wheels by 90 deg (phi = pi/2): the curvature follows A sin(phi + B).
    r2 = SimRobot(c, world)
    r2.command(0.0, 0.5)
    r2.step(math.pi)  # pi/2 rotation at 0.5 rad/s, plus the ramps
    r2.command(0.0, 0.0)
    r2.step(2.0)
    phi = r2.odometry().theta
    th0 = r2.ground_truth().theta
    r2.command(0.5, 0.0)
    r2.step(21.0)
    dth = r2.ground_truth().theta - th0
    assert dth == pytest.approx(a_per_m * math.sin(phi + b_rad) * r2.distance_travelled_m, rel=1e-6)


def _open3d_depth(robot: SimRobot, rays: np.ndarray) -> np.ndarray:
    import open3d as o3d

    scene = robot.world.raycasting_scene()
    return np.asarray(scene.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy())


@pytest.mark.parametrize("world", ["office", "catacomb"])
def test_column_casting_is_open3ds(world: str) -> None:
    # the depth rig by plan-view columns against Embree on the mission worlds' meshes:
    # from 20 free poses, the same rays hit (within the rig's range), at distances within
    # float32 rounding of Embree's (its triangles are float32: up to ~6e-5 m at 4.5 m)
    robot = SimRobot(cfg(world=world, seed=3))
    assert robot._columns_castable()
    g = robot.world.grid
    free = np.argwhere(robot.world.clearance_m() > 0.35)
    rng = np.random.default_rng(1)
    rays = np.zeros((robot._depth.n_rays, 6), dtype=np.float32)
    max_z = float(robot._depth.max_z.max())
    for _ in range(20):
        xy = g.cell_to_world(free[rng.integers(len(free))][None])[0]
        robot._depth.fill_rays(Pose2(xy[0], xy[1], rng.uniform(-math.pi, math.pi)), rays)
        ref = _open3d_depth(robot, rays)
        got = robot._cast_depth_columns(rays)
        ref_in, got_in = ref <= max_z, got <= max_z
        np.testing.assert_array_equal(got_in, ref_in)
        np.testing.assert_allclose(got[got_in], ref[ref_in], rtol=0, atol=1e-4)


def test_column_casting_geometry() -> None:
    # one column of a level camera in the box world: rays going down meet the floor
    # (t = height / drop), level ones the wall at x = 9.9 m, rising ones pass over the
    # 2 m wall when above it there; off the grid nothing is hit
    from mission.hardware.sim.raycast import cast_columns, column_groups

    robot = SimRobot(quiet(cfg()), box_world())
    ox, oz = 2.0, 0.4
    dz = np.array([-0.2, -0.1, 0.0, 0.1, 0.25, 0.3])
    rays = np.zeros((dz.size, 6), dtype=np.float32)
    rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 3], rays[:, 5] = ox, 3.0, oz, 1.0, dz
    group, first = column_groups(rays[:, :3].astype(np.float64), rays[:, 3:].astype(np.float64))
    assert first.tolist() == [0] and group.tolist() == [0] * dz.size
    wall = robot.world.grid.data != FREE
    t = cast_columns(rays, group, first, wall, 0.0, 0.0, 0.1, 2.0, 20.0, np.empty(dz.size, "f4"))
    expect = [oz / 0.2, oz / 0.1, 9.9 - ox, 9.9 - ox, 9.9 - ox, math.inf]
    # 0.4 + 0.25 * 7.9 = 2.375 > 2 m at the wall: over it; 0.4 + 0.1 * 7.9 = 1.19: a hit
    expect[4] = math.inf
    np.testing.assert_allclose(t, np.array(expect, dtype=np.float32), rtol=1e-6)
    t_far = cast_columns(rays, group, first, wall, 0.0, 0.0, 0.1, 2.0, 5.0, np.empty(6, "f4"))
    assert np.isinf(t_far[2:]).all() and t_far[0] == pytest.approx(2.0)  # beyond t_max


def test_column_casting_falls_back_to_open3d() -> None:
    # a pitched camera's rays share no plan-view ray; dynamic obstacles are not grid cells
    pitched = cfg(world="office", seed=1)
    cams = [c.model_copy(update={"pitch_rad": 0.2}) for c in pitched.sensors.depth_cameras]
    pitched.sensors = pitched.sensors.model_copy(update={"depth_cameras": cams})
    assert not SimRobot(pitched)._columns_castable()
    robot = SimRobot(cfg(world="office", seed=1))
    assert robot._columns_castable()
    robot.add_obstacle(robot.world.start.x + 1.5, robot.world.start.y, 0.2)
    assert not robot._columns_castable()
    cloud, _, _ = robot.cast_sensors(True, False, False)
    assert cloud is not None and len(cloud) > 1000


def test_world_transforms_equal_scipys_exactly() -> None:
    """The simulator's wall clearance and the generators' line widening use the planner's
    exact distance transform instead of scipy.ndimage's (whose import cost ~0.3 s of every
    start-up): the same float64 values, so every generated world is the same."""
    from scipy import ndimage

    from mission.hardware.sim.world import wall_clearance_m
    from planning._edt import distance_cells

    rng = np.random.default_rng(5)
    for density in (0.002, 0.05, 0.4):
        walls = rng.random((83, 121)) < density
        padded = np.pad(~walls, 1, constant_values=False)
        want = np.maximum(ndimage.distance_transform_edt(padded)[1:-1, 1:-1] * 0.05 - 0.025, 0.0)
        np.testing.assert_array_equal(wall_clearance_m(walls, 0.05), want)
        np.testing.assert_array_equal(distance_cells(walls), ndimage.distance_transform_edt(~walls))
    assert np.isinf(wall_clearance_m(np.zeros((4, 5), dtype=bool), 0.05)).all()

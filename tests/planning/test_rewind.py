"""TrajectoryRewinder (homing paper III-C) with small fakes: a kinematic robot with biased
odometry in a world of wall points, keyframes in memory and the real PathFollower.

The simulator-based acceptance runs are in tests/system/test_rewind_sim.py.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from perception.config import RegistrationConfig
from perception.geometry import Pose2, normalize_angle
from perception.observation import LaserScan, Observation
from planning.config import ControllerConfig, RewindConfig
from planning.errors import PlanningInputError
from planning.rewind import TrajectoryRewinder, estimate_rewind, rewind_waypoint_indices


# --- fakes ----------------------------------------------------------------------------------
def _wall_points(rng: np.random.Generator, a, b, spacing=0.04, h=1.2) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(int(np.hypot(*(b - a)) / spacing), 2)
    t = np.linspace(0, 1, n)
    xy = a + t[:, None] * (b - a)
    zs = np.arange(0.05, h, 0.1)
    pts = np.array([[x, y, z] for x, y in xy for z in zs])
    return pts + rng.normal(0, 0.003, pts.shape)


def _boxes(rng, centres, half=0.15) -> list[np.ndarray]:
    out = []
    for cx, cy in centres:
        c = [
            (cx - half, cy - half),
            (cx + half, cy - half),
            (cx + half, cy + half),
            (cx - half, cy + half),
        ]
        out += [_wall_points(rng, c[i], c[(i + 1) % 4], h=0.8) for i in range(4)]
    return out


def l_world(
    rng: np.random.Generator,
    featureless_x: tuple[float, float] | None = None,
    pillars_y: bool = True,
) -> np.ndarray:
    """An L-shaped corridor 1.6 m wide: along +x to x=8, then along +y to y=6.

    Pillars along the walls give features; ``featureless_x`` leaves a stretch without them,
    ``pillars_y=False`` the whole y leg.
    """
    walls = [
        _wall_points(rng, (-1.0, -0.8), (8.8, -0.8)),
        _wall_points(rng, (-1.0, 0.8), (7.2, 0.8)),
        _wall_points(rng, (7.2, 0.8), (7.2, 7.0)),
        _wall_points(rng, (8.8, -0.8), (8.8, 7.0)),
        _wall_points(rng, (-1.0, -0.8), (-1.0, 0.8)),
        _wall_points(rng, (7.2, 7.0), (8.8, 7.0)),
    ]
    pillars = []
    for x in np.arange(0.5, 7.0, 1.1):
        if featureless_x and featureless_x[0] <= x <= featureless_x[1]:
            continue
        pillars.append((x, 0.62 if int(x * 10) % 2 else -0.62))
    for y in np.arange(1.5, 6.5, 1.1) if pillars_y else []:
        pillars.append((7.38 if int(y * 10) % 2 else 8.62, y))
    return np.vstack(walls + _boxes(rng, pillars))


def l_route() -> list[Pose2]:
    """Forward keyframe poses every 0.25 m along the L (with a 90 deg arc at the corner)."""
    poses = [Pose2(x, 0.0, 0.0) for x in np.arange(0.0, 7.0, 0.25)]
    for a in np.linspace(0, math.pi / 2, 8)[1:]:
        poses.append(Pose2(7.0 + math.sin(a) * 1.0, 1.0 - math.cos(a) * 1.0, a))
    poses += [Pose2(8.0, y, math.pi / 2) for y in np.arange(1.25, 5.6, 0.25)]
    return poses


class FakeRobot:
    """Unicycle with biased odometry; clouds of the visible world points at 2 Hz."""

    def __init__(
        self,
        world: np.ndarray,
        start: Pose2,
        rng: np.random.Generator,
        scale_bias=0.03,
        curvature_bias=0.02,
        dt=0.05,
    ) -> None:
        self.world, self.rng, self.dt = world, rng, dt
        self.true = start
        self.odom = start
        self.t = 0.0
        self.scale_bias, self.curvature_bias = scale_bias, curvature_bias
        self.v = self.w = 0.0
        self.dropout: tuple[float, float] | None = None
        self.slip: tuple[float, float] | None = None
        self.next_cloud = 0.0

    def cloud(self, pose: Pose2) -> np.ndarray:
        p = pose.inverse().transform_points(self.world)
        r = np.hypot(p[:, 0], p[:, 1])
        bearing = np.arctan2(p[:, 1], p[:, 0])
        m = (r > 0.5) & (r < 4.5) & (np.abs(bearing) < math.pi / 4)
        return p[m] + self.rng.normal(0, 0.005, (int(m.sum()), 3))

    def read(self) -> Observation:
        cloud = None
        if self.t >= self.next_cloud - 1e-9:
            self.next_cloud += 0.5
            if not (self.dropout and self.dropout[0] <= self.t < self.dropout[1]):
                cloud = self.cloud(self.true)
        return Observation(self.t, self.odom, cloud)

    def step(self, v: float, w: float) -> None:
        dt = self.dt
        slipping = self.slip and self.slip[0] <= self.t < self.slip[1]
        true_v = 0.0 if slipping else v  # tracks spin: odometry moves, the robot does not
        self.true = self.true @ Pose2(true_v * dt, 0.0, w * dt)
        ov = v * (1 + self.scale_bias)
        self.odom = self.odom @ Pose2(ov * dt, 0.0, (w + self.curvature_bias * abs(v)) * dt)
        self.t += dt


@dataclass
class Keyframe:
    id: int
    T_odom_base: Pose2
    cloud: np.ndarray

    def load_cloud(self) -> np.ndarray:
        return self.cloud


def record(world: np.ndarray, route: list[Pose2], rng) -> list[Keyframe]:
    """Keyframes as if driven forward with odometry == truth (drift enters on the way back)."""
    robot = FakeRobot(world, route[0], rng)
    return [Keyframe(i, p, robot.cloud(p)) for i, p in enumerate(route)]


def run(rewinder: TrajectoryRewinder, robot: FakeRobot, max_s: float = 300.0) -> list[Pose2]:
    truth = []
    while not (rewinder.done or rewinder.failed) and robot.t < max_s:
        v, w = rewinder.step(robot.read(), robot.dt)
        robot.step(v, w)
        truth.append(robot.true)
    return truth


def make(keyframes, use_icp=True, reg: RegistrationConfig | None = None) -> TrajectoryRewinder:
    return TrajectoryRewinder(
        keyframes,
        RewindConfig(use_icp=use_icp),
        reg or RegistrationConfig(),
        ControllerConfig(),
        None,
    )


def deviation(truth: list[Pose2], route: list[Pose2]) -> float:
    """Mean distance of the rewound true positions to the forward polyline."""
    P = np.array([[p.x, p.y] for p in route])
    a, b = P[:-1], P[1:]
    ab = b - a
    out = []
    for q in truth:
        xy = np.array([q.x, q.y])
        t = np.clip(((xy - a) * ab).sum(1) / np.maximum((ab**2).sum(1), 1e-12), 0, 1)
        out.append(np.min(np.hypot(*(a + t[:, None] * ab - xy).T)))
    return float(np.mean(out))


# --- tests ----------------------------------------------------------------------------------
def test_waypoints_are_the_subsampled_trajectory_in_reverse() -> None:
    route = l_route()
    kfs = [Keyframe(i, p, np.zeros((0, 3))) for i, p in enumerate(route)]
    rw = make(kfs)
    wps = rw.waypoint_poses
    assert wps[0] == route[-1] and wps[-1] == route[0]
    fwd = list(reversed(wps))
    for k, (a, b) in enumerate(itertools.pairwise(fwd)):
        # III-C: 1 m or 10 deg from the previous kept pose (the last pose is always kept)
        assert a.distance_to(b) <= 1.0 + 0.5  # + one keyframe spacing
        if k < len(fwd) - 2:
            assert a.distance_to(b) >= 1.0 - 1e-9 or abs(a.theta - b.theta) >= math.radians(10)
    assert all(w.kind == "drive" for w in rw.waypoints)


def test_rotation_in_place_becomes_rotate_waypoints() -> None:
    poses = [Pose2(x, 0, 0) for x in np.arange(0, 2.01, 0.25)]
    poses += [Pose2(2.0, 0.0, a) for a in np.radians([15, 30, 45, 60, 75, 90])]
    poses += [Pose2(2.0, y, math.pi / 2) for y in np.arange(0.25, 2.01, 0.25)]
    kfs = [Keyframe(i, p, np.zeros((0, 3))) for i, p in enumerate(poses)]
    rw = make(kfs)
    kinds = [w.kind for w in rw.waypoints]
    assert kinds.count("rotate") >= 5
    assert rw.legs[0].kind == "drive" and rw.legs[-1].kind == "drive"


def test_no_keyframes_is_an_input_error() -> None:
    with pytest.raises(PlanningInputError, match="no keyframes"):
        make([])


def test_rewind_with_icp_comes_home_and_beats_odometry() -> None:
    rng = np.random.default_rng(7)
    world = l_world(rng)
    route = l_route()
    kfs = record(world, route, rng)
    results = {}
    for use_icp in (True, False):
        robot = FakeRobot(world, route[-1], np.random.default_rng(8))
        robot.odom = route[-1]
        rw = make(kfs, use_icp=use_icp)
        truth = run(rw, robot)
        results[use_icp] = (rw, truth, robot)
    rw, truth, robot = results[True]
    assert rw.done and rw.failed is None
    assert robot.true.distance_to(route[0]) <= rw.config.d_max_m
    s = rw.summary()
    assert s["accepted"] >= 0.8 * s["steps"] and s["steps"] == len(rw.waypoints)
    dev_icp = deviation(truth, route)
    assert dev_icp <= 0.07
    assert len(rw._cloud_cache) <= 1  # stored clouds are not accumulated in memory
    # every report row carries the numbers the issue asks for
    row = rw.report[3]
    assert row.accepted and row.reason == "ok" and 0 < row.fitness <= 1 and row.rmse_m < 0.05
    assert row.expected == rw.waypoint_poses[row.waypoint]
    # odometry only: same drive, clearly worse (the biases accumulate)
    rw0, truth0, robot0 = results[False]
    assert all(r.reason == "icp disabled" for r in rw0.report)
    assert robot0.true.distance_to(route[0]) > 3 * robot.true.distance_to(route[0])
    assert deviation(truth0, route) > 2 * dev_icp


def test_sensor_dropout_continues_on_odometry_and_is_reported() -> None:
    rng = np.random.default_rng(9)
    world = l_world(rng)
    route = l_route()
    kfs = record(world, route, rng)
    robot = FakeRobot(world, route[-1], np.random.default_rng(10))
    # a few waypoints without any cloud (the safety layer creeps on the stale data, so
    # the window is longer than the 2-3 waypoints it covers)
    robot.dropout = (8.0, 16.0)
    rw = make(kfs)
    run(rw, robot)
    assert rw.done
    drops = [r for r in rw.report if r.reason.startswith("no cloud")]
    assert 2 <= len(drops) <= 6
    assert all(not r.accepted and r.corrected == r.predicted for r in drops)
    assert rw.summary()["dropouts"] == len(drops)
    assert robot.true.distance_to(route[0]) <= rw.config.d_max_m


def make_cfg(keyframes, **rewind: object) -> TrajectoryRewinder:
    return TrajectoryRewinder(
        keyframes, RewindConfig(**rewind), RegistrationConfig(), ControllerConfig(), None
    )


def test_featureless_stretch_is_corrected_across_the_corridor_only() -> None:
    rng = np.random.default_rng(11)
    world = l_world(rng, featureless_x=(-1.0, 7.0))  # no pillars anywhere along x
    route = l_route()
    kfs = record(world, route, rng)
    robot = FakeRobot(world, route[-1], np.random.default_rng(12))
    rw = make(kfs)
    run(rw, robot)
    partial = [r for r in rw.report if r.partial]
    # the x-corridor has no features along x: its alignments constrain y and yaw only
    assert len(partial) >= 3
    for r in partial:
        assert r.accepted and r.constrained_dofs == 2 and r.reason.startswith("ok (partial")
        assert r.expected.theta == pytest.approx(0.0, abs=0.2)  # on the x leg
        # no correction along the corridor axis (x); a rotation about p_j moves the robot
        # by at most heading change x lever arm (a few cm) along x
        assert abs(r.corrected.x - r.predicted.x) <= 0.02
    assert any(abs(r.corrected.y - r.predicted.y) > 0.005 for r in partial)
    assert rw.summary()["partial"] == len(partial)
    assert rw.done
    assert robot.true.distance_to(route[0]) <= 0.5


def test_featureless_stretch_rejected_when_partial_corrections_are_off() -> None:
    rng = np.random.default_rng(11)
    world = l_world(rng, featureless_x=(-1.0, 7.0))
    route = l_route()
    kfs = record(world, route, rng)
    robot = FakeRobot(world, route[-1], np.random.default_rng(12))
    rw = make_cfg(kfs, accept_partial=False)
    run(rw, robot)
    degenerate = [r for r in rw.report if r.reason.startswith("degenerate")]
    assert len(degenerate) >= 3
    assert all(not r.accepted and r.corrected == r.predicted for r in degenerate)
    assert not any(r.partial for r in rw.report)
    # the corridor's along-x uncertainty is bounded by odometry; the robot still gets home
    assert rw.done
    assert robot.true.distance_to(route[0]) <= 0.5


def test_slip_burst_is_corrected_by_next_accepted_alignment() -> None:
    rng = np.random.default_rng(13)
    world = l_world(rng)
    route = l_route()
    kfs = record(world, route, rng)
    robot = FakeRobot(world, route[-1], np.random.default_rng(14))
    robot.slip = (10.0, 11.0)  # tracks spin for 1 s: odometry runs ahead of the robot
    rw = make(kfs)
    run(rw, robot)
    assert rw.done
    after = [r for r in rw.report if r.stamp_s > 11.0 and r.accepted]
    assert after, "an alignment after the slip"
    first = after[0]
    assert math.hypot(first.correction.x, first.correction.y) > 0.1  # the slip shows
    assert robot.true.distance_to(route[0]) <= rw.config.d_max_m


def test_one_bad_alignment_does_not_throw_the_robot_off() -> None:
    rng = np.random.default_rng(15)
    world = l_world(rng)
    route = l_route()
    kfs = record(world, route, rng)
    # keyframe clouds of two waypoints replaced by a view from somewhere else entirely
    rw = make(kfs)
    for w in rw.waypoints[3:5]:
        kfs[w.keyframe_index].cloud = FakeRobot(world, route[0], rng).cloud(Pose2(8.0, 5.0, -2.0))
    robot = FakeRobot(world, route[-1], np.random.default_rng(16))
    run(rw, robot)
    bad = [r for r in rw.report if r.waypoint in (3, 4)]
    assert all(not r.accepted for r in bad)
    assert rw.done and robot.true.distance_to(route[0]) <= rw.config.d_max_m


def test_figure_4_style_plot_is_written(tmp_path) -> None:
    from perception.geometry import poses_to_array
    from perception.grid import GridMap
    from planning.rewind_plot import plot_rewind

    rng = np.random.default_rng(17)
    world = l_world(rng)
    route = l_route()
    kfs = record(world, route, rng)
    robot = FakeRobot(world, route[-1], np.random.default_rng(18))
    rw = make(kfs)
    odom = []
    while not rw.done and robot.t < 200:
        obs = robot.read()
        odom.append(obs.T_odom_base)
        robot.step(*rw.step(obs, robot.dt))
    grid = GridMap(np.zeros((200, 240), np.int8), 0.05, (-1.5, -1.5))
    out = plot_rewind(
        tmp_path / "rewind.png",
        forward_odom=poses_to_array(route),
        rewind_odom=poses_to_array(odom),
        waypoints=poses_to_array(rw.waypoint_poses),
        corrected=poses_to_array([s.corrected for s in rw.report]),
        grid=grid,
        accepted=[s.accepted for s in rw.report],
        title="fake L corridor",
    )
    assert out.is_file() and out.stat().st_size > 10_000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rewind_started_beside_p_n_facing_away_turns_first_and_aligns_there() -> None:
    """After part of the way home by map the robot stands near p_n but faces elsewhere."""
    rng = np.random.default_rng(21)
    world = l_world(rng)
    route = l_route()
    kfs = record(world, route, rng)
    robot = FakeRobot(world, route[-1] @ Pose2(0.10, 0.20, 1.05), np.random.default_rng(22))
    robot.odom = route[-1] @ Pose2(0.0, 0.12, 0.90)  # odometry: 0.13 m / 9 deg off the truth
    rw = make(kfs)
    commands: list[tuple[float, float]] = []
    truth: list[Pose2] = []
    while not (rw.done or rw.failed) and robot.t < 300.0:
        v, w = rw.step(robot.read(), robot.dt)
        commands.append((v, w))
        robot.step(v, w)
        truth.append(robot.true)
    # it turned in place (no translation) before anything else, towards p_n's heading
    first_move = next(i for i, (v, _w) in enumerate(commands) if abs(v) > 1e-9)
    assert first_move >= 5
    assert all(w < 0 for _v, w in commands[:first_move] if abs(w) > 1e-9)
    # the first alignment is at p_n, where it stands, and it finds the true offset
    row = rw.report[0]
    assert row.waypoint == 0 and row.accepted, row.reason
    p_n = rw.waypoint_poses[0]
    true_rel = p_n.inverse() @ truth[round(row.stamp_s / robot.dt) - 1]
    est_rel = p_n.inverse() @ row.corrected
    assert est_rel.distance_to(true_rel) <= 0.05
    assert abs(normalize_angle(est_rel.theta - true_rel.theta)) <= math.radians(2.0)
    assert rw.done and robot.true.distance_to(route[0]) <= 0.5


# --- the lidar in the alignment (issue 15) -------------------------------------------------
SCAN_HEIGHT_M = 0.3


def fake_scan(world: np.ndarray, pose: Pose2, rng, beams: int = 360) -> LaserScan:
    """A 360 degree scan of the world points near the scan plane (nearest per beam)."""
    p = pose.inverse().transform_points(world)
    xy = p[np.abs(p[:, 2] - SCAN_HEIGHT_M) <= 0.06, :2]
    r = np.hypot(xy[:, 0], xy[:, 1])
    k = ((np.arctan2(xy[:, 1], xy[:, 0]) + math.pi) / (2 * math.pi) * beams).astype(int) % beams
    ranges = np.full(beams, np.inf)
    np.minimum.at(ranges, k, r)
    ranges = ranges + rng.normal(0, 0.01, beams)
    angles = -math.pi + (np.arange(beams) + 0.5) * 2 * math.pi / beams
    return LaserScan(angles, ranges, 0.1, 8.0)


class LidarRobot(FakeRobot):
    """`FakeRobot` with a 360 degree lidar (a scan every tick besides the 2 Hz clouds)."""

    def read(self) -> Observation:
        obs = super().read()
        obs.scan = fake_scan(self.world, self.true, self.rng)
        return obs


@dataclass
class ScanKeyframe(Keyframe):
    scan: LaserScan | None = None


def test_lidar_scan_in_the_alignment_corrects_along_corridor_drift_at_a_corner() -> None:
    """Driving backwards down a featureless corridor, the cameras see only the corridor:
    the alignments fix the lateral offset and the heading, and odometry's along-corridor
    error (3 % scale bias over ~4.5 m) reaches the corner. There the cameras still look back
    up the corridor; the 360 degree scan also sees the corner's walls. With the scan in the
    alignment the corner is corrected in all 3 DOF; without it the along-corridor error stays
    and the next leg starts offset sideways by it (tunnels seed 3: 0.3 m, a blocked rewind)."""
    rng = np.random.default_rng(31)
    world = l_world(rng, featureless_x=(-1.0, 7.0), pillars_y=False)
    route = l_route()
    kfs = [
        ScanKeyframe(i, p, FakeRobot(world, p, rng).cloud(p), fake_scan(world, p, rng))
        for i, p in enumerate(route)
    ]

    def corner_errors(align_scan: bool) -> tuple[list[float], list[int]]:
        cfg = RewindConfig(align_scan=align_scan, scan_height_m=SCAN_HEIGHT_M)
        rw = TrajectoryRewinder(kfs, cfg, RegistrationConfig(), ControllerConfig(), None)
        robot = LidarRobot(world, route[-1], np.random.default_rng(32))
        truth = run(rw, robot)
        assert rw.done and robot.true.distance_to(route[0]) <= 0.5
        corner = [r for r in rw.report if r.accepted and 0.2 < r.expected.theta < 1.4]
        assert corner, "alignments at the corner"
        err = [r.corrected.distance_to(truth[round(r.stamp_s / robot.dt) - 1]) for r in corner]
        return err, [r.constrained_dofs for r in corner]

    with_scan, dofs = corner_errors(True)
    without, dofs_without = corner_errors(False)
    # measured: <= 3 mm with the scan, up to 82 mm without (seeds 31, 32)
    assert max(with_scan) <= 0.02, with_scan
    assert all(d == 3 for d in dofs), dofs
    assert max(without) >= 0.06, without  # the drift the scan removes is really there
    assert min(dofs_without) <= 2


def test_scan_strip_is_a_vertical_wall_at_the_scan_height() -> None:
    from planning.rewind import scan_strip

    xy = np.column_stack([np.linspace(0.0, 2.0, 201), np.full(201, 0.8)])
    pts = scan_strip(xy, 0.3, 0.1, 0.1, 0.25)
    assert sorted(set(np.round(pts[:, 2], 6))) == [0.2, 0.3, 0.4]
    assert len(pts) == 3 * 21  # one point per 0.1 m cell (x = 0 .. 2.0 m), three layers
    assert np.allclose(pts[:, 1], 0.8)
    nan = np.array([[np.nan, 1.0], [1.0, 1.0], [1.1, 1.0]])
    assert len(scan_strip(nan, 0.3, 0.1, 0.1, 0.25)) == 2 * 3


def test_scan_strip_drops_lone_points_whose_normal_is_undefined() -> None:
    """Beams grazing a gallery's wall far away land metres apart: alone, each would be a
    vertical line of points with any horizontal normal (an along-gallery constraint that is
    not there)."""
    from planning.rewind import scan_strip

    # a 1.0 m gallery seen from its axis by a 1 degree lidar out to 8 m
    a = np.radians(np.arange(-180.0, 180.0, 1.0) + 0.5)
    r = np.minimum(0.5 / np.abs(np.sin(a)), 8.0)
    xy = np.column_stack([r * np.cos(a), r * np.sin(a)])[r < 8.0]
    pts = scan_strip(xy, 0.3, 0.1, 0.1, 0.25)
    kept_x = np.abs(pts[:, 0])
    assert kept_x.max() < 4.0  # beyond ~3 m the hits are > 0.25 m apart along the wall
    assert kept_x.max() > 2.0
    # what is kept has a neighbour in its layer: normals are those of the walls
    from scipy.spatial import cKDTree

    layer = pts[np.isclose(pts[:, 2], 0.3), :2]
    d, _ = cKDTree(layer).query(layer, k=2)
    assert (d[:, 1] <= 0.25).all()


# --- a robot without depth cameras (a 2D lidar alone) ------------------------------------
class LidarOnlyRobot(FakeRobot):
    """`FakeRobot` whose only exteroceptive sensor is a 360 degree lidar (every tick)."""

    def read(self) -> Observation:
        return Observation(self.t, self.odom, None, scan=fake_scan(self.world, self.true, self.rng))


def test_lidar_only_robot_rewinds_on_its_scans() -> None:
    """No depth cameras: the keyframes hold no cloud, only the scan. With ``scan_only`` each
    waypoint aligns the scans in the plane and the rewind follows the truth; without it,
    nothing can be aligned and odometry's 3 % scale and curvature bias carry the robot off."""
    rng = np.random.default_rng(41)
    world = l_world(rng)
    route = l_route()
    kfs = [
        ScanKeyframe(i, p, np.zeros((0, 3)), fake_scan(world, p, rng)) for i, p in enumerate(route)
    ]

    def rewind(scan_only: bool) -> tuple[TrajectoryRewinder, list[Pose2], Pose2]:
        cfg = RewindConfig(scan_only=scan_only, scan_height_m=SCAN_HEIGHT_M)
        rw = TrajectoryRewinder(kfs, cfg, RegistrationConfig(), ControllerConfig(), None)
        robot = LidarOnlyRobot(world, route[-1], np.random.default_rng(42))
        truth = run(rw, robot)
        return rw, truth, robot.true

    rw, truth, end = rewind(True)
    assert rw.done and not rw.failed
    aligned = [r for r in rw.report if r.accepted]
    assert len(aligned) >= 0.9 * len(rw.waypoints), [r.reason for r in rw.report]
    err = [r.corrected.distance_to(truth[max(round(r.stamp_s / 0.05) - 1, 0)]) for r in aligned]
    # measured: 19 of 19 accepted, mean 4 mm, max 10 mm, 0.14 m from home (seeds 41, 42)
    assert float(np.mean(err)) <= 0.02 and max(err) <= 0.05, err
    assert end.distance_to(route[0]) <= rw.config.d_max_m

    rw0, _, end0 = rewind(False)
    assert not any(r.accepted for r in rw0.report)  # no cloud anywhere: odometry alone
    # measured: 8.1 m from home, blocked by the corridor's wall on the way
    assert end0.distance_to(route[0]) >= 1.0


def test_scan_registration_recovers_a_known_offset_and_flags_a_corridor() -> None:
    """`register_scan` (2D, with the cloud guards): in the L world's corner it recovers a
    known 12 cm / 4 deg offset in all 3 DOF; in a featureless corridor it is degenerate and
    corrects only across the corridor and the heading (the partial correction)."""
    from perception.registration import register_scan, scan_target

    rng = np.random.default_rng(43)
    world = l_world(rng, featureless_x=(-1.0, 7.0), pillars_y=False)
    cfg = RegistrationConfig()

    def near(xy: np.ndarray) -> np.ndarray:  # a 3 m lidar: the corridor's ends out of sight
        return xy[np.hypot(xy[:, 0], xy[:, 1]) <= 3.0]

    for at, dofs in ((Pose2(7.6, 0.3, 0.8), 3), (Pose2(3.0, 0.0, 0.0), 2)):
        target = scan_target(near(fake_scan(world, at, rng).points()), cfg)
        truth = Pose2(0.10, -0.07, math.radians(4.0))  # source pose in the target frame
        source = near(fake_scan(world, at @ truth, rng).points())
        res = register_scan(source, target, Pose2(), cfg)
        assert res.constrained_dofs == dofs, res.reason
        if dofs == 3:
            assert res.accepted, res.reason
            assert res.delta.distance_to(truth) <= 0.01
            assert abs(normalize_angle(res.delta.theta - truth.theta)) <= math.radians(0.5)
        else:
            assert not res.accepted and "degenerate" in res.reason
            part = res.partial_delta
            assert part is not None
            assert abs(part.y - truth.y) <= 0.01  # across the corridor: corrected
            assert abs(part.x) <= 0.01  # along it: the initial guess is kept
            assert abs(normalize_angle(part.theta - truth.theta)) <= math.radians(0.5)
    # too few points: not attempted, a reason
    res = register_scan(np.zeros((5, 2)), target, Pose2(), cfg)
    assert not res.accepted and "too few points" in res.reason


class _DoneFollower:
    """A follower already within its goal tolerance of each path's end it is given (as the
    controller's 0.15 m, wider than the rewind's 0.1 m waypoint tolerance): done at once,
    commanding nothing; ``never_done`` makes it command nothing without being done."""

    def __init__(self, never_done: bool = False) -> None:
        self.never_done = never_done
        self._done = False
        self.paths = 0

    def set_path(self, path_xy, backwards: bool = False) -> None:
        self.paths += 1
        self._done = not self.never_done

    def compute(self, pose: Pose2, dt_s: float) -> tuple[float, float]:
        return 0.0, 0.0

    @property
    def done(self) -> bool:
        return self._done

    def reset(self) -> None:
        self._done = False


def _straight_keyframes() -> list[Keyframe]:
    return [
        Keyframe(i, Pose2(x, 0.0, 0.0), np.zeros((0, 3)))
        for i, x in enumerate(np.arange(0, 4.01, 0.25))
    ]


def test_a_follower_done_short_of_a_waypoint_ends_the_leg() -> None:
    """The follower done is the leg's end reached: the leg's waypoints are arrived at even
    when one is outside the waypoint tolerance (levels seed 12 stood still 770 s there with
    the follower done and the next waypoint 0.101 m away). Here the robot never moves, so
    after the leg the rewind re-approaches p0 and fails, typed, instead of waiting."""
    kfs = _straight_keyframes()
    follower = _DoneFollower()
    rw = TrajectoryRewinder(
        kfs, RewindConfig(use_icp=False), RegistrationConfig(), ControllerConfig(), None,
        follower_factory=lambda: follower,
    )  # fmt: skip
    odom = kfs[-1].T_odom_base
    for k in range(40):  # 4 s at 10 Hz
        rw.step(Observation(0.1 * k, odom, None), 0.1)
        if rw.failed:
            break
    assert rw.failed is not None and rw.failed.reason.value == "not_home", rw.failed
    assert "from p0 after 3 re-approaches" in rw.failed.message
    assert follower.paths == 1 + 3  # the leg, then the re-approaches of p0


def test_a_rewind_commanding_nothing_short_of_p0_fails_stalled() -> None:
    """Nothing the rewinder waits for before p0 holds the robot still: a zero command that
    lasts idle_timeout_s is a fault, reported (stalled) rather than waited out."""
    kfs = _straight_keyframes()
    cfg = RewindConfig(use_icp=False, idle_timeout_s=5.0)
    rw = TrajectoryRewinder(
        kfs, cfg, RegistrationConfig(), ControllerConfig(), None,
        follower_factory=lambda: _DoneFollower(never_done=True),
    )  # fmt: skip
    odom, t = kfs[-1].T_odom_base, 0.0
    while rw.failed is None and t < 30.0:
        rw.step(Observation(t, odom, None), 0.1)
        t += 0.1
    assert rw.failed is not None and rw.failed.reason.value == "stalled"
    assert "rewind idle: no command towards waypoint" in rw.failed.message
    assert t == pytest.approx(5.0, abs=0.25)


def test_the_estimate_counts_the_rewinders_own_waypoints() -> None:
    """`estimate_rewind` sums over the waypoints the rewinder will stop at (III-C
    subsampling): 4 m straight, a quarter turn on the spot in 0.2 rad steps, 2 m on."""
    route = [Pose2(x, 0.0, 0.0) for x in np.arange(0, 4.01, 0.25)]
    route += [Pose2(4.0, 0.0, min(0.2 * k, math.pi / 2)) for k in range(1, 9)]
    route += [Pose2(4.0, y, math.pi / 2) for y in np.arange(0.25, 2.01, 0.25)]
    kfs = [Keyframe(i, p, np.zeros((0, 3))) for i, p in enumerate(route)]
    cfg = RewindConfig(use_icp=False)
    rw = TrajectoryRewinder(kfs, cfg, RegistrationConfig(), ControllerConfig(), None)
    kept = rewind_waypoint_indices(kfs, cfg)
    assert [kfs[i].T_odom_base for i in reversed(kept)] == rw.waypoint_poses
    est = estimate_rewind(kfs, cfg, v_max_mps=0.4)
    # 0..4 m and 5..6 m every metre, the turn's 7 steps of 0.2 rad on the spot (its last
    # 0.17 rad, under 10 deg, is turned while driving to the 5 m waypoint: not counted)
    assert est.waypoints == len(kept) == 5 + 7 + 2
    assert est.distance_m == pytest.approx(6.0, abs=1e-9)
    assert est.turn_in_place_rad == pytest.approx(1.4, abs=1e-9)
    assert est.duration_s == pytest.approx(6.0 / 0.4 + 1.4 * 3.2, abs=1e-9)
    assert estimate_rewind(kfs[:1], cfg, v_max_mps=0.4).duration_s == 0.0


# --- shortcuts: the loops of the recorded trajectory ----------------------------------------
def u_route() -> tuple[list[Pose2], int]:
    """Out along the corridor (A, x 0 -> 6), back (B, 6 -> 1), out again (C, 1 -> 6): true
    poses every 0.25 m, turns on the spot at both ends; and the index where B starts."""
    a = [Pose2(x, 0.0, 0.0) for x in np.arange(0.0, 6.01, 0.25)]
    turn1 = [Pose2(6.0, 0.0, t) for t in np.linspace(0.0, math.pi, 9)[1:]]
    b = [Pose2(x, 0.0, math.pi) for x in np.arange(5.75, 0.99, -0.25)]
    turn2 = [Pose2(1.0, 0.0, normalize_angle(t)) for t in np.linspace(math.pi, 2 * math.pi, 9)[1:]]
    c = [Pose2(x, 0.0, 0.0) for x in np.arange(1.25, 6.01, 0.25)]
    return a + turn1 + b + turn2 + c, len(a)


def drifted(route: list[Pose2], start: int, drift_m: float) -> list[Pose2]:
    """The route as odometry recorded it: exact up to ``start``, then off along +x by a
    share of ``drift_m`` growing with the distance driven since (0.01 rad of heading too)."""
    travel = np.concatenate(
        [[0.0], np.cumsum([q.distance_to(p) for p, q in itertools.pairwise(route)])]
    )
    total = travel[-1] - travel[start]
    out = []
    for i, p in enumerate(route):
        s = max(travel[i] - travel[start], 0.0) / total if i >= start else 0.0
        out.append(Pose2(drift_m * s, 0.0, 0.01 * s) @ p)
    return out


def rewind_u(drift_m: float, shortcuts: bool = True, lidar_only: bool = False):
    """Rewind the U route recorded with ``drift_m`` of odometry drift over B and C (depth
    clouds, or a 360 degree lidar alone); returns the rewinder, the robot, the route and the
    true pose at each shortcut step's stamp."""
    rng = np.random.default_rng(11)
    world = l_world(rng)
    route, b0 = u_route()
    odom = drifted(route, b0, drift_m)
    sensor = FakeRobot(world, route[0], rng)
    if lidar_only:
        kfs: list[Keyframe] = [
            ScanKeyframe(i, o, np.zeros((0, 3)), fake_scan(world, p, rng))
            for i, (p, o) in enumerate(zip(route, odom, strict=True))
        ]
        robot: FakeRobot = LidarOnlyRobot(world, route[-1], np.random.default_rng(12))
        cfg = RewindConfig(shortcuts=shortcuts, scan_only=True, scan_height_m=SCAN_HEIGHT_M)
        rw = TrajectoryRewinder(kfs, cfg, RegistrationConfig(), ControllerConfig(), None)
    else:
        kfs = [
            Keyframe(i, o, sensor.cloud(p))
            for i, (p, o) in enumerate(zip(route, odom, strict=True))
        ]
        robot = FakeRobot(world, route[-1], np.random.default_rng(12))
        rw = make_cfg(kfs, shortcuts=shortcuts)
    robot.odom = odom[-1]
    truth_at: dict[float, Pose2] = {}
    while not (rw.done or rw.failed) and robot.t < 300.0:
        obs = robot.read()
        truth_at[round(obs.stamp_s, 3)] = robot.true
        v, w = rw.step(obs, robot.dt)
        robot.step(v, w)
    at_shortcut = [truth_at[round(s.stamp_s, 3)] for s in rw.report if s.kind == "shortcut"]
    return rw, robot, route, at_shortcut


def test_a_rewind_skips_a_loop_it_verified_and_comes_home_sooner() -> None:
    """B and C retrace A; with 0.3 m of drift over them the rewind aligns its first cloud
    with C's last waypoint and with A's beside it, and drives A home: the same place,
    checked by the second alignment (A's odometry is exact here, so the estimate after the
    shortcut is the truth)."""
    rw, robot, route, at = rewind_u(0.3)
    assert rw.done and rw.failed is None
    assert robot.true.distance_to(route[0]) <= rw.config.d_max_m
    assert len(rw.shortcuts) == 1
    cut = rw.shortcuts[0]
    assert cut.from_waypoint <= 1 and cut.loop_m >= 9.0  # B and C (10 m) skipped
    assert cut.to_waypoint - cut.from_waypoint - 1 >= 15
    assert 0.15 <= cut.drift_m <= 0.45  # the drift it corrected, about 0.3 m
    step = next(s for s in rw.report if s.kind == "shortcut")
    assert step.accepted and not step.partial and step.fitness >= 0.8
    assert step.corrected.distance_to(at[0]) <= 0.1  # the estimate is where the robot is
    s = rw.summary()
    assert s["skipped_waypoints"] == cut.to_waypoint - cut.from_waypoint - 1
    assert s["steps"] == len(rw.waypoints) - s["skipped_waypoints"]
    # the whole loop driven instead: home too, but it takes much longer
    full, full_robot, _, _ = rewind_u(0.3, shortcuts=False)
    assert full.done and not full.shortcuts and len(full.report) == len(full.waypoints)
    assert robot.t < 0.6 * full_robot.t


def test_a_shortcut_is_not_taken_where_odometry_drifted_too_far_to_verify_it() -> None:
    """With 1.5 m of drift every candidate is ~1 m from where the odometry puts it: the
    alignment that would confirm it has to move the estimate more than the 0.6 m a guess
    may be off (pillars repeat every 1.1 m): no shortcut, and the rewind drives the loop."""
    rw, robot, route, at = rewind_u(1.5)
    assert rw.done and rw.failed is None
    assert robot.true.distance_to(route[0]) <= rw.config.d_max_m
    # whatever was taken put the estimate where the robot truly was
    for step, true in zip([s for s in rw.report if s.kind == "shortcut"], at, strict=True):
        assert step.corrected.distance_to(true) <= 0.1
    assert rw.summary()["shortcut_tries"] >= 3


def test_a_lidar_only_rewind_skips_the_loop_on_its_scans() -> None:
    """No depth cameras: the shortcut is verified on the 360 degree scans alone, as every
    waypoint's alignment is (``scan_only``)."""
    rw, robot, route, at = rewind_u(0.3, lidar_only=True)
    assert rw.done and rw.failed is None
    assert robot.true.distance_to(route[0]) <= rw.config.d_max_m
    assert len(rw.shortcuts) == 1 and rw.shortcuts[0].loop_m >= 9.0
    step = next(s for s in rw.report if s.kind == "shortcut")
    assert step.corrected.distance_to(at[0]) <= 0.1

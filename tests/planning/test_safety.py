"""The local safety layer (`planning.safety.LocalSafety`) on hand-made scans and clouds.

A corridor 1.0 m wide along x (walls at y = +-0.5), a 0.6 m robot (radius 0.3 m, margin
0.1 m): 0.2 m to either side when centred.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.geometry import Pose2
from perception.observation import LaserScan, Observation
from planning.config import SafetyConfig
from planning.footprint import Footprint
from planning.safety import GuardAction, LocalSafety

FP = Footprint(radius_m=0.3, safety_margin_m=0.1)
V_MAX, A_MAX, W_MAX = 0.4, 0.8, 1.0


def wall_points(walls: list[tuple[tuple[float, float], tuple[float, float]]]) -> np.ndarray:
    pts = []
    for (x0, y0), (x1, y1) in walls:
        n = max(int(math.hypot(x1 - x0, y1 - y0) / 0.02), 1)
        t = np.linspace(0.0, 1.0, n + 1)
        pts.append(np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)]))
    return np.vstack(pts)


CORRIDOR = [((-5.0, 0.5), (5.0, 0.5)), ((-5.0, -0.5), (5.0, -0.5))]


def scan_of(points_world: np.ndarray, pose: Pose2) -> LaserScan:
    """A scan seeing ``points_world`` (the nearest per degree) from ``pose``."""
    p = pose.inverse().transform_points(points_world)
    a = np.arctan2(p[:, 1], p[:, 0])
    r = np.hypot(p[:, 0], p[:, 1])
    bins = np.round(np.degrees(a)).astype(int)
    angles, ranges = [], []
    for b in np.unique(bins):
        m = bins == b
        k = int(np.argmin(np.where(m, r, np.inf)))
        angles.append(a[k])
        ranges.append(r[k])
    return LaserScan(np.array(angles), np.array(ranges), 0.1, 8.0)


def layer(**cfg: object) -> LocalSafety:
    return LocalSafety(FP, SafetyConfig(**cfg), V_MAX, A_MAX, W_MAX)  # type: ignore[arg-type]


def seen(pose: Pose2, walls=CORRIDOR, t: float = 0.0, **cfg: object) -> LocalSafety:
    s = layer(**cfg)
    s.observe(Observation(t, pose, scan=scan_of(wall_points(walls), pose)))
    return s


def test_straight_down_a_centred_corridor_passes_unchanged() -> None:
    pose = Pose2(0.0, 0.0, 0.0)
    s = seen(pose)
    for v in (0.4, -0.4):
        g = s.guard(v, 0.0, pose)
        assert g.action == GuardAction.PASSED and (g.v, g.w) == (v, 0.0)
    assert s.guard(0.4, 0.0, pose).clearance_m == pytest.approx(0.5, abs=0.01)


def test_turning_in_place_is_always_allowed() -> None:
    pose = Pose2(0.0, 0.19, 0.0)  # 0.31 m from the wall: inside the contact margin
    s = seen(pose)
    g = s.guard(0.0, 0.8, pose)
    assert (g.v, g.w) == (0.0, 0.8) and g.action == GuardAction.PASSED


def test_an_arc_into_the_wall_is_steered_along_it_and_never_collides() -> None:
    pose = Pose2(0.0, 0.1, 0.3)  # heading 17 deg towards the left wall
    s = seen(pose)
    g = s.guard(0.4, 0.8, pose)  # and turning further into it
    assert g.action != GuardAction.PASSED and g.v < 0.4
    # simulate the guarded commands: the footprint never touches the wall, and where the
    # arc is blocked another turn rate takes the robot on
    p = pose
    actions = set()
    for _ in range(60):
        g = s.guard(0.4, 0.8, p)
        actions.add(g.action)
        p = p @ Pose2(g.v * 0.1, 0.0, g.w * 0.1)
        assert 0.5 - abs(p.y) >= FP.radius_m + 0.01
        s.observe(Observation(0.0, p, scan=scan_of(wall_points(CORRIDOR), p)))
    assert actions <= {GuardAction.SLOWED, GuardAction.STEERED, GuardAction.BLOCKED}


def test_a_blocked_arc_is_replaced_by_the_nearest_free_turn_rate() -> None:
    pose = Pose2(0.0, 0.13, 0.3)  # 0.37 m from the left wall, heading 17 deg into it
    s = seen(pose)
    g = s.guard(0.4, 0.5, pose)  # its arc meets the footprint's limit within 5 cm
    assert g.action == GuardAction.STEERED
    assert g.w < 0.5 and g.v > 0.0
    assert g.free_m >= SafetyConfig().stop_margin_m + 0.05


def test_facing_a_wall_translation_is_refused() -> None:
    walls = [*CORRIDOR, ((0.4, -0.5), (0.4, 0.5))]  # a wall 0.4 m ahead: 0.05 m to go
    pose = Pose2()
    s = seen(pose, walls)
    g = s.guard(0.3, 0.0, pose)
    assert g.action == GuardAction.BLOCKED and g.v == 0.0
    # backwards, away from it, is fine
    assert s.guard(-0.3, 0.0, pose).action == GuardAction.PASSED


def test_slows_to_stop_before_an_obstacle_ahead() -> None:
    walls = [*CORRIDOR, ((0.5, -0.5), (0.5, 0.5))]
    pose = Pose2()
    s = seen(pose, walls, lookahead_m=1.5)
    g = s.guard(0.4, 0.0, pose)
    # free 0.5 - 0.3 - 0.05 = 0.15 m: braking at 0.8 m/s^2 from the allowed speed stops
    # within it, after the reaction time and the stop margin
    assert g.action == GuardAction.SLOWED and 0.05 < g.v < 0.4
    cfg = SafetyConfig(lookahead_m=1.5)
    stop = g.v * cfg.reaction_s + g.v**2 / (2 * A_MAX) + cfg.stop_margin_m
    assert stop <= g.free_m + 1e-9


def test_inside_the_margin_the_footprint_speed_limit_applies() -> None:
    pose = Pose2(0.0, 0.12, 0.0)  # clearance 0.38 m: 80 % into the 0.1 m margin
    s = seen(pose)
    g = s.guard(0.4, 0.0, pose)
    assert g.action == GuardAction.SLOWED
    assert g.v == pytest.approx(FP.speed_limit(0.38, V_MAX), abs=0.01)
    assert g.v < 0.4


def test_limit_correction_keeps_the_path_clear_of_the_wall() -> None:
    """ICP asks for 0.25 m sideways in a 1.0 m corridor: the path may move 0.15 m."""
    odom = Pose2()
    s = seen(odom)
    path = np.column_stack([np.linspace(0.5, 1.5, 21), np.zeros(21)])  # ahead, y = 0
    predicted = Pose2()
    # the estimate moves to y = +0.25: the believed path (y = 0) is then 0.25 m to the
    # robot's right, i.e. 0.25 m from the right wall
    lim = s.limit_correction(predicted, Pose2(0.0, 0.25, 0.0), odom, path)
    assert lim.limited and 0.4 <= lim.fraction <= 0.6
    assert lim.clearance_m >= 0.35 - 1e-6
    assert lim.clearance_full_m == pytest.approx(0.25, abs=0.02)
    assert lim.clearance_none_m == pytest.approx(0.5, abs=0.02)
    assert lim.applied.y == pytest.approx(0.25 * lim.fraction)
    small = s.limit_correction(predicted, Pose2(0.0, 0.08, 0.02), odom, path)
    assert not small.limited and small.applied == Pose2(0.0, 0.08, 0.02)


def test_in_a_gallery_narrower_than_the_margin_allows_only_resolved_differences_limit() -> None:
    """A 0.66 m gallery (walls at y = +-0.33): the centred path keeps 0.33 m, under radius +
    correction margin (0.35 m), so no fraction of any correction meets the margin. A 2 cm
    correction costs 2 cm of clearance, less than the 4 cm cells the points are thinned to:
    all of it is applied (ranking by such differences applied none, and the estimate drifted
    to the wall over many waypoints in 0.8 m galleries). An 8 cm one costs 8 cm: it is
    limited to the largest share within 4 cm of the best clearance, 0.5 of it."""
    gallery = [((-5.0, 0.33), (5.0, 0.33)), ((-5.0, -0.33), (5.0, -0.33))]
    odom = Pose2()
    s = seen(odom, walls=gallery)
    assert s.config.voxel_m == pytest.approx(0.04)
    path = np.column_stack([np.linspace(0.5, 1.5, 21), np.zeros(21)])
    small = s.limit_correction(Pose2(), Pose2(0.0, 0.02, 0.0), odom, path)
    assert small.clearance_none_m == pytest.approx(0.33, abs=0.01)
    assert small.clearance_full_m == pytest.approx(0.31, abs=0.01)
    assert not small.limited and small.applied == Pose2(0.0, 0.02, 0.0)
    big = s.limit_correction(Pose2(), Pose2(0.0, 0.08, 0.0), odom, path)
    assert big.clearance_full_m == pytest.approx(0.25, abs=0.01)
    assert big.fraction == pytest.approx(0.5, abs=0.1)
    assert big.clearance_m >= big.clearance_none_m - 0.04 - 1e-9
    assert big.applied.y == pytest.approx(0.08 * big.fraction)


def test_a_heading_correction_that_swings_the_path_into_the_wall_is_limited() -> None:
    odom = Pose2()
    s = seen(odom)
    path = np.column_stack([np.linspace(0.5, 1.5, 21), np.zeros(21)])
    lim = s.limit_correction(Pose2(), Pose2(0.0, 0.0, 0.35), odom, path)
    # 0.35 rad turns the path's far end 1.5 sin(0.35) = 0.51 m sideways: into the wall
    assert lim.limited and lim.clearance_m >= 0.35 - 1e-6


def test_clouds_are_remembered_where_they_were_seen_while_the_robot_moves() -> None:
    s = layer(cloud_memory_s=2.0)
    box = np.array([[1.0, y, z] for y in np.linspace(-0.2, 0.2, 9) for z in (0.3, 0.6)])
    s.observe(Observation(0.0, Pose2(), cloud_base=box))  # a box 1 m ahead
    # the robot has driven 0.65 m towards it (the box left the cameras' view): it is
    # 0.35 m ahead now, at the contact margin
    pose = Pose2(0.65, 0.0, 0.0)
    s.observe(Observation(0.5, pose))
    assert s.clearance(np.array([[0.65, 0.0]]))[0] == pytest.approx(0.35, abs=0.01)
    g = s.guard(0.3, 0.0, pose)
    assert g.action == GuardAction.BLOCKED
    # floor and ceiling points are not obstacles
    s2 = layer()
    s2.observe(Observation(0.0, Pose2(), cloud_base=np.array([[0.5, 0.0, 0.01], [0.5, 0, 1.8]])))
    assert not np.isfinite(s2.clearance(np.array([[0.5, 0.0]]))[0])


def test_stale_data_limits_the_speed_and_bad_points_are_dropped() -> None:
    pose = Pose2()
    s = seen(pose)
    s.observe(Observation(5.0, pose))  # nothing new for 5 s (a sensor dropout)
    assert s.data_age_s == pytest.approx(5.0)
    g = s.guard(0.4, 0.0, pose)
    assert g.v == pytest.approx(SafetyConfig().stale_speed_mps)
    nan, inf = np.nan, np.inf
    bad = np.array(
        [
            [nan, 0.0, 0.5],
            [inf, 1.0, 0.5],
            [0.8, 0.0, 0.5],  # the one good point
            [0.5, nan, 0.5],
            [-inf, nan, 0.5],
            [0.6, 0.1, nan],
            [0.6, 0.2, inf],
            [0.6, 0.3, -inf],
            [nan, nan, nan],
        ]
    )
    s3 = layer()
    s3.observe(
        Observation(0.0, pose, cloud_base=bad, scan=LaserScan(np.zeros(0), np.zeros(0), 0.1, 8.0))
    )
    assert len(s3.points_odom) == 1 and np.isfinite(s3.points_odom).all()


def test_without_any_sensor_data_nothing_is_changed() -> None:
    s = layer()
    g = s.guard(0.4, 0.3, Pose2())
    assert (g.v, g.w, g.action) == (0.4, 0.3, GuardAction.PASSED)
    lim = s.limit_correction(Pose2(), Pose2(0.0, 0.5, 0.0), Pose2(), np.zeros((3, 2)))
    assert lim.fraction == 1.0


def test_inside_the_contact_margin_noisy_scans_never_ratchet_the_robot_closer() -> None:
    """Pushed to 0.32 m from a wall (the path it follows leans into it), with 1 cm range
    noise on every scan: each tick allows only motions that keep the clearance measured
    *now*, so the noise cannot walk the robot in (it did with a 1 cm allowance a tick)."""
    rng = np.random.default_rng(3)
    pts = wall_points(CORRIDOR)
    p = Pose2(0.0, 0.18, -0.05)  # backwards along x with its tail towards +y
    s = layer()
    closest = math.inf
    for k in range(80):
        noisy = pts + rng.normal(0.0, 0.01, pts.shape)
        s.observe(Observation(0.1 * k, p, scan=scan_of(noisy, p)))
        g = s.guard(-0.2, -0.1, p)  # reversing, turning the tail towards the wall
        p = p @ Pose2(g.v * 0.1, 0.0, g.w * 0.1)
        closest = min(closest, 0.5 - abs(p.y))
    assert closest >= 0.32 - 0.005


def test_clearance_equals_a_kd_tree_query_bit_for_bit() -> None:
    """Both ways `clearance` answers (a compiled pass for a tick's few positions, a KD-tree
    for large queries) give scipy's KD-tree distances exactly, the range bound included
    (a point exactly ``range_m`` away is not within it)."""
    from scipy.spatial import cKDTree

    from planning._safety_kernel import nearest_distances

    rng = np.random.default_rng(7)
    for scale in (1e-3, 1.0, 10.0):
        pts = rng.uniform(-3.0, 3.0, (rng.integers(1, 900), 2)) * scale
        q = rng.uniform(-4.0, 4.0, (25, 2))
        want = cKDTree(pts).query(q, k=1, distance_upper_bound=3.0)[0]
        assert np.array_equal(nearest_distances(pts, q, 3.0), want)
    edge = nearest_distances(np.array([[3.0, 0.0], [0.0, 5.0]]), np.zeros((1, 2)), 3.0)
    assert edge[0] == math.inf
    pose = Pose2(0.0, 0.1, 0.2)
    s = seen(pose)
    few = rng.uniform(-1.0, 1.0, (5, 2))
    many = rng.uniform(-4.0, 4.0, (4000, 2))  # above the brute-force bound: the KD-tree
    tree = cKDTree(s.points_odom)
    for q in (few, many):
        assert np.array_equal(s.clearance(q), tree.query(q, k=1, distance_upper_bound=3.0)[0])
    assert s._tree is not None  # the large query built (and kept) the tree

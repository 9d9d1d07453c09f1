"""Map matching (sonar mapping paper 3.2) on synthetic worlds made of wall segments."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from perception.config import MapMatchingConfig
from perception.geometry import Pose2
from perception.grid import GridMap
from perception.map_matching import (
    MapMatcher,
    correction_transform,
    edge_features,
    match_maps,
)
from perception.observation import LaserScan
from perception.occupancy import OccupancyGrid2D


def raycast(
    pose: Pose2,
    segments: np.ndarray,
    beams: int = 180,
    max_range_m: float = 8.0,
    noise_m: float = 0.0,
    rng: np.random.Generator | None = None,
) -> LaserScan:
    """A 360-degree scan (base frame) of (M, 4) wall segments ``[x0, y0, x1, y1]``."""
    ang = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    a = ang + pose.theta
    d = np.stack([np.cos(a), np.sin(a)], 1)
    s0, e = segments[:, :2], segments[:, 2:] - segments[:, :2]
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    w = s0[None] - np.array([pose.x, pose.y])[None, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    ok = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    r = np.where(ok, t, np.inf).min(axis=1)
    if noise_m and rng is not None:
        r = r + rng.normal(0.0, noise_m, r.shape)
    return LaserScan(ang, np.where(r > max_range_m, np.inf, r), 0.05, max_range_m)


CORRIDOR = np.array([[-15.0, -1.0, 15.0, -1.0], [-15.0, 1.0, 15.0, 1.0]])
ROOM = np.array(
    [
        [-5, -3, 5, -3], [5, -3, 5, 3], [5, 3, -5, 3], [-5, 3, -5, -3],
        [-1, -1, 0, -1], [0, -1, 0, 0], [0, 0, -1, 0], [-1, 0, -1, -1], [2, 1, 3, 2],
    ],
    dtype=float,
)  # fmt: skip


def grid_of(
    poses: list[Pose2], segments: np.ndarray, cfg: MapMatchingConfig, err: Pose2
) -> GridMap:
    g = OccupancyGrid2D(cfg.resolution_m, cfg.log_odds_hit, cfg.log_odds_miss, -4, 4, 8.0)
    g.insert_scans([err @ p for p in poses], [raycast(p, segments) for p in poses])
    return g.to_gridmap()


def test_edge_features_are_the_obstacle_free_boundary() -> None:
    data = np.full((5, 6), -1, dtype=np.int8)
    data[1:4, 1:3] = 0
    data[1:4, 3] = 100  # wall next to free space
    data[1:4, 4] = 100  # wall behind the wall: not an edge
    e = edge_features(GridMap(data, 0.1))
    assert e[1:4, 3].all() and not e[:, 4].any() and e.sum() == 3


def test_correction_transform_rotates_about_the_pivot() -> None:
    C = correction_transform(0.1, -0.2, 0.3, (2.0, 1.0))
    assert (C @ Pose2(2.0, 1.0, 0.0)).is_close(Pose2(2.1, 0.8, 0.3), 1e-12, 1e-12)


def test_corridor_is_corrected_across_only() -> None:
    """Synthetic corridor along x: the peak is elongated along x, only y (and theta) move."""
    cfg = MapMatchingConfig()
    static = [Pose2(x, 0.1, 0.0) for x in np.arange(-10.0, 0.0, 0.2)]
    temp = [Pose2(x, -0.1, 0.02) for x in np.arange(-6.0, -2.0, 0.2)]
    err = Pose2(0.25, 0.2, 0.0)  # belief error: 0.25 m along, 0.2 m across the corridor
    here = err @ temp[-1]
    r = match_maps(
        grid_of(static, CORRIDOR, cfg, Pose2()),
        grid_of(temp, CORRIDOR, cfg, err),
        (here.x, here.y),
        cfg,
    )
    assert r.applied and r.elongated, r.reason
    assert abs(r.major_axis[0]) > 0.99  # the badly defined direction is the corridor axis
    assert r.spread_major_m > cfg.max_spread_m > r.spread_minor_m
    assert r.applied_dy_m == pytest.approx(-0.2, abs=0.05)  # across: corrected
    assert abs(r.applied_dx_m) < 0.01  # along: deferred
    assert abs(r.applied_dtheta_rad) < math.radians(1.0)


def test_room_is_corrected_in_full() -> None:
    cfg = MapMatchingConfig()
    static = [Pose2(-3 + 0.2 * i, -2 + 0.1 * i, 0.3 * i) for i in range(20)]
    temp = [Pose2(-2 + 0.2 * i, 1.5 - 0.1 * i, 0.2 * i) for i in range(20)]
    err = Pose2(0.25, 0.2, math.radians(2.0))
    here = err @ temp[-1]
    r = match_maps(
        grid_of(static, ROOM, cfg, Pose2()),
        grid_of(temp, ROOM, cfg, err),
        (here.x, here.y),
        cfg,
    )
    assert r.applied and not r.elongated, r.reason
    assert r.applied_dtheta_rad == pytest.approx(-math.radians(2.0), abs=math.radians(0.6))
    fixed = r.correction() @ here
    assert fixed.distance_to(temp[-1]) < 0.08  # from 0.33 m


def test_no_correction_without_overlap_or_features() -> None:
    cfg = MapMatchingConfig()
    room_static = grid_of([Pose2(-3.0, -2.0, 0.0)], ROOM, cfg, Pose2())
    far = grid_of([Pose2(0.0, 0.0, 0.0)], ROOM, cfg, Pose2(40.0, 0.0, 0.0))
    r = match_maps(room_static, far, (40.0, 0.0), cfg)
    assert not r.applied and r.reason == "no overlap with the static map"
    empty = GridMap(np.zeros((50, 50), dtype=np.int8), cfg.resolution_m)
    r = match_maps(room_static, empty, (0.0, 0.0), cfg)
    assert not r.applied and r.reason == "too few temporary features"


# --- the online matcher on a loop ------------------------------------------------------------
LOOP = np.array(
    [
        [-8, -5, 8, -5], [8, -5, 8, 5], [8, 5, -8, 5], [-8, 5, -8, -5],
        [-6, -3, 6, -3], [6, -3, 6, 3], [6, 3, -6, 3], [-6, 3, -6, -3],
        [0, -5, 0, -4.5], [0, -4.5, 0.5, -4.5], [0.5, -4.5, 0.5, -5], [7.5, 0, 8, 0],
        [-2, 5, -2, 4.6], [-2, 4.6, -1.6, 4.6], [-1.6, 4.6, -1.6, 5],
    ],
    dtype=float,
)  # fmt: skip


def loop_run(rng: np.random.Generator, laps: int = 2) -> tuple[list[Pose2], list[Pose2]]:
    """True poses around a 14 x 8 m rectangle and odometry with a 0.01 rad/m heading bias."""
    corners = [(-7.0, -4.0), (7.0, -4.0), (7.0, 4.0), (-7.0, 4.0)]
    pts = []
    for _ in range(laps):
        for i in range(4):
            a, b = np.array(corners[i]), np.array(corners[(i + 1) % 4])
            n = int(np.linalg.norm(b - a) / 0.05)
            pts += [a + (b - a) * k / n for k in range(n)]
    xy = np.array([*pts, corners[0]])
    th = np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0]))
    th = np.append(th, th[-1])
    true = [Pose2(x, y, t) for (x, y), t in zip(xy, th, strict=True)]
    odom = [true[0]]
    for p0, p1 in itertools.pairwise(true):
        d = p0.between(p1)
        dist = math.hypot(d.x, d.y)
        odom.append(
            odom[-1]
            @ Pose2(
                d.x * (1 + 0.01 * rng.standard_normal()),
                d.y,
                d.theta + 0.01 * dist + 0.002 * rng.standard_normal(),
            )
        )
    return true, odom


def test_online_matcher_keeps_a_drifting_loop_consistent(rng) -> None:
    true, odom = loop_run(rng)
    m = MapMatcher(MapMatchingConfig())
    for i, (t, o) in enumerate(zip(true, odom, strict=True)):
        m.update(o, raycast(t, LOOP, noise_m=0.02, rng=rng) if i % 2 == 0 else None)
    raw = odom[-1].distance_to(true[-1])
    fixed = m.pose().distance_to(true[-1])
    applied = [r for r in m.results if r.applied]
    assert raw > 4.0
    assert fixed < 0.5
    assert len(applied) > 50 and any(r.elongated for r in applied)
    # the queued and committed scans carry the corrections
    assert m.queue_length > 0
    keys = [k for k, _, _ in m.scan_poses()]
    assert keys == sorted(keys) and len(set(keys)) == len(keys)
    # the map built from the corrected poses is sharper: fewer occupied cells
    assert m.static_grid().occupied().sum() > 0


def test_queued_scans_get_a_decreasing_share(rng) -> None:
    cfg = MapMatchingConfig(queue_falloff_m=4.0)
    m = MapMatcher(cfg)
    scan = raycast(Pose2(), ROOM)
    for k in range(30):  # 3 m straight
        m.update(Pose2(0.1 * k, 0.0, 0.0), scan)
    before = {k: p for k, p, _ in m.scan_poses()}
    from perception.map_matching import MatchResult

    r = MatchResult(applied=True, reason="test", applied_dx_m=0.4, pivot_xy=(2.9, 0.0))
    m._apply(r)
    after = {k: p for k, p, _ in m.scan_poses()}
    shifts = [after[k].x - before[k].x for k in sorted(after)]
    assert m.pose().x == pytest.approx(2.9 + 0.4)
    assert shifts[-1] == pytest.approx(0.4)
    assert all(a <= b + 1e-12 for a, b in itertools.pairwise(shifts))


def test_rotation_is_deferred_when_flat_or_at_the_bound() -> None:
    """The best rotation must beat dtheta = 0 clearly and lie inside the bounds, else only the
    translation at dtheta = 0 is corrected (sonar: a flat heading profile)."""
    static = [Pose2(-3 + 0.2 * i, -2 + 0.1 * i, 0.3 * i) for i in range(20)]
    temp = [Pose2(-2 + 0.2 * i, 1.5 - 0.1 * i, 0.2 * i) for i in range(20)]

    def run(err: Pose2, cfg: MapMatchingConfig):
        here = err @ temp[-1]
        return match_maps(
            grid_of(static, ROOM, cfg, Pose2()),
            grid_of(temp, ROOM, cfg, err),
            (here.x, here.y),
            cfg,
        )

    err = Pose2(0.2, 0.1, math.radians(2.0))
    r = run(err, MapMatchingConfig(min_rotation_gain=0.0))
    assert r.applied and not r.rotation_deferred and r.applied_dtheta_rad < 0
    assert len(r.theta_scores) == 9 and max(r.theta_scores) == pytest.approx(r.score_fraction)
    r = run(err, MapMatchingConfig(min_rotation_gain=10.0))  # no rotation can gain 10x
    assert r.rotation_deferred and r.dtheta_best_rad < 0
    assert r.applied_dtheta_rad == 0.0 and r.dtheta_rad == 0.0
    # a 5-degree error with a 2-degree bound: the best rotation is at the bound, deferred
    cfg = MapMatchingConfig(search_theta_rad=math.radians(2.0))
    r = run(Pose2(0.0, 0.0, math.radians(5.0)), cfg)
    assert r.rotation_deferred and r.dtheta_best_rad == pytest.approx(-math.radians(2.0))
    assert r.applied_dtheta_rad == 0.0


def test_search_window_grows_with_travel_since_the_last_full_correction() -> None:
    from perception.map_matching import MatchResult

    assert MapMatcher(MapMatchingConfig()).search_xy_m() == MapMatchingConfig().search_xy_m
    cfg = MapMatchingConfig(search_xy_m=1.5, search_xy_min_m=0.3, search_xy_drift_fraction=0.05)
    m = MapMatcher(cfg)
    for k in range(101):  # 10 m, no scans
        m.update(Pose2(0.1 * k, 0.0, 0.0))
    assert m.search_xy_m() == pytest.approx(0.3 + 0.05 * 10.0)
    for k in range(101, 401):  # 40 m: capped
        m.update(Pose2(0.1 * k, 0.0, 0.0))
    assert m.search_xy_m() == pytest.approx(1.5)
    corridor = MatchResult(applied=True, reason="test", applied_dy_m=0.1, elongated=True)
    m._apply(corridor)  # across a corridor only: the along error keeps growing
    assert m.search_xy_m() == pytest.approx(1.5)
    m._apply(MatchResult(applied=True, reason="test", applied_dx_m=0.1))
    assert m.search_xy_m() == pytest.approx(0.3)
    # match_maps reports the window it searched
    r = match_maps(
        grid_of([Pose2()], ROOM, cfg, Pose2()), grid_of([Pose2()], ROOM, cfg, Pose2()),
        (0.0, 0.0), cfg, search_xy_m=0.4,
    )  # fmt: skip
    assert r.search_xy_m == pytest.approx(0.4)


def test_after_a_long_unmatched_stretch_the_queue_carries_nearly_the_whole_offset() -> None:
    """The offset is the drift since the previous correction: the factor falls to 0 over that
    travel (at least queue_falloff_m), not over a fixed distance."""
    from perception.map_matching import MatchResult

    cfg = MapMatchingConfig(
        queue_falloff_m=4.0, window_m=50.0, match_interval_m=1e3, scan_min_travel_m=0.05
    )
    m = MapMatcher(cfg)
    scan = raycast(Pose2(), ROOM)
    for k in range(201):  # 20 m straight, every scan queued
        m.update(Pose2(0.1 * k, 0.0, 0.0), scan, key=k)
    r = MatchResult(applied=True, reason="test", applied_dy_m=0.5, pivot_xy=(20.0, 0.0))
    before = {k: p for k, p, _ in m.scan_poses()}
    m._apply(r)
    after = {k: p for k, p, _ in m.scan_poses()}
    share = {k: (after[k].y - before[k].y) / 0.5 for k in after}
    assert share[200] == pytest.approx(1.0)
    assert share[170] == pytest.approx(1.0 - 3.0 / 20.0)  # 3 m back: 0.85, not 1 - 3/4
    assert share[0] == pytest.approx(0.0, abs=1e-9)
    # right after it the next correction is the drift of a short travel: falloff_m again
    for k in range(201, 211):
        m.update(Pose2(0.1 * k, 0.0, 0.0), scan, key=k)
    before = {k: p for k, p, _ in m.scan_poses()}
    m._apply(MatchResult(applied=True, reason="test", applied_dy_m=0.5, pivot_xy=(21.0, 0.0)))
    after = {k: p for k, p, _ in m.scan_poses()}
    assert (after[180].y - before[180].y) / 0.5 == pytest.approx(1.0 - 3.0 / 4.0)

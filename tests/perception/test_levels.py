"""The multi-level map: floors by normals, the projection at the robot's level."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.config import MappingConfig
from perception.geometry import Pose3
from perception.grid import FREE, OCCUPIED, UNKNOWN
from perception.levels import LevelMap, LevelMapper, classify_floor, on_level
from perception.observation import LaserScan


def plane(x0: float, x1: float, y0: float, y1: float, z, step: float = 0.05) -> np.ndarray:
    """Points of the surface z(x, y) over a box (z a number or a function)."""
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    x, y = x.ravel(), y.ravel()
    zz = np.full(x.size, float(z)) if np.isscalar(z) else z(x, y)
    return np.column_stack([x, y, zz])


def test_floor_told_by_normals_oriented_to_the_sensor_in_the_gravity_frame() -> None:
    floor = plane(1.0, 3.0, -1.0, 1.0, 0.0)
    yy, zz = np.meshgrid(np.arange(-1.0, 1.0, 0.05), np.arange(0.05, 1.0, 0.05))
    wall = np.column_stack([np.full(yy.size, 3.2), yy.ravel(), zz.ravel()])
    ceiling = plane(1.0, 2.0, -1.0, 1.0, 1.0)
    world = np.vstack([floor, wall, ceiling])
    kind = np.repeat([0, 1, 2], [len(floor), len(wall), len(ceiling)])
    # the robot on a 15 degree ramp, nose up: in its frame the level floor looks tilted
    T = Pose3(0.0, 0.0, 0.0, 0.03, -math.radians(15.0), 0.0)
    base = T.inverse().transform_points(world)
    sensor = np.array([0.0, 0.0, 0.4])
    pts, is_floor, voxel = classify_floor(base, sensor, T.rotation(), 0.1, 0.15, 0.85)
    full = is_floor[voxel]
    assert full[kind == 0].mean() > 0.95
    assert full[kind == 1].mean() < 0.05 and full[kind == 2].mean() < 0.05
    assert len(pts) < len(base) / 2 and voxel.shape == (len(base),)
    # levelled wrongly (the attitude ignored), the tilted floor is still floor at 15 deg
    # but a 40 degree slope is not: the classification is a gravity test
    steep = Pose3(pitch=-math.radians(40.0)).inverse().transform_points(floor)
    _, f2, v2 = classify_floor(steep, sensor, np.eye(3), 0.1, 0.15, 0.85)
    assert f2[v2].mean() < 0.05


def _scene(beyond_seen_from_m: float = 0.4) -> LevelMap:
    """Lower floor (z 0), a 16.7 deg ramp up to a deck (z 1.2), a bridge of the deck over a
    lower corridor that branches off the lower floor; the camera saw each surface from 0.4 m
    above it (from its own level), the lower corridor east of the bridge from
    ``beyond_seen_from_m``."""
    lm = LevelMap(MappingConfig())
    for pts, z in [
        (plane(0.0, 8.0, 0.0, 2.0, 0.0), 0.0),  # lower floor
        (plane(8.0, 12.0, 0.0, 2.0, lambda x, y: (x - 8.0) * 0.3), 0.6),  # ramp to 1.2
        (plane(12.0, 16.0, 0.0, 2.0, 1.2), 1.2),  # deck
        (plane(14.0, 16.0, 2.0, 6.0, 1.2), 1.2),  # bridge going north from the deck
        (plane(4.0, 6.0, 2.0, 4.5, 0.0), 0.0),  # lower branch north ...
        (plane(6.0, 16.0, 3.5, 4.5, 0.0), 0.0),  # ... then east under the bridge
    ]:
        lm._add_floor(pts, camera=True, view_z=z + 0.4)
    lm._add_floor(plane(16.0, 18.0, 3.5, 4.5, 0.0), camera=True, view_z=beyond_seen_from_m)
    return lm


def _value(lm: LevelMap, robot: tuple[float, float, float], xy: tuple[float, float]) -> int:
    g = lm.project(np.array(robot)).grid
    rc = g.world_to_cell(np.array([xy]))[0]
    return int(g.data[rc[0], rc[1]])


def test_projection_from_below_passes_under_the_bridge_and_up_the_ramp() -> None:
    lm = _scene()
    below = (1.0, 1.0, 0.0)
    proj = lm.project(np.array(below))
    g = proj.grid
    rc = g.world_to_cell(np.array([[15.0, 4.0]]))[0]
    assert proj.floor_m[rc[0], rc[1]] == pytest.approx(0.0, abs=1e-9)  # the lower floor
    assert g.data[rc[0], rc[1]] == FREE  # under the bridge
    assert _value(lm, below, (10.0, 1.0)) == FREE  # the ramp is a floor, not a wall
    assert _value(lm, below, (13.0, 1.0)) == FREE  # the deck, reached by the ramp
    assert _value(lm, below, (15.0, 2.3)) == FREE  # the bridge where nothing is below
    # beside the corridor under the bridge the bridge is overhead: the corridor's floor may
    # go on there unseen (the cameras have not looked), not a wall
    assert _value(lm, below, (15.0, 3.2)) == UNKNOWN
    assert _value(lm, below, (-3.0, 1.0)) == UNKNOWN


def test_projection_from_the_deck_takes_the_bridge_and_blocks_the_drop() -> None:
    lm = _scene(beyond_seen_from_m=1.6)  # the lower corridor seen over the bridge's end
    deck = (13.0, 1.0, 1.2)
    proj = lm.project(np.array(deck))
    g = proj.grid
    rc = g.world_to_cell(np.array([[15.0, 4.0]]))[0]
    assert proj.floor_m[rc[0], rc[1]] == pytest.approx(1.2, abs=1e-9)  # the bridge wins
    assert g.data[rc[0], rc[1]] == FREE
    # where the bridge ends over the lower corridor: a 1.2 m drop, not a way
    assert _value(lm, deck, (16.05, 4.0)) == OCCUPIED
    assert _value(lm, deck, (15.95, 4.0)) == FREE
    assert _value(lm, deck, (2.0, 1.0)) == FREE  # down the ramp the lower floor is reachable


def test_points_on_the_level_of_the_projection_only() -> None:
    # the keyframes the footprint test holds against the map at the robot's level: under
    # the bridge (z 0) and on it (z 1.2) the same column, one of them on each level
    lm = _scene()
    xy = np.array([[15.0, 4.0], [15.0, 4.0], [13.0, 1.0], [2.0, 1.0], [-30.0, 1.0]])
    z = np.array([0.0, 1.2, 1.2, 0.0, 0.0])
    from_deck = on_level(lm.project(np.array([13.0, 1.0, 1.2])), xy, z, 0.5)
    assert from_deck.tolist() == [False, True, True, True, False]
    from_below = on_level(lm.project(np.array([1.0, 1.0, 0.0])), xy, z, 0.5)
    assert from_below.tolist() == [True, False, True, True, False]


def test_a_floor_seen_only_from_below_is_unknown_from_above() -> None:
    # the lower corridor beyond the bridge was only driven (seen from 0.4 m): from the deck
    # the bridge may well continue above it, so it is a frontier, not a drop-off
    lm = _scene(beyond_seen_from_m=0.4)
    deck = (13.0, 1.0, 1.2)
    assert _value(lm, deck, (16.05, 4.0)) == UNKNOWN
    assert _value(lm, deck, (15.95, 4.0)) == FREE
    assert _value(lm, (1.0, 1.0, 0.0), (16.05, 4.0)) == FREE  # from below: its own floor


def test_obstacles_count_within_the_robot_height_above_the_floor_under_them() -> None:
    lm = _scene()
    res = lm.resolution_m
    lm._obstacles = np.floor(
        np.array([[3.05, 1.05, 0.3], [5.05, 1.05, 0.85], [15.05, 4.05, 0.35]]) / res
    ).astype(np.int64)
    below, deck = (1.0, 1.0, 0.0), (13.0, 1.0, 1.2)
    assert _value(lm, below, (3.05, 1.05)) == OCCUPIED  # a box on the floor
    assert _value(lm, below, (5.05, 1.05)) == FREE  # a beam 0.85 m up: the robot passes
    assert _value(lm, below, (15.05, 4.05)) == OCCUPIED  # in the underpass, in the way
    assert _value(lm, deck, (15.05, 4.05)) == FREE  # below the bridge: not the deck's business


def test_steep_ramps_are_blocked_and_gentle_ones_are_not() -> None:
    for incline, expected in ((12.0, FREE), (30.0, OCCUPIED)):
        lm = LevelMap(MappingConfig())
        t = math.tan(math.radians(incline))
        lm._add_floor(
            np.vstack(
                [
                    plane(0.0, 4.0, 0.0, 2.0, 0.0),
                    plane(4.0, 7.0, 0.0, 2.0, lambda x, y, t=t: (x - 4.0) * t),
                ]
            ),
            camera=True,
        )
        assert _value(lm, (1.0, 1.0, 0.0), (5.5, 1.0)) == expected


def test_lidar_beams_on_a_known_floor_are_invalid_and_ranges_levelled() -> None:
    mapper = LevelMapper(MappingConfig(), np.array([0.0, 0.0, 0.4]), 0.3, lidar_height_m=0.3)
    # a floor rising ahead: at x = 2 it is at the lidar's height
    mapper.map._add_floor(plane(0.0, 4.0, -2.0, 2.0, lambda x, y: 0.15 * x), camera=True)
    scan = LaserScan(np.array([0.0, math.pi / 2]), np.array([2.0, 1.0]), 0.1, 8.0)
    out = mapper.filter_scan(scan, Pose3())
    assert np.isnan(out.ranges_m[0]) and out.ranges_m[1] == pytest.approx(1.0)
    # on a 15 degree slope a beam straight ahead reaches a wall 3.4 % nearer in plan view
    empty = LevelMapper(MappingConfig(), np.array([0.0, 0.0, 0.4]), 0.3)
    tilted = empty.filter_scan(
        LaserScan(np.array([0.0]), np.array([3.0]), 0.1, 8.0),
        Pose3(pitch=-math.radians(15.0)),
    )
    lvl = np.array([3.0, 0.0, 0.3]) @ Pose3(pitch=-math.radians(15.0)).rotation().T
    assert tilted.ranges_m[0] == pytest.approx(math.hypot(lvl[0], lvl[1]))


def test_a_short_unseen_gap_between_floors_of_a_level_is_floor() -> None:
    # the cameras' blind zone: a corridor seen from around a corner has an unseen first
    # metre; up to floor_gap_m it is bridged, a longer gap stays unknown
    for gap, expected in ((0.5, FREE), (1.5, UNKNOWN)):
        lm = LevelMap(MappingConfig())
        lm._add_floor(
            np.vstack([plane(0.0, 3.0, 0.0, 1.5, 0.0), plane(3.0 + gap, 7.0, 0.0, 1.5, 0.01)]),
            camera=True,
            view_z=0.4,
        )
        assert _value(lm, (1.0, 0.75, 0.0), (3.0 + gap / 2, 0.75)) == expected
        # beyond the gap the floor is the level's (reached through it) or, past the 1 m the
        # level is carried over unknown columns, not known to be
        assert _value(lm, (1.0, 0.75, 0.0), (6.0, 0.75)) == (FREE if gap < 1.0 else UNKNOWN)


def _free_width(lm: LevelMap, robot: tuple[float, float, float], y: float) -> float:
    """The widest run of free cells across the corridor (x 0-1.4 m) at ``y``, m, in the
    projection from ``robot``."""
    g = lm.project(np.array(robot)).grid
    cells = g.world_to_cell(np.array([[x, y] for x in np.arange(0.05, 1.4, 0.1)]))
    run = best = 0
    for r, c in cells:
        run = run + 1 if g.data[r, c] == FREE else 0
        best = max(best, run)
    return best * g.resolution_m


def test_a_seam_between_floors_seen_with_different_height_drift_is_not_a_wall() -> None:
    # a corridor mapped from both ends: from the south at the true height, from the north
    # after a loop with the odometry 0.08 m low; between them the cameras' blind zone; at the
    # rim of the south patch a few floor-level returns whose normals were not told as floor
    lm = LevelMap(MappingConfig())
    south, north = plane(0.0, 1.4, 0.0, 4.6, 0.0), plane(0.0, 1.4, 5.2, 9.0, -0.08)
    rim = plane(0.0, 1.4, 4.6, 4.8, 0.04)  # 4 cm up: within the clearance of its own floor
    box = plane(0.3, 0.5, 3.0, 3.2, 0.33)  # a box 0.33 m tall: an obstacle
    pts = np.vstack([south, rim, box])
    floor = np.r_[np.ones(len(south), bool), np.zeros(len(rim) + len(box), bool)]
    # one cloud from the camera 0.4 m up at (0.7, 1.0), in the base frame
    base = Pose3(0.7, 1.0, 0.0)
    lm.insert_classified(base, pts - [0.7, 1.0, 0.0], floor, np.array([0.0, 0.0, 0.4]))
    lm._add_floor(north, camera=True, view_z=0.32)
    robot = (0.7, 7.0, -0.08)  # back on the north patch, its odometry 8 cm low
    for y in (4.65, 4.75, 4.85, 4.95, 5.05, 5.15):  # the rim, the gap: floor, not a wall
        assert _free_width(lm, robot, y) == pytest.approx(1.4), y
    g = lm.project(np.array(robot)).grid
    rc = g.world_to_cell(np.array([[0.4, 3.1]]))[0]
    assert g.data[rc[0], rc[1]] == OCCUPIED  # the box still is one


def test_at_an_overlap_the_floor_reached_with_less_climbing_is_the_level() -> None:
    # at the foot of the ramp the deck and its bridge are 10 m away up the ramp, the corridor
    # under the bridge 15 m away along the lower floor: the corridor is the robot's level
    # there (the bridge's walls are not in its way)
    lm = _scene()
    foot = (8.0, 1.0, 0.0)
    proj = lm.project(np.array(foot))
    rc = proj.grid.world_to_cell(np.array([[15.0, 4.0], [14.05, 4.0]]))
    assert proj.floor_m[rc[0, 0], rc[0, 1]] == pytest.approx(0.0, abs=1e-9)
    assert proj.grid.data[rc[0, 0], rc[0, 1]] == FREE
    assert proj.grid.data[rc[1, 0], rc[1, 1]] == FREE  # under the bridge's west edge


def test_points_beside_where_the_projection_passes_to_another_floor_are_not_judged() -> None:
    # a projection whose west half is the corridor's floor (0) and east half a gallery's
    # (1.2, reached the long way round): the 2D map draws the edge between them as a wall,
    # which a keyframe on either side stood beside; with a radius it is not judged
    from perception.grid import GridMap
    from perception.levels import LevelProjection

    floor = np.zeros((20, 20))
    floor[:, 10:] = 1.2
    proj = LevelProjection(GridMap(np.zeros((20, 20), np.int8), 0.1, (0.0, 0.0)), floor, 0.0)
    xy = np.array([[1.05, 1.0], [0.5, 1.0], [1.5, 1.0]])
    z = np.array([1.2, 0.0, 1.2])
    assert on_level(proj, xy, z, 0.5).tolist() == [True, True, True]
    assert on_level(proj, xy, z, 0.5, radius_m=0.3).tolist() == [False, True, True]
    assert proj.floor_at((0.55, 0.55)) == 0.0 and math.isnan(proj.floor_at((-1.0, 0.5)))


def _interleaved_passes(drift_m: float, seed: int = 3) -> LevelMap:
    """A corridor (x 0-1.4 m) mapped by two passes: clouds from the south at the true
    height (floor y 0-5 m) and, after a loop, from the north with the odometry
    ``drift_m`` high (floor y 3.5-9 m). Each cloud holds a different number of points per
    column (1 or 12, as voxel means of real clouds at varying range do), so where the passes
    overlap (y 3.5-5 m) the merged heights interleave column by column between the two
    (levels seed 3: 0.02-0.18 m)."""
    rng = np.random.default_rng(seed)
    lm = LevelMap(MappingConfig())
    sensor = np.array([0.0, 0.0, 0.4])
    for y_robot, z, y0, y1 in [(0.5, 0.0, 0.0, 5.0), (1.5, 0.0, 0.5, 5.0)] + [
        (y, drift_m, 3.5, 9.0) for y in (9.5, 8.5)
    ]:
        cols = plane(0.05, 1.4, y0 + 0.05, y1, z, step=0.1)
        pts = np.repeat(cols, rng.choice([1, 12], len(cols)), axis=0)
        pts[:, :2] += rng.uniform(-0.04, 0.04, (len(pts), 2))
        pts[:, 2] += rng.normal(0.0, 0.005, len(pts))
        base = Pose3(0.7, y_robot, z)
        lm.insert_classified(base, pts - [0.7, y_robot, z], np.ones(len(pts), bool), sensor)
    return lm


def test_two_passes_floors_interleaved_by_height_drift_are_not_a_wall() -> None:
    # depth-camera paper III-D: the 2D map is the 3D map's obstacles within the robot's
    # height above the floor; a drift of 0.14 m between two passes is no obstacle
    lm = _interleaved_passes(0.14)
    m = lm.floor_means()
    g = lm.project(np.array([0.7, 8.0, 0.14])).grid
    rc = g.world_to_cell(np.array([[0.7, y] for y in np.arange(3.55, 5.0, 0.1)]))
    zs = m[rc[:, 0], rc[:, 1], 0]
    assert np.nanmax(np.abs(np.diff(zs))) > 0.1  # the seam's heights interleave: steps
    for y in np.arange(3.55, 5.0, 0.1):  # every row across the seam: free, wall to wall
        assert _free_width(lm, (0.7, 8.0, 0.14), y) >= 1.1, y
    assert _free_width(lm, (0.7, 1.0, 0.0), 4.25) >= 1.1  # and from the south
    safe = lm.drift_safe()
    assert safe[rc[:, 0], rc[:, 1]].all()


def test_the_drift_tolerance_is_what_keeps_the_seam_open(monkeypatch) -> None:
    import perception.levels as levels

    lm = _interleaved_passes(0.14)
    monkeypatch.setattr(levels, "DRIFT_M", 0.0)  # the rules on the merged heights alone
    widths = [_free_width(lm, (0.7, 8.0, 0.14), y) for y in np.arange(3.55, 5.0, 0.1)]
    assert min(widths) < 0.6  # narrower than the robot (0.6 m): the corridor was closed


def test_a_step_seen_in_one_cloud_stays_a_wall_within_the_drift_tolerance() -> None:
    # a 0.2 m platform beside the floor, both in the same cloud: a step, not drift
    lm = LevelMap(MappingConfig())
    pts = np.vstack([plane(0.0, 3.0, 0.0, 1.4, 0.0), plane(3.0, 5.0, 0.0, 1.4, 0.2)])
    lm.insert_classified(Pose3(-1.0, 0.7, 0.0), pts - [-1.0, 0.7, 0.0], np.ones(len(pts), bool),
                         np.array([0.0, 0.0, 0.4]))  # fmt: skip
    g = lm.project(np.array([1.0, 0.7, 0.0])).grid
    row = g.world_to_cell(np.array([[x, 0.7] for x in np.arange(2.55, 3.5, 0.1)]))
    vals = g.data[row[:, 0], row[:, 1]]
    assert (vals == OCCUPIED).any()  # the platform's edge
    assert (vals[:4] == FREE).all()  # the floor up to it
    assert not lm.drift_safe()[row[4, 0], row[4, 1]]  # the edge columns saw the step


def test_the_crest_of_a_ramp_seen_from_its_foot_is_not_steep() -> None:
    # a 15 deg ramp (limit 20 deg) whose last two rows were seen 3 cm apart by noise: the
    # one-sided slope at the edge of what was seen (2 rows, 0.4 = 22 deg) must not seal the
    # frontier off; the two-sided interior of a 30 deg ramp stays blocked
    lm = LevelMap(MappingConfig())
    t15 = math.tan(math.radians(15.0))
    ramp = plane(0.0, 1.4, 0.0, 3.0, lambda x, y: y * t15)
    lm._add_floor(ramp, camera=True, view_z=0.4)
    lm._add_floor(plane(0.0, 1.4, 3.0, 3.1, 3.1 * t15 + 0.03), camera=True, view_z=0.4)
    g = lm.project(np.array([0.7, 0.2, 0.0])).grid
    top = g.world_to_cell(np.array([[x, 3.05] for x in np.arange(0.25, 1.2, 0.1)]))
    assert (g.data[top[:, 0], top[:, 1]] == FREE).all()
    steep = LevelMap(MappingConfig())
    t30 = math.tan(math.radians(30.0))
    steep._add_floor(plane(0.0, 1.4, 0.0, 3.0, lambda x, y: y * t30), camera=True, view_z=0.4)
    gs = steep.project(np.array([0.7, 0.2, 0.0])).grid
    mid = gs.world_to_cell(np.array([[0.7, 1.5]]))[0]
    assert gs.data[mid[0], mid[1]] == OCCUPIED

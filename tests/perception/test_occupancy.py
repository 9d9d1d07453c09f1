"""2D log-odds occupancy grid: ray tracing, clamping, growing bounds, map_server export."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from perception.geometry import Pose2
from perception.grid import read_map_server, write_map_server
from perception.observation import LaserScan
from perception.occupancy import OccupancyGrid2D


def _room_scan(half_m: float = 2.0, beams: int = 720) -> LaserScan:
    """Scan from the centre of a square room of side 2*half_m."""
    a = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    r = np.minimum(
        half_m / np.maximum(np.abs(np.cos(a)), 1e-12), half_m / np.maximum(np.abs(np.sin(a)), 1e-12)
    )
    return LaserScan(a, r, 0.05, 8.0)


def _cell(g, x, y):
    rc = g.world_to_cell(np.array([[x, y]]))[0]
    return int(g.data[rc[0], rc[1]])


def test_room_walls_occupied_inside_free_outside_unknown() -> None:
    occ = OccupancyGrid2D(resolution_m=0.05)
    occ.insert_scan(Pose2(0.0, 0.0, 0.0), _room_scan())
    g = occ.to_gridmap()
    assert _cell(g, 2.01, 0.3) == 100 and _cell(g, -0.7, -1.98) == 100
    assert _cell(g, 0.5, 0.5) == 0 and _cell(g, -1.5, 1.2) == 0
    assert g.origin_xy[0] < -2.0 and g.origin_xy[0] + g.width_m > 2.0
    # a cell beyond the wall was never observed
    assert g.unknown().sum() > 0
    occ_cells = g.occupied().sum()
    assert 4 * 80 * 0.8 < occ_cells < 4 * 80 * 2.0  # one-cell-thick walls, ~80 cells per side


def test_rotated_pose_gives_the_same_room() -> None:
    occ = OccupancyGrid2D(0.05)
    scan = _room_scan()
    # the same room seen from a rotated base: rotate the beams the other way
    shifted = LaserScan(scan.angles_rad - 0.3, scan.ranges_m, 0.05, 8.0)
    occ.insert_scan(Pose2(0.0, 0.0, 0.3), shifted)
    g = occ.to_gridmap()
    assert _cell(g, 2.01, 0.0) == 100 and _cell(g, 0.0, 0.0) == 0


def test_log_odds_are_clamped() -> None:
    occ = OccupancyGrid2D(
        0.05, log_odds_hit=0.85, log_odds_miss=-0.4, log_odds_min=-2.0, log_odds_max=3.5
    )
    for _ in range(30):
        occ.insert_scan(Pose2(), _room_scan())
    assert occ.logodds.max() == np.float32(3.5)
    assert occ.logodds.min() == np.float32(-2.0)
    # one cell per scan: the centre cell is passed by all 720 beams but updated once per scan
    occ2 = OccupancyGrid2D(0.05)
    occ2.insert_scan(Pose2(), _room_scan())
    assert occ2.logodds.min() == np.float32(-0.4)


def test_bounds_grow_and_old_content_is_kept() -> None:
    occ = OccupancyGrid2D(0.05)
    occ.insert_scan(Pose2(), _room_scan())
    occ.insert_scan(Pose2(30.0, -20.0, 0.0), _room_scan())
    g = occ.to_gridmap()
    assert _cell(g, 2.01, 0.3) == 100 and _cell(g, 32.01, -19.7) == 100
    assert _cell(g, 30.5, -19.5) == 0 and _cell(g, 0.5, 0.5) == 0
    assert _cell(g, 15.0, -10.0) == -1


def test_nan_dropped_and_no_return_clears_to_max_range() -> None:
    a = np.array([0.0, math.pi / 2, math.pi])
    scan = LaserScan(a, np.array([np.nan, np.inf, 9.0]), 0.05, 8.0)  # 9 >= range max: no return
    occ = OccupancyGrid2D(0.05, max_range_m=3.0)
    occ.insert_scan(Pose2(), scan)
    g = occ.to_gridmap()
    assert _cell(g, 0.0, 2.9) == 0 and _cell(g, -2.9, 0.0) == 0
    assert g.occupied().sum() == 0
    assert np.all(g.data[g.world_to_cell(np.array([[1.0, 0.0]]))[:, 0]] != 100)


def test_export_map_server_round_trip(tmp_path: Path) -> None:
    occ = OccupancyGrid2D(0.05)
    occ.insert_scan(Pose2(), _room_scan())
    g = occ.to_gridmap()
    write_map_server(g, tmp_path / "map.yaml")
    back, meta = read_map_server(tmp_path / "map.yaml")
    assert back.shape == g.shape and meta["resolution"] == 0.05
    assert np.array_equal(back.data, g.data)
    assert np.allclose(back.origin_xy, g.origin_xy)


def test_batched_insertion_equals_sequential() -> None:
    poses = [Pose2(0.1 * i, 0.05 * i, 0.02 * i) for i in range(5)]
    scans = [_room_scan() for _ in poses]
    a, b = OccupancyGrid2D(0.05), OccupancyGrid2D(0.05)
    for p, s in zip(poses, scans, strict=True):
        a.insert_scan(p, s)
    b.insert_scans(poses, scans)
    ga, gb = a.to_gridmap(), b.to_gridmap()
    assert ga.shape == gb.shape and np.array_equal(ga.data, gb.data)


def test_to_gridmap_equals_the_numpy_expressions_bit_for_bit() -> None:
    """The compiled crop and trinary pass give what numpy's masks gave: the same crop, and
    thresholds compared at float32 (a log-odds exactly at float32(-0.2) is not free)."""
    import numpy as np

    from perception.grid import FREE, OCCUPIED, UNKNOWN
    from perception.occupancy import OccupancyGrid2D

    rng = np.random.default_rng(5)
    g = OccupancyGrid2D(resolution_m=0.05, occupied_threshold=0.5, free_threshold=-0.2)
    for trial in range(5):
        h, w = int(rng.integers(3, 60)), int(rng.integers(3, 60))
        L = rng.normal(0.0, 1.0, (h, w)).astype(np.float32)
        L.flat[::7] = np.float32(-0.2)
        L.flat[::11] = np.float32(0.5)
        mark = (rng.random((h, w)) < (0.0 if trial == 0 else 0.3)).astype(np.int32)
        if trial == 4:
            mark[:] = 0
            mark[h - 1, 0] = 3  # one known cell in a corner: the crop's margin clips
        g.logodds, g._mark = L, mark
        g._cell0 = np.array([-7, 4], dtype=np.int64)
        known = mark != 0
        g._known = None
        if known.any():  # the bounds insert_scans keeps (the invariant is tested below)
            rc = np.argwhere(known) + g._cell0
            g._known = (rc.min(axis=0), rc.max(axis=0))
        got = g.to_gridmap()
        if not known.any():
            assert got.data.shape == (1, 1) and got.data[0, 0] == UNKNOWN
            continue
        rows, cols = np.flatnonzero(known.any(axis=1)), np.flatnonzero(known.any(axis=0))
        r0, r1 = max(rows[0] - 2, 0), min(rows[-1] + 3, h)
        c0, c1 = max(cols[0] - 2, 0), min(cols[-1] + 3, w)
        Lc, k = L[r0:r1, c0:c1], known[r0:r1, c0:c1]
        want = np.full(Lc.shape, UNKNOWN, dtype=np.int8)
        want[k & (-0.2 > Lc)] = FREE
        want[k & (0.5 < Lc)] = OCCUPIED
        np.testing.assert_array_equal(got.data, want)
        assert got.origin_xy == ((4 + c0) * 0.05, (-7 + r0) * 0.05)


def test_known_bounds_are_the_box_of_the_marked_cells(rng) -> None:
    """to_gridmap crops to bounds kept by insert_scans (no pass over the array): they are
    exactly the box of the cells the scans marked, through growth, hits, no-returns and
    clear()."""
    import numpy as np

    from perception.geometry import Pose2
    from perception.observation import LaserScan
    from perception.occupancy import OccupancyGrid2D

    g = OccupancyGrid2D(resolution_m=0.05, max_range_m=4.0)
    for step in range(40):
        if step == 25:
            g.clear()
            assert g._known is None and g.to_gridmap().data.shape == (1, 1)
        n = int(rng.integers(1, 30))
        ranges = rng.uniform(0.05, 6.0, n)
        ranges[rng.random(n) < 0.2] = np.inf  # no return: cleared up to the max range
        ranges[rng.random(n) < 0.1] = np.nan  # invalid beam
        scan = LaserScan(np.sort(rng.uniform(-np.pi, np.pi, n)), ranges, 0.1, 5.0)
        pose = Pose2(*rng.uniform(-20, 20, 2), float(rng.uniform(-np.pi, np.pi)))
        g.insert_scan(pose, scan)
        known = np.argwhere(g._mark != 0) + g._cell0
        if len(known) == 0:
            assert g._known is None
            continue
        assert g._known is not None
        np.testing.assert_array_equal(g._known[0], known.min(axis=0))
        np.testing.assert_array_equal(g._known[1], known.max(axis=0))


def test_incremental_rendering_equals_a_full_one() -> None:
    """to_gridmap after each insertion (the rendering kept and redone only where the scans
    touched, through growth in every direction and a clear) equals a fresh grid's render
    of the same arrays."""
    import numpy as np

    from perception.geometry import Pose2
    from perception.observation import LaserScan
    from perception.occupancy import OccupancyGrid2D

    rng = np.random.default_rng(2)
    g = OccupancyGrid2D(resolution_m=0.05, max_range_m=4.0)
    angles = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    for k in range(40):
        if k == 25:
            g.clear()
        pose = Pose2(*rng.uniform(-6.0, 6.0, 2), rng.uniform(-np.pi, np.pi))
        ranges = rng.uniform(0.3, 5.0, angles.size)
        ranges[rng.random(angles.size) < 0.1] = np.inf
        g.insert_scan(pose, LaserScan(angles, ranges, 0.1, 4.5))
        if k % 3 == 0:
            continue  # several insertions between renders too
        got = g.to_gridmap()
        fresh = OccupancyGrid2D(resolution_m=0.05, max_range_m=4.0)
        fresh.logodds, fresh._mark = g.logodds.copy(), g._mark.copy()
        fresh._cell0, fresh._known = g._cell0.copy(), g._known
        want = fresh.to_gridmap()
        np.testing.assert_array_equal(got.data, want.data)
        assert got.origin_xy == want.origin_xy
        got.data[:] = 0  # the caller's copy: the kept rendering is not its array
        np.testing.assert_array_equal(g.to_gridmap().data, want.data)


def test_many_scans_with_shared_bearings_trace_the_same_beams(rng) -> None:
    """insert_scans of many scans with the same bearings (a rebuild) computes all beams in
    one pass: the same log-odds and marks, bit for bit, as scan by scan; NaN, no-return,
    too-near and beyond-range beams, range limits differing per scan, and scans whose
    bearings differ (scan by scan again) included."""
    a = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    poses, scans = [], []
    for i in range(40):
        r = rng.uniform(0.02, 12.0, a.size)
        r[rng.random(a.size) < 0.1] = np.inf
        r[rng.random(a.size) < 0.05] = np.nan
        poses.append(Pose2(*rng.normal(0.0, 2.0, 3)))
        scans.append(LaserScan(a.copy(), r, 0.05 + 0.05 * (i % 3), 8.0 + (i % 4)))
    for batch in (scans, [*scans[:5], LaserScan(a[::2].copy(), np.ones(180), 0.1, 8.0)]):
        n = len(batch)
        many, one = OccupancyGrid2D(0.05), OccupancyGrid2D(0.05)
        many.insert_scans(poses[:n], batch)
        for p, s in zip(poses[:n], batch, strict=True):  # one scan at a time: _beams
            one.insert_scans([p], [s])
        # the arrays grow in chunks (differently call by call): compare them cell by cell
        # in global cells, over the one-at-a-time grid's extent (the batch's is larger)
        r0, c0 = (one._cell0 - many._cell0).tolist()
        h, w = one.logodds.shape
        assert np.array_equal(many.logodds[r0 : r0 + h, c0 : c0 + w], one.logodds)
        assert np.array_equal(many._mark[r0 : r0 + h, c0 : c0 + w] != 0, one._mark != 0)
        assert many.logodds.sum() == one.logodds.sum()  # nothing outside that extent
        ga, gb = many.to_gridmap(), one.to_gridmap()
        assert ga.origin_xy == gb.origin_xy and np.array_equal(ga.data, gb.data)
    # the batch's beams themselves (marks differ scan by scan: compare the batch path's
    # beams with _beams' concatenation)
    grid = OccupancyGrid2D(0.05)
    end, hit, start, sid = grid._beams_of_many(poses, scans)
    k = 0
    for i, (p, s) in enumerate(zip(poses, scans, strict=True)):
        e, h = grid._beams(p, s)
        assert np.array_equal(end[k : k + len(e)], e) and np.array_equal(hit[k : k + len(e)], h)
        assert (sid[k : k + len(e)] == i).all() and (start[k : k + len(e)] == (p.x, p.y)).all()
        k += len(e)
    assert k == len(end)

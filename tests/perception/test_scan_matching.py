"""2D scan matching: point-to-line ICP and correlative search against known transforms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.geometry import Pose2
from perception.scan_matching import (
    MatchTarget,
    correlative_search_multires,
    icp_2d,
    scan_points,
    voxel_thin,
)
from tests.perception.synthetic_world import make_scan, ring_world


@pytest.fixture
def scans(rng):
    segs = ring_world()
    a, b = Pose2(-1.0, 2.0, 1.5), Pose2(-0.9, 2.3, 1.62)
    sa = voxel_thin(scan_points(make_scan(segs, a, rng)), 0.05)
    sb = voxel_thin(scan_points(make_scan(segs, b, rng)), 0.05)
    return sa, sb, a.between(b)


def test_icp_recovers_a_known_transform(scans) -> None:
    sa, sb, truth = scans
    res = icp_2d(sb, MatchTarget.build(sa), Pose2(), max_correspondence_m=0.5, iterations=30)
    T = res.T_target_source
    assert math.hypot(T.x - truth.x, T.y - truth.y) < 0.01  # 1 cm
    assert abs(T.theta - truth.theta) < math.radians(0.3)
    assert res.fitness > 0.9 and res.rmse_m < 0.02
    assert res.information.shape == (3, 3) and res.min_eigenvalue > 1e4


def test_correlative_search_then_icp_recovers_a_large_offset(scans) -> None:
    sa, sb, truth = scans
    init = truth @ Pose2(0.6, -0.5, math.radians(12))  # far outside ICP's basin
    start = correlative_search_multires(sb, sa, init, 1.0, math.radians(20))
    res = icp_2d(sb, MatchTarget.build(sa), start, 0.3, 30)
    T = res.T_target_source
    assert math.hypot(T.x - truth.x, T.y - truth.y) < 0.02
    assert abs(T.theta - truth.theta) < math.radians(0.5)


def test_degenerate_corridor_has_a_small_eigenvalue(rng) -> None:
    # two parallel walls along x: translation along x is unconstrained
    x = np.linspace(-4, 4, 400)
    pts = np.vstack(
        [np.column_stack([x, np.full_like(x, 1.0)]), np.column_stack([x, np.full_like(x, -1.0)])]
    )
    pts = pts + rng.normal(0, 0.005, pts.shape)
    res = icp_2d(pts[::3], MatchTarget.build(pts), Pose2(0.0, 0.05, 0.0), 0.3, 20)
    assert res.min_eigenvalue < 1e-2 * res.information[1, 1]
    assert abs(res.T_target_source.y) < 0.01


def test_prior_holds_the_unconstrained_direction(rng) -> None:
    x = np.linspace(-4, 4, 400)
    pts = np.vstack(
        [np.column_stack([x, np.full_like(x, 1.0)]), np.column_stack([x, np.full_like(x, -1.0)])]
    )
    prior = (Pose2(0.3, 0.0, 0.0), np.diag([1e4, 1e4, 1e4]))
    res = icp_2d(pts[::3], MatchTarget.build(pts), Pose2(0.3, 0.05, 0.0), 0.3, 20, prior=prior)
    assert res.T_target_source.x == pytest.approx(0.3, abs=0.01)  # kept by the prior
    assert abs(res.T_target_source.y) < 0.01  # fixed by the walls


def test_voxel_thin_keeps_one_point_per_cell(rng) -> None:
    p = rng.uniform(0, 1, (5000, 2))
    q = voxel_thin(p, 0.1)
    assert q.shape[0] <= 100 and q.shape[0] > 90


def test_register_to_keyframes_corrects_the_odometry_between_keyframes(rng) -> None:
    """A scan between two keyframes starts at its keyframe's pose composed with odometry that
    is 4 degrees / 8 cm off (MIT CSAIL's FLASER odometry in a turn); registered to the local
    map of the keyframes it lands within 1.5 cm / 0.3 degrees of the truth. A start beyond the
    front end's correction bound (1 m off) is rejected and keeps its composed pose, and a
    scan without a keyframe (nearest < 0) is left alone."""
    from perception.config import SlamConfig
    from perception.scan_matching import register_to_keyframes

    segs = ring_world()
    kf = [Pose2(-1.0, 2.0, 1.5), Pose2(-0.8, 2.6, 1.7), Pose2(-0.6, 3.2, 1.9)]
    kpts = [voxel_thin(scan_points(make_scan(segs, p, rng)), 0.05) for p in kf]
    truth = Pose2(-0.75, 2.85, 1.78)
    pts = scan_points(make_scan(segs, truth, rng))
    starts = [truth @ Pose2(0.05, -0.06, math.radians(4.0)), truth @ Pose2(1.0, 0.0, 0.0), truth]
    poses, ok = register_to_keyframes(
        [pts, pts, pts],
        np.array([s.as_array() for s in starts]),
        np.array([1, 1, -1]),
        np.array([p.as_array() for p in kf]),
        kpts,
        SlamConfig(),
    )
    assert ok.tolist() == [True, False, False]
    got = Pose2.from_array(poses[0])
    assert math.hypot(got.x - truth.x, got.y - truth.y) < 0.015
    assert abs(got.theta - truth.theta) < math.radians(0.3)
    assert np.array_equal(poses[1], starts[1].as_array())  # kept
    assert np.array_equal(poses[2], starts[2].as_array())


def test_bucket_grid_nearest_is_the_trees_bounded_query(rng) -> None:
    """icp_2d's nearest-neighbour search (bucket grid, 3 x 3 cells) returns what the KD-tree's
    bounded query does: the nearest target point closer than the gate, else none; also for
    queries outside the target's extent and for a sparse target over a large area (cells
    grown past the gate to bound the grid's memory)."""
    from scipy.spatial import cKDTree

    from perception.scan_matching import _BucketGrid, _nearest

    for pts in (rng.uniform(-5, 5, (400, 2)), rng.uniform(-500, 500, (50, 2))):
        queries = np.concatenate(
            [rng.uniform(-8, 8, (2000, 2)), pts + rng.normal(0, 0.1, pts.shape)]
        )
        tree = cKDTree(pts)
        for gate in (0.05, 0.3, 1.0):
            grid = _BucketGrid.build(pts, gate)
            assert grid.cell_m >= gate and grid.nx * grid.ny <= 70 * len(pts) + 1000
            d, j = tree.query(queries, k=1, distance_upper_bound=gate)
            got = np.array([
                _nearest(q[0], q[1], pts, grid.origin, grid.cell_m, grid.nx, grid.ny,
                         grid.start, grid.order, gate * gate)
                for q in queries
            ])  # fmt: skip
            want = np.where(np.isfinite(d), j, -1)
            np.testing.assert_array_equal(got, want)


def test_correlative_scores_sum_every_offset(rng) -> None:
    """The correlative search's scores (offsets innermost) are the plain sums."""
    from perception.scan_matching import _correlative_scores

    field = rng.random((40, 50)).astype(np.float32)
    cells = rng.integers(3, 36, (4, 25, 2))
    # the search's consecutive offsets (read as slices) and any others
    for offs in (np.arange(-3, 4), np.array([-3, -1, 0, 2])):
        got = _correlative_scores(field, cells, offs)
        gx, gy = np.meshgrid(offs, offs, indexing="ij")
        for t in range(4):
            for o, (dx, dy) in enumerate(zip(gx.ravel(), gy.ravel(), strict=True)):
                want = 0.0
                for cx, cy in cells[t]:  # in source order: the same float sums
                    want += float(field[cx + dx, cy + dy])
                assert got[t, o] == want


def _correlative_search_numpy(src, tgt, init, search_xy_m, search_theta_rad, res, step, sigma):
    """The NumPy formulation of `correlative_search` (its kernel must give the same bits)."""
    from perception.scan_matching import _correlative_scores, _likelihood_field

    n_th = round(search_theta_rad / step)
    thetas = init.theta + step * np.arange(-n_th, n_th + 1)
    rotated = []
    for th in thetas:
        c, s = math.cos(th), math.sin(th)
        rotated.append(src @ np.array([[c, s], [-s, c]]) + [init.x, init.y])
    allp = np.concatenate(rotated)
    margin = search_xy_m + 2 * res
    lo, hi = allp.min(axis=0) - margin, allp.max(axis=0) + margin
    shape = np.ceil((hi - lo) / res).astype(int) + 1
    inside = np.all((tgt >= lo - 3 * sigma) & (tgt <= hi + 3 * sigma), axis=1)
    cells = np.floor((tgt[inside] - lo) / res).astype(int)
    ok = np.all((cells >= 0) & (cells < shape), axis=1)
    field = _likelihood_field(
        np.ascontiguousarray(cells[ok], dtype=np.int64), int(shape[0]), int(shape[1]), res, sigma
    )
    offs = np.arange(-round(search_xy_m / res), round(search_xy_m / res) + 1)
    gx, gy = np.meshgrid(offs, offs, indexing="ij")
    ox, oy = gx.ravel(), gy.ravel()
    cells_src = np.stack([np.floor((p - lo) / res).astype(np.int64) for p in rotated])
    scores = _correlative_scores(field, cells_src, offs)
    t, b = np.unravel_index(int(np.argmax(scores)), scores.shape)
    pose = Pose2(init.x + ox[b] * res, init.y + oy[b] * res, float(thetas[t]))
    far = np.flatnonzero(np.hypot(ox - ox[b], oy - oy[b]) * res >= max(3 * res, 0.5))
    sub = scores[:, far]
    t2, f2 = np.unravel_index(int(np.argmax(sub)), sub.shape)
    b2 = int(far[f2])
    second_pose = Pose2(init.x + ox[b2] * res, init.y + oy[b2] * res, float(thetas[t2]))
    return pose, float(scores[t, b]) / len(src), float(sub[t2, f2]) / len(src), second_pose


@pytest.mark.parametrize("window_m", [0.3, 1.0, 3.7])
def test_correlative_search_is_its_numpy_formulation(scans, window_m) -> None:
    """The compiled search (rotation, field, scores, best and second peak in one kernel)
    returns exactly what the NumPy steps it replaced return, at coarse and fine settings."""
    from perception.scan_matching import _correlative_search

    sa, sb, truth = scans
    init = truth @ Pose2(0.4, -0.3, math.radians(9))
    for res, step in ((max(0.1, window_m / 15.0), math.radians(2.0)), (0.1, math.radians(0.5))):
        got = _correlative_search(
            sb, sa, init, window_m, math.radians(20), res, step, res, 30.0, max(3 * res, 0.5)
        )
        want = _correlative_search_numpy(sb, sa, init, window_m, math.radians(20), res, step, res)
        assert got[0].as_array().tolist() == want[0].as_array().tolist()
        assert got[1:3] == want[1:3]
        assert got[3] is not None
        assert got[3].as_array().tolist() == want[3].as_array().tolist()


def test_voxel_thin_is_the_cell_means_in_key_order(rng) -> None:
    pts = np.round(rng.uniform(-2, 2, (3000, 2)), 2)  # many points per 5 cm cell
    out = voxel_thin(pts, 0.05)
    keys = np.floor(pts / 0.05).astype(np.int64)
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    want = np.zeros((len(uniq), 2))
    np.add.at(want, inv.ravel(), pts)
    want /= np.bincount(inv.ravel())[:, None]
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-12)
    assert voxel_thin(np.zeros((0, 2)), 0.05).shape == (0, 2)


def test_likelihood_field_is_the_distance_transforms_gaussian(rng) -> None:
    """The rasterised field equals exp(-d^2 / 2 sigma^2) of scipy's Euclidean distance
    transform of the target cells wherever that is above float32 noise (6 sigma)."""
    from scipy import ndimage

    from perception.scan_matching import _likelihood_field

    for res, sigma in ((0.1, 0.1), (0.27, 0.27), (0.1, 0.25)):
        cells = np.unique(rng.integers(0, 60, (80, 2)), axis=0)
        occ = np.ones((60, 70), dtype=bool)
        occ[cells[:, 0], cells[:, 1]] = False
        dist = ndimage.distance_transform_edt(occ) * res
        want = np.exp(-0.5 * (dist / sigma) ** 2).astype(np.float32)
        got = _likelihood_field(cells.astype(np.int64), 60, 70, res, sigma)
        assert got.dtype == np.float32 and got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=2e-8)


def test_target_normals_are_the_kd_trees_pca(rng) -> None:
    """MatchTarget's normals (neighbours from its bucket grid) are bit for bit those of the
    PCA of scipy's k nearest neighbours, on wall-like, clustered and sparse point sets."""
    from scipy.spatial import cKDTree

    wall = np.column_stack([np.linspace(0, 4, 80), 0.01 * rng.standard_normal(80)])
    sets = [wall, rng.random((300, 2)) * 0.05, rng.random((40, 2)) * 50.0, rng.random((4, 2))]
    for pts in sets:
        _, idx = cKDTree(pts).query(pts, k=min(6, len(pts)))
        nb = pts[idx]
        d = nb - nb.mean(axis=1, keepdims=True)
        cxx, cyy = (d[..., 0] ** 2).sum(1), (d[..., 1] ** 2).sum(1)
        phi = 0.5 * np.arctan2(2 * (d[..., 0] * d[..., 1]).sum(1), cxx - cyy)
        want = np.column_stack([-np.sin(phi), np.cos(phi)])
        np.testing.assert_array_equal(MatchTarget.build(pts).normals, want)

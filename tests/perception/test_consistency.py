"""Statistical pieces and geometry of the map consistency test, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.config import ConsistencyConfig
from perception.consistency import (
    MODE_EXACT,
    MODE_NOISE,
    MODE_TEST,
    PolygonCache,
    binomial_cutoff,
    binomial_cutoffs,
    check_consistency,
    distance_to_path,
    half_normal_moments,
    local_arrays,
    pair_statistics,
    place_polygons,
    scan_polygon,
    subsample_indices,
    z_statistic,
    z_threshold,
)
from perception.consistency import _geometry as geo
from perception.errors import InputError
from perception.observation import LaserScan

S45 = math.sqrt(0.5)


def _fan(ranges: list[float], angles_deg: list[float], range_max: float = 80.0) -> LaserScan:
    return LaserScan(
        np.deg2rad(np.asarray(angles_deg, dtype=float)),
        np.asarray(ranges, dtype=float),
        1e-3,
        range_max,
    )


def _placed(scan: LaserScan, pose=(0.0, 0.0, 0.0), max_range: float = 8.0):
    poly = scan_polygon(scan, max_range)
    assert poly is not None
    return place_polygons([poly], np.array([pose], dtype=float))


def _inside_and_distance(placed, x: float, y: float) -> float | None:
    """None when outside, else d(p) (both kernels)."""
    k = geo.locate(x, y, 0, placed.V, placed.S, placed.voff, placed.loff, placed.lut)
    if k < 0:
        return None
    d = geo.boundary_distance(x, y, 0, k, placed.V, placed.S, placed.voff, placed.BB)
    brute = geo.boundary_distance_brute(x, y, 0, placed.V, placed.S, placed.voff)
    assert d == pytest.approx(brute, abs=1e-12)
    return float(d)


# --- statistics ---------------------------------------------------------------------------
def test_half_normal_moments() -> None:
    mean, var = half_normal_moments(0.03)  # Consist's prior, s^2 = 0.03 m^2
    assert mean == pytest.approx(math.sqrt(0.06 / math.pi))  # 0.138198 m
    assert mean == pytest.approx(0.1381977, abs=1e-7)
    assert var == pytest.approx(0.03 * (1 - 2 / math.pi))  # 0.0109014 m^2
    assert var == pytest.approx(0.0109014, abs=1e-7)
    sample = np.abs(np.random.default_rng(3).normal(0.0, math.sqrt(0.03), 200_000))
    assert sample.mean() == pytest.approx(mean, rel=0.01)
    assert sample.var() == pytest.approx(var, rel=0.02)


def test_z_test_pieces() -> None:
    assert z_threshold(0.01) == pytest.approx(2.3263479, abs=1e-6)
    assert z_threshold(0.05) == pytest.approx(1.6448536, abs=1e-6)
    # (0.2 - 0.1) / sqrt(0.04 / 25) = 0.1 / 0.04
    assert z_statistic(0.2, 25, 0.1, 0.04) == pytest.approx(2.5)
    assert z_statistic(0.2, 0, 0.1, 0.04) == -math.inf


def test_binomial_cutoff_hand_values() -> None:
    # r = 10, p = 0.015: P(X > 0) = 1 - 0.985^10 = 0.1403 > 0.01;
    # P(X > 1) = 1 - 0.85973 - 10 * 0.015 * 0.985^9 = 0.00935 <= 0.01 -> xi = 1
    assert 1 - 0.985**10 == pytest.approx(0.14027, abs=1e-5)
    assert 1 - 0.985**10 - 10 * 0.015 * 0.985**9 == pytest.approx(0.00935, abs=1e-5)
    assert binomial_cutoff(10, 0.015, 0.01) == 1
    # r = 1: P(X > 0) = 0.015 > 0.01, P(X > 1) = 0 -> xi = 1: one pair can never condemn a scan
    assert binomial_cutoff(1, 0.015, 0.01) == 1
    assert binomial_cutoff(0, 0.015, 0.01) == 0
    # r = 2: P(X > 1) = 0.015^2 = 0.000225 <= 0.01 -> xi = 1
    assert binomial_cutoff(2, 0.015, 0.01) == 1
    # definition check on a range of r: P(X > xi) <= a' < P(X > xi - 1)
    for r in (5, 37, 120, 400):
        xi = binomial_cutoff(r, 0.015, 0.01)
        pmf = [math.comb(r, i) * 0.015**i * 0.985 ** (r - i) for i in range(r + 1)]
        assert sum(pmf[xi + 1 :]) <= 0.01 < sum(pmf[xi:])
    r = np.r_[0:120, 250, 599]
    np.testing.assert_array_equal(
        binomial_cutoffs(r, 0.015, 0.01), [binomial_cutoff(int(v), 0.015, 0.01) for v in r]
    )


def test_binomial_cutoffs_are_scipys_binom_isf() -> None:
    """The vectorised cut-offs call scipy's binom.isf ufunc directly (no scipy.stats
    import at start-up): the same values as binom.isf over the range the test sees."""
    from scipy.stats import binom

    r = np.arange(1, 3000)
    for p, a in [(0.015, 0.01), (0.05, 0.05), (0.3, 0.001)]:
        assert np.array_equal(binomial_cutoffs(r, p, a), binom.isf(a, r, p).astype(np.int64))


def test_subsample_and_path_distance() -> None:
    poses = np.array([[0, 0, 0], [0.3, 0, 0], [0.6, 0, 0], [0.6, 0, 0.1], [0.6, 0, 0.2]])
    assert subsample_indices(poses, 0.5, math.radians(10)) == [0, 2, 4]
    path = np.array([[0.0, 0.0], [10.0, 0.0]])
    d = distance_to_path(np.array([[5.0, 3.0], [-4.0, 3.0], [12.0, 0.0]]), path)
    np.testing.assert_allclose(d, [3.0, 5.0, 2.0])


# --- polygons, inside/outside, d(p) ---------------------------------------------------------
def test_inside_outside_and_distance_on_a_hand_made_polygon() -> None:
    # viewpoint (0, 0), endpoints at 1 m and -45, 0, 45 deg
    placed = _placed(_fan([1.0, 1.0, 1.0], [-45.0, 0.0, 45.0]))
    # nearest boundary of (0.5, 0) is a viewpoint ray: 0.5 * sin(45 deg)
    assert _inside_and_distance(placed, 0.5, 0.0) == pytest.approx(0.5 * S45)
    # (0.9, 0): the chords to (1, 0) at 0.1 * cos(22.5 deg)
    assert _inside_and_distance(placed, 0.9, 0.0) == pytest.approx(0.1 * math.cos(math.pi / 8))
    for outside in [(1.2, 0.0), (-0.1, 0.0), (0.5, 0.6), (0.5, -0.6), (0.0, 0.0)]:
        assert _inside_and_distance(placed, *outside) is None
    # the same polygon placed at (2, 1, 90 deg)
    moved = _placed(_fan([1.0, 1.0, 1.0], [-45.0, 0.0, 45.0]), (2.0, 1.0, math.pi / 2))
    assert _inside_and_distance(moved, 2.0, 1.9) == pytest.approx(0.1 * math.cos(math.pi / 8))
    assert _inside_and_distance(moved, 2.9, 1.0) is None


def test_polygon_rule_no_return_and_long_readings() -> None:
    # beam at 0 deg without return (81.91 m, invalid): the polygon cuts across from -45 to 45
    placed = _placed(_fan([1.0, 81.91, 1.0], [-45.0, 0.0, 45.0], range_max=81.0))
    assert placed.voff[-1] == 2
    assert _inside_and_distance(placed, 0.8, 0.0) is None  # beyond the chord x = 0.7071
    assert _inside_and_distance(placed, 0.6, 0.0) == pytest.approx(S45 - 0.6)
    # zero (no return) is skipped too; NaN as well
    placed0 = _placed(_fan([1.0, 0.0, math.nan, 1.0], [-45.0, -10.0, 10.0, 45.0]))
    assert placed0.voff[-1] == 2
    # a real long reading (20 m > 8 m max range) is clamped at 8 m and does not occlude
    poly = scan_polygon(_fan([1.0, 20.0, 1.0], [-45.0, 0.0, 45.0]), 8.0)
    assert poly is not None
    assert poly.x[1] == pytest.approx(8.0)
    np.testing.assert_array_equal(poly.occluding, [True, False, True])
    assert _inside_and_distance(_placed(_fan([1.0, 20.0, 1.0], [-45.0, 0.0, 45.0])), 3.0, 0.0)
    # fewer than two valid beams: no polygon
    assert scan_polygon(_fan([81.91, 81.91, 81.91], [-45.0, 0.0, 45.0], 81.0), 8.0) is None


def test_boundary_distance_matches_brute_force(rng: np.random.Generator) -> None:
    """Random scans (90 to 360 deg, with gaps): the production walk (the pair kernel's, with
    its block skipping and the seam's wrap-around) == all edges; inside == ray-casting parity
    on the explicit polygon."""
    for fov, n in ((180.0, 181), (359.0, 360), (90.0, 40), (300.0, 150), (270.0, 400)):
        for _ in range(5):
            ang = np.linspace(-fov / 2, fov / 2, n)
            r = rng.uniform(0.5, 6.0, n)
            r[rng.random(n) < 0.15] = 81.91  # no returns
            scan = _fan(list(r), list(ang), range_max=81.0)
            pose = (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi))
            placed = _placed(scan, pose)
            vx, vy = placed.V[:, 0], placed.V[:, 1]
            poly = np.column_stack([np.r_[pose[0], vx], np.r_[pose[1], vy]])
            # points all over, and near the viewpoint (close to both viewpoint rays)
            near = rng.uniform(-1.0, 1.0, (250, 2))
            pts = np.r_[rng.uniform(-9, 9, (250, 2)), near] + np.array(pose[:2])
            inside = _parity_inside(poly, pts)
            for (x, y), expect in zip(pts, inside, strict=True):
                got = _inside_and_distance(placed, float(x), float(y))
                assert (got is not None) == expect, (fov, x, y)


def _parity_inside(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Even-odd ray casting (+x direction) of points (N, 2) against a closed polygon."""
    a, b = poly, np.roll(poly, -1, axis=0)
    x, y = pts[:, None, 0], pts[:, None, 1]
    crosses = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
            b[None, :, 1] - a[None, :, 1]
        )
    return np.asarray((crosses & (xc > x)).sum(axis=1) % 2 == 1)


def _wall_scan(offset: float = 0.0) -> LaserScan:
    """180 beams from -60 to 60 deg onto the wall x = 2 + offset."""
    ang = np.linspace(-60.0, 60.0, 121)
    return _fan(list((2.0 + offset) / np.cos(np.deg2rad(ang))), list(ang))


def test_pair_statistics_on_a_shifted_wall() -> None:
    # A sees the wall at x = 2; B, 0.1 m further along x, sees the same wall "at 2 m" too:
    # B's wall is at x = 2.1, so A's endpoints lie 0.1 m inside B's polygon
    scan = _wall_scan()
    polys = [scan_polygon(scan, 8.0), scan_polygon(scan, 8.0)]
    placed = place_polygons(polys, np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]))  # type: ignore[arg-type]
    st = pair_statistics(placed, np.array([0]), np.array([1]), 10, 10)
    assert st.count[0] > 100  # most of A's 121 endpoints, none of B's
    assert st.n_drop[0] == st.count[0] - 10
    # the chord is at 0.1 m; only points near the fan's edges are closer to a viewpoint ray
    assert st.mean_drop[0] == pytest.approx(0.1, abs=0.005)
    assert st.mean_all[0] <= 0.1 + 1e-9
    assert st.var_all[0] < 1e-4
    assert st.exact[0] == 1


# --- the whole test on synthetic scans -----------------------------------------------------
def _room_scans(n: int, rng: np.random.Generator, noise: float = 0.01):
    """A robot driving along y = 0 inside the box [-1, 21] x [-2, 2], 361-beam 360 deg scans."""
    ang = np.deg2rad(np.linspace(-180, 179, 360))
    poses = np.column_stack([np.linspace(0, 20, n), np.zeros(n), np.zeros(n)])
    scans = []
    for x, y, _ in poses:
        c, s = np.cos(ang), np.sin(ang)
        with np.errstate(divide="ignore"):
            tx = np.where(c > 0, (21 - x) / c, np.where(c < 0, (-1 - x) / c, np.inf))
            ty = np.where(s > 0, (2 - y) / s, np.where(s < 0, (-2 - y) / s, np.inf))
        r = np.minimum(tx, ty) + rng.normal(0, noise, len(ang))
        scans.append(LaserScan(ang, r, 0.05, 30.0))
    return poses, scans


def test_consistent_room_and_injected_shift(rng: np.random.Generator) -> None:
    poses, scans = _room_scans(60, rng)
    cfg = ConsistencyConfig(max_range_m=8.0, subsample_distance_m=0.3)
    res = check_consistency(poses, scans, poses, cfg)
    assert res.consistent
    assert res.scans == 60
    assert res.pairs_tested > 500
    assert res.pairs_failed <= 0.02 * res.pairs_tested
    # the map claims the second half 0.5 m to the side; odometry still says the truth
    broken = poses.copy()
    broken[30:, 1] += 0.5
    bad = check_consistency(broken, scans, poses, cfg)
    assert not bad.consistent
    assert len(bad.inconsistent_scans) >= 10
    # path-local (homing III-B): scans within 0.5 * 8 m of a path in the good part only
    near = cfg.model_copy(update={"path_margin_factor": 0.5})
    good_path = np.array([[0.0, 0.0], [2.0, 0.0]])
    local = check_consistency(broken, scans, poses, near, path_xy=good_path)
    assert local.consistent and local.scans == 18  # x <= 6 m
    across = check_consistency(broken, scans, poses, near, path_xy=np.array([[8.0, 0], [12, 0]]))
    assert not across.consistent


def test_bad_input_is_handled_and_reported(rng: np.random.Generator) -> None:
    poses, scans = _room_scans(12, rng)
    cfg = ConsistencyConfig(max_range_m=8.0, subsample_distance_m=0.3)
    ang = scans[0].angles_rad
    scans[3] = LaserScan(ang, np.full(len(ang), np.nan), 0.05, 30.0)  # all NaN
    scans[4] = LaserScan(ang, np.full(len(ang), 30.0), 0.05, 30.0)  # all max range
    nan_some = scans[5].ranges_m.copy()
    nan_some[::3] = np.nan
    scans[5] = LaserScan(ang, nan_some, 0.05, 30.0)  # some NaN: usable
    poses = poses.copy()
    poses[6, 0] = np.nan  # non-finite pose
    res = check_consistency(poses, scans, poses, cfg, ids=list(range(100, 112)))
    assert sorted(res.unusable_scans) == [103, 104, 106]
    assert res.consistent and 105 in res.tested_ids
    single = check_consistency(poses[:1], scans[:1], None, cfg)
    assert single.consistent and single.scans == 1 and single.pairs_tested == 0
    # duplicate poses (a robot standing still, scans repeated): no crash, consistent
    dup = check_consistency(np.repeat(poses[:1], 3, 0), [scans[0]] * 3, None, cfg)
    assert dup.consistent
    empty = check_consistency(np.zeros((0, 3)), [], None, cfg)
    assert empty.consistent and empty.scans == 0
    with pytest.raises(InputError, match="poses_map has shape"):
        check_consistency(poses[:3], scans, None, cfg)


# --- bound decisions of the pairwise kernel (MODE_TEST, MODE_NOISE) --------------------------
@pytest.mark.parametrize("half", [False, True], ids=["360deg", "180deg"])
def test_bound_modes_agree_with_the_exact_statistics(rng: np.random.Generator, half: bool) -> None:
    """Pairs decided from upper bounds of d(p) are decided as the exact statistics would;
    pairs not decided get statistics bit-identical to MODE_EXACT. 360 degree scans take the
    kernel's general polar lookup, 180 degree ones its branch-free half-plane lookup."""
    poses, scans = _room_scans(40, rng, noise=0.02)
    if half:  # the front half of each scan
        front = np.abs(scans[0].angles_rad) <= np.pi / 2 - 1e-3
        scans = [LaserScan(s.angles_rad[front], s.ranges_m[front], 0.05, 30.0) for s in scans]
    poses = poses.copy()
    poses[20:, 1] += 0.3  # some pairs fail, some stay far below the cut-off
    poses[:, 2] += rng.normal(0.0, 0.02, len(poses))
    polys = [scan_polygon(s, 8.0) for s in scans]
    placed = place_polygons(polys, poses)  # type: ignore[arg-type]
    pi, pj = np.triu_indices(len(polys), 1)
    ex = pair_statistics(placed, pi, pj, 10, 10, MODE_EXACT)
    assert (ex.exact == 1)[ex.count >= 10].all()
    # MODE_TEST with a tight null distribution: the exact z-test decides every pair
    mu = np.full(len(pi), 0.03)
    var = np.full(len(pi), 1e-4)
    zth = z_threshold(0.01)
    bt = pair_statistics(placed, pi, pj, 10, 10, MODE_TEST, mu, var, (zth,))
    tested = ex.count >= 10
    assert np.array_equal(bt.count, ex.count) and tested.sum() > 200
    z = (ex.mean_drop - mu) / np.sqrt(var / np.maximum(ex.n_drop, 1))
    exact_fail = tested & (ex.n_drop > 0) & (z > zth)
    decided = tested & (bt.exact == 0)
    assert decided.sum() > 20 and exact_fail.sum() > 10
    assert not (decided & exact_fail).any()
    und = tested & (bt.exact == 1)
    for name in ("mean_drop", "n_drop", "mean_all", "var_all"):
        assert np.array_equal(getattr(bt, name)[und], getattr(ex, name)[und])
    # MODE_NOISE: decided pairs stay under the half-normal prior
    prior_mu, prior_var = half_normal_moments(0.03)
    zq = z_threshold(0.05)
    bn = pair_statistics(placed, pi, pj, 10, 0, MODE_NOISE, prm=(zq, prior_var, prior_mu))
    exn = pair_statistics(placed, pi, pj, 10, 0, MODE_EXACT)
    dn = tested & (bn.exact == 0)
    assert dn.sum() > 20 and (tested & (bn.exact == 1)).sum() > 10
    assert (exn.var_all[dn] < prior_var).all()
    assert (exn.mean_all[dn] - zq * np.sqrt(prior_var / exn.count[dn]) < prior_mu).all()
    un = tested & (bn.exact == 1)
    assert np.array_equal(bn.mean_all[un], exn.mean_all[un])
    assert np.array_equal(bn.var_all[un], exn.var_all[un])


@pytest.mark.parametrize("half", [False, True], ids=["360deg", "180deg"])
def test_polygon_major_sweep_counts_and_decisions(rng: np.random.Generator, half: bool) -> None:
    """The sweep over a common point grid finds exactly the pair kernel's occluding counts,
    and a pair it decides from its bounds passes the exact z-test."""
    from perception.consistency import _sweep as sweep

    poses, scans = _room_scans(40, rng, noise=0.02)
    if half:
        front = np.abs(scans[0].angles_rad) <= np.pi / 2 - 1e-3
        scans = [LaserScan(s.angles_rad[front], s.ranges_m[front], 0.05, 30.0) for s in scans]
    poses = poses.copy()
    poses[20:, 1] += 0.3
    poses[:, 2] += rng.normal(0.0, 0.02, len(poses))
    placed = place_polygons([scan_polygon(s, 8.0) for s in scans], poses)  # type: ignore[misc]
    pi, pj = np.triu_indices(len(scans), 1)
    ex = pair_statistics(placed, pi, pj, 10, 10, MODE_EXACT)
    mu = np.full(len(pi), 0.03)
    var = np.full(len(pi), 1e-4)
    zth = z_threshold(0.01)
    for cell in (0.05, sweep.GRID_CELL_M, 0.7):
        grid = sweep.point_grid(placed.P, placed.poff, cell)
        count, undecided = sweep.sweep_bounds(
            pi, pj, placed.V, placed.S, placed.voff, placed.loff, placed.lut, *grid, cell,
            mu, var, zth, 10, 10,
        )  # fmt: skip
        tested = ex.count >= 10
        assert np.array_equal(count[tested], ex.count[tested]) and tested.sum() > 200
        assert (count[~tested] < 10).all()
        z = (ex.mean_drop - mu) / np.sqrt(var / np.maximum(ex.n_drop, 1))
        exact_fail = tested & (ex.n_drop > 0) & (z > zth)
        decided = tested & (undecided == 0)
        assert decided.sum() > 20 and exact_fail.sum() > 10
        assert not (decided & exact_fail).any()


def test_batched_local_polygons_equal_the_per_scan_ones(rng: np.random.Generator) -> None:
    """The one-call polygon builder of a full test gives the per-scan polygons' flat arrays
    bit for bit: unsorted bearings, NaN and no-return beams, a gap wider than the wedge
    limit (virtual vertices), 180 and 360 degree scans."""
    _, scans = _room_scans(6, rng, noise=0.02)
    r = scans[1].ranges_m.copy()
    r[::7] = np.nan
    r[3::11] = 80.0  # no return
    scans[1] = LaserScan(scans[1].angles_rad, r, 0.05, 30.0)
    order = rng.permutation(len(scans[2].angles_rad))
    scans[2] = LaserScan(scans[2].angles_rad[order], scans[2].ranges_m[order], 0.05, 30.0)
    keep = np.abs(scans[3].angles_rad) <= np.pi / 2 - 1e-3
    scans[3] = LaserScan(scans[3].angles_rad[keep], scans[3].ranges_m[keep], 0.05, 30.0)
    gap = np.abs(scans[4].angles_rad) > 2.0  # only the rear: a 4 rad gap in front
    scans[4] = LaserScan(scans[4].angles_rad[gap], scans[4].ranges_m[gap], 0.05, 30.0)
    pos = np.arange(len(scans))
    batch = PolygonCache(scans, pos, 8.0)._batch(pos)
    single = local_arrays([scan_polygon(s, 8.0) for s in scans])  # type: ignore[misc]
    for a, b in zip(batch, single, strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    nan_scan = LaserScan(scans[0].angles_rad, np.full(360, np.nan), 0.05, 30.0)
    with pytest.raises(InputError, match="fewer than 2 valid beams"):
        PolygonCache([scans[0], nan_scan], pos[:2], 8.0)._batch(pos[:2])


def test_the_sweep_in_chunks_of_pairs_gives_the_same_result(
    rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Huge maps sweep their pairs in chunks (memory): the result does not depend on it."""
    import perception.consistency.pairs as pairs

    odom, scans = _room_scans(30, rng, noise=0.02)
    poses = odom.copy()
    poses[15:, 1] += 0.3  # the map breaks half-way; odometry (the noise estimate) does not
    cfg = ConsistencyConfig(max_range_m=8.0)
    whole = check_consistency(poses, scans, odom, cfg)
    monkeypatch.setattr(pairs, "_SWEEP_PAIRS", 7)
    chunked = check_consistency(poses, scans, odom, cfg)
    assert whole.pairs_tested > 100 and whole.pairs_failed > 10
    assert (chunked.pairs_tested, chunked.pairs_failed) == (whole.pairs_tested, whole.pairs_failed)
    assert chunked.inconsistent_scans == whole.inconsistent_scans
    assert np.array_equal(chunked.failed_pairs, whole.failed_pairs)


def test_levels_are_tested_apart_by_their_heights() -> None:
    """Scans of a gallery above a corridor overlap in plan view; their walls differ. Tested
    as one map they are inconsistent; with their heights each level is tested on its own
    (homing paper III-B, per level) and both are consistent."""
    from perception.config import ConsistencyConfig
    from perception.consistency import check_consistency
    from perception.geometry import Pose2
    from tests.perception.synthetic_world import make_scan, ring_route, ring_world

    rng = np.random.default_rng(5)
    route = ring_route(0.25, laps=1.0)
    lower = ring_world()
    upper = lower.copy()
    upper[:, [1, 3]] += 0.6  # the level above: the same ring, its walls 0.6 m further north
    far = [Pose2(p.x + 100.0, p.y, p.theta) for p in route[:30]]  # the way up, elsewhere
    poses = route + far + route
    scans = (
        [make_scan(lower, p, rng, max_range=4.5) for p in route]
        + [make_scan(lower, Pose2(p.x - 100.0, p.y, p.theta), rng, max_range=4.5) for p in far]
        + [make_scan(upper, p, rng, max_range=4.5) for p in route]
    )
    P = np.array([[p.x, p.y, p.theta] for p in poses])
    cfg = ConsistencyConfig()
    together = check_consistency(P, scans, P, cfg)
    assert not together.consistent
    n = len(route)
    heights = np.r_[np.zeros(n), np.linspace(0.0, 1.3, len(far)), np.full(n, 1.3)]
    apart = check_consistency(P, scans, P, cfg, heights_m=heights)
    assert apart.consistent and apart.pairs_tested > 0

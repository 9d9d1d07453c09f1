"""The numba distance transform equals scipy's exactly; frontier kernels equal the full
Dijkstra field (reachability and distances)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from perception.grid import GridMap
from planning import _frontier_kernel as fkernel
from planning._edt import (
    candidates_within,
    distance_cells,
    edt_sq_with_columns,
    nearest_candidates,
    nearest_feature,
)
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.frontiers import distance_field, find_frontiers, reachable_mask, score_frontiers


@pytest.mark.parametrize(
    ("shape", "p"),
    [((1, 1), 1.0), ((1, 9), 0.3), ((9, 1), 0.3), ((60, 90), 0.01), ((200, 150), 0.001)],
)
def test_distance_transform_matches_scipy_bit_for_bit(shape: tuple[int, int], p: float) -> None:
    rng = np.random.default_rng(3)
    feature = rng.random(shape) < p
    feature.flat[0] = True
    ref = ndimage.distance_transform_edt(~feature)
    assert np.array_equal(distance_cells(feature), ref)
    d, rows, cols = nearest_feature(feature)
    assert np.array_equal(d, ref)
    assert feature[rows, cols].all()  # the reported nearest cells are features ...
    r, c = np.indices(shape)
    assert np.array_equal(np.sqrt((rows - r) ** 2 + (cols - c) ** 2), ref)  # ... that far


def _rooms() -> GridMap:
    data = np.zeros((60, 120), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    data[:, 58:62] = 100
    data[20:40, 58:62] = 0
    data[1:-1, 80:-1] = -1
    data[5:15, 20:30] = 100
    return GridMap(data, 0.05)


def test_reachability_and_early_exit_distances_equal_the_full_field() -> None:
    grid = _rooms()
    cm = Costmap.from_grid(grid, 0.2, PlanningConfig())
    full = distance_field(cm, (1.0, 1.5))
    assert np.array_equal(reachable_mask(cm, (1.0, 1.5)), np.isfinite(full))
    scored = find_frontiers(grid, cm, (1.0, 1.5), PlanningConfig(frontier_min_size_m=0.3))
    assert scored and all(f.reachable for f in scored)
    for f in scored:
        assert f.goal_cell is not None
        assert f.distance_m == full[f.goal_cell]  # bit-identical, not approximately
    # scoring from a precomputed field gives the same numbers
    again = find_frontiers(grid, cm, (1.0, 1.5), PlanningConfig(frontier_min_size_m=0.3), full)
    assert [f.cost for f in again] == [f.cost for f in scored]
    score_frontiers(again, cm, (1.0, 1.5))  # already scored: nothing to do
    assert [f.cost for f in again] == [f.cost for f in scored]


@pytest.mark.parametrize("radius", [0.5, 1.0, 2.5, 7.0, 500.0])
def test_candidates_within_radius_equal_the_full_transform_inside_it(radius: float) -> None:
    """The cells candidates_within keeps, their nearest feature (read back through a label
    per cell) and clearance flag are the full transform's, selected inside the radius."""
    rng = np.random.default_rng(11)
    shape = (70, 110)
    feature = rng.random(shape) < 0.01
    feature[0, 0] = True
    d, rows, cols = nearest_feature(feature)
    allowed = rng.random(shape) < 0.7
    cell_id = np.arange(shape[0] * shape[1], dtype=np.int64).reshape(shape)
    clearance = rng.random(shape)
    rc, nearest, clear = candidates_within(feature, radius, allowed, cell_id, clearance, 0.4)
    cand = allowed & (d * 1.0 <= radius)
    assert np.array_equal(rc, np.argwhere(cand))
    assert np.array_equal(nearest // shape[1], rows[cand])
    assert np.array_equal(nearest % shape[1], cols[cand])
    assert np.array_equal(clear, clearance[cand] >= 0.4)
    labels = rng.integers(1, 9, shape).astype(np.int32)  # ndimage.label's dtype
    _, lab, _ = candidates_within(feature, radius, allowed, labels, clearance, 0.4)
    assert lab.dtype == np.int32 and np.array_equal(lab, labels[rows[cand], cols[cand]])


@pytest.mark.parametrize(("radius", "seed"), [(1.0, 0), (2.5, 1), (7.0, 2), (30.0, 3)])
def test_nearest_candidates_choose_what_all_candidates_choose(radius: float, seed: int) -> None:
    """Per label, the candidate nearest in metres to the label's target cell centre (clear
    ones first, first of equals in row-major order) is the same whether chosen from all
    candidates or from nearest_candidates' reduced set, which holds exactly the ties of
    the least cell distance (cells and label of each as candidates_within gives them)."""
    rng = np.random.default_rng(seed)
    shape = (90, 130)
    feature = rng.random(shape) < 0.004
    feature[45, 60] = True
    labels, n = ndimage.label(feature, structure=np.ones((3, 3), dtype=bool))
    allowed = rng.random(shape) < 0.8
    clearance = rng.random(shape)
    target = np.full((n + 1, 2), -1, dtype=np.int64)
    cells = np.argwhere(feature)
    for lab in range(1, n + 1):
        if lab % 4:  # every fourth label dropped
            own = cells[labels[feature] == lab]
            target[lab] = own[rng.integers(len(own))]
    grid = GridMap(np.zeros(shape, dtype=np.int8), 0.05, (-3.2, 1.7))
    rc_all, lab_all, clear_all = candidates_within(feature, radius, allowed, labels, clearance, 0.4)
    rc, lab_red, clear = nearest_candidates(
        feature, radius, allowed, labels, clearance, 0.4, target
    )

    def choose(rc: np.ndarray, lab: np.ndarray, ok: np.ndarray, label: int):  # type: ignore[no-untyped-def]
        sel = np.flatnonzero(lab == label)
        if sel.size and ok[sel].any():
            sel = sel[ok[sel]]
        if not sel.size:
            return None
        pts = grid.cell_to_world(rc[sel])
        mid = grid.cell_to_world(target[label][None])[0]
        return tuple(rc[sel][int(np.argmin(np.hypot(*(pts - mid).T)))])

    chosen = 0
    for label in range(1, n + 1):
        if target[label, 0] < 0:
            assert not (lab_red == label).any()
            continue
        want = choose(rc_all, lab_all, clear_all, label)
        assert choose(rc, lab_red, clear, label) == want
        chosen += want is not None
        # the reduced set: every tie of the least squared cell distance, no other cell
        sel = np.flatnonzero(lab_all == label)
        if sel.size and clear_all[sel].any():
            sel = sel[clear_all[sel]]
        d2 = ((rc_all[sel] - target[label]) ** 2).sum(axis=1)
        ties = rc_all[sel][d2 == d2.min()] if sel.size else np.empty((0, 2), dtype=np.int64)
        assert np.array_equal(rc[lab_red == label], ties)
    assert chosen > 5


@pytest.mark.parametrize("p", [0.45, 0.6])
def test_large_components_equal_the_bincount_lookup(p: float) -> None:
    """The pockets kept by size (and the one at [0, 0]) equal the numpy expression on
    scipy's labels (4-connected)."""
    rng = np.random.default_rng(5)
    unk = rng.random((120, 170)) < p
    unk[0, :] = unk[-1, :] = unk[:, 0] = unk[:, -1] = True  # the padded outside
    labels, _ = ndimage.label(unk)
    sizes = np.bincount(labels.ravel())
    for min_cells in (0.0, 3.0, 7.5, 40.0, float(sizes[1:].max())):
        big = sizes >= min_cells
        big[0] = False
        big[labels[0, 0]] = True
        got = fkernel.large_open_components(unk, min_cells)
        assert np.array_equal(got, big[labels])
        assert 0 < got.sum() < unk.sum() or min_cells == 0.0


@pytest.mark.parametrize("p", [0.0, 0.02, 0.3, 0.6, 1.0])
def test_frontier_labels_equal_scipys(p: float) -> None:
    """label_cells: scipy's 8-connected labels (the same numbers), argwhere and the
    labels of the mask's cells, on sparse to full masks with borders and a thin diagonal."""
    rng = np.random.default_rng(7)
    mask = rng.random((90, 130)) < p
    mask[5:60, 5:60] |= np.eye(55, dtype=bool)  # one component through corners only
    mask[:, -1] |= p > 0.5
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    got, got_n, cells, cell_label = fkernel.label_cells(mask)
    assert got_n == n and got.dtype == labels.dtype
    assert np.array_equal(got, labels)
    assert np.array_equal(cells, np.argwhere(mask))
    assert np.array_equal(cell_label, labels[mask])


def test_clearance_probe_equals_the_costmaps_clearance_everywhere() -> None:
    """ClearanceProbe (a local search from one cell) gives Costmap.clearance_xy's value bit
    for bit: at every cell, in unknown cells, at the map's edges and corners, outside the
    map, at NaN, and on a map without obstacles (inf)."""
    from perception.grid import GridMap
    from planning.costmap import ClearanceProbe, Costmap

    rng = np.random.default_rng(7)
    for trial in range(6):
        h, w = int(rng.integers(1, 40)), int(rng.integers(1, 40))
        data = rng.choice(np.array([-1, 0, 100, 60, 20], dtype=np.int8), size=(h, w))
        if trial == 0:
            data[data >= 50] = 0  # no obstacle: inf everywhere
        elif trial == 1:
            data[:] = 0
            data[h - 1, w - 1] = 100  # one obstacle in a corner: far cells search the grid
        else:  # sparse obstacles among free, unknown and low-occupancy cells
            data = np.where(data >= 50, np.int8(0), data)
            data[rng.random((h, w)) < 0.05 * trial] = 100
        grid = GridMap(data, 0.05, (-0.3, 0.7))
        cm = Costmap.from_grid(grid, 0.25)
        probe = ClearanceProbe.from_grid(grid, 0.25)
        rr, cc = np.mgrid[-1 : h + 1, -1 : w + 1]
        pts = grid.cell_to_world(np.column_stack([rr.ravel(), cc.ravel()]))
        # anywhere in cells (a robot moving within one: the probe's last answer), on
        # cell edges, one cell beyond the map
        lo = np.asarray(grid.origin_xy) - 0.05
        anywhere = lo + rng.random((300, 2)) * (np.array([w, h]) * 0.05 + 0.1)
        edges = grid.cell_to_world(np.column_stack([rr.ravel(), cc.ravel()])[::7]) - 0.025
        pts = np.vstack(
            [pts, [[np.nan, 0.8]], [[0.0, np.inf]], anywhere, np.repeat(anywhere[:5], 3, 0), edges]
        )
        with np.errstate(invalid="ignore"):  # the NaN point's cell is garbage (unused)
            want = cm.clearance_xy(pts)
            got = np.array([probe.clearance_xy(p) for p in pts])
            tuples = np.array([probe.clearance_xy((float(x), float(y))) for x, y in pts])
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(tuples, want)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_repaired_transform_equals_the_full_one(seed: int) -> None:
    # a map growing by its edges while obstacles appear and vanish in patches (a keyframe's
    # view): the repaired squared distances and column pass are the full transform's, and
    # a transform repaired from a repaired one still is
    rng = np.random.default_rng(seed)
    feature = rng.random((40, 50)) < 0.02
    feature[0, 0] = True
    sq, col = edt_sq_with_columns(feature)
    for step in range(12):
        top, left = (int(rng.integers(0, 4)), int(rng.integers(0, 4))) if step % 3 else (0, 0)
        h, w = feature.shape
        grown = np.zeros(
            (h + top + int(rng.integers(0, 3)), w + left + int(rng.integers(0, 3))), bool
        )
        grown[top : top + h, left : left + w] = feature
        r, c = int(rng.integers(0, grown.shape[0] - 8)), int(rng.integers(0, grown.shape[1] - 8))
        grown[r : r + 8, c : c + 8] = rng.random((8, 8)) < 0.3
        if step == 5:
            grown[:] = False  # every obstacle gone but one far away
            grown[-1, -1] = True
        sq, col = edt_sq_with_columns(grown, (feature, sq, col), (top, left))
        full_sq, full_col = edt_sq_with_columns(grown)
        assert np.array_equal(sq, full_sq)
        assert np.array_equal(col, full_col)
        assert np.array_equal(np.sqrt(sq), ndimage.distance_transform_edt(~grown))
        feature = grown
    with pytest.raises(ValueError, match="not inside"):
        edt_sq_with_columns(feature[:-1], (feature, sq, col), (0, 0))


def test_costmap_from_a_previous_one_equals_a_fresh_one() -> None:
    cfg = PlanningConfig()
    grid = _rooms()
    first = Costmap.from_grid(grid, 0.2, cfg)
    data = np.full((70, 125), -1, dtype=np.int8)  # grown by 10 rows below, 5 columns left
    data[10:, 5:] = grid.data
    data[30:34, 40:44] = 100  # a crate appears
    data[10 + 5 : 10 + 15, 5 + 20 : 5 + 30] = 0  # the box is gone
    res = grid.resolution_m
    moved = GridMap(data, res, (grid.origin_xy[0] - 5 * res, grid.origin_xy[1] - 10 * res))
    repaired = Costmap.from_grid(moved, 0.2, cfg, previous=first)
    fresh = Costmap.from_grid(moved, 0.2, cfg)
    for name in ("obstacle", "distance_m", "traversable", "cost"):
        assert np.array_equal(getattr(repaired, name), getattr(fresh, name)), name
    # a previous costmap of other cells (half a cell off) is not used, and changes nothing
    off = GridMap(data, res, (moved.origin_xy[0] + res / 2, moved.origin_xy[1]))
    assert np.array_equal(
        Costmap.from_grid(off, 0.2, cfg, previous=first).distance_m,
        Costmap.from_grid(off, 0.2, cfg).distance_m,
    )


def test_padded_cost_written_with_the_costmap_equals_the_padding_of_its_cost() -> None:
    from dataclasses import replace

    cm = Costmap.from_grid(_rooms(), 0.2, PlanningConfig())
    assert cm._padded_cost is not None  # the common path writes it in its pass
    lazy = replace(cm, _padded_cost=None).padded_cost()
    assert lazy.dtype == cm.padded_cost().dtype == np.float32
    assert np.array_equal(cm.padded_cost(), lazy)
    assert np.isinf(lazy[[0, -1], :]).all() and np.isinf(lazy[:, [0, -1]]).all()


@pytest.mark.parametrize("seed", [3, 4, 5, 6])
def test_repair_where_obstacles_only_appear_equals_the_full_transform(seed: int) -> None:
    # rows whose column pass only fell (obstacles added, none removed: a keyframe's new
    # walls) are updated under the old row, not recomputed (planning._edt._lower_row):
    # the same squared distances as the full transform, in open space (a lone obstacle's
    # parabola wins far along the row) and next to walls, chained over many steps
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(20, 70)), int(rng.integers(20, 90))
    feature = np.zeros((h, w), bool)
    feature[int(rng.integers(0, h)), int(rng.integers(0, w))] = True
    sq, col = edt_sq_with_columns(feature)
    for step in range(25):
        grown = feature.copy()
        k = int(rng.integers(1, 6))
        grown[rng.integers(0, h, k), rng.integers(0, w, k)] = True  # a few new obstacles
        if step % 4 == 3:  # a short wall
            r, c = int(rng.integers(0, h)), int(rng.integers(0, w - 5))
            grown[r, c : c + 5] = True
        if step % 7 == 6:  # now and then one vanishes too (a raised row: recomputed)
            on = np.argwhere(grown)
            if len(on) > 1:
                grown[tuple(on[int(rng.integers(0, len(on)))])] = False
        sq, col = edt_sq_with_columns(grown, (feature, sq, col), (0, 0))
        full_sq, full_col = edt_sq_with_columns(grown)
        assert np.array_equal(sq, full_sq)
        assert np.array_equal(col, full_col)
        feature = grown


def test_lower_row_is_the_minimum_with_the_new_parabola() -> None:
    """_lower_row: ``min(row, (q - c)^2 + fc)`` exactly, on rows that are lower envelopes
    of random parabolas (where the new one wins on one side of c only, both, or nowhere)."""
    from planning._edt import _lower_row

    rng = np.random.default_rng(11)
    for _ in range(500):
        w = int(rng.integers(1, 60))
        q = np.arange(w, dtype=np.float64)
        sites = rng.integers(0, w, int(rng.integers(1, 5)))
        heights = rng.integers(0, 400, sites.size).astype(np.float64)
        row = np.min((q[None, :] - sites[:, None]) ** 2 + heights[:, None], axis=0)
        c = int(rng.integers(0, w))
        fc = float(rng.integers(0, 400))
        want = np.minimum(row, (q - c) ** 2 + fc)
        got = row.copy()
        _lower_row(got, c, fc)
        assert np.array_equal(got, want)

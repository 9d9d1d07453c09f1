"""The band-only OctoMap's dense voxels (`perception.octomap3d.BandVoxels`) against OctoMap.

OctoMap 1.10's ``insertPointCloud`` (through pyoctomap) is the oracle: after the same
insertions every leaf it holds has the same float32 log-odds in the block, and the block
holds no other voxel.
"""

from __future__ import annotations

import numpy as np
import pytest

from perception.geometry import Pose2
from perception.octomap3d import _KEY_OFFSET, BandVoxels, OctoMap3D

pyoctomap = pytest.importorskip("pyoctomap")

PARAMS = (0.7, 0.4, 0.12, 0.97)  # prob_hit, prob_miss, clamp_min, clamp_max


def _tree(res: float) -> object:
    t = pyoctomap.OcTree(res)
    t.setProbHit(PARAMS[0])
    t.setProbMiss(PARAMS[1])
    t.setClampingThresMin(PARAMS[2])
    t.setClampingThresMax(PARAMS[3])
    return t


def _leaves(tree: object, res: float) -> dict[tuple[int, int, int], np.float32]:
    out = {}
    for it in tree.begin_leafs():  # type: ignore[attr-defined]
        c = np.asarray(it.getCoordinate(), dtype=np.float64)
        key = tuple(int(v) for v in np.floor(c / res).astype(np.int64) + _KEY_OFFSET)
        out[key] = np.float32(tree.search(c).getLogOdds())  # type: ignore[attr-defined]
    return out


def _cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    """Points around a sensor at the origin: walls, floor, clutter, some beyond range and
    some on voxel borders exactly (multiples of the resolution)."""
    ang = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(0.2, 6.0, n)
    z = rng.uniform(-0.1, 0.7, n)
    pts = np.column_stack([r * np.cos(ang), r * np.sin(ang), z])
    pts[: n // 10] = np.round(pts[: n // 10] / 0.1) * 0.1
    # a wall seen in every frame: its voxels reach the upper clamp
    wall = np.array([[3.0, y, z] for y in np.arange(-1.0, 1.0, 0.05) for z in (0.15, 0.35)])
    return np.vstack([pts, wall])


@pytest.mark.parametrize("res", [0.1, 0.05])
def test_band_voxels_equal_octomaps_leaves(res: float) -> None:
    rng = np.random.default_rng(11)
    tree = _tree(res)
    band = BandVoxels(res, *PARAMS)
    max_range = 4.5 + res
    for k in range(12):  # a moving sensor, the same places seen again (clamps reached)
        origin = np.array([0.3 * (k % 4), -0.2 * (k % 3), 0.4])
        pts = _cloud(rng, 1500) + np.array([0.0, origin[1], 0.0])
        if k == 5:
            pts = pts[:0]  # an empty cloud changes nothing
        tree.insertPointCloud(pts, origin, max_range=max_range, lazy_eval=True)
        band.insert(pts, origin, max_range)
    want = _leaves(tree, res)
    keys, values = band.known()
    got = {tuple(int(v) for v in key): val for key, val in zip(keys, values, strict=True)}
    assert len(want) > 5000
    assert got.keys() == want.keys()
    assert all(got[k] == want[k] for k in want)  # float32, bit for bit
    assert values.max() == np.float32(np.log(0.97 / 0.03))  # clamped at the top
    # labels as pyoctomap's getLabels reads them, unknown voxels included
    probe = rng.uniform([-5, -5, -0.3], [5, 5, 0.9], (4000, 3))
    np.testing.assert_array_equal(band.labels(probe), tree.getLabels(probe))


def test_unlimited_range_and_a_point_in_the_origins_voxel() -> None:
    tree = _tree(0.1)
    band = BandVoxels(0.1, *PARAMS)
    origin = np.array([0.05, 0.05, 0.45])
    pts = np.array([[0.06, 0.04, 0.41], [9.0, 0.3, 0.2], [-3.0, -7.5, 0.0]])
    tree.insertPointCloud(pts, origin, max_range=-1.0, lazy_eval=True)
    band.insert(pts, origin, -1.0)
    keys, values = band.known()
    want = _leaves(tree, 0.1)
    got = {tuple(k): v for k, v in zip(keys.tolist(), values, strict=True)}
    assert got == want
    # the point in the origin's own voxel only hits it (no ray)
    assert band.labels(origin[None])[0] == 1


def test_band_only_map_gives_its_tree_and_memory() -> None:
    om = OctoMap3D(resolution_m=0.1, band_only=True)
    wall = np.array([[2.0, y, z] for y in np.arange(-0.5, 0.5, 0.02) for z in (0.2, 0.3)])
    om.insert_cloud(Pose2(), wall, 0.4)
    assert om.obstacle_cells_xy().shape[0] > 0
    tree = om.tree
    assert om.is_occupied(np.array([[2.05, 0.0, 0.25]]))[0] == 1
    np.testing.assert_array_equal(
        tree.getLabels(np.array([[2.05, 0.0, 0.25], [1.05, 0.0, 0.35], [9.0, 9.0, 0.3]])),
        [1, 0, -1],
    )
    assert om.memory_bytes() > 0


def test_a_block_that_would_outgrow_its_bound_hands_over_to_octomaps_tree(caplog) -> None:
    """A robot driving 40 m down a gallery: with a 0.05 MB bound the block cannot hold it and
    the map continues in OctoMap's tree; the band, its projection and every voxel are the
    unbounded block's."""
    rng = np.random.default_rng(5)
    maps = {
        mb: OctoMap3D(resolution_m=0.1, band_only=True, band_block_max_mb=mb) for mb in (None, 0.05)
    }
    for x in np.arange(0.0, 40.0, 1.0):
        walls = np.array(
            [[dx, side, z] for dx in np.arange(0.0, 3.0, 0.05) for side in (-0.9, 0.9)
             for z in (0.15, 0.3, 0.45)]
        )  # fmt: skip
        cloud = walls + rng.normal(0, 0.01, walls.shape)
        for om in maps.values():
            om.insert_cloud(Pose2(x, 0.0, 0.0), cloud, 0.4)
    free, bounded = maps[None], maps[0.05]
    assert free._voxels is not None and bounded._voxels is None  # handed over on the way
    assert "sparse tree" in caplog.text
    np.testing.assert_array_equal(free.obstacle_cells_xy(), bounded.obstacle_cells_xy())
    keys, values = free._voxels.known()
    want = {tuple(int(v) for v in k): v for k, v in zip(keys, values, strict=True)}
    assert _leaves(bounded.tree, 0.1) == want
    assert bounded.memory_bytes() < free.memory_bytes()

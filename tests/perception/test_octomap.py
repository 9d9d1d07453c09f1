"""3D OctoMap: floor removal by normals, log-odds clamping, height-band projection (depth III-A/B)."""

from __future__ import annotations

import numpy as np
import pytest

from perception.geometry import Pose2
from perception.grid import GridMap
from perception.octomap3d import OctoMap3D, remove_floor


def _grid_pts(x0, x1, y0, y1, z0, z1, step=0.02) -> np.ndarray:
    xs = np.arange(x0, x1 + 1e-9, step) if x1 > x0 else np.array([x0])
    ys = np.arange(y0, y1 + 1e-9, step) if y1 > y0 else np.array([y0])
    zs = np.arange(z0, z1 + 1e-9, step) if z1 > z0 else np.array([z0])
    X, Y, Z = np.meshgrid(xs, ys, zs, indexing="ij")
    return np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])


def _floor() -> np.ndarray:
    return _grid_pts(0.5, 4.0, -1.0, 1.0, 0.0, 0.0, step=0.04)


def _underpass_and_low_beam() -> np.ndarray:
    # a slab at 0.8-1.0 m (robot height 0.5 m fits below) and a low beam at 0.2-0.4 m;
    # each as its camera-facing side and bottom face
    slab = np.vstack([_grid_pts(2.0, 2.0, -1, 1, 0.8, 1.0), _grid_pts(2.0, 2.3, -1, 1, 0.8, 0.8)])
    beam = np.vstack([_grid_pts(3.0, 3.0, -1, 1, 0.2, 0.4), _grid_pts(3.0, 3.3, -1, 1, 0.2, 0.2)])
    return np.vstack([_floor(), slab, beam])


def _occupied(g: GridMap, x: float, y: float, tol_cells: int = 1) -> bool:
    rc = g.world_to_cell(np.array([[x, y]]))[0]
    r0, c0 = max(rc[0] - tol_cells, 0), max(rc[1] - tol_cells, 0)
    return bool((g.data[r0 : rc[0] + tol_cells + 1, c0 : rc[1] + tol_cells + 1] == 100).any())


def test_floor_points_are_removed_by_normal() -> None:
    wall = _grid_pts(3.0, 3.0, -1, 1, 0.0, 1.0, step=0.04)
    pts = np.vstack([_floor(), wall])
    kept = remove_floor(pts, normal_min_z=0.85, floor_height_max_m=0.08, radius_m=0.15)
    assert np.all(kept[:, 0] > 2.9)  # only the wall remains
    assert kept.shape[0] > 0.9 * wall.shape[0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_normals_are_open3ds(seed: int) -> None:
    # the compiled neighbourhoods and plane fit against Open3D's estimate_normals: a noisy
    # floor, a wall's foot, a corner, scattered points and a few isolated ones (< 3
    # neighbours: Open3D's (0, 0, 1)); |n_z| to 1e-6 where the plane is well defined
    import open3d as o3d

    from perception.octomap3d import normals_abs_z

    rng = np.random.default_rng(seed)
    floor = _grid_pts(0.0, 2.0, -1.0, 1.0, 0.0, 0.0, step=0.1) + rng.normal(0, 0.005, (441, 3))
    wall = _grid_pts(2.3, 2.3, -1.0, 1.0, 0.0, 0.1, step=0.05)
    scattered = rng.uniform([-1.0, -2.0, -0.1], [0.0, -1.0, 0.1], (200, 3))
    lonely = np.array([[5.0, 5.0, 0.0], [5.05, 5.0, 0.0], [-4.0, 3.0, 0.05]])
    pts = np.vstack([floor, wall, scattered, lonely])
    for radius, max_nn in ((0.25, 16), (0.15, 5), (0.4, 30)):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
        ref = np.abs(np.asarray(pc.normals)[:, 2])
        got = normals_abs_z(pts, radius, max_nn)
        planar = slice(0, len(floor) + len(wall))
        np.testing.assert_allclose(got[planar], ref[planar], atol=1e-6)
        np.testing.assert_array_equal(got[-3:], ref[-3:])  # isolated: (0, 0, 1)
        np.testing.assert_array_equal(got >= 0.85, ref >= 0.85)


def test_underpass_is_free_and_low_beam_is_an_obstacle() -> None:
    om = OctoMap3D(resolution_m=0.1, z_min_m=0.08, z_max_m=0.5, max_range_m=4.5)
    cloud = _underpass_and_low_beam()
    om.insert_cloud(Pose2(), cloud, sensor_height_m=0.4)
    g = om.project(resolution_m=0.05)
    assert _occupied(g, 3.05, 0.0)  # the low beam blocks the robot
    assert _occupied(g, 3.05, 0.9)
    assert not _occupied(g, 2.1, 0.0, tol_cells=0)  # the robot fits under the slab
    xy = om.obstacle_cells_xy()
    assert np.all((xy[:, 0] > 2.9) & (xy[:, 0] < 3.4))
    # the 3D map itself knows the slab: occupied voxel at its face
    assert om.is_occupied(np.array([[2.05, 0.0, 0.9]]))[0] == 1


def test_overlay_marks_obstacles_in_the_2d_grid() -> None:
    om = OctoMap3D(resolution_m=0.1)
    om.insert_cloud(Pose2(1.0, 0.0, 0.0), _underpass_and_low_beam(), 0.4)
    base = GridMap(np.zeros((100, 140), dtype=np.int8), 0.05, (0.0, -2.5))
    g = om.overlay(base)
    assert _occupied(g, 4.05, 0.0) and not _occupied(g, 3.1, 0.0, tol_cells=0)


def test_overlay_keeps_a_wall_where_the_fine_map_sees_it() -> None:
    # a wall face exactly on a voxel boundary (x = 2.0): noisy points on both sides of it
    # occupy the voxel column [1.9, 2.0] too; where the fine (lidar) map sees the wall and
    # the free space in front of it, the wall stays where the fine map puts it
    rng = np.random.default_rng(1)
    wall = _grid_pts(2.0, 2.0, -1.0, 1.0, 0.1, 0.45, step=0.01)
    wall[:, 0] += rng.normal(0.0, 0.004, len(wall))
    om = OctoMap3D(resolution_m=0.1)
    om.insert_cloud(Pose2(), wall, 0.4)
    assert np.any(np.isclose(om.obstacle_cells_xy()[:, 0], 1.95))  # the straddling column
    data = np.zeros((60, 60), dtype=np.int8)  # 3 x 3 m at 5 cm, origin (0, -1.5)
    data[:, 40:] = 100  # the lidar's wall at x >= 2.0
    g = om.overlay(GridMap(data, 0.05, (0.0, -1.5)))
    assert not _occupied(g, 1.925, 0.0, tol_cells=0) and not _occupied(g, 1.975, 0.5, tol_cells=0)
    assert _occupied(g, 2.025, 0.0, tol_cells=0)
    # without the fine map's wall (it cannot see this obstacle) the column counts whole
    g2 = om.overlay(GridMap(np.zeros((60, 60), dtype=np.int8), 0.05, (0.0, -1.5)))
    assert _occupied(g2, 1.925, 0.0, tol_cells=0) and _occupied(g2, 1.975, 0.5, tol_cells=0)


def test_log_odds_are_clamped() -> None:
    om = OctoMap3D(resolution_m=0.1, prob_hit=0.7, clamp_max=0.97)
    wall = _grid_pts(2.0, 2.0, -0.5, 0.5, 0.1, 0.4, step=0.02)
    for _ in range(25):
        om.insert_cloud(Pose2(), wall, 0.4)
    node = om.tree.search(np.array([2.05, 0.0, 0.25]))
    assert node is not None
    assert node.getOccupancy() == pytest.approx(0.97, abs=1e-3)


def test_ray_clears_a_removed_obstacle() -> None:
    om = OctoMap3D(resolution_m=0.1)
    box = _grid_pts(2.0, 2.0, -0.3, 0.3, 0.25, 0.45, step=0.02)
    om.insert_cloud(Pose2(), box, 0.4)
    assert om.obstacle_cells_xy().shape[0] > 0
    wall = _grid_pts(4.0, 4.0, -0.5, 0.5, 0.1, 0.45, step=0.02)
    for _ in range(10):  # the box is gone: beams pass to a wall behind it
        om.insert_cloud(Pose2(), wall, 0.4)
    xy = om.obstacle_cells_xy()
    assert np.all(xy[:, 0] > 3.9)


def test_band_only_keeps_the_full_maps_band() -> None:
    # rays to points above the band end one voxel layer above it: the band's voxels (hits
    # and the clearing of earlier hits), hence the projection, are the full map's; a
    # moving robot and a cloud with noise, so clearing and re-querying are exercised
    rng = np.random.default_rng(3)
    full = OctoMap3D(resolution_m=0.1, z_min_m=0.08, z_max_m=0.5, max_range_m=4.5)
    cut = OctoMap3D(resolution_m=0.1, z_min_m=0.08, z_max_m=0.5, max_range_m=4.5, band_only=True)
    assert cut.band_top_m == pytest.approx(0.65)
    wall = _grid_pts(3.0, 3.0, -1.5, 1.5, 0.0, 2.0, step=0.03)
    for k in range(6):
        cloud = np.vstack([_underpass_and_low_beam(), wall])
        cloud = cloud + rng.normal(0.0, 0.02, cloud.shape)
        T = Pose2(0.3 * k, 0.1 * k, 0.05 * k)
        n_full = full.insert_cloud(T, T.inverse().transform_points(cloud), 0.4)
        assert cut.insert_cloud(T, T.inverse().transform_points(cloud), 0.4) == n_full
        np.testing.assert_array_equal(np.unique(cut._band, axis=0), np.unique(full._band, axis=0))
    assert full.is_occupied(np.array([[3.05, 0.0, 1.55]]))[0] == 1  # the full map's wall top
    assert cut.is_occupied(np.array([[3.05, 0.0, 1.55]]))[0] == -1  # not kept


def test_a_cloud_all_beyond_range_inserts_nothing_and_keeps_the_map() -> None:
    # an open cave hall: every point the camera sees is beyond the map's range (found by
    # `ariadne run --world cave --seed 7`, which crashed on the empty remainder)
    om = OctoMap3D(resolution_m=0.1, z_min_m=0.08, z_max_m=0.5, max_range_m=4.5)
    om.insert_cloud(Pose2(), _underpass_and_low_beam(), sensor_height_m=0.4)
    before = om.obstacle_cells_xy().copy()
    far = _grid_pts(6.0, 6.0, -1, 1, 0.2, 0.4)
    assert om.insert_cloud(Pose2(), far, 0.4) == 0
    np.testing.assert_array_equal(om.obstacle_cells_xy(), before)


def _overlay_numpy(om: OctoMap3D, grid: GridMap) -> np.ndarray:
    """`OctoMap3D.overlay` as its docstring reads, in numpy (the compiled pass must agree)."""
    from scipy import ndimage

    data = grid.data.copy()
    xy = om.obstacle_cells_xy()
    step, half = grid.resolution_m, om.resolution_m / 2
    offs = np.arange(-half + step / 2, half, step)
    ox, oy = np.meshgrid(offs, offs)
    k = offs.shape[0] ** 2
    pts = (xy[:, None, :] + np.stack([ox.ravel(), oy.ravel()], axis=1)[None]).reshape(-1, 2)
    rc = grid.world_to_cell(pts)
    ok = grid.in_bounds(rc)
    reach = int(np.ceil((half + om.resolution_m) / step))
    near = ndimage.binary_dilation(grid.data >= 100, np.ones((2 * reach + 1,) * 2, dtype=bool))
    centre = grid.world_to_cell(xy)
    c_ok = grid.in_bounds(centre)
    col_near = np.zeros(len(xy), dtype=bool)
    col_near[c_ok] = near[centre[c_ok, 0], centre[c_ok, 1]]
    seen_free = np.zeros(len(pts), dtype=bool)
    seen_free[ok] = grid.data[rc[ok, 0], rc[ok, 1]] == 0
    ok &= ~(np.repeat(col_near, k) & seen_free)
    data[rc[ok, 0], rc[ok, 1]] = 100
    return data


@pytest.mark.parametrize("fine_m", [0.05, 0.1, 0.03])
def test_overlay_equals_its_definition(fine_m: float) -> None:
    rng = np.random.default_rng(5)
    om = OctoMap3D(resolution_m=0.1)
    om.insert_cloud(Pose2(0.3, -0.2, 0.4), _underpass_and_low_beam(), 0.4)
    wall = _grid_pts(2.0, 2.0, -1.0, 1.0, 0.1, 0.45, step=0.01)
    wall[:, 0] += rng.normal(0.0, 0.01, len(wall))
    om.insert_cloud(Pose2(0.0, 0.5, -0.3), wall, 0.4)
    n = round(3.0 / fine_m)
    for _ in range(5):
        data = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=(n, n), p=[0.3, 0.6, 0.1])
        grid = GridMap(data, fine_m, (float(rng.uniform(-0.5, 0.5)), -1.6))
        assert np.array_equal(om.overlay(grid).data, _overlay_numpy(om, grid))

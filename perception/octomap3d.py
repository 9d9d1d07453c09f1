"""3D occupancy map (OctoMap via ``pyoctomap``) and its projection to a 2D obstacle map.

Depth-camera paper III-A/B:

- the map is an OctoMap; each voxel's occupancy is updated in log-odds with the beam-based
  inverse sensor model (end voxel hit, voxels along the beam free; eq. 1 in log-odds form),
  with clamping thresholds so the map can change again ("bounded occupancy values");
- "we filter out points corresponding to the floor, prior to map updates. Therefore, we
  consider a point's normal from its local neighborhood": points whose normal is (nearly)
  vertical and which lie at floor height are removed (Open3D's estimate_normals, computed
  by a compiled pass);
- "only obstacles within the vertical extent of the robot are hereby projected into the 2D
  obstacle map": occupied voxels with ``z`` in ``[floor_height_max_m, robot_height_m]``
  mark their column; an underpass above the robot stays free, a low beam is an obstacle.

The projection is maintained incrementally: after each insertion the voxels hit by in-band
points, and the previously occupied in-band voxels within sensor range, are re-queried.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from perception.geometry import FloatArray, Pose2
from perception.grid import FREE, OCCUPIED, UNKNOWN, GridMap
from perception.keyframes import finite_points
from perception.voxels import voxel_means

if TYPE_CHECKING:
    from perception.config import MappingConfig

#: grid cells of the normals' neighbour search beyond which Open3D's k-d tree is used
_MAX_NORMAL_CELLS = 1 << 22


@njit(cache=True, nogil=True)
def _smallest_eigenvector_abs_z(a00, a01, a02, a11, a12, a22):  # type: ignore[no-untyped-def]
    """``|z|`` of the unit eigenvector of the symmetric 3x3 matrix's least eigenvalue, by
    the closed form Open3D's ``FastEigen3x3`` uses (Geometric Tools' robust symmetric
    solver: the matrix scaled by its largest entry, eigenvalues by the trigonometric
    formula, the eigenvector as the longest cross product of two rows of ``A - l I``);
    ``-1.0`` for the zero matrix (Open3D's zero normal)."""
    mx = max(a00, a01, a02, a11, a12, a22)
    if mx == 0.0:
        return -1.0
    a00 /= mx
    a01 /= mx
    a02 /= mx
    a11 /= mx
    a12 /= mx
    a22 /= mx
    norm = a01 * a01 + a02 * a02 + a12 * a12
    if norm <= 0.0:  # diagonal: the axis of the least entry (Open3D's order of tests)
        if a00 < a11 and a00 < a22:
            return 0.0
        if a11 < a00 and a11 < a22:
            return 0.0
        return 1.0
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + norm * 2.0) / 6.0)
    c00 = b11 * b22 - a12 * a12
    c01 = a01 * b22 - a12 * a02
    c02 = a01 * a12 - b11 * a02
    half_det = min(max((b00 * c00 - a01 * c01 + a02 * c02) / (p * p * p) * 0.5, -1.0), 1.0)
    angle = math.acos(half_det) / 3.0
    ev = q + p * math.cos(angle + 2.09439510239319549) * 2.0  # the least eigenvalue
    r0x, r0y, r0z = a00 - ev, a01, a02
    r1x, r1y, r1z = a01, a11 - ev, a12
    r2x, r2y, r2z = a02, a12, a22 - ev
    best_z = 0.0
    best = -1.0
    for ux, uy, uz, vx, vy, vz in (
        (r0x, r0y, r0z, r1x, r1y, r1z),
        (r0x, r0y, r0z, r2x, r2y, r2z),
        (r1x, r1y, r1z, r2x, r2y, r2z),
    ):
        cx = uy * vz - uz * vy
        cy = uz * vx - ux * vz
        cz = ux * vy - uy * vx
        d = cx * cx + cy * cy + cz * cz
        if d > best:
            best = d
            best_z = cz
    if best <= 0.0:
        return -1.0
    return abs(best_z) / math.sqrt(best)


@njit(cache=True, nogil=True)
def _normals_abs_z(p, radius, max_nn, max_cells):  # type: ignore[no-untyped-def]
    """``((N,) |n_z|, ok)`` of the normals Open3D's ``estimate_normals`` with
    ``KDTreeSearchParamHybrid(radius, max_nn)`` gives the (N, 3) points ``p``: the plane
    of each point's ``max_nn`` nearest neighbours within ``radius`` (itself included; its
    covariance from the cumulants, as Open3D's ``ComputeNormal``), ``1.0`` (Open3D's
    ``(0, 0, 1)``) with fewer than three. Neighbours are found in a grid of ``radius``
    cells over x, y instead of a k-d tree; ``ok`` False (nothing computed) when that grid
    would exceed ``max_cells``."""
    n = p.shape[0]
    out = np.ones(n)
    if n == 0:
        return out, True
    r2 = radius * radius
    x0 = p[:, 0].min()
    y0 = p[:, 1].min()
    w = np.int64(np.floor((p[:, 0].max() - x0) / radius)) + 1
    h = np.int64(np.floor((p[:, 1].max() - y0) / radius)) + 1
    if w * h > max_cells:
        return out, False
    cell = np.empty(n, dtype=np.int64)
    start = np.zeros(w * h + 1, dtype=np.int64)
    for i in range(n):
        k = np.int64(np.floor((p[i, 1] - y0) / radius)) * w + np.int64(
            np.floor((p[i, 0] - x0) / radius)
        )
        cell[i] = k
        start[k + 1] += 1
    for c in range(w * h):
        start[c + 1] += start[c]
    order = np.empty(n, dtype=np.int64)
    fill = start[:-1].copy()
    for i in range(n):  # a counting sort: each cell's points in input order
        order[fill[cell[i]]] = i
        fill[cell[i]] += 1
    # the max_nn nearest so far, by distance (a tie keeps the one met first)
    near_i = np.empty(max_nn, dtype=np.int64)
    near_d = np.empty(max_nn)
    for i in range(n):
        gx0 = cell[i] % w
        gy0 = cell[i] // w
        m = 0
        for gy in range(max(gy0 - 1, 0), min(gy0 + 2, h)):
            for gx in range(max(gx0 - 1, 0), min(gx0 + 2, w)):
                q0 = gy * w + gx
                for t in range(start[q0], start[q0 + 1]):
                    j = order[t]
                    ddx = p[j, 0] - p[i, 0]
                    ddy = p[j, 1] - p[i, 1]
                    ddz = p[j, 2] - p[i, 2]
                    d2 = ddx * ddx + ddy * ddy + ddz * ddz
                    if d2 > r2 or (m == max_nn and d2 >= near_d[m - 1]):
                        continue
                    q = m if m < max_nn else max_nn - 1
                    while q > 0 and near_d[q - 1] > d2:
                        near_d[q] = near_d[q - 1]
                        near_i[q] = near_i[q - 1]
                        q -= 1
                    near_d[q] = d2
                    near_i[q] = j
                    if m < max_nn:
                        m += 1
        if m < 3:
            continue
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = 0.0
        for t in range(m):
            j = near_i[t]
            x, y, z = p[j, 0], p[j, 1], p[j, 2]
            s0 += x
            s1 += y
            s2 += z
            s3 += x * x
            s4 += x * y
            s5 += x * z
            s6 += y * y
            s7 += y * z
            s8 += z * z
        s0 /= m
        s1 /= m
        s2 /= m
        s3 /= m
        s4 /= m
        s5 /= m
        s6 /= m
        s7 /= m
        s8 /= m
        nz = _smallest_eigenvector_abs_z(
            s3 - s0 * s0, s4 - s0 * s1, s5 - s0 * s2, s6 - s1 * s1, s7 - s1 * s2, s8 - s2 * s2
        )
        out[i] = 1.0 if nz < 0.0 else nz
    return out, True


def normals_abs_z(points: FloatArray, radius_m: float, max_nn: int = 16) -> FloatArray:
    """(N,) ``|n_z|`` of the (N, 3) ``points``' normals as Open3D's ``estimate_normals``
    with ``KDTreeSearchParamHybrid(radius_m, max_nn)`` estimates them (`_normals_abs_z`;
    Open3D itself for points spread over more than ``_MAX_NORMAL_CELLS`` grid cells)."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    nz, ok = _normals_abs_z(p, float(radius_m), int(max_nn), _MAX_NORMAL_CELLS)
    if ok:
        return np.asarray(nz, dtype=np.float64)
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn))
    return np.asarray(np.abs(np.asarray(pc.normals)[:, 2]), dtype=np.float64)


def remove_floor(
    points: FloatArray,
    normal_min_z: float,
    floor_height_max_m: float,
    radius_m: float,
    voxel_m: float | None = None,
    max_nn: int = 16,
) -> FloatArray:
    """Drop floor points: normal with ``|n_z| >= normal_min_z`` and ``z <= floor_height_max_m``.

    Only points at floor height can be floor, so normals (PCA of the neighbourhood: the
    ``max_nn`` nearest within the radius, as Open3D's hybrid search, compiled here) are
    estimated on those alone: the floor's come out vertical, the foot of a wall's
    horizontal (its points spread along the wall and a few cm up, not across it).

    :param points: (N, 3) base or map frame with z up (z = height above the floor), m.
    :param voxel_m: downsample to this voxel size first (faster); ``None`` = no.
    :returns: (M, 3) remaining points (downsampled if ``voxel_m``).
    """
    p = finite_points(points)
    if p.shape[0] == 0:
        return p
    if voxel_m:
        # the points Open3D's voxel_down_sample gives, in another order: what follows
        # judges each point by its neighbours, and the OctoMap update is a set of voxels
        p = voxel_means(p, voxel_m)
    low = p[:, 2] <= floor_height_max_m
    if low.sum() < 3:
        return p
    radius = max(radius_m, 2.5 * voxel_m) if voxel_m else radius_m
    # Open3D's estimate_normals (a k-d tree, its bindings) took ~1.8 ms for the ~900 low
    # points of a depth frame; the same neighbourhoods in a grid take a fraction of it
    nz = normals_abs_z(p[low], radius, max_nn)
    keep = ~low
    keep[np.flatnonzero(low)[nz < normal_min_z]] = True
    return np.asarray(p[keep], dtype=np.float64)


def unique_rows(a: np.ndarray) -> np.ndarray:
    """``np.unique(a, axis=0)`` of (N, D) integer rows (voxel indices) via one int64 key per
    row: several times faster than numpy's structured-view sort, same lexicographic order."""
    if a.shape[0] == 0:
        return a
    lo = a.min(axis=0)
    span = a.max(axis=0) - lo + 1
    key = np.zeros(a.shape[0], dtype=np.int64)
    for j in range(a.shape[1]):  # row-major key == lexicographic order of the rows
        key = key * span[j] + (a[:, j] - lo[j])
    _, first = np.unique(key, return_index=True)
    return a[first]


@njit(cache=True, nogil=True)
def _overlay_columns(data, cols, res, step, x0, y0, off_x, off_y, reach):  # type: ignore[no-untyped-def]
    """`OctoMap3D.overlay`'s marks in one pass over the band's voxels ``cols`` (M, 2) (x, y
    voxel indices; repeats only mark the same cells again): the fine cells of ``data``
    (H, W) under each column at the offsets ``(off_x, off_y)`` become occupied, except
    cells seen free where a fine obstacle lies within ``reach`` cells of the column's
    centre. The same float operations as ``obstacle_cells_xy`` / ``GridMap.world_to_cell``
    (cell of the column centre plus offset), so the same cells, bit for bit."""
    h, w = data.shape
    out = data.copy()
    # a column's centre cell is its own when columns are at least a fine cell apart: a
    # column met again (the band holds a voxel per height) has made its marks already
    dedupe = res >= step
    done = np.zeros((h, w) if dedupe else (1, 1), dtype=np.bool_)
    for i in range(cols.shape[0]):
        cx = (cols[i, 0] + 0.5) * res
        cy = (cols[i, 1] + 0.5) * res
        cr = np.int64(np.floor((cy - y0) / step))
        cc = np.int64(np.floor((cx - x0) / step))
        near = False
        if 0 <= cr < h and 0 <= cc < w:
            if dedupe:
                if done[cr, cc]:
                    continue
                done[cr, cc] = True
            for r in range(max(cr - reach, 0), min(cr + reach + 1, h)):
                for c in range(max(cc - reach, 0), min(cc + reach + 1, w)):
                    if data[r, c] >= OCCUPIED:
                        near = True
                        break
                if near:
                    break
        for k in range(off_x.shape[0]):
            fr = np.int64(np.floor((cy + off_y[k] - y0) / step))
            fc = np.int64(np.floor((cx + off_x[k] - x0) / step))
            if not (0 <= fr < h and 0 <= fc < w):
                continue
            if near and data[fr, fc] == FREE:
                continue  # the fine map's own view of that surface (see overlay)
            out[fr, fc] = OCCUPIED
    return out


class OctoMap3D:
    """An OctoMap in the map frame with a 2D projection of the robot's height band.

    :param resolution_m: voxel size.
    :param prob_hit, prob_miss: inverse sensor model, ``P(n | z_t)`` for end / passed voxels.
    :param clamp_min, clamp_max: clamping probabilities.
    :param max_range_m: beams are cut at this length.
    :param z_min_m, z_max_m: the robot's height band (obstacles projected to 2D).
    :param band_only: keep only what the band's projection reads: a ray to a point above
        the band ends in the first voxel layer wholly above it (`band_top_m`), where it
        marks a hit no projection reads. The free voxels it passes below that layer are
        the full ray's (the same line from the same origin, up to the float32 rounding of
        its end), so the band, its clearing and the projection are the full map's; the
        voxels above are not kept (the flat world's 3D map is read only through the band).
        With the cameras at 0.4 m, about two thirds of a depth frame's points lie above a
        0.5 m band, most of their beams' length above it: OctoMap's update of an office
        keyframe takes ~1.5 ms instead of ~3 ms.
    """

    def __init__(
        self,
        resolution_m: float = 0.1,
        prob_hit: float = 0.7,
        prob_miss: float = 0.4,
        clamp_min: float = 0.12,
        clamp_max: float = 0.97,
        max_range_m: float = 4.5,
        z_min_m: float = 0.08,
        z_max_m: float = 0.5,
        floor_normal_min_z: float = 0.85,
        normal_radius_m: float = 0.15,
        band_only: bool = False,
    ) -> None:
        import pyoctomap

        self.resolution_m = float(resolution_m)
        self.tree = pyoctomap.OcTree(self.resolution_m)
        self.tree.setProbHit(prob_hit)
        self.tree.setProbMiss(prob_miss)
        self.tree.setClampingThresMin(clamp_min)
        self.tree.setClampingThresMax(clamp_max)
        self.max_range_m = float(max_range_m)
        self.z_min_m, self.z_max_m = float(z_min_m), float(z_max_m)
        self.floor_normal_min_z = float(floor_normal_min_z)
        self.normal_radius_m = float(normal_radius_m)
        self.band_only = bool(band_only)
        # in-band voxels believed occupied, (M, 3) voxel indices
        self._band = np.zeros((0, 3), dtype=np.int64)
        self._dirty_inner = False
        self.clouds_inserted = 0

    @classmethod
    def from_config(cls, mapping: MappingConfig) -> OctoMap3D:
        return cls(
            mapping.octomap_resolution_m,
            mapping.octomap_prob_hit,
            mapping.octomap_prob_miss,
            mapping.octomap_clamp_min,
            mapping.octomap_clamp_max,
            mapping.octomap_max_range_m,
            mapping.floor_height_max_m,
            mapping.robot_height_m,
            mapping.floor_normal_min_z,
            mapping.normal_radius_m,
            mapping.octomap_band_only,
        )

    def _voxel(self, p: FloatArray) -> np.ndarray:
        return np.floor(p / self.resolution_m).astype(np.int64)

    def insert_cloud(
        self, T_map_base: Pose2, cloud_base: FloatArray, sensor_height_m: float = 0.4
    ) -> int:
        """Integrate one depth cloud (base frame) taken at ``T_map_base``.

        :param sensor_height_m: height of the beams' origin above the floor.
        :returns: the number of points inserted (after floor removal and downsampling).
        """
        pts = remove_floor(
            cloud_base,
            self.floor_normal_min_z,
            self.floor_height_max_m,
            self.normal_radius_m,
            voxel_m=self.resolution_m,  # one point per voxel: the map cannot hold more
        )
        r = np.hypot(pts[:, 0], pts[:, 1])
        pts = pts[r <= self.max_range_m]
        if pts.shape[0] == 0:  # all floor, or all beyond range (an open cave hall)
            return 0
        pm = np.ascontiguousarray(T_map_base.transform_points(pts))
        origin = np.array([T_map_base.x, T_map_base.y, sensor_height_m])
        if self.band_only:
            pm = self._cut_above_band(pm, origin)
        # lazy: inner nodes are refreshed in :meth:`update_inner` (leaf queries do not need them)
        self.tree.insertPointCloud(
            pm, origin, max_range=self.max_range_m + self.resolution_m, lazy_eval=True
        )
        self._dirty_inner = True
        self.clouds_inserted += 1
        self._update_projection(pm, origin)
        return int(pm.shape[0])

    @property
    def band_top_m(self) -> float:
        """Height where `band_only` cuts rays: the middle of the first voxel layer wholly
        above the band (the band's voxels are those of points in ``[z_min_m, z_max_m]``,
        so the layer of ``z_max_m`` is one of them), m."""
        return (math.floor(self.z_max_m / self.resolution_m) + 1.5) * self.resolution_m

    def _cut_above_band(self, points_map: FloatArray, origin: FloatArray) -> FloatArray:
        """(N, 3) ``points_map`` with each point above `band_top_m` moved back along its
        ray from ``origin`` to that height (the others unchanged); all unchanged when the
        origin is not below it (a ray from above passes the band on its way down)."""
        top = self.band_top_m
        if not origin[2] < top:
            return points_map
        up = points_map[:, 2] > top
        if not up.any():
            return points_map
        out = points_map.copy()
        d = points_map[up] - origin
        out[up] = origin + d * ((top - origin[2]) / d[:, 2])[:, None]
        return out

    @property
    def floor_height_max_m(self) -> float:
        return self.z_min_m

    def _update_projection(self, points_map: FloatArray, origin: FloatArray) -> None:
        res = self.resolution_m
        band = (points_map[:, 2] >= self.z_min_m) & (points_map[:, 2] <= self.z_max_m)
        cur = self._voxel(points_map[band])
        old = self._band
        # beams only pass inside the box spanned by the origin and the points: in-band voxels
        # believed occupied there are re-queried (a beam may have cleared them)
        lo = np.minimum(points_map[:, :2].min(axis=0), origin[:2]) - res
        hi = np.maximum(points_map[:, :2].max(axis=0), origin[:2]) + res
        centres_xy = (old[:, :2] + 0.5) * res
        inside = np.all((centres_xy >= lo) & (centres_xy <= hi), axis=1)
        cand = unique_rows(np.vstack([cur, old[inside]]))
        if cand.shape[0] == 0:
            return
        labels = self.tree.getLabels(np.ascontiguousarray((cand + 0.5) * res))
        self._band = np.vstack([old[~inside], cand[np.asarray(labels) == 1]])

    def update_inner(self) -> None:
        """Refresh the inner nodes after lazy insertions (before writing or pruning)."""
        if self._dirty_inner:
            self.tree.updateInnerOccupancy()
            self._dirty_inner = False

    def obstacle_cells_xy(self) -> FloatArray:
        """(M, 2) centres of the 2D columns holding an occupied in-band voxel, map frame."""
        if self._band.shape[0] == 0:
            return np.zeros((0, 2))
        cols = unique_rows(self._band[:, :2])
        return np.asarray((cols + 0.5) * self.resolution_m, dtype=np.float64)

    def project(self, resolution_m: float | None = None) -> GridMap:
        """The 2D obstacle map: 100 where an in-band voxel is occupied, else 0 (free) inside
        the obstacles' bounding box; -1 if nothing has been seen."""
        res = resolution_m or self.resolution_m
        xy = self.obstacle_cells_xy()
        if xy.shape[0] == 0:
            return GridMap(np.full((1, 1), UNKNOWN, dtype=np.int8), res, (0.0, 0.0))
        lo = np.floor(xy.min(axis=0) / res) * res - res
        cells = np.floor((xy - lo) / res).astype(np.int64)
        shape = (int(cells[:, 1].max()) + 2, int(cells[:, 0].max()) + 2)
        data = np.full(shape, FREE, dtype=np.int8)
        data[cells[:, 1], cells[:, 0]] = OCCUPIED
        return GridMap(data, res, (float(lo[0]), float(lo[1])))

    def is_occupied(self, xyz: FloatArray) -> np.ndarray:
        """(N,) int labels of the voxels at (N, 3) map points: 1 occupied, 0 free, -1 unknown."""
        labels: NDArray[Any] = self.tree.getLabels(
            np.ascontiguousarray(np.atleast_2d(xyz), dtype=np.float64)
        )
        return labels

    def overlay(self, grid: GridMap) -> GridMap:
        """``grid`` with the projected 3D obstacles marked occupied (same extent).

        A column marks every fine cell it covers (columns may be coarser than ``grid``),
        except where the fine 2D map has its own obstacle within one column of it: there
        the column is the same surface the 2D sensor sees, and the fine map's cells that it
        has observed *free* stay free. Otherwise a 0.1 m voxel straddling a wall face would
        push the wall up to a voxel into the free space (a 0.8 m door would map 0.6 m wide);
        obstacles the 2D sensor cannot see (a table top, a low beam) keep the whole column.
        """
        if self._band.shape[0] == 0:
            return GridMap(grid.data.copy(), grid.resolution_m, grid.origin_xy)
        # every fine cell covered by an obstacle column (columns may be coarser)
        step = grid.resolution_m
        half = self.resolution_m / 2
        offs = np.arange(-half + step / 2, half, step)
        ox, oy = np.meshgrid(offs, offs)
        reach = int(np.ceil((half + self.resolution_m) / step))
        data = _overlay_columns(
            np.ascontiguousarray(grid.data),
            np.ascontiguousarray(self._band[:, :2]),
            self.resolution_m,
            step,
            float(grid.origin_xy[0]),
            float(grid.origin_xy[1]),
            np.ascontiguousarray(ox.ravel()),
            np.ascontiguousarray(oy.ravel()),
            reach,
        )
        return GridMap(data, grid.resolution_m, grid.origin_xy)

    def memory_bytes(self) -> int:
        return int(self.tree.memoryUsage())

    def write(self, path: str | Path) -> None:
        """Write the tree as an OctoMap binary ``.bt`` file."""
        self.update_inner()
        self.tree.writeBinary(str(path).encode())

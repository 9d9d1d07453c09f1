"""Worlds with height: levels, floor heights, headroom, and their triangle mesh.

A flat world (`world.World` without terrain) is walls extruded from a 2D grid over a floor
at z = 0. A `Terrain` gives the same grid *levels*: each level is a set of free cells with a
floor height and a headroom (ceiling height above the floor) per cell. Levels may overlap in
plan view at different heights — a gallery on level 1 passing over a corridor of level 0 is
an underpass — and they meet where they share cells at the same floor height: a ramp is a
corridor whose cells belong to both levels and whose floor rises from one level's height to
the other's. Uneven floors are floor heights that vary from cell to cell.

Geometry (what the sensors see and the robot drives on):

- floor heights are given at cell centres; the surface is triangulated over the cell
  *corners*, each corner taking the mean of the adjacent cells (of every level) whose floor
  lies within ``seam_tolerance_m`` of the level's own cells there, so a ramp meets the deck
  it leads to without a seam; the same for ceilings;
- every column of the grid holds one vertical interval of free space per level
  ``[floor, floor + headroom]``; the mesh has the floors (facing up), the ceilings (facing
  down) and, between neighbouring columns, vertical faces wherever one column's interval is
  not open in its neighbour (rock, a slab's edge, the side of a bridge). Shared cells (a
  ramp in two levels) are meshed once.

The robot drives on one level at a time (`mission.hardware.sim.robot.SimRobot`): its
footprint is checked against that level's walls (cells not free, or with headroom below the
robot's height), and on a shared cell it may continue on the other level. Its height, roll
and pitch follow the floor under its tracks (`Terrain.attitude`).

All coordinates in the world frame, metres; cells follow `perception.grid.GridMap`
(``[row, col]``, row 0 at the lowest y).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.errors import WorldError

FloatArray = NDArray[np.float64]

#: corners of the track contact patch (forward, left) in the base frame, m: the plane fitted
#: through the floor at these points gives the robot's height, roll and pitch
TRACK_CONTACTS_M = ((0.25, 0.2), (0.25, -0.2), (-0.25, 0.2), (-0.25, -0.2))


@dataclass(eq=False)
class Level:
    """One level of a `Terrain`.

    :param name: e.g. ``"lower"``.
    :param free: (H, W) bool, cells of free space on this level.
    :param floor_m: (H, W) floor height at the cell centres (ignored outside ``free``), m.
    :param headroom_m: (H, W) ceiling minus floor (> 0 on free cells), m.
    """

    name: str
    free: NDArray[np.bool_]
    floor_m: NDArray[np.float64]
    headroom_m: NDArray[np.float64]


@dataclass(eq=False)
class Terrain:
    """Levels on one grid (module docstring).

    :param levels: at least one `Level`, all of the grid's shape.
    :param resolution_m: cell side, m.
    :param origin_xy: world coordinates of the lower-left corner of cell (0, 0), m.
    :param seam_tolerance_m: floors (ceilings) of adjacent cells closer than this are one
        continuous surface.
    :raises WorldError: shapes differ, heights not finite on free cells, headroom <= 0.
    """

    levels: list[Level]
    resolution_m: float
    origin_xy: tuple[float, float] = (0.0, 0.0)
    seam_tolerance_m: float = 0.1
    _floor_v: list[NDArray[np.float64]] = field(default_factory=list, init=False, repr=False)
    _ceil_v: list[NDArray[np.float64]] = field(default_factory=list, init=False, repr=False)
    _clearance: dict[tuple[int, float], NDArray[np.float64]] = field(
        default_factory=dict, init=False, repr=False
    )
    _mesh: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.levels:
            raise WorldError("terrain: no levels")
        shape = self.levels[0].free.shape
        for k, lv in enumerate(self.levels):
            lv.free = np.asarray(lv.free, dtype=bool)
            lv.floor_m = np.asarray(lv.floor_m, dtype=np.float64)
            lv.headroom_m = np.asarray(lv.headroom_m, dtype=np.float64)
            if lv.free.shape != shape or lv.floor_m.shape != shape or lv.headroom_m.shape != shape:
                raise WorldError(
                    f"terrain level {k} ({lv.name}): arrays must all have shape {shape}"
                )
            f, h = lv.floor_m[lv.free], lv.headroom_m[lv.free]
            if not (np.isfinite(f).all() and np.isfinite(h).all()):
                raise WorldError(f"terrain level {k} ({lv.name}): non-finite floor or headroom")
            if (h <= 0).any():
                raise WorldError(f"terrain level {k} ({lv.name}): headroom must be > 0")
            # the outermost ring is rock: the robot can never leave the grid
            lv.free[0, :] = lv.free[-1, :] = False
            lv.free[:, 0] = lv.free[:, -1] = False
        floors = self._stack("floor")
        ceilings = self._stack("ceiling")
        self._floor_v = [
            _corner_heights(floors, k, self.seam_tolerance_m) for k in range(len(self.levels))
        ]
        self._ceil_v = [
            _corner_heights(ceilings, k, self.seam_tolerance_m) for k in range(len(self.levels))
        ]

    # --- grid ---------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        h, w = self.levels[0].free.shape
        return int(h), int(w)

    def _stack(self, what: str) -> NDArray[np.float64]:
        """(L, H, W) floor or ceiling heights, NaN outside each level's free cells."""
        out = np.full((len(self.levels), *self.shape), np.nan)
        for k, lv in enumerate(self.levels):
            v = lv.floor_m if what == "floor" else lv.floor_m + lv.headroom_m
            out[k][lv.free] = v[lv.free]
        return out

    def union_free(self) -> NDArray[np.bool_]:
        """(H, W) cells free on any level (the plan view a flat consumer sees)."""
        m = np.zeros(self.shape, dtype=bool)
        for lv in self.levels:
            m |= lv.free
        return m

    def cell(self, x: float, y: float) -> tuple[int, int]:
        """``(row, col)`` of the cell holding (x, y); may lie outside the grid."""
        return (
            math.floor((y - self.origin_xy[1]) / self.resolution_m),
            math.floor((x - self.origin_xy[0]) / self.resolution_m),
        )

    def in_bounds(self, r: int, c: int) -> bool:
        h, w = self.shape
        return 0 <= r < h and 0 <= c < w

    def levels_at(self, x: float, y: float) -> list[int]:
        """Indices of the levels with a free cell at (x, y)."""
        r, c = self.cell(x, y)
        if not self.in_bounds(r, c):
            return []
        return [k for k, lv in enumerate(self.levels) if lv.free[r, c]]

    def shared(self, a: int, b: int, x: float, y: float) -> bool:
        """Levels ``a`` and ``b`` are one surface at (x, y) (a ramp both belong to)."""
        r, c = self.cell(x, y)
        if not self.in_bounds(r, c):
            return False
        la, lb = self.levels[a], self.levels[b]
        return bool(
            la.free[r, c]
            and lb.free[r, c]
            and abs(la.floor_m[r, c] - lb.floor_m[r, c]) < self.seam_tolerance_m
        )

    # --- surfaces -----------------------------------------------------------------------
    def corner_floor(self, level: int) -> NDArray[np.float64]:
        """(H + 1, W + 1) floor heights at the cell corners of ``level`` (NaN: no free cell
        of the level touches the corner)."""
        return self._floor_v[level]

    def corner_ceiling(self, level: int) -> NDArray[np.float64]:
        return self._ceil_v[level]

    def floor_at(self, level: int, x: float, y: float) -> float:
        """Height of ``level``'s floor at (x, y), m, on the meshed surface (each cell is two
        triangles split along its lower-left to upper-right diagonal); NaN off the level."""
        res = self.resolution_m
        gx = (x - self.origin_xy[0]) / res
        gy = (y - self.origin_xy[1]) / res
        c, r = math.floor(gx), math.floor(gy)
        if not self.in_bounds(r, c):
            return math.nan
        v = self._floor_v[level]
        z00, z01, z10, z11 = v[r, c], v[r, c + 1], v[r + 1, c], v[r + 1, c + 1]
        fx, fy = gx - c, gy - r
        if fx >= fy:
            return float(z00 + fx * (z01 - z00) + fy * (z11 - z01))
        return float(z00 + fy * (z10 - z00) + fx * (z11 - z10))

    def attitude(self, level: int, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """``(z, roll, pitch)`` of a robot at (x, y) heading ``yaw`` resting on ``level``.

        The plane through the floor under the four track contacts (`TRACK_CONTACTS_M`, least
        squares) sets the base frame: its origin on the plane under the robot centre, its z
        axis the plane's normal. Angles per `perception.geometry.rotation_rpy` (nose up is
        negative pitch). Contacts off the level (NaN) fall back to the centre's height.
        """
        cy, sy = math.cos(yaw), math.sin(yaw)
        zc = self.floor_at(level, x, y)
        zs = []
        for u, v in TRACK_CONTACTS_M:
            z = self.floor_at(level, x + cy * u - sy * v, y + sy * u + cy * v)
            zs.append(zc if math.isnan(z) else z)
        (ff_l, ff_r, rr_l, rr_r) = zs
        lx = TRACK_CONTACTS_M[0][0] - TRACK_CONTACTS_M[2][0]
        ly = TRACK_CONTACTS_M[0][1] - TRACK_CONTACTS_M[1][1]
        b = ((ff_l + ff_r) - (rr_l + rr_r)) / (2.0 * lx)  # dz per m forward
        cc = ((ff_l + rr_l) - (ff_r + rr_r)) / (2.0 * ly)  # dz per m to the left
        z = 0.25 * sum(zs)
        n = math.sqrt(1.0 + b * b + cc * cc)
        return z, math.asin(cc / n), -math.atan(b)

    def passable(self, level: int, robot_height_m: float) -> NDArray[np.bool_]:
        """Cells of ``level`` the robot fits in: free, headroom at least its height."""
        lv = self.levels[level]
        return np.asarray(lv.free & (lv.headroom_m >= robot_height_m))

    def clearance_m(self, level: int, robot_height_m: float) -> NDArray[np.float64]:
        """(H, W) distance from cell centres to the nearest non-passable cell edge on
        ``level``, m (cached; `world.wall_clearance_m`)."""
        key = (level, round(float(robot_height_m), 6))
        if key not in self._clearance:
            from mission.hardware.sim.world import wall_clearance_m

            walls = ~self.passable(level, robot_height_m)
            self._clearance[key] = wall_clearance_m(walls, self.resolution_m)
        return self._clearance[key]

    def under_other_level(self, level: int) -> NDArray[np.bool_]:
        """(H, W) cells of ``level`` with another level's free space above their ceiling
        (an underpass: a gallery crosses over here)."""
        lv = self.levels[level]
        ceiling = lv.floor_m + lv.headroom_m
        out = np.zeros(self.shape, dtype=bool)
        for j, other in enumerate(self.levels):
            if j != level:
                out |= other.free & (other.floor_m >= ceiling - 1e-6)
        return np.asarray(out & lv.free)

    def own_cells(self, level: int) -> NDArray[np.bool_]:
        """(H, W) cells free on ``level`` and on no other level (no overlap, no ramp)."""
        own = self.levels[level].free.copy()
        for j, other in enumerate(self.levels):
            if j != level:
                own &= ~other.free
        return np.asarray(own)

    def coverage(self, surfaces_xyz: FloatArray, tolerance_m: float = 0.2) -> list[float]:
        """Per level, the fraction of its own cells (`own_cells`) whose floor a map holds:
        a mapped floor surface (``surfaces_xyz`` (M, 3): column centre and height, world
        frame) in the cell within ``tolerance_m`` of the true floor height."""
        h, w = self.shape
        res = self.resolution_m
        p = np.asarray(surfaces_xyz, dtype=np.float64).reshape(-1, 3)
        r = np.floor((p[:, 1] - self.origin_xy[1]) / res).astype(np.int64)
        c = np.floor((p[:, 0] - self.origin_xy[0]) / res).astype(np.int64)
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        r, c, z = r[ok], c[ok], p[ok, 2]
        out = []
        for k, lv in enumerate(self.levels):
            own = self.own_cells(k)
            seen = np.zeros(self.shape, dtype=bool)
            good = own[r, c] & (np.abs(z - lv.floor_m[r, c]) <= tolerance_m)
            seen[r[good], c[good]] = True
            n = int(own.sum())
            out.append(float(seen.sum()) / n if n else 0.0)
        return out

    def slope_deg(self, level: int) -> NDArray[np.float64]:
        """(H, W) floor slope of each free cell of ``level`` (steepest of its two triangles'
        gradients), degrees; NaN elsewhere."""
        v = self._floor_v[level]
        res = self.resolution_m
        gx1 = (v[:-1, 1:] - v[:-1, :-1]) / res  # lower-right triangle
        gy1 = (v[1:, 1:] - v[:-1, 1:]) / res
        gx2 = (v[1:, 1:] - v[1:, :-1]) / res  # upper-left triangle
        gy2 = (v[1:, :-1] - v[:-1, :-1]) / res
        s = np.maximum(np.hypot(gx1, gy1), np.hypot(gx2, gy2))
        out = np.degrees(np.arctan(s))
        out[~self.levels[level].free] = np.nan
        return np.asarray(out, dtype=np.float64)

    # --- mesh ---------------------------------------------------------------------------
    def mesh(self) -> Any:
        """Cached ``open3d.t.geometry.TriangleMesh`` of floors, ceilings and walls."""
        if self._mesh is None:
            import open3d as o3d

            verts, tris = self.mesh_arrays()
            mesh = o3d.t.geometry.TriangleMesh()
            mesh.vertex.positions = o3d.core.Tensor.from_numpy(np.ascontiguousarray(verts))
            mesh.triangle.indices = o3d.core.Tensor.from_numpy(np.ascontiguousarray(tris))
            self._mesh = mesh
        return self._mesh

    def _own(self) -> list[NDArray[np.bool_]]:
        """Per level, the free cells not already meshed by an earlier level (shared cells)."""
        own = []
        tol = self.seam_tolerance_m
        for k, lv in enumerate(self.levels):
            m = lv.free.copy()
            for j in range(k):
                o = self.levels[j]
                m &= ~(o.free & (np.abs(o.floor_m - lv.floor_m) < tol))
            own.append(m)
        return own

    def mesh_arrays(self) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """Vertices (V, 3) float32 and triangles (T, 3) int32 (module docstring)."""
        res = self.resolution_m
        ox, oy = self.origin_xy
        quads: list[NDArray[np.float64]] = []  # (K, 4, 3) corners a, b, c, d: tris abc, acd
        for k, own in enumerate(self._own()):
            r, c = np.nonzero(own)
            if r.size == 0:
                continue
            x0, x1 = ox + c * res, ox + (c + 1) * res
            y0, y1 = oy + r * res, oy + (r + 1) * res
            fv, cv = self._floor_v[k], self._ceil_v[k]
            f00, f01, f10, f11 = fv[r, c], fv[r, c + 1], fv[r + 1, c], fv[r + 1, c + 1]
            c00, c01, c10, c11 = cv[r, c], cv[r, c + 1], cv[r + 1, c], cv[r + 1, c + 1]
            # floor, normal up: (00, 01, 11), (00, 11, 10)
            quads.append(
                np.stack(
                    [
                        np.column_stack([x0, y0, f00]),
                        np.column_stack([x1, y0, f01]),
                        np.column_stack([x1, y1, f11]),
                        np.column_stack([x0, y1, f10]),
                    ],
                    axis=1,
                )
            )
            # ceiling, normal down
            quads.append(
                np.stack(
                    [
                        np.column_stack([x0, y0, c00]),
                        np.column_stack([x0, y1, c10]),
                        np.column_stack([x1, y1, c11]),
                        np.column_stack([x1, y0, c01]),
                    ],
                    axis=1,
                )
            )
            quads.extend(self._walls(k, own))
        if not quads:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
        q = np.concatenate(quads, axis=0)
        verts = q.reshape(-1, 3).astype(np.float32)
        base = 4 * np.arange(q.shape[0])[:, None]
        tris = np.concatenate([base + np.array([0, 1, 2]), base + np.array([0, 2, 3])])
        tris = tris.astype(np.int32)
        return verts, tris

    def _walls(self, k: int, own: NDArray[np.bool_]) -> list[NDArray[np.float64]]:
        """Vertical faces of level ``k``'s own cells towards neighbours where its interval of
        free space is not open (rock, another level's slab, a lower ceiling)."""
        res = self.resolution_m
        ox, oy = self.origin_xy
        h, w = self.shape
        fv, cv = self._floor_v[k], self._ceil_v[k]
        out: list[NDArray[np.float64]] = []
        # direction: neighbour offset, the edge's two corners (row, col offsets), flip winding
        for (dr, dc), (a, b), flip in (
            ((0, -1), ((0, 0), (1, 0)), False),  # west edge x = x0, normal +x
            ((0, 1), ((0, 1), (1, 1)), True),  # east edge, normal -x
            ((-1, 0), ((0, 0), (0, 1)), True),  # south edge y = y0, normal +y
            ((1, 0), ((1, 0), (1, 1)), False),  # north edge, normal -y
        ):
            r, c = np.nonzero(own)
            nr, nc = r + dr, c + dc
            inb = (nr >= 0) & (nr < h) & (nc >= 0) & (nc < w)
            ra, ca_ = r + a[0], c + a[1]
            rb, cb_ = r + b[0], c + b[1]
            fa, fb = fv[ra, ca_], fv[rb, cb_]
            ta, tb = cv[ra, ca_], cv[rb, cb_]
            lo, hi = 0.5 * (fa + fb), 0.5 * (ta + tb)
            covered_any = np.zeros(r.size, dtype=bool)
            full = np.zeros(r.size, dtype=bool)
            nr_c, nc_c = np.clip(nr, 0, h - 1), np.clip(nc, 0, w - 1)
            covers: list[tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]] = []
            for j, lj in enumerate(self.levels):
                has = inb & lj.free[nr_c, nc_c]
                if not has.any():
                    continue
                jf, jc = self._floor_v[j], self._ceil_v[j]
                jlo = 0.5 * (jf[ra, ca_] + jf[rb, cb_])
                jhi = 0.5 * (jc[ra, ca_] + jc[rb, cb_])
                covered_any |= has
                full |= has & (jlo <= lo + 1e-3) & (jhi >= hi - 1e-3)
                covers.append((has, jlo, jhi))
            corner = np.stack(
                [
                    ox + ca_ * res,
                    oy + ra * res,
                    ox + cb_ * res,
                    oy + rb * res,
                ],
                axis=1,
            )
            # fully exposed: one face from floor to ceiling, following both corners
            exp = ~covered_any
            if exp.any():
                out.append(_vertical_quads(corner[exp], fa[exp], fb[exp], ta[exp], tb[exp], flip))
            partial = np.flatnonzero(covered_any & ~full)
            rows: list[tuple[int, float, float, float, float]] = []
            for i in partial.tolist():
                segs = [(float(lo[i]), float(hi[i]))]
                for has, jlo, jhi in covers:
                    if has[i]:
                        segs = _subtract(segs, float(jlo[i]), float(jhi[i]))
                for s_lo, s_hi in segs:
                    if s_hi - s_lo < 0.005:
                        continue
                    b_a = fa[i] if s_lo <= lo[i] + 1e-9 else s_lo
                    b_b = fb[i] if s_lo <= lo[i] + 1e-9 else s_lo
                    t_a = ta[i] if s_hi >= hi[i] - 1e-9 else s_hi
                    t_b = tb[i] if s_hi >= hi[i] - 1e-9 else s_hi
                    rows.append((i, b_a, b_b, t_a, t_b))
            if rows:
                idx = np.array([t[0] for t in rows])
                vals = np.array([t[1:] for t in rows], dtype=np.float64)
                out.append(
                    _vertical_quads(
                        corner[idx], vals[:, 0], vals[:, 1], vals[:, 2], vals[:, 3], flip
                    )
                )
        return out


def _subtract(segs: list[tuple[float, float]], lo: float, hi: float) -> list[tuple[float, float]]:
    """Intervals ``segs`` minus ``[lo, hi]``."""
    out = []
    for a, b in segs:
        if hi <= a or lo >= b:
            out.append((a, b))
            continue
        if lo > a:
            out.append((a, lo))
        if hi < b:
            out.append((hi, b))
    return out


def _vertical_quads(
    corner: NDArray[np.float64],
    za_lo: NDArray[np.float64],
    zb_lo: NDArray[np.float64],
    za_hi: NDArray[np.float64],
    zb_hi: NDArray[np.float64],
    flip: bool,
) -> NDArray[np.float64]:
    """(K, 4, 3) quads standing on the edges ``corner`` (K, 4: xa, ya, xb, yb)."""
    a_lo = np.column_stack([corner[:, 0], corner[:, 1], za_lo])
    b_lo = np.column_stack([corner[:, 2], corner[:, 3], zb_lo])
    b_hi = np.column_stack([corner[:, 2], corner[:, 3], zb_hi])
    a_hi = np.column_stack([corner[:, 0], corner[:, 1], za_hi])
    order = [a_lo, a_hi, b_hi, b_lo] if flip else [a_lo, b_lo, b_hi, a_hi]
    return np.stack(order, axis=1)


def _corner_heights(values: NDArray[np.float64], k: int, tol: float) -> NDArray[np.float64]:
    """(H + 1, W + 1) heights at the cell corners for level ``k`` (module docstring).

    :param values: (L, H, W) per-level cell heights, NaN outside the levels.
    """
    n_lv, h, w = values.shape
    p = np.full((n_lv, h + 2, w + 2), np.nan)
    p[:, 1:-1, 1:-1] = values
    # the four cells around corner (i, j) are cells (i-1, j-1), (i-1, j), (i, j-1), (i, j)
    g = np.stack([p[:, :-1, :-1], p[:, :-1, 1:], p[:, 1:, :-1], p[:, 1:, 1:]], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref = np.nanmean(g[k], axis=0)
        allv = g.reshape(n_lv * 4, h + 1, w + 1)
        sel = np.abs(allv - ref[None]) <= tol
        num = np.where(sel, allv, 0.0).sum(axis=0)
        cnt = sel.sum(axis=0)
        out = np.where(cnt > 0, num / np.maximum(cnt, 1), np.nan)
    return np.asarray(out, dtype=np.float64)

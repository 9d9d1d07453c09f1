"""The map against the robot's own trajectory: a static world has no wall where the robot was.

Ariadne's addition to the path-local test (homing paper III-B). The pairwise test of
:mod:`.check` compares scans with scans; a wrong loop closure spread over a long chain of
keyframes bends the map by a few centimetres per scan pair, which that test cannot tell from
noise, and yet the bend can move a wall of one stretch across a passage the robot drove
along in another: the map then closes the robot's own way back (in a 1.0 m gallery a 0.15 m
lateral misfit is enough for a 0.6 m robot) and the planner finds home "unreachable" on a
map that passed the test. The robot's body is free-space evidence no scan can contest: at
every keyframe the disc of the robot's physical radius was empty. An obstacle cell of the
map closer than ``clearance_m`` to a keyframe pose (well inside the footprint, so that pose
error and the grid's cells do not count) is a contradiction between the map and the
trajectory it was built from.

Measured on the final maps of the 350 missions of the tight-passage sweep (every
keyframe; the distance to the nearest point of an obstacle cell): none of the 258 missions
without a fault has an obstacle cell nearer than 0.28 m to a keyframe pose (robot radius
0.30 m); 37 of the 80 with a false loop closure have one nearer than 0.15 m.

A person or a box that appears where the robot drove earlier also makes the test fail, as
it makes the pairwise test fail; the conservative answer (rewind) is the intended one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from perception.consistency.selection import distance_to_path
from perception.errors import InputError
from perception.geometry import FloatArray
from perception.grid import GridMap

__all__ = ["FootprintResult", "footprint_test"]


@dataclass(frozen=True)
class FootprintResult:
    """Outcome of :func:`footprint_test`.

    :param tested: keyframe poses tested (those near the path, when one was given).
    :param violations: ids of the keyframes with an obstacle cell within the clearance.
    :param distances_m: per violation, the distance from the pose to the nearest point of
        the nearest obstacle cell, m.
    :param positions_xy: (V, 2) the violating poses, map frame, m.
    """

    tested: int
    violations: list[int] = field(default_factory=list)
    distances_m: list[float] = field(default_factory=list)
    positions_xy: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def consistent(self) -> bool:
        return not self.violations

    def describe(self) -> str:
        """One line for feedback and logs ("" when consistent)."""
        if self.consistent:
            return ""
        k = int(np.argmin(self.distances_m))
        x, y = self.positions_xy[k]
        return (
            f"the map has walls where the robot drove: {len(self.violations)} keyframes with "
            f"an obstacle within the clearance (keyframe {self.violations[k]} at "
            f"({x:.2f}, {y:.2f}): {self.distances_m[k]:.2f} m)"
        )


def footprint_test(
    grid: GridMap,
    poses_xy: FloatArray,
    ids: list[int] | None,
    clearance_m: float,
    path_xy: FloatArray | None = None,
    margin_m: float = math.inf,
    occupied_threshold: int = 50,
) -> FootprintResult:
    """Keyframes whose pose has an occupied cell of ``grid`` closer than ``clearance_m``.

    :param grid: the occupancy grid built from the keyframes (map frame).
    :param poses_xy: (N, 2) keyframe base positions at the same estimate, map frame, m.
    :param ids: N keyframe ids reported (default 0..N-1).
    :param clearance_m: distance, m, from the pose to the nearest point of an obstacle cell
        below which the pose contradicts the map; 0 disables the test.
    :param path_xy: (M, 2) path home; only poses within ``margin_m`` of it are tested (the
        path-local restriction of homing paper III-B), None tests all.
    :param occupied_threshold: occupancy percent from which a cell is an obstacle.
    :raises InputError: shapes or a negative clearance.
    """
    p = np.asarray(poses_xy, dtype=np.float64).reshape(-1, 2)
    id_list = list(range(len(p))) if ids is None else [int(i) for i in ids]
    if len(id_list) != len(p):
        raise InputError(f"{len(id_list)} ids for {len(p)} poses")
    if not clearance_m >= 0.0:
        raise InputError(f"footprint clearance must be >= 0 m, got {clearance_m}")
    sel = np.flatnonzero(np.isfinite(p).all(axis=1))
    if path_xy is not None and len(sel):
        path = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
        if len(path):
            sel = sel[distance_to_path(p[sel], path) <= margin_m]
    if clearance_m == 0.0 or len(sel) == 0:
        return FootprintResult(len(sel))
    res = grid.resolution_m
    half = 0.5 * res
    reach = math.ceil(clearance_m / res) + 1
    dr, dc = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    offsets = np.column_stack([dr.ravel(), dc.ravel()])  # (M, 2) row, col
    cells = grid.world_to_cell(p[sel])  # (K, 2)
    cand = (cells[:, None, :] + offsets[None, :, :]).reshape(-1, 2)  # (K * M, 2)
    inside = grid.in_bounds(cand)
    occ = np.zeros(len(cand), dtype=bool)
    occ[inside] = grid.data[cand[inside, 0], cand[inside, 1]] >= occupied_threshold
    # distance from the pose to the nearest point of each candidate cell (a square)
    centre = grid.cell_to_world(cand).reshape(len(sel), len(offsets), 2)
    gap = np.maximum(np.abs(centre - p[sel, None, :]) - half, 0.0)
    d = np.where(occ.reshape(len(sel), -1), np.hypot(gap[..., 0], gap[..., 1]), np.inf)
    nearest = d.min(axis=1)
    bad = np.flatnonzero(nearest < clearance_m)
    return FootprintResult(
        tested=len(sel),
        violations=[id_list[int(sel[b])] for b in bad],
        distances_m=[float(nearest[b]) for b in bad],
        positions_xy=p[sel[bad]].copy(),
    )

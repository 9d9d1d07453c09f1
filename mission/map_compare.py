"""Compare a built occupancy map with a reference map of the same place.

The two maps live in unrelated frames (a bag's odometry frame vs. the map_server frame), so
they are aligned first: an exhaustive search over heading (``angle_step_deg``) where, for
each heading, the best translation is found by FFT cross-correlation of the rotated occupied
cells with the (dilated) reference occupied cells; the best candidates are refined by
trimmed point-to-point ICP on occupied cell centres. The figure of merit is the *overlap*:
the fraction of the built map's occupied cells within ``tolerance_m`` of a reference
occupied cell after alignment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.errors import DataError
from perception.geometry import FloatArray, Pose2
from perception.grid import GridMap


@dataclass
class MapComparison:
    """Result of `compare_maps`.

    :param T_ref_map: the built map's frame in the reference frame.
    :param overlap: fraction of built occupied cells within ``tolerance_m`` of reference ones.
    :param overlap_2cells: the same with a tolerance of two reference cells.
    :param median_distance_m: median distance of built occupied cells to the reference walls.
    :param runner_up_overlap: best overlap of an alignment > 0.5 m / 5 deg from the chosen one
        (how ambiguous the alignment is).
    """

    T_ref_map: Pose2
    overlap: float
    overlap_2cells: float
    median_distance_m: float
    occupied_cells: int
    reference_occupied_cells: int
    tolerance_m: float
    runner_up_overlap: float


def occupied_centres(grid: GridMap) -> FloatArray:
    """(N, 2) world coordinates of the occupied cell centres."""
    rc = np.argwhere(grid.occupied())
    if rc.size == 0:
        return np.zeros((0, 2))
    return grid.cell_to_world(rc)


def _rot(theta: float) -> FloatArray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def compare_maps(
    grid: GridMap,
    reference: GridMap,
    tolerance_m: float = 0.1,
    angle_step_deg: float = 2.0,
    coarse_resolution_m: float = 0.1,
    candidates: int = 6,
) -> MapComparison:
    """Align ``grid`` to ``reference`` and measure the overlap of occupied cells.

    :raises DataError: either map has no occupied cells.
    """
    from scipy import fft, ndimage
    from scipy.spatial import cKDTree

    A = occupied_centres(grid)
    B = occupied_centres(reference)
    if len(A) == 0 or len(B) == 0:
        raise DataError("map comparison: a map has no occupied cells")
    mean_a = A.mean(axis=0)
    Ac = A - mean_a
    res = float(coarse_resolution_m)
    # Reference raster, dilated by the tolerance so near-misses count (coarse stage only).
    b_min = B.min(axis=0) - 1.0
    Bi = np.floor((B - b_min) / res).astype(np.int64)
    HB, WB = int(Bi[:, 1].max()) + 2, int(Bi[:, 0].max()) + 2
    mask = np.zeros((HB, WB), dtype=bool)
    mask[Bi[:, 1], Bi[:, 0]] = True
    mask = ndimage.binary_dilation(mask, iterations=max(1, round(tolerance_m / res)))
    ext = int(np.ceil(2.0 * np.linalg.norm(Ac, axis=1).max() / res)) + 2
    shape = (HB + ext, WB + ext)
    F_ref = fft.rfft2(mask.astype(np.float32), s=shape)
    coarse: list[tuple[float, float, FloatArray]] = []
    for theta in np.deg2rad(np.arange(-180.0, 180.0, angle_step_deg)):
        Ar = Ac @ _rot(float(theta)).T
        Ai = np.floor((Ar + 0.5 * ext * res) / res).astype(np.int64)
        img = np.zeros((ext, ext), dtype=np.float32)
        img[Ai[:, 1], Ai[:, 0]] = 1.0
        corr = fft.irfft2(F_ref * fft.rfft2(img[::-1, ::-1], s=shape), s=shape)
        r, c = np.unravel_index(int(np.argmax(corr)), shape)
        # corr[r, c]: image pixel p lands on reference pixel p + (r, c) - (ext - 1).
        shift = np.array([c - ext + 1, r - ext + 1], dtype=np.float64)
        t = b_min + 0.5 * ext * res + shift * res
        coarse.append((float(corr[r, c]), float(theta), t))
    coarse.sort(key=lambda x: -x[0])

    tree = cKDTree(B)

    def transform(theta: float, t: FloatArray) -> FloatArray:
        return Ac @ _rot(theta).T + t

    def icp(theta: float, t: FloatArray, iterations: int = 30) -> tuple[float, FloatArray]:
        for _ in range(iterations):
            P = transform(theta, t)
            d, idx = tree.query(P)
            keep = d < max(3.0 * tolerance_m, float(np.percentile(d, 80)))
            if keep.sum() < 3:
                break
            p, q = Ac[keep], B[idx[keep]]
            mp, mq = p.mean(axis=0), q.mean(axis=0)
            U, _, Vt = np.linalg.svd((p - mp).T @ (q - mq))
            R = Vt.T @ U.T
            if np.linalg.det(R) < 0:
                Vt[1] *= -1
                R = Vt.T @ U.T
            new_theta = math.atan2(R[1, 0], R[0, 0])
            new_t = mq - R @ mp
            done = abs(new_theta - theta) < 1e-6 and np.linalg.norm(new_t - t) < 1e-6
            theta, t = new_theta, new_t
            if done:
                break
        return theta, t

    refined = []
    for _, theta, t in coarse[:candidates]:
        th, tt = icp(theta, t)
        d, _ = tree.query(transform(th, tt))
        refined.append((float((d <= tolerance_m).mean()), th, tt, d))
    refined.sort(key=lambda x: -x[0])
    best_overlap, th, tt, d = refined[0]
    runner_up = 0.0
    for ov, th2, tt2, _ in refined[1:]:
        if np.linalg.norm(tt2 - tt) > 0.5 or abs(
            math.remainder(th2 - th, 2 * math.pi)
        ) > math.radians(5):
            runner_up = max(runner_up, ov)
    # Express the alignment of the centred points as a transform of the map frame itself.
    T_ref_centred = Pose2(float(tt[0]), float(tt[1]), th)
    T_ref_map = T_ref_centred @ Pose2(-float(mean_a[0]), -float(mean_a[1]), 0.0)
    return MapComparison(
        T_ref_map=T_ref_map,
        overlap=best_overlap,
        overlap_2cells=float((d <= 2.0 * reference.resolution_m + 1e-9).mean()),
        median_distance_m=float(np.median(d)),
        occupied_cells=len(A),
        reference_occupied_cells=len(B),
        tolerance_m=tolerance_m,
        runner_up_overlap=runner_up,
    )

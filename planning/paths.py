"""Path utilities: length, validity against a costmap, shortcut smoothing, subsampling.

Paths are (N, 2) float64 arrays of map-frame positions in metres.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.geometry import Pose2, Pose3, normalize_angle
from planning.costmap import Costmap
from planning.errors import PlanningInputError

__all__ = [
    "closest_point_index",
    "densify",
    "path_is_valid",
    "path_length",
    "segment_is_free",
    "smooth_path",
    "subsample_poses",
]


def _as_path(path_xy: ArrayLike) -> NDArray[np.float64]:
    p = np.asarray(path_xy, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise PlanningInputError(f"a path must have shape (N, 2), got {p.shape}")
    if not np.isfinite(p).all():
        raise PlanningInputError("a path contains NaN/inf coordinates")
    return p


def path_length(path_xy: ArrayLike) -> float:
    """Sum of segment lengths of an (N, 2) path, m (0 for N < 2)."""
    p = _as_path(path_xy)
    if len(p) < 2:
        return 0.0
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


def densify(path_xy: ArrayLike, step_m: float) -> NDArray[np.float64]:
    """Points along the path no farther apart than ``step_m`` (vertices included)."""
    p = _as_path(path_xy)
    if len(p) < 2:
        return p.copy()
    out = [p[:1]]
    for a, b in itertools.pairwise(p):
        n = max(1, math.ceil(float(np.hypot(*(b - a))) / step_m))
        t = np.arange(1, n + 1)[:, None] / n
        out.append(a + t * (b - a))
    return np.vstack(out)


def segment_is_free(costmap: Costmap, a: ArrayLike, b: ArrayLike) -> bool:
    """The straight segment a->b is collision-free for the robot (sampled at res/4)."""
    seg = np.vstack([np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)])
    return bool(costmap.is_free_xy(densify(seg, costmap.resolution_m * 0.25)).all())


def path_is_valid(
    path_xy: ArrayLike, costmap: Costmap, start_index: int = 0, clearance_m: float | None = None
) -> bool:
    """The path from vertex ``start_index`` on is collision-free on ``costmap``.

    Used after a map update to decide whether a replan is needed (depth-camera paper III-D:
    "it checks whether the previous plan is still valid and replans the path only if
    necessary"). Segments are sampled at a quarter cell.

    :param clearance_m: required distance to obstacles; default the costmap's inflated
        radius (robot radius + safety margin, what the planner guarantees).
    """
    p = _as_path(path_xy)[max(0, start_index) :]
    if len(p) == 0:
        return False
    pts = densify(p, costmap.resolution_m * 0.25)
    if clearance_m is None:
        return bool(costmap.is_free_xy(pts).all())
    return bool(costmap.is_safe_xy(pts, clearance_m).all())


def smooth_path(
    path_xy: ArrayLike, costmap: Costmap, max_segment_m: float = 2.0
) -> NDArray[np.float64]:
    """Greedy line-of-sight shortcutting that never makes a valid path invalid.

    From each kept vertex, jump to the farthest later vertex whose straight segment is free
    (and no longer than ``max_segment_m``, so a follower still sees intermediate points);
    every new segment is checked on ``costmap`` with the same sampling as
    :func:`path_is_valid`, and original segments are kept when no shortcut is free.
    The first and last points are unchanged; the length never increases.
    """
    p = _as_path(path_xy)
    if len(p) <= 2:
        return p.copy()
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
    keep = [0]
    i = 0
    n = len(p)
    while i < n - 1:
        # Scan back from the farthest candidate (visibility is not monotone along a path);
        # candidates lie within max_segment_m of arc length, so the scan stays local.
        j = int(np.searchsorted(s, s[i] + max_segment_m, side="right")) - 1
        j = min(max(j, i + 1), n - 1)
        while j > i + 1:
            if float(np.hypot(*(p[j] - p[i]))) <= max_segment_m and segment_is_free(
                costmap, p[i], p[j]
            ):
                break
            j -= 1
        keep.append(j)
        i = j
    return p[keep]


def closest_point_index(path_xy: ArrayLike, xy: ArrayLike) -> int:
    """Index of the path vertex nearest to ``xy``."""
    p = _as_path(path_xy)
    q = np.asarray(xy, dtype=np.float64).reshape(2)
    return int(np.argmin(np.hypot(p[:, 0] - q[0], p[:, 1] - q[1])))


def subsample_poses3(
    poses: Sequence[Pose3], distance_m: float = 1.0, angle_rad: float = math.radians(10.0)
) -> list[int]:
    """`subsample_poses` for 6D poses: 1 m of travel in 3D (along a ramp, not its plan
    view) or a rotation of 10 degrees about any axis (so the foot and the top of a ramp,
    where the robot pitches, get a waypoint: the view changes most there). Flat poses
    (z = roll = pitch = 0) give the planar result.

    :returns: strictly increasing indices into ``poses`` (empty for no poses).
    """
    R = [p.rotation() for p in poses]

    def apart(j: int, i: int) -> bool:
        # rotation angle of R_j^T R_i from its trace
        c = (float(np.trace(R[j].T @ R[i])) - 1.0) / 2.0
        angle = math.acos(max(-1.0, min(1.0, c)))
        return poses[i].distance_to(poses[j]) >= distance_m or angle >= angle_rad

    return _subsample(len(poses), apart, distance_m, angle_rad)


def subsample_poses(
    poses: Sequence[Pose2], distance_m: float = 1.0, angle_rad: float = math.radians(10.0)
) -> list[int]:
    """Indices of the poses kept when subsampling a trajectory.

    Homing paper III-C: "we subsample the trajectory in such a way that each pose P is
    either 1 m away from the previous one or that there is a rotation of at least 10°
    between two poses." A pose is kept when it is at least ``distance_m`` from, or rotated
    at least ``angle_rad`` relative to, the previously *kept* pose. The first and the last
    pose are always kept.

    :returns: strictly increasing indices into ``poses`` (empty for no poses).
    """

    def apart(j: int, i: int) -> bool:
        p, last = poses[i], poses[j]
        return (
            p.distance_to(last) >= distance_m
            or abs(normalize_angle(p.theta - last.theta)) >= angle_rad
        )

    return _subsample(len(poses), apart, distance_m, angle_rad)


def _subsample(
    n: int, apart: Callable[[int, int], bool], distance_m: float, angle_rad: float
) -> list[int]:
    """Pose 0, every pose ``apart`` from the previously kept one, and pose n - 1."""
    if distance_m <= 0 or angle_rad <= 0:
        raise PlanningInputError(
            f"subsampling thresholds must be positive, got {distance_m} m, {angle_rad} rad"
        )
    if n == 0:
        return []
    kept = [0]
    for i in range(1, n):
        if apart(kept[-1], i):
            kept.append(i)
    if kept[-1] != n - 1:
        kept.append(n - 1)
    return kept

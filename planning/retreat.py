"""Back out along the recorded trajectory: the recovery for a start the map rules out.

When the map changes under the robot (walls of a pocket or a door filled in by new scans,
a SLAM correction shifting them), the robot's own cell can end up *in collision* on the
costmap (`planning.footprint`: the physical footprint overlaps an obstacle), or in a piece
of free space that the map no longer connects to its goal. Neither means the goal is
unreachable: the robot got here, along a trajectory that was physically free when it
drove it. The answer is to retrace that trajectory, newest pose first, to the first point
the current map accepts (traversable and, when asked, connected to the goal), and plan on
from there. The prefix is driven like any path (a disc turns in place without sweeping
anything new).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planning.costmap import Costmap
from planning.errors import PlanningError, PlanningInputError

__all__ = ["RetreatError", "retreat_path"]


class RetreatError(PlanningError):
    """No point of the recorded trajectory within reach is usable on the current map."""


def retreat_path(
    costmap: Costmap,
    robot_xy: ArrayLike,
    trajectory_xy: ArrayLike,
    target: NDArray[np.bool_] | None = None,
    max_length_m: float = 5.0,
    beyond_m: float = 0.0,
    join_radius_m: float = 0.5,
) -> NDArray[np.float64]:
    """The way back along ``trajectory_xy`` to the first point the map accepts.

    The trajectory is joined at a vertex near the robot and walked towards older poses.
    A place the robot passed more than once (into a pocket and backing out of it) is
    joined where the way back is shortest: walking back from the newest visit would only
    retrace the last back-out.

    :param robot_xy: the robot's position (map frame, m); the path starts here.
    :param trajectory_xy: (N, 2) recorded positions, oldest first, map frame, m (e.g. the
        keyframes' SLAM poses), of which the last ``max_length_m`` are used.
    :param target: optional (H, W) bool mask the end point must lie in (e.g. the cells
        connected to the goal).
    :param max_length_m: give up beyond this much retracing, m.
    :param beyond_m: carry on this far past the first accepted point while the points stay
        accepted (so that a follower stopping within its goal tolerance is inside), m.
    :param join_radius_m: trajectory vertices this close to the robot (or the nearest one)
        are candidate joins, m.
    :returns: (K, 2) path from ``robot_xy`` to the accepted point (K >= 2), densified at a
        quarter cell, so that every point of it was checked.
    :raises RetreatError: no accepted point within ``max_length_m`` from any join, or the
        trajectory runs through an obstacle cell first (the map contradicts it: retracing
        would be a guess then).
    :raises PlanningInputError: non-finite or malformed input.
    """
    r = np.asarray(robot_xy, dtype=np.float64).reshape(-1)[:2]
    traj = np.asarray(trajectory_xy, dtype=np.float64)
    if traj.ndim != 2 or traj.shape[1] != 2:
        raise PlanningInputError(f"trajectory must have shape (N, 2), got {traj.shape}")
    if not (np.isfinite(r).all() and np.isfinite(traj).all()):
        raise PlanningInputError("robot position or trajectory not finite")
    if target is not None and target.shape != costmap.shape:
        raise PlanningInputError(f"target mask {target.shape} != costmap {costmap.shape}")
    if len(traj) == 0:
        raise RetreatError("no recorded trajectory to back out along")
    back = traj[::-1]
    seg = np.hypot(*np.diff(back, axis=0).T) if len(back) > 1 else np.zeros(0)
    along = np.concatenate([[0.0], np.cumsum(seg)])
    recent = np.flatnonzero(along <= max_length_m)
    d = np.hypot(back[recent, 0] - r[0], back[recent, 1] - r[1])
    if d.min() > max_length_m:
        raise RetreatError(
            f"the recorded trajectory is {d.min():.2f} m from the robot"
            f" (more than {max_length_m:.1f} m)"
        )
    joins = recent[d <= max(join_radius_m, float(d.min()) + 1e-9)]
    best: NDArray[np.float64] | None = None
    best_len = math.inf
    error: RetreatError | None = None
    for j in joins:
        try:
            pts = np.vstack([r[None, :], back[j:]])
            keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-9])
            path = _walk(costmap, pts[keep], target, max_length_m, beyond_m)
        except RetreatError as exc:
            error = error or exc
            continue
        length = float(np.hypot(*np.diff(path, axis=0).T).sum())
        if length < best_len:
            best, best_len = path, length
    if best is None:
        assert error is not None
        raise error
    return best


def _walk(
    costmap: Costmap,
    pts: NDArray[np.float64],
    target: NDArray[np.bool_] | None,
    max_length_m: float,
    beyond_m: float,
) -> NDArray[np.float64]:
    step = costmap.resolution_m * 0.25
    out = [pts[:1]]
    total = 0.0
    accepted_at: float | None = None
    for a, b in itertools.pairwise(pts):
        length = float(np.hypot(*(b - a)))
        n = max(1, math.ceil(length / step))
        t = np.arange(1, n + 1)[:, None] / n
        p = a + t * (b - a)
        s = total + t[:, 0] * length
        rc, inside = costmap.cells_of(p)
        if not inside.all():
            k = int(np.argmin(inside))
            raise RetreatError(
                f"the recorded trajectory leaves the map at ({p[k, 0]:.2f}, {p[k, 1]:.2f})"
            )
        rows, cols = rc[:, 0], rc[:, 1]
        # Obstacle cells under the robot's own footprint are already contradicted by the
        # robot standing there; beyond it, an obstacle on the trajectory is one the map
        # insists on (or something new): do not drive through it.
        blocked = costmap.obstacle[rows, cols] & (s > costmap.robot_radius_m)
        ok = costmap.traversable[rows, cols] & (s <= max_length_m)
        if target is not None:
            ok &= target[rows, cols]
        i0 = 0
        if accepted_at is None:
            first_ok = int(np.argmax(ok)) if ok.any() else n
            first_blocked = int(np.argmax(blocked)) if blocked.any() else n
            if first_blocked < first_ok:
                q = p[first_blocked]
                raise RetreatError(
                    f"the recorded trajectory runs through an obstacle of the map at "
                    f"({q[0]:.2f}, {q[1]:.2f}), {s[first_blocked]:.2f} m back"
                )
            if first_ok == n:
                out.append(p)
                total += length
                if total > max_length_m:
                    break
                continue
            accepted_at, i0 = float(s[first_ok]), first_ok
        # from the first accepted point on: go on while accepted, up to beyond_m further
        keep = ok[i0:] & (s[i0:] <= accepted_at + beyond_m)
        stop = int(np.argmin(keep)) if not keep.all() else len(keep)
        if stop == 0:
            return np.vstack(out)
        out.append(p[: i0 + stop])
        if stop < len(keep):
            return np.vstack(out)
        total += length
    if accepted_at is not None:
        return np.vstack(out)
    why = "collision-free" if target is None else "collision-free and connected to the goal"
    raise RetreatError(
        f"no point of the recorded trajectory within {min(total, max_length_m):.1f} m back is {why}"
    )

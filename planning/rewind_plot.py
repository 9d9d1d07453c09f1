"""A plot of a rewind like the homing paper's Figure 4 (matplotlib imported inside).

Forward odometry in black, the odometry recorded while rewinding in grey, the waypoints
(temporary destinations picked from the forward odometry) in red and the same waypoints
after the ICP correction in blue; optionally over an occupancy map and with the ground
truth of both runs (dashed) when a simulator provides it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from perception.geometry import FloatArray, Pose2
from perception.grid import GridMap


def _xy(a: ArrayLike | None) -> FloatArray | None:
    if a is None:
        return None
    arr = np.asarray(a, dtype=np.float64)
    if arr.size == 0:
        return None
    return arr.reshape(len(arr), -1)[:, :2]


def plot_rewind(
    path: str | Path,
    forward_odom: ArrayLike,
    rewind_odom: ArrayLike,
    waypoints: ArrayLike,
    corrected: ArrayLike,
    grid: GridMap | None = None,
    T_map_odom: Pose2 | None = None,
    forward_truth: ArrayLike | None = None,
    rewind_truth: ArrayLike | None = None,
    accepted: Sequence[bool] | None = None,
    title: str = "",
) -> Path:
    """Write a Figure-4-style PNG and return its path.

    :param path: output PNG.
    :param forward_odom: (N, 2|3) forward odometry poses (odometry frame).
    :param rewind_odom: (M, 2|3) raw odometry while rewinding.
    :param waypoints: (K, 2|3) the rewind waypoints p_j.
    :param corrected: (K', 2|3) the ICP-corrected poses of the steps.
    :param grid: map drawn underneath (its own frame, e.g. the simulator's world frame).
    :param T_map_odom: maps odometry-frame points into the grid's frame (identity if None).
    :param forward_truth: optional (N, 2|3) true forward positions (odometry/start frame).
    :param rewind_truth: optional (M, 2|3) true rewind positions (odometry/start frame).
    :param accepted: per corrected pose, whether the correction was accepted (rejected ones
        are drawn hollow).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = T_map_odom or Pose2()

    def to_map(a: ArrayLike | None) -> FloatArray | None:
        xy = _xy(a)
        return None if xy is None else T.transform_points(xy)

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    if grid is not None:
        img = np.full(grid.data.shape, 0.85)
        img[grid.free()] = 1.0
        img[grid.occupied()] = 0.25
        x0, y0 = grid.origin_xy
        ax.imshow(
            img,
            cmap="gray",
            vmin=0,
            vmax=1,
            origin="lower",  # row 0 is the lowest y (ROS convention)
            extent=(x0, x0 + grid.width_m, y0, y0 + grid.height_m),
            interpolation="nearest",
        )
    layers = [
        (to_map(forward_truth), dict(color="green", lw=1.0, ls="--", label="forward (truth)")),
        (to_map(rewind_truth), dict(color="orange", lw=1.0, ls="--", label="rewind (truth)")),
        (to_map(forward_odom), dict(color="black", lw=1.6, label="forward odometry")),
        (to_map(rewind_odom), dict(color="0.55", lw=1.4, label="rewind odometry")),
    ]
    for xy, style in layers:
        if xy is not None:
            ax.plot(xy[:, 0], xy[:, 1], **style)  # type: ignore[arg-type]
    wp = to_map(waypoints)
    if wp is not None:
        ax.plot(wp[:, 0], wp[:, 1], "-", color="red", lw=1.0, marker="o", ms=3, label="waypoints")
    cp = to_map(corrected)
    if cp is not None:
        ok = np.ones(len(cp), bool) if accepted is None else np.asarray(accepted, bool)
        ax.plot(cp[:, 0], cp[:, 1], "-", color="blue", lw=1.0, label="ICP-corrected")
        ax.plot(cp[ok, 0], cp[ok, 1], "o", color="blue", ms=3)
        if (~ok).any():
            ax.plot(cp[~ok, 0], cp[~ok, 1], "o", mfc="none", mec="blue", ms=5, label="rejected")
    # frame the trajectories, not the whole map
    pts = [a for a in (to_map(forward_odom), to_map(rewind_odom), wp) if a is not None]
    if pts:
        allp = np.vstack(pts)
        lo, hi = allp.min(axis=0) - 2.0, allp.max(axis=0) + 2.0
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out

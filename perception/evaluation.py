"""SLAM accuracy metrics.

- Relative pose error of Kümmerle et al. 2009 ("On measuring the accuracy of SLAM
  algorithms"): for every ground-truth relation ``delta*_ij`` between the poses at stamps
  ``t_i, t_j``, the estimated relation ``delta_ij = x_i^-1 (+) x_j`` is compared with it,
  ``e_ij = delta_ij (-) delta*_ij``; the translational error is ``|trans(e_ij)|`` and the
  rotational error ``|rot(e_ij)|``; the paper reports their mean and standard deviation.
- Absolute trajectory error against a ground truth sampled at the same stamps (simulator).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from perception.errors import DataError
from perception.geometry import FloatArray, Pose2, normalize_angles
from perception.trajectory_io import Relation, Trajectory


@dataclass(slots=True)
class RelativePoseError:
    """Kümmerle et al. 2009 metric (section IV, eq. 2), absolute (not squared) errors."""

    translational_error_mean_m: float
    translational_error_std_m: float
    rotational_error_mean_rad: float
    rotational_error_std_rad: float
    translational_error_max_m: float
    relations_used: int
    relations_total: int
    tolerance_s: float


def match_stamps(stamps_s: FloatArray, query_s: FloatArray, tolerance_s: float) -> np.ndarray:
    """Index of the nearest stamp for each query, or -1 if none within ``tolerance_s``.

    :param stamps_s: (N,) sorted stamps; :param query_s: (M,) stamps to look up.
    :returns: (M,) int64 indices into ``stamps_s``.
    """
    st = np.asarray(stamps_s, dtype=np.float64)
    q = np.asarray(query_s, dtype=np.float64)
    if st.size == 0:
        return np.full(q.shape, -1, dtype=np.int64)
    right = np.clip(np.searchsorted(st, q), 0, st.size - 1)
    left = np.clip(right - 1, 0, st.size - 1)
    pick = np.where(np.abs(st[left] - q) <= np.abs(st[right] - q), left, right)
    pick = np.where(np.abs(st[pick] - q) <= tolerance_s, pick, -1)
    return pick.astype(np.int64)


def relative_pose_error(
    trajectory: Trajectory, relations: Sequence[Relation], tolerance_s: float = 0.01
) -> RelativePoseError:
    """Kümmerle relative pose error of ``trajectory`` against ground-truth ``relations``.

    Each relation stamp is matched to the nearest trajectory stamp within ``tolerance_s``;
    relations with an unmatched stamp are not used (``relations_used`` < ``relations_total``).

    :raises DataError: no relation could be matched.
    """
    if not relations:
        raise DataError("no relations given")
    t1 = np.array([r.stamp1_s for r in relations])
    t2 = np.array([r.stamp2_s for r in relations])
    i1 = match_stamps(trajectory.stamps_s, t1, tolerance_s)
    i2 = match_stamps(trajectory.stamps_s, t2, tolerance_s)
    ok = (i1 >= 0) & (i2 >= 0)
    if not ok.any():
        raise DataError(
            f"none of the {len(relations)} relations matched a trajectory stamp within "
            f"{tolerance_s} s (trajectory spans {trajectory.stamps_s[0]:.3f}.."
            f"{trajectory.stamps_s[-1]:.3f} s)"
        )
    trans, rot = [], []
    for k in np.flatnonzero(ok):
        a = Pose2.from_array(trajectory.poses[i1[k]])
        b = Pose2.from_array(trajectory.poses[i2[k]])
        est = a.between(b)
        err = relations[int(k)].delta.between(est)  # e = delta* (-) delta, Kümmerle eq. 2
        trans.append(math.hypot(err.x, err.y))
        rot.append(abs(err.theta))
    tr, ro = np.array(trans), np.array(rot)
    return RelativePoseError(
        translational_error_mean_m=float(tr.mean()),
        translational_error_std_m=float(tr.std()),
        rotational_error_mean_rad=float(ro.mean()),
        rotational_error_std_rad=float(ro.std()),
        translational_error_max_m=float(tr.max()),
        relations_used=int(ok.sum()),
        relations_total=len(relations),
        tolerance_s=float(tolerance_s),
    )


def relations_from_reference(
    reference: Trajectory, relations: Sequence[Relation], tolerance_s: float = 0.01
) -> list[Relation]:
    """The stamp pairs of ``relations`` with the motion ``reference`` makes between them:
    ground truth taken from another trajectory (e.g. how far ``replay``'s trajectory is from
    ``map build``'s on the same data, over the published relations' pairs). Pairs whose
    stamps the reference does not hold within ``tolerance_s`` are left out.

    :raises DataError: no pair matched the reference.
    """
    t1 = np.array([r.stamp1_s for r in relations])
    t2 = np.array([r.stamp2_s for r in relations])
    i1 = match_stamps(reference.stamps_s, t1, tolerance_s)
    i2 = match_stamps(reference.stamps_s, t2, tolerance_s)
    out = [
        Relation(r.stamp1_s, r.stamp2_s, reference.pose(int(a)).between(reference.pose(int(b))))
        for r, a, b in zip(relations, i1, i2, strict=True)
        if a >= 0 and b >= 0
    ]
    if not out:
        raise DataError(
            f"none of the {len(relations)} relations matched a reference stamp within "
            f"{tolerance_s} s"
        )
    return out


@dataclass(slots=True)
class AbsoluteError:
    """Position error of an estimate against ground truth at the same instants."""

    mean_m: float
    rmse_m: float
    max_m: float
    final_m: float
    heading_mean_rad: float
    samples: int


def absolute_trajectory_error(estimate: FloatArray, ground_truth: FloatArray) -> AbsoluteError:
    """Errors of ``(N, 3)`` estimated poses against ``(N, 3)`` ground truth, same frame.

    No alignment is applied: both are in the start frame (home = origin), which is what
    the homing task needs.
    """
    e = np.asarray(estimate, dtype=np.float64).reshape(-1, 3)
    g = np.asarray(ground_truth, dtype=np.float64).reshape(-1, 3)
    if e.shape != g.shape or e.shape[0] == 0:
        raise DataError(f"estimate {e.shape} and ground truth {g.shape} must match, N > 0")
    d = np.hypot(e[:, 0] - g[:, 0], e[:, 1] - g[:, 1])
    dth = np.abs(normalize_angles(e[:, 2] - g[:, 2]))
    return AbsoluteError(
        mean_m=float(d.mean()),
        rmse_m=float(np.sqrt(np.mean(d * d))),
        max_m=float(d.max()),
        final_m=float(d[-1]),
        heading_mean_rad=float(dth.mean()),
        samples=int(d.size),
    )

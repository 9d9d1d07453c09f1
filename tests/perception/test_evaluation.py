"""Kümmerle relative pose error, absolute error, TUM and relations I/O."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from perception.errors import DataError
from perception.evaluation import (
    absolute_trajectory_error,
    match_stamps,
    relative_pose_error,
)
from perception.geometry import Pose2
from perception.trajectory_io import Relation, Trajectory, read_relations, read_tum, write_tum


def _traj(n: int = 50) -> Trajectory:
    t = np.arange(n) * 0.5
    poses = np.column_stack([np.cos(t / 5) * 3, np.sin(t / 5) * 3, t / 5 + math.pi / 2])
    poses[:, 2] = np.angle(np.exp(1j * poses[:, 2]))
    return Trajectory(t, poses)


def _relations(tr: Trajectory, step: int = 3) -> list[Relation]:
    out = []
    for i in range(0, len(tr) - step):
        a, b = tr.pose(i), tr.pose(i + step)
        out.append(Relation(float(tr.stamps_s[i]), float(tr.stamps_s[i + step]), a.between(b)))
    return out


def test_tum_round_trip(tmp_path: Path) -> None:
    tr = _traj()
    write_tum(tmp_path / "t.tum", tr.stamps_s, tr.poses)
    back = read_tum(tmp_path / "t.tum")
    assert np.allclose(back.stamps_s, tr.stamps_s)
    assert np.allclose(back.poses[:, :2], tr.poses[:, :2], atol=1e-6)
    assert np.allclose(np.angle(np.exp(1j * (back.poses[:, 2] - tr.poses[:, 2]))), 0, atol=1e-6)


def test_perfect_trajectory_has_zero_error() -> None:
    tr = _traj()
    e = relative_pose_error(tr, _relations(tr))
    assert e.translational_error_mean_m < 1e-9 and e.rotational_error_mean_rad < 1e-9
    assert e.relations_used == e.relations_total == len(tr) - 3


def test_known_perturbation_gives_known_error() -> None:
    tr = _traj()
    rel = _relations(tr, step=1)
    # one pose shifted by 0.1 m: the two relations touching it are off by 0.1 m
    bad = Trajectory(tr.stamps_s.copy(), tr.poses.copy())
    p = tr.pose(10) @ Pose2(0.1, 0.0, 0.0)
    bad.poses[10] = p.as_array()
    e = relative_pose_error(bad, rel)
    assert e.translational_error_mean_m == pytest.approx(2 * 0.1 / len(rel), rel=1e-6)
    assert e.translational_error_max_m == pytest.approx(0.1, rel=1e-6)
    # a global rigid motion of the trajectory does not change the relative error
    T = Pose2(5.0, -2.0, 1.0)
    moved = np.array([(T @ tr.pose(i)).as_array() for i in range(len(tr))])
    assert (
        relative_pose_error(Trajectory(tr.stamps_s, moved), rel).translational_error_mean_m < 1e-9
    )


def test_stamp_matching_tolerance() -> None:
    st = np.array([0.0, 1.0, 2.0])
    assert match_stamps(st, np.array([0.004, 1.5, 2.009, -0.02]), 0.01).tolist() == [0, -1, 2, -1]
    tr = _traj(10)
    rel = [Relation(100.0, 101.0, Pose2()), *_relations(tr)]
    e = relative_pose_error(tr, rel, tolerance_s=0.01)
    assert e.relations_used == e.relations_total - 1
    with pytest.raises(DataError, match="none of the 1 relations"):
        relative_pose_error(tr, rel[:1])


def test_relations_reader_and_errors(tmp_path: Path) -> None:
    f = tmp_path / "r.relations"
    f.write_text("1.0 2.0 0.5 0.1 0 0 0 0.2\n# comment\n2.0 3.0 0.4 0 0 0 0 -0.1\n")
    rel = read_relations(f)
    assert len(rel) == 2 and rel[0].delta.is_close(Pose2(0.5, 0.1, 0.2), 1e-12, 1e-12)
    f.write_text("1.0 2.0 x 0 0 0 0 0\n")
    with pytest.raises(DataError, match=r"r\.relations:1"):
        read_relations(f)
    g = tmp_path / "t.tum"
    g.write_text("0 1 2\n")
    with pytest.raises(DataError, match=r"t\.tum:1: expected 8"):
        read_tum(g)


def test_absolute_error() -> None:
    gt = np.zeros((4, 3))
    est = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.2, 0], [0.3, 0.4, 0.1]])
    e = absolute_trajectory_error(est, gt)
    assert e.mean_m == pytest.approx((0 + 0.1 + 0.2 + 0.5) / 4)
    assert e.final_m == pytest.approx(0.5) and e.max_m == pytest.approx(0.5)

"""SLAM where a scan match is hard: a stretch without scans, a turn the odometry missed."""

from __future__ import annotations

import bz2
from pathlib import Path

import pytest


def _mit_head_with_gap(log: Path, lines: int, drop: slice, out: Path) -> Path:
    """The first ``lines`` lines of a CARMEN log with the FLASER records ``drop`` removed."""
    with bz2.open(log, "rt") as fh:
        head = [next(fh) for _ in range(lines)]
    laser = [i for i, line in enumerate(head) if line.startswith("FLASER")]
    gone = set(laser[drop])
    out.write_text("".join(line for i, line in enumerate(head) if i not in gone))
    return out


@pytest.mark.slow
def test_a_scan_gap_in_a_turn_is_bridged_by_the_search(data_dir: Path, tmp_path: Path) -> None:
    """MIT CSAIL's first 320 lines with 40 scans (8.7 s) dropped in the middle of a turn.

    Over the gap the odometry says 2.6 m and 88 deg; the truth is ~22 deg less. ICP from the
    prediction fails, the correlative search finds the right pose, but its window (5.5 m)
    coarsens the grid to 0.37 m cells and the runner-up 1.1 m away scores 0.92 of the best:
    rejected as ambiguous, the plain-odometry edge bent the map and the loop back (scans
    77-125 seen again at 258-290) was 1.12 m off (relative-pose error 0.095 m). Refined by
    ICP, the runner-up holds 0.30 of the scan against the winner's 0.71: not a look-alike.
    """
    from perception.evaluation import relative_pose_error
    from perception.offline_slam import build_map_from_log
    from perception.trajectory_io import read_relations, read_tum

    carmen = data_dir / "carmen"
    part = _mit_head_with_gap(
        carmen / "mit-csail.clf.bz2", 320, slice(100, 140), tmp_path / "g.clf"
    )
    built = build_map_from_log(part, tmp_path / "map")
    assert built.scans_used == 277
    assert built.scan_matches_rejected == 0  # before: the gap's match, 1
    rels = read_relations(carmen / "mit-csail.relations")
    tr = read_tum(tmp_path / "map" / "trajectory.tum")
    rpe = relative_pose_error(tr, rels)
    assert rpe.relations_used == 139
    # measured 0.0225 m / 0.0084 rad (before: 0.0949 m / 0.0368 rad); without the gap 0.0224 m
    assert rpe.translational_error_mean_m <= 0.03
    assert rpe.rotational_error_mean_rad <= 0.012
    loop = [r for r in rels if r.stamp2_s - r.stamp1_s > 2.0 and r.stamp2_s <= tr.stamps_s[-1]]
    assert len(loop) == 11
    # measured 0.038 m (before: 1.12 m)
    assert relative_pose_error(tr, loop).translational_error_mean_m <= 0.06


@pytest.mark.slow
def test_a_weak_icp_match_is_checked_by_the_search(data_dir: Path, tmp_path: Path) -> None:
    """FR079's first 7,800 lines (2,700 scans, 900 keyframes): in a turn on the spot at
    580.56 s the odometry says 2.1 deg where the robot turned 10.5 (the published corrected
    log). ICP from the prediction stopped in a local minimum 6.4 deg short, holding 0.54 of
    the scan (accepted: >= 0.5), and the next keyframes inherited it: on the whole log that
    keyframe failed the consistency test against three others (28 pairs). The true
    alignment holds 0.95 of the scan; the correlative search finds it."""
    import math

    import numpy as np

    from perception.evaluation import match_stamps
    from perception.g2o_io import read_g2o
    from perception.geometry import Pose2
    from perception.keyframes import KeyframeStore
    from perception.logs import read_carmen
    from perception.offline_slam import build_map_from_log
    from perception.world_model import read_parents

    carmen = data_dir / "carmen"
    with bz2.open(carmen / "fr079.clf.bz2", "rt") as fh:
        head = [next(fh) for _ in range(7800)]
    part = tmp_path / "fr079_part.clf"
    part.write_text("".join(head))
    build_map_from_log(part, tmp_path / "map")
    kfs = list(KeyframeStore.open(tmp_path / "map"))
    cor = read_carmen(carmen / "freiburg-079-corrected.log.gz")
    stamps = np.array([k.stamp_s for k in kfs])
    ci = match_stamps(cor.stamps(), stamps, 0.06)
    a, b = (int(np.argmin(np.abs(stamps - t))) for t in (579.843416, 580.560315))
    assert ci[a] >= 0 and ci[b] >= 0
    truth = cor.scans[ci[a]].pose.between(cor.scans[ci[b]].pose)
    assert math.degrees(truth.theta) == pytest.approx(10.49, abs=0.01)
    # The front end's own answer, which no later loop closure changes: the scan-match
    # edges of graph.g2o from keyframe a to b (each keyframe from its parent); and the
    # optimised map keeps the turn. The local minimum ICP stopped in turned 3.87 deg, the
    # odometry 2.1. The head ends two keyframes after the turn, and the local map it is
    # matched to depends on which loop closures the part took before (measured 10.21 deg;
    # 8.89 when satisfied closures wait for a batched update, the keyframes' estimate then
    # 2.3 m elsewhere after another searched closure; 8.99 with at most two verifications
    # a keyframe): within 2 deg of the truth, not at the local minimum.
    g = read_g2o(tmp_path / "map" / "graph.g2o")
    parents = read_parents(tmp_path / "map" / "keyframes")
    edges: dict[tuple[int, int], Pose2] = {}
    for e in g.edges:
        edges.setdefault((e.i, e.j), e.delta)  # a keyframe's own edge comes before closures
    front, n = Pose2.identity(), int(kfs[b].id)
    while n != int(kfs[a].id):
        p = parents[n][0] if n in parents else n - 1
        front, n = edges[(p, n)] @ front, p
    assert math.degrees(front.theta) == pytest.approx(math.degrees(truth.theta), abs=2.0)
    slam = kfs[a].T_map_base.between(kfs[b].T_map_base)
    assert math.degrees(slam.theta) == pytest.approx(math.degrees(truth.theta), abs=2.0)

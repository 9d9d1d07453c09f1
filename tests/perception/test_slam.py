"""Pose-graph SLAM: scan-matched odometry, verified loop closures, fault injection, g2o."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from perception.config import MappingConfig, SlamConfig
from perception.evaluation import absolute_trajectory_error
from perception.g2o_io import PoseGraph2D, read_g2o
from perception.geometry import poses_to_array
from perception.slam import PoseGraphSlam, optimize_pose_graph
from perception.world_model import WorldModel
from tests.perception.synthetic_world import drive


@pytest.fixture(scope="module")
def ring_run():
    """One noisy lap and a bit around the ring world (seed 3), through the world model."""
    rng = np.random.default_rng(3)
    truth, obs = drive(rng, laps=1.15)
    wm = WorldModel(mapping=MappingConfig(use_octomap=False), slam=SlamConfig())
    est = []
    for o in obs:
        wm.update(o)
        est.append(wm.pose())
    return truth, obs, wm, est


def test_slam_error_is_small_where_odometry_drifts(ring_run) -> None:
    truth, obs, wm, est = ring_run
    gt = poses_to_array(truth)
    slam = absolute_trajectory_error(poses_to_array(est), gt)
    odom = absolute_trajectory_error(poses_to_array([o.T_odom_base for o in obs]), gt)
    assert odom.final_m > 1.0  # the drive drifts (curvature bias)
    assert slam.mean_m < 0.05 and slam.max_m < 0.15
    st = wm.slam.stats
    assert st.loop_closures_accepted >= 1
    assert st.scan_matches_accepted >= 0.95 * (st.keyframes - 1)


def test_keyframes_every_quarter_metre(ring_run) -> None:
    _, _, wm, _ = ring_run
    P = wm.keyframes.odom_poses()
    steps = np.hypot(np.diff(P[:, 0]), np.diff(P[:, 1]))
    turns = np.abs(np.angle(np.exp(1j * np.diff(P[:, 2]))))
    assert np.all((steps >= 0.25 - 1e-9) | (turns >= np.radians(10) - 1e-9))
    assert np.median(steps) < 0.35  # 0.1 m odometry steps: the first one past 0.25 m
    assert len(wm.keyframes) == len(wm.slam)


def test_false_loop_closure_makes_the_error_jump(ring_run, tmp_path: Path) -> None:
    truth, _, wm, _ = ring_run
    # a private copy of the graph: replay the same edges into a new SLAM
    slam = PoseGraphSlam(SlamConfig(loop_closure=False))
    for kf in wm.keyframes:
        slam.add_keyframe(kf.T_odom_base, wm.slam.points(kf.id))
    kf_truth = [truth[round(kf.stamp_s / 0.1)] for kf in wm.keyframes]
    before = absolute_trajectory_error(slam.poses()[-1:], poses_to_array(kf_truth[-1:])).mean_m
    edge = slam.inject_false_loop_closure(1.0)
    after = absolute_trajectory_error(slam.poses()[-1:], poses_to_array(kf_truth[-1:])).mean_m
    assert edge.kind == "false_loop_closure" and edge.j == len(slam) - 1
    assert after > before + 0.7  # most of the 1 m offset ends up in the estimate
    # the fault is in the exported graph
    slam.export_g2o(tmp_path / "g.g2o")
    g = read_g2o(tmp_path / "g.g2o")
    assert len(g.vertices) == len(slam) and len(g.edges) == len(slam.edges)


def test_g2o_round_trip_and_reoptimisation(ring_run, tmp_path: Path) -> None:
    _, _, wm, _ = ring_run
    path = wm.export_g2o(tmp_path / "graph.g2o")
    g = read_g2o(path)
    assert sorted(g.vertices) == list(range(len(wm.slam)))
    kinds = {e.kind for e in wm.slam.edges}
    assert "loop_closure" in kinds
    # re-optimising the exported graph from its own solution barely moves it
    opt, e0, e1 = optimize_pose_graph(g)
    P = wm.slam.poses()
    moved = max(np.hypot(opt[i].x - P[i, 0], opt[i].y - P[i, 1]) for i in g.vertices)
    assert moved < 0.05 and e1 <= e0 + 1e-6


def test_odometry_frontend_reproduces_odometry(ring_run) -> None:
    _, _, wm, _ = ring_run
    slam = PoseGraphSlam(SlamConfig(frontend="odometry"))
    kfs = list(wm.keyframes)[:40]
    for kf in kfs:
        slam.add_keyframe(kf.T_odom_base, wm.slam.points(kf.id))
    assert np.allclose(slam.poses(), poses_to_array([k.T_odom_base for k in kfs]), atol=1e-6)


def test_killian_court_graph_optimises(data_dir: Path) -> None:
    g = read_g2o(data_dir / "posegraphs" / "input_MITb_g2o.g2o")
    assert len(g.vertices) == 808 and len(g.edges) == 827
    sub = PoseGraph2D(
        {k: v for k, v in g.vertices.items()},
        list(g.edges),
    )
    _, e0, e1 = optimize_pose_graph(sub)
    assert e1 < 0.01 * e0


@pytest.mark.slow
def test_catacomb_exploration_keeps_slam_error_low_until_a_false_loop_closure() -> None:
    """Suite version of the acceptance run (the 10-minute one is scripts/slam_sim_eval.py)."""
    from mission.trials.exploration import run_slam_exploration

    run = run_slam_exploration("catacomb", 1, duration_s=60.0, fault_at_s=45.0, fault_offset_m=1.0)
    before = run.error(t1=45.0)
    after = run.error(t0=46.0)
    odom = absolute_trajectory_error(run.odometry, run.truth)
    assert run.keyframes > 30 and run.collisions == 0
    assert before.mean_m < 0.10 and before.max_m < 0.25
    assert odom.max_m > 3 * before.max_m  # the simulator's odometry drifts
    assert after.mean_m > before.mean_m + 0.4  # the wrong constraint bends the estimate


def _log_head(log: Path, lines: int, tmp_path: Path) -> Path:
    """The first ``lines`` lines of a bzip2 CARMEN log, as a plain log in ``tmp_path``."""
    import bz2

    with bz2.open(log, "rt") as fh:
        head = [next(fh) for _ in range(lines)]
    part = tmp_path / f"{log.name.split('.')[0]}_part.clf"
    part.write_text("".join(head))
    return part


@pytest.mark.slow
def test_aces_first_1030_s_build_is_consistent_and_closes_the_return(
    data_dir: Path, tmp_path: Path
) -> None:
    """ACES (Kümmerle et al. 2009 data), the first 10,500 log lines (~1,030 s, 1,000 keyframes).

    They hold both turns on the spot where the odometry heading is ~10 degrees off, ICP from
    the odometry prediction fell into a local minimum and the plain-odometry edge bent the
    map (keyframes 421-422 and 804-806 were inconsistent before the correlative retry), and
    the loop back to the start (~4 m of drift, keyframes ~740-830). The full log
    (scripts/map_build_eval.py, ~45 s CPU) is left to the acceptance run.

    The part ran to 9,500 lines (~940 s) before: 50 keyframes after the return, where one
    searched closure or two had been found, each discounted by the robust kernel at 4 m of
    residual, so whether the loop closed hung on whether the second search's winner passed
    the ambiguity test (a change to which closures are taken earlier left it 3.6 m open:
    63 keyframes inconsistent). With the return driven on for 100 keyframes more it closes
    from the closures found along it (that change too: 0 of 15,272 pairs failed). The
    return is checked against the published relations that span it (> 300 s apart).
    """
    from perception.config import ConsistencyConfig
    from perception.consistency import check_consistency
    from perception.evaluation import relative_pose_error
    from perception.logs import load_scan_dataset
    from perception.offline_slam import build_map_from_log
    from perception.trajectory_io import read_relations, read_tum

    carmen = data_dir / "carmen"
    built = build_map_from_log(
        _log_head(carmen / "aces.clf.bz2", 10_500, tmp_path), tmp_path / "map"
    )
    assert built.keyframes > 950 and built.scan_matches_rejected <= 3
    # the map: keyframe scans at their SLAM poses; Consist's 8 m range for laser logs
    d = load_scan_dataset(tmp_path / "map")
    res = check_consistency(
        d.poses_map, d.scans, d.poses_odom, ConsistencyConfig(max_range_m=8.0), ids=d.ids
    )
    assert res.scans > 500 and res.pairs_tested > 12_000
    assert res.consistent, f"inconsistent keyframes {res.inconsistent_scans}"
    assert res.pairs_failed <= 0.001 * res.pairs_tested  # measured 0 of 15,244
    # and the trajectory is at graph-SLAM accuracy where relations fall inside the part
    tr = read_tum(tmp_path / "map" / "trajectory.tum")
    rels = read_relations(carmen / "aces.relations")
    rpe = relative_pose_error(tr, rels)
    assert rpe.relations_used > 800
    assert rpe.translational_error_mean_m <= 0.06  # measured 0.0352
    # the return to the start: measured 0.080 m (left open: 4.3 m)
    back = [r for r in rels if r.stamp2_s - r.stamp1_s > 300 and r.stamp2_s <= tr.stamps_s[-1]]
    assert len(back) == 24
    assert relative_pose_error(tr, back).translational_error_mean_m <= 0.3


@pytest.mark.slow
def test_mit_csail_fast_turns_and_first_loop(data_dir: Path, tmp_path: Path) -> None:
    """MIT CSAIL (Kümmerle et al. 2009 data), the first 320 log lines (317 FLASER scans, 65 s).

    Its FLASER odometry lags and then jumps: one 46 degree step between two scans in a 95
    degree turn (scans 113-117) is ~20 degrees off, another turn 16 degrees, both beyond the
    fixed 15 degree window the front end used; the plain-odometry edges then bent the map and
    the loop back at scan ~260-290 (to scans 77-125) was 2-3 m off and never closed (whole log:
    relative-pose error 1.16 m). The rotation window now grows with the odometry turn, and
    every scan between keyframes is registered to its keyframes' local map.
    """
    from perception.evaluation import relative_pose_error
    from perception.offline_slam import build_map_from_log
    from perception.trajectory_io import read_relations, read_tum

    carmen = data_dir / "carmen"
    built = build_map_from_log(
        _log_head(carmen / "mit-csail.clf.bz2", 320, tmp_path), tmp_path / "map"
    )
    assert built.scans_used == 317 and built.scan_matches_rejected == 0
    assert built.loop_closures_accepted >= 5
    rels = read_relations(carmen / "mit-csail.relations")
    tr = read_tum(tmp_path / "map" / "trajectory.tum")
    rpe = relative_pose_error(tr, rels)
    assert rpe.relations_used == 162  # those inside the part
    # measured 0.0224 m / 0.0082 rad (before: 0.129 m / 0.057 rad, 4 scan matches rejected)
    assert rpe.translational_error_mean_m <= 0.03
    assert rpe.rotational_error_mean_rad <= 0.012
    # the loop back (relations spanning > 2 s: scans 77-125 seen again at 258-290)
    loop = [r for r in rels if r.stamp2_s - r.stamp1_s > 2.0 and r.stamp2_s <= tr.stamps_s[-1]]
    assert len(loop) == 11
    # measured 0.038 m (before: 1.52 m)
    assert relative_pose_error(tr, loop).translational_error_mean_m <= 0.06
    odom = relative_pose_error(read_tum(tmp_path / "map" / "odometry.tum"), rels)
    assert odom.translational_error_mean_m > 2 * rpe.translational_error_mean_m  # 0.051 m


def test_loop_closures_only_between_keyframes_of_one_level(ring_run) -> None:
    from perception.scan_matching import scan_points

    _, _, wm, _ = ring_run
    kfs = list(wm.keyframes)
    lap = int(0.8 * len(kfs))  # the ring's first lap; the rest revisits its start

    def rerun(heights: np.ndarray) -> int:
        slam = PoseGraphSlam(SlamConfig())
        for kf, z in zip(kfs, heights, strict=True):
            slam.add_keyframe(kf.T_odom_base, scan_points(kf.scan), z_m=float(z))
        return slam.stats.loop_closures_accepted

    flat = np.zeros(len(kfs))
    assert rerun(flat) >= 1
    # the same scans with the revisit 1.3 m higher (a gallery over the corridor): never
    # closed with the first lap, however alike the walls look
    other = flat.copy()
    other[lap:] = 1.3
    assert rerun(other) == 0


def test_a_rejected_loop_closure_is_tried_again_only_when_its_estimate_moved(ring_run) -> None:
    """A pair verified and rejected is skipped while its relative estimate stays within the
    search's resolution (5 cm, 0.5 deg), tried again once it moves; accepted pairs and
    their count are those of a run that verifies everything."""
    from perception.geometry import Pose2

    _, _, wm, _ = ring_run
    slam = wm.slam
    j, k = 0, len(slam) - 1
    init = slam.pose(j).between(slam.pose(k))
    slam._rejected[(j, k)] = init
    assert slam._rejected_at(j, k, init)
    assert slam._rejected_at(j, k, init @ Pose2(0.03, 0.0, 0.005))
    assert not slam._rejected_at(j, k, init @ Pose2(0.06, 0.0, 0.0))
    assert not slam._rejected_at(j, k, init @ Pose2(0.0, 0.0, 0.01))
    assert not slam._rejected_at(j + 1, k, init)
    del slam._rejected[(j, k)]


def test_loop_targets_are_rebuilt_when_their_poses_move(ring_run) -> None:
    """A cached loop-closure target is the local map at the poses it was built at: reused
    while they are unchanged, rebuilt (the same as a fresh one) once one moves."""
    _, _, wm, _ = ring_run
    slam = wm.slam
    j = 10
    tgt, target = slam._loop_target(j)
    again, target2 = slam._loop_target(j)
    assert again is tgt and target2 is target
    saved = slam._poses.copy()
    try:
        slam._poses[j + 1, 0] += 0.2  # a neighbour in j's window moves
        moved, _ = slam._loop_target(j)
        fresh = slam._local_points(slam._window(j), slam.pose(j))
        assert moved is not tgt
        np.testing.assert_array_equal(moved, fresh)
        assert not np.array_equal(moved, tgt)
    finally:
        slam._poses = saved
        slam._targets.clear()


def test_a_place_just_searched_is_verified_by_icp_alone(ring_run) -> None:
    """A candidate within loop_closure_window // 2 nodes of one whose search was rejected
    from at most that many keyframes before is verified without a search while that
    estimate stays within the coarse search's step (0.1 m, 2 deg); farther candidates,
    later keyframes and a moved estimate are searched."""
    from perception.geometry import Pose2

    _, _, wm, _ = ring_run
    slam = wm.slam
    h = slam.config.loop_closure_window // 2
    j, k2 = 10, len(slam) - 1 - h
    then = slam.pose(j).between(slam.pose(k2))
    saved = dict(slam._searched)
    try:
        slam._searched = {j: (k2, then)}
        assert slam._searched_recently(j, k2 + h)
        assert slam._searched_recently(j + h, k2 + 1) and slam._searched_recently(j - h, k2 + 2)
        assert not slam._searched_recently(j + h + 1, k2 + 1)  # another place
        assert not slam._searched_recently(j, k2 + h + 1)  # moved on by half a local map
        assert not slam._searched_recently(j, k2)  # not from the same keyframe again
        slam._searched = {j: (k2, then @ Pose2(0.08, 0.0, 0.03))}
        assert slam._searched_recently(j, k2 + 1)
        slam._searched = {j: (k2, then @ Pose2(0.11, 0.0, 0.0))}  # the estimate moved
        assert not slam._searched_recently(j, k2 + 1)
        slam._searched = {j: (k2, then @ Pose2(0.0, 0.0, 0.04))}
        assert not slam._searched_recently(j, k2 + 1)
    finally:
        slam._searched = saved


def test_a_pair_a_satisfied_loop_closure_confirms_is_not_searched(ring_run) -> None:
    """The global passes' rule: a loop closure within 2 * loop_closure_window nodes of both
    nodes of a pair confirms the pair's estimate when the estimate satisfies it to the
    search's step (0.1 m, 2 deg); one farther away, or one the estimate does not satisfy
    (a closure still discounted by the robust kernel), does not."""
    from perception.geometry import Pose2

    _, _, wm, _ = ring_run
    slam = wm.slam
    span = 2 * slam.config.loop_closure_window
    j2, k2 = 5, len(slam) - 1 - span
    est = slam.pose(j2).between(slam.pose(k2))
    ties = {k2: [(j2, est @ Pose2(0.05, -0.05, 0.02))]}
    assert slam._confirmed(j2 + span, k2 - span, ties)
    assert slam._confirmed(j2, k2 + span, ties)
    assert not slam._confirmed(j2 + span + 1, k2, ties)
    assert not slam._confirmed(j2, k2 + span + 1, ties)
    assert not slam._confirmed(j2, k2, {k2: [(j2, est @ Pose2(0.3, 0.0, 0.0))]})
    assert not slam._confirmed(j2, k2, {k2: [(j2, est @ Pose2(0.0, 0.0, 0.05))]})
    assert not slam._confirmed(j2, k2, {})

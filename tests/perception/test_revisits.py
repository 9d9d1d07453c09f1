"""A graph the size of the place, not of the run (issue 22): no keyframes where the graph
already holds the place consistently (`PoseGraphSlam.localize`), a continuous way back for
the rewind (`WorldModel.rewind_keyframes`), and the same graph rebuilt from a recording."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from perception.config import MappingConfig, SlamConfig
from perception.errors import DataError
from perception.evaluation import absolute_trajectory_error
from perception.geometry import Pose2, poses_to_array
from perception.keyframes import KeyframeStore
from perception.observation import Observation
from perception.scan_matching import scan_points
from perception.slam import seen_through
from perception.world_model import PARENTS_NAME, WorldModel, read_parents
from tests.perception.synthetic_world import (
    drive,
    make_scan,
    noisy_odometry,
    ring_route,
    ring_world,
)

LAPS = 3.2


def _door_drive(laps: float) -> tuple[list[Pose2], list[Observation]]:
    """The ring driven ``laps`` times; from the second lap on, a door 1.5 m wide is open in
    the inner block's south wall (x 3.8-5.3 m): the block's inside is new to the map."""
    rng = np.random.default_rng(3)
    segs = ring_world()
    south = np.flatnonzero((segs == [0, 0, 6, 0]).all(axis=1))[0]
    opened = np.vstack([np.delete(segs, south, axis=0), [[0, 0, 3.8, 0], [5.3, 0, 6, 0]]])
    truth = ring_route(0.1, laps)
    odom = noisy_odometry(truth, rng)
    per_lap = int(len(truth) / laps)
    obs = [
        Observation(0.1 * i, o, scan=make_scan(segs if i < per_lap else opened, t, rng))
        for i, (t, o) in enumerate(zip(truth, odom, strict=True))
    ]
    return truth, obs


def _run(
    laps: float,
    skip: bool,
    door: bool = False,
    storage: Path | None = None,
    min_keyframes: int = 0,
) -> Any:
    truth, obs = _door_drive(laps) if door else drive(np.random.default_rng(3), laps=laps)
    wm = WorldModel(
        mapping=MappingConfig(use_octomap=False),
        slam=SlamConfig(revisit_skip=skip, revisit_min_keyframes=min_keyframes),
        storage_dir=storage,
    )
    est = []
    lap_kf = []  # keyframes made by the end of each lap
    n_lap = len(obs) / laps
    for n, o in enumerate(obs):
        wm.update(o)
        est.append(wm.pose())
        if int((n + 1) / n_lap) > len(lap_kf):
            lap_kf.append(len(wm.keyframes))
    return truth, obs, wm, est, lap_kf


@pytest.fixture(scope="module")
def laps() -> Any:
    return _run(LAPS, True)


@pytest.fixture(scope="module")
def laps_every_keyframe() -> Any:
    return _run(LAPS, False)


@pytest.fixture(scope="module")
def door_laps(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return _run(LAPS, True, door=True, storage=tmp_path_factory.mktemp("door"))


def test_laps_after_the_first_add_no_keyframes(laps: Any, laps_every_keyframe: Any) -> None:
    truth, obs, wm, est, lap_kf = laps
    _, _, wm_all, est_all, lap_all = laps_every_keyframe
    # every keyframe: ~94 per lap (a keyframe every 0.25 m / 10 deg), the same each lap
    per_lap = lap_all[0]
    assert len(wm_all.keyframes) > 280
    assert lap_all[2] - lap_all[1] > 0.9 * per_lap
    # with the rule: the first lap as before, the second and third add nothing (measured:
    # 91, 91, 91 keyframes at the end of laps 1-3, 91 after 3.2 laps)
    assert lap_kf[0] == pytest.approx(per_lap, abs=0.1 * per_lap)
    assert lap_kf[2] - lap_kf[0] <= 2
    assert len(wm.keyframes) <= lap_kf[0] + 2
    st = wm.slam.stats
    assert st.revisits > 150 and st.revisits_contradicted == 0
    assert wm.stats.revisits == st.revisits
    # localization against the held place still constrains the pose: the estimate is as
    # good as with every keyframe (ATE against ground truth, m; measured ~0.004 both) ...
    gt = poses_to_array(truth)
    e = absolute_trajectory_error(poses_to_array(est), gt)
    e_all = absolute_trajectory_error(poses_to_array(est_all), gt)
    assert e.mean_m < 0.01 and e.max_m < 0.05
    assert e.mean_m < e_all.mean_m + 0.005
    # ... while odometry alone drifts far more over the same drive
    odo = poses_to_array([o.T_odom_base for o in obs])
    assert absolute_trajectory_error(odo, gt).max_m > 5 * e.max_m


def test_loop_closures_are_still_found(laps: Any) -> None:
    """The first lap's loop is closed as without the rule: the return to the start is a
    loop closure in the graph, and then the start is a held place."""
    _, _, wm, _, _ = laps
    assert wm.slam.stats.loop_closures_accepted >= 1
    assert any(e.kind == "loop_closure" and e.i < 10 for e in wm.slam.edges)


def test_a_changed_place_makes_keyframes_only_there(door_laps: Any) -> None:
    """From the second lap on a door is open: the scans there see through the wall the
    first lap mapped, so that place is not held and gets keyframes (the consistency test
    gets to see it); the rest of the ring adds none."""
    truth, _, wm, est, lap_kf = door_laps
    per_lap = lap_kf[0]
    later = wm.keyframes.map_poses()[per_lap:]
    assert 0 < lap_kf[1] - lap_kf[0] < 0.35 * per_lap  # measured 25 of 91
    door_xy = np.array([4.55, 0.0])
    assert np.hypot(*(later[:, :2] - door_xy).T).max() < 4.5  # all where the door is seen
    assert wm.slam.stats.revisits_contradicted > 0
    e = absolute_trajectory_error(poses_to_array(est), poses_to_array(truth))
    assert e.mean_m < 0.01 and e.max_m < 0.05


def test_a_localization_corrects_the_pose_against_the_held_place() -> None:
    """Driving a lap, then the same lap again with odometry offset by 0.15 m: the second
    lap makes no keyframes, and the pose follows the held map, not the offset odometry."""
    truth, obs = drive(np.random.default_rng(5), laps=2.05)
    wm = WorldModel(
        mapping=MappingConfig(use_octomap=False),
        slam=SlamConfig(revisit_skip=True, revisit_min_keyframes=0),
    )
    n_lap = int(len(obs) / 2.05)
    off = Pose2(0.0, 0.15, 0.0)
    errs = []
    for n, o in enumerate(obs):
        if n >= n_lap:  # a slip: the odometry frame jumps 0.15 m
            o = Observation(o.stamp_s, off @ o.T_odom_base, scan=o.scan)
        wm.update(o)
        if n == n_lap - 1:
            kf_first = len(wm.keyframes)
        if n > n_lap + 40:
            errs.append(wm.pose().distance_to(truth[n]))
    assert len(wm.keyframes) - kf_first <= 3
    assert wm.slam.stats.revisits > 50
    assert float(np.median(errs)) < 0.05  # the 0.15 m slip is corrected


def test_the_way_back_is_continuous(door_laps: Any, laps_every_keyframe: Any) -> None:
    _, _, wm, _, _ = door_laps
    trail = wm.rewind_keyframes()
    ids = [k.id for k in trail]
    assert ids[0] == 0 and ids[-1] == len(wm.keyframes) - 1 and ids == sorted(ids)
    xy = np.array([[k.T_odom_base.x, k.T_odom_base.y] for k in trail])
    steps = np.hypot(*np.diff(xy, axis=0).T)
    # a hop to a parent: at most the revisit radius (1 m) plus a keyframe step
    assert steps.max() < 1.3
    # the newest keyframe sits at its raw odometry pose: the rewind starts where the robot is
    assert trail[-1].T_odom_base.distance_to(wm.keyframes[ids[-1]].T_odom_base) < 1e-9
    # the keyframes in id order instead jump where a stretch was localized
    raw = wm.keyframes.odom_poses()
    assert np.hypot(*np.diff(raw[:, :2], axis=0).T).max() > 2.0
    # without skipped keyframes the way back is every keyframe at its raw odometry pose
    _, _, wm_all, _, _ = laps_every_keyframe
    trail_all = wm_all.rewind_keyframes()
    assert [k.id for k in trail_all] == list(range(len(wm_all.keyframes)))
    P = poses_to_array([k.T_odom_base for k in trail_all])
    assert np.abs(P - wm_all.keyframes.odom_poses()).max() < 1e-6
    # what the rewind reads of a keyframe besides its pose: cloud, its voxel, the scans
    for k in trail[:: max(len(trail) // 5, 1)]:
        kf = wm.keyframes[k.id]
        assert k.scan is kf.scan and k.virtual_scan is kf.virtual_scan
        assert k.cloud_voxel_m == kf.cloud_voxel_m and k.cloud_path == kf.cloud_path


def test_a_recording_rebuilds_the_same_graph(door_laps: Any) -> None:
    _, _, wm, _, _ = door_laps
    wm.flush()
    assert wm.storage_dir is not None
    parents = read_parents(wm.storage_dir / "keyframes")
    assert len(parents) >= 2  # each lap after the first: keyframes after a held stretch
    jumps = [k for k in range(1, len(wm.slam)) if wm.slam.parent(k)[0] != k - 1]
    assert sorted(parents) == jumps
    again = WorldModel(mapping=MappingConfig(use_octomap=False), slam=SlamConfig())
    for kf in KeyframeStore.open(wm.storage_dir):
        obs = Observation(kf.stamp_s, kf.T_odom_base, scan=kf.scan)
        assert again.add_recorded_keyframe(obs, parents.get(kf.id)) is not None
    assert len(again.slam) == len(wm.slam)
    for k in range(1, len(wm.slam)):
        assert again.slam.parent(k)[0] == wm.slam.parent(k)[0]
    assert np.hypot(*(again.slam.poses() - wm.slam.poses())[:, :2].T).max() < 0.02


def test_parents_file_problems_are_named(tmp_path: Path) -> None:
    assert read_parents(tmp_path) == {}
    f = tmp_path / PARENTS_NAME
    f.write_text('{"k": 40, "parent": 3, "T": [0.1, 0.0, 0.0]}\n{"k": 41, "par')
    assert list(read_parents(tmp_path)) == [40]  # cut off mid-write: ignored
    f.write_text('{"k": 40, "parent": 3}\n{"k": 41, "parent": 4, "T": [0, 0, 0]}\n')
    with pytest.raises(DataError, match=rf"{PARENTS_NAME}:1: malformed"):
        read_parents(tmp_path)


def test_a_place_whose_map_the_scan_contradicts_is_not_held(laps: Any) -> None:
    """Held means held consistently: where the older nodes' walls lie in the new scan's free
    space (a bent map, e.g. after a wrong loop closure), the scan makes a keyframe, so the
    consistency test gets to see the contradiction."""
    truth, obs, wm, _, _ = laps
    slam = wm.slam
    o = obs[-40]  # a revisit: the last lap
    assert o.scan is not None
    pts = scan_points(o.scan)
    pred = Pose2(0.05, -0.03, 0.02) @ truth[-40]  # the map frame is the start's: ~ truth
    assert slam.localize(pts, pred) is not None
    before = slam.stats.revisits_contradicted
    # bend the map there: the older nodes 2-4 m away are displaced 0.4 m sideways, the
    # nearest ones (the ICP target) are not
    P = slam._poses
    d = np.hypot(P[:, 0] - pred.x, P[:, 1] - pred.y)
    far = (d > 2.0) & (d < 4.0) & (np.arange(len(P)) < len(P) - 30)
    saved = P.copy()
    try:
        P[far, 1] += 0.4
        assert slam.localize(pts, pred) is None
        assert slam.stats.revisits_contradicted == before + 1
    finally:
        slam._poses[:] = saved


def test_seen_through_counts_mapped_points_inside_the_scans_free_space() -> None:
    angles = np.radians(np.arange(-60, 61, 1.0))
    wall = np.column_stack([np.full(angles.size, 3.0), 3.0 * np.tan(angles)])  # x = 3 m
    scan = wall[np.abs(wall[:, 1]) < 4.0]
    # a mapped wall 1 m in front of the real one: all in free space; behind it: occluded
    front = np.column_stack([np.full(20, 2.0), np.linspace(-1.0, 1.0, 20)])
    behind = np.column_stack([np.full(20, 4.0), np.linspace(-1.0, 1.0, 20)])
    on = np.column_stack([np.full(20, 3.05), np.linspace(-1.0, 1.0, 20)])
    assert seen_through(scan, front, 8.0, 0.3) == 20
    assert seen_through(scan, behind, 8.0, 0.3) == 0
    assert seen_through(scan, on, 8.0, 0.3) == 0
    assert seen_through(scan, front, 1.5, 0.3) == 0  # beyond the range checked
    outside = np.column_stack([np.full(5, 1.0), np.full(5, -3.0)])  # outside the scan's span
    assert seen_through(scan, outside, 8.0, 0.3) == 0
    assert seen_through(scan[:1], front, 8.0, 0.3) == 0


def test_a_corridor_is_held_across_and_dead_reckoned_along() -> None:
    """A featureless corridor (two walls, ends out of range) driven out and back: on the
    way back the scans fix the pose across the corridor and the heading, not along it.
    The place is held all the same (corrected across only): no keyframes on the way back,
    and the lateral error stays that of the first pass while odometry drifts sideways."""
    rng = np.random.default_rng(11)
    segs = np.array([[-20.0, -1.0, 50.0, -1.0], [-20.0, 1.0, 50.0, 1.0]])
    out = [Pose2(0.1 * i, 0.0, 0.0) for i in range(200)]  # x 0 -> 19.9 m
    turn = [Pose2(19.9, 0.0, math.radians(10.0 * i)) for i in range(1, 19)]
    back = [Pose2(19.9 - 0.1 * i, 0.0, math.pi) for i in range(1, 200)]
    truth = out + turn + back
    odom = noisy_odometry(truth, rng)
    wm = WorldModel(
        mapping=MappingConfig(use_octomap=False),
        slam=SlamConfig(revisit_skip=True, revisit_min_keyframes=0),
    )
    lateral = []
    for i, (t, o) in enumerate(zip(truth, odom, strict=True)):
        wm.update(Observation(0.1 * i, o, scan=make_scan(segs, t, rng)))
        if i == len(out) + len(turn) - 1:
            kf_out = len(wm.keyframes)
        if i >= len(out) + len(turn) + 100:  # the last 10 m back: nodes 10+ m of path old
            lateral.append((abs(wm.pose().y), abs(o.y)))
    st = wm.slam.stats
    # measured: 11 of 80 (the first 8 m back, nodes there younger than revisit_min_path_m)
    assert len(wm.keyframes) - kf_out <= 0.2 * kf_out
    assert st.revisits > 30
    lat = np.array(lateral)
    assert lat[:, 0].max() < 0.05  # m, across the corridor
    assert lat[:, 1].max() > 3 * lat[:, 0].max()  # odometry drifted sideways


def test_the_rule_waits_for_the_graph_to_hold_revisit_min_keyframes(laps: Any) -> None:
    """``slam.revisit_min_keyframes`` (default 1,000): below it every keyframe is kept and
    the way back is the keyframes themselves; past it revisits are localized."""
    lap_rule = laps[4]
    per_lap = lap_rule[0]  # ~91 keyframes in the first lap
    _, _, wm, _, lap_kf = _run(LAPS, True, min_keyframes=int(1.5 * per_lap))
    # laps 1 and 2 make keyframes as without the rule until the graph holds 1.5 laps' worth
    assert lap_kf[1] >= int(1.5 * per_lap)
    assert lap_kf[2] - lap_kf[1] <= 2  # then the rule holds the place again
    assert wm.stats.revisits > 0
    assert SlamConfig().revisit_skip and SlamConfig().revisit_min_keyframes == 1000
    # a graph below the bound: no revisit, the rewind's way back is every keyframe as is
    _, _, small, _, _ = _run(1.5, True, min_keyframes=10_000)
    assert small.stats.revisits == 0
    assert [k.id for k in small.rewind_keyframes()] == [k.id for k in small.keyframes]
    assert all(a is b for a, b in zip(small.rewind_keyframes(), small.keyframes, strict=True))

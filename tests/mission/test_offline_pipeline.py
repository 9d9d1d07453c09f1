"""One offline pipeline (issue 16): a bag written from a log replays to map build's map,
trajectory and consistency verdict.

The ACES log's first 1,000 lines (~100 s, 493 scans, its first loop closures) are written as
a ROS 1 bag with rosbags (`write_bag_from_log`), replayed, and compared with map build on the
same lines. The full-log figure is a measurement (README, SLAM results table).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mission.cli import main
from mission.hardware.bag import BagRobot, write_bag_from_log
from perception.config import ConsistencyConfig
from perception.logs import read_carmen
from perception.offline_slam import build_map_from_log, log_stamps
from tests.perception.test_slam import _log_head

OUTPUTS = (
    "odometry.tum",
    "trajectory.tum",
    "slam.tum",
    "graph.g2o",
    "map.pgm",
    "map.yaml",
    "keyframes/index.jsonl",
    "state.json",
)


@pytest.fixture
def aces_head(data_dir: Path, tmp_path: Path) -> Path:
    return _log_head(data_dir / "carmen" / "aces.clf.bz2", 1000, tmp_path)


def test_bag_from_log_holds_the_log(aces_head: Path, tmp_path: Path) -> None:
    """Every laser record comes back as one observation: the laser pose the log states, the
    IPC stamp, the same valid beams, ranges and bearings to float32 precision."""
    bag = tmp_path / "aces.bag"
    summary = write_bag_from_log(aces_head, bag)
    log = read_carmen(aces_head)
    stamps, kind = log_stamps(aces_head, log.scans)
    assert summary.ros1 and summary.scans == len(log.scans) == 493 and kind == "ipc"
    with BagRobot(bag) as robot:
        assert robot.info.topics == {"odom": "/odom", "scan": "/scan"}
        obs = list(robot.observations())
    assert len(obs) == len(log.scans)
    for o, r, t in zip(obs, log.scans, stamps, strict=True):
        assert o.extras["ros_stamp_s"] == pytest.approx(t, abs=1e-8)
        assert o.T_odom_base.is_close(r.pose, tol_m=1e-9, tol_rad=1e-9)
        assert o.scan is not None
        valid = r.scan.valid_mask()
        np.testing.assert_array_equal(o.scan.valid_mask(), valid)
        np.testing.assert_allclose(o.scan.ranges_m[valid], r.scan.ranges_m[valid], rtol=1e-6)
        np.testing.assert_allclose(o.scan.angles_rad, r.scan.angles_rad, atol=1e-6)
    with pytest.raises(Exception, match="already exists"):
        write_bag_from_log(aces_head, bag)


@pytest.mark.slow
def test_replay_of_the_logs_bag_is_map_build(
    aces_head: Path, data_dir: Path, tmp_path: Path, capsys
) -> None:
    """Replay of the bag and map build of the log: the same keyframes, verdict and files,
    and the replay's trajectory within 0.05 m relative-pose error of map build's over the
    published relations' pairs (measured 0.006 m on 1,500 lines)."""
    built = build_map_from_log(aces_head, tmp_path / "build", consistency=ConsistencyConfig())
    bag = tmp_path / "aces.bag"
    assert main(["map", "to-bag", str(aces_head), str(bag)]) == 0
    capsys.readouterr()
    assert main(["replay", str(bag), "--out", str(tmp_path / "replay"), "--json"]) == 0
    replay = json.loads(capsys.readouterr().out)
    for name in OUTPUTS:
        assert (tmp_path / "build" / name).is_file(), name
        assert (tmp_path / "replay" / name).is_file(), name
    assert built.loop_closures_accepted >= 3  # the part holds loops
    assert abs(replay["keyframes"] - built.keyframes) <= 2
    # the same consistency test: verdict, range, scans and (float32 ranges apart) pairs
    assert built.consistent is True and replay["consistent"] is True
    assert built.consistency_max_range_m == replay["consistency_max_range_m"] == 8.0
    # (the subsampling can keep one scan more or less where a step is at its threshold)
    assert built.scans_tested > 40 and abs(replay["scans_tested"] - built.scans_tested) <= 1
    assert abs(replay["pairs_tested"] - built.pairs_tested) <= 0.03 * built.pairs_tested
    # ... which `ariadne check OUT` repeats on either directory with its defaults
    for d, pairs in (("build", built.pairs_tested), ("replay", replay["pairs_tested"])):
        assert main(["check", str(tmp_path / d), "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["consistent"] is True and out["pairs_tested"] == pairs, d
    assert replay["transient_points_removed"] == pytest.approx(
        built.transient_points_removed, abs=5
    )
    # the trajectory: replay against map build over ACES's relation pairs
    rel = str(data_dir / "carmen" / "aces.relations")
    args = ["map", "evaluate", str(tmp_path / "replay" / "trajectory.tum"), rel, "--json"]
    assert main([*args, "--reference", str(tmp_path / "build" / "trajectory.tum")]) == 0
    vs_build = json.loads(capsys.readouterr().out)
    assert vs_build["relations_used"] > 60
    assert vs_build["translational_error_mean_m"] <= 0.05
    # and both against the published relations alike
    assert main(args) == 0
    rpe_replay = json.loads(capsys.readouterr().out)["translational_error_mean_m"]
    assert main(["map", "evaluate", built.files["trajectory"], rel, "--json"]) == 0
    rpe_build = json.loads(capsys.readouterr().out)["translational_error_mean_m"]
    assert rpe_build <= 0.06 and abs(rpe_replay - rpe_build) <= 0.01

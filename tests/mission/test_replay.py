"""`ariadne replay`: map + consistency + recording from bags; map comparison against a reference."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mission.cli import main
from mission.map_compare import compare_maps, occupied_centres
from mission.replay import replay_bag
from perception.geometry import Pose2
from perception.grid import GridMap, read_map_server, write_map_server
from tests.mission.test_bag import ROOM_HALF_M, write_bag

RECORDING_FILES = (
    "config.yaml",
    "events.jsonl",
    "odometry.tum",
    "slam.tum",
    "keyframes/index.jsonl",
    "graph.g2o",
    "map.pgm",
    "map.yaml",
    "state.json",
)


def room_reference(tmp_path: Path, resolution_m: float = 0.05) -> Path:
    n = round(2 * (ROOM_HALF_M + 0.5) / resolution_m)
    data = np.zeros((n, n), dtype=np.int8)
    origin = (-ROOM_HALF_M - 0.5, -ROOM_HALF_M - 0.5)
    xy = origin[0] + (np.arange(n) + 0.5) * resolution_m
    X, Y = np.meshgrid(xy, xy)
    wall = (np.abs(np.abs(X) - ROOM_HALF_M) < resolution_m) | (
        np.abs(np.abs(Y) - ROOM_HALF_M) < resolution_m
    )
    inside = (np.abs(X) <= ROOM_HALF_M + resolution_m) & (np.abs(Y) <= ROOM_HALF_M + resolution_m)
    data[~inside] = -1
    data[wall & inside] = 100
    write_map_server(GridMap(data, resolution_m, origin), tmp_path / "room.yaml")
    return tmp_path / "room.yaml"


def test_replay_synthetic_room(tmp_path: Path, capsys) -> None:
    bag = write_bag(tmp_path / "room", duration_s=4.0)
    out = tmp_path / "rec"
    ref = room_reference(tmp_path)
    assert main(["replay", str(bag), "--out", str(out), "--reference", str(ref), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for name in RECORDING_FILES:
        assert (out / name).is_file(), name
    assert result["observations"] == 40 and result["keyframes"] >= 8  # 2 m at 0.25 m spacing
    assert result["consistent"] is True  # perfect odometry, perfect scans
    assert result["comparison"]["overlap"] >= 0.95
    state = json.loads((out / "state.json").read_text())
    assert state["kind"] == "replay" and state["keyframes"] == result["keyframes"]
    kinds = [json.loads(line)["event"] for line in (out / "events.jsonl").read_text().splitlines()]
    assert kinds[0] == "bag" and "consistency" in kinds and kinds[-1] == "done"


def _rasterise(points_xy: np.ndarray, resolution_m: float) -> GridMap:
    lo = points_xy.min(axis=0) - 1.0
    rc = np.floor((points_xy - lo) / resolution_m).astype(int)[:, ::-1]
    shape = rc.max(axis=0) + 3
    data = np.zeros(shape, dtype=np.int8)
    data[rc[:, 0], rc[:, 1]] = 100
    return GridMap(data, resolution_m, (float(lo[0]), float(lo[1])))


@pytest.mark.data
def test_compare_maps_recovers_a_known_transform(data_dir: Path) -> None:
    ref, _ = read_map_server(data_dir / "ros2" / "mac_1st_floor_final.yaml")
    B = occupied_centres(ref)
    # A 12 m x 12 m piece of the floor, moved into a frame of our own.
    c = np.array([6.0, -12.0])
    piece = B[np.all(np.abs(B - c) < 6.0, axis=1)]
    T_ref_map = Pose2(5.3, -11.2, math.radians(37.0))
    grid = _rasterise(T_ref_map.inverse().transform_points(piece), 0.05)
    cmp = compare_maps(grid, ref)
    assert cmp.T_ref_map.distance_to(T_ref_map) < 0.05
    assert abs(math.remainder(cmp.T_ref_map.theta - T_ref_map.theta, 2 * math.pi)) < math.radians(
        1.0
    )
    assert cmp.overlap > 0.97
    assert cmp.runner_up_overlap < cmp.overlap - 0.2  # the alignment is unambiguous


@pytest.mark.data
def test_replay_turtlebot_bag_matches_the_floor_map(data_dir: Path, tmp_path: Path) -> None:
    """Acceptance: map the TurtleBot 4 bag, report its consistency, compare with the floor map.

    Measured (SLAM map, 0.05 m cells): 87.7-88.2 % of the built map's occupied cells lie
    within 0.1 m of an occupied cell of mac_1st_floor_final.pgm after alignment (a map from
    raw odometry: 76 %; the best wrong alignment: ~50 %). The bound leaves room for mapping
    parameter changes.
    """
    res = replay_bag(
        data_dir / "ros2" / "macfirst_floor_take_2",
        tmp_path / "rec",
        reference_yaml=data_dir / "ros2" / "mac_1st_floor_final.yaml",
    )
    assert res.observations == 357 and res.keyframes >= 40
    assert res.odometry_length_m == pytest.approx(8.35, abs=0.05)
    assert res.consistent is True and res.pairs_tested > 100
    assert res.comparison is not None
    assert res.comparison["overlap"] >= 0.80
    assert res.comparison["runner_up_overlap"] < res.comparison["overlap"] - 0.2
    for name in RECORDING_FILES:
        assert (tmp_path / "rec" / name).is_file(), name
    grid, _ = read_map_server(tmp_path / "rec" / "map.yaml")
    assert grid.occupied().sum() == res.occupied_cells


def _bag_scan_stamps(duration_s: float) -> np.ndarray:
    """The header stamps of `write_bag`'s scans (10 Hz, 7 ms after an odometry message)."""
    k = np.arange(int(duration_s * 50) + 1)
    return 1_700_000_000.0 + k[k % 5 == 2] / 50 + 0.007


def _fail_at_keyframe(monkeypatch, n: int, exc: BaseException) -> None:
    """Make SLAM's ``n``-th ``add_keyframe`` raise ``exc`` (an error escaping SLAM)."""
    from perception.slam import PoseGraphSlam

    real = PoseGraphSlam.add_keyframe
    calls = [0]

    def add_keyframe(self, *args, **kwargs):
        calls[0] += 1
        if calls[0] == n:
            raise exc
        return real(self, *args, **kwargs)

    monkeypatch.setattr(PoseGraphSlam, "add_keyframe", add_keyframe)


def test_replay_tum_files_carry_the_bags_stamps(tmp_path: Path, capsys) -> None:
    """slam.tum/odometry.tum rows are stamped with the scans' header stamps (issue 22), and
    slam.tum is the final estimate: here (perfect odometry) the true poses, to 1 cm."""
    from perception.trajectory_io import read_tum
    from tests.mission.test_bag import true_pose

    bag = write_bag(tmp_path / "room", duration_s=4.0)
    out = tmp_path / "rec"
    assert main(["replay", str(bag), "--out", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["completed"] is True and result["reason"] == ""
    assert result["stamps"] == "header" and result["observations_total"] == 40
    expected = _bag_scan_stamps(4.0)
    for name in ("slam.tum", "odometry.tum"):
        tum = read_tum(out / name)
        assert np.allclose(tum.stamps_s, expected, atol=1e-6), name
    slam = read_tum(out / "slam.tum")
    for t, p in zip(slam.stamps_s, slam.poses, strict=True):
        truth = true_pose(float(t - 1_700_000_000.0))  # the map frame is the odometry's
        assert truth.distance_to(Pose2(*map(float, p))) < 0.01


def test_replay_whose_slam_fails_half_way_keeps_its_partial_results(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    """Acceptance (issue 22): an error escaping SLAM half-way through the bag still leaves
    slam.tum, map.yaml and a JSON with completed false and the reason; exit code 1."""
    from perception.trajectory_io import read_tum

    bag = write_bag(tmp_path / "room", duration_s=4.0)
    out = tmp_path / "rec"
    _fail_at_keyframe(monkeypatch, 5, RuntimeError("linear solver exploded (forced by the test)"))
    assert main(["replay", str(bag), "--out", str(out), "--json"]) == 1
    result = json.loads(capsys.readouterr().out)
    assert result["completed"] is False
    assert "RuntimeError: linear solver exploded" in result["reason"]
    assert str(bag) in result["reason"]
    assert result["keyframes"] == 4 and 0 < result["observations"] < 40
    assert result["consistent"] is None  # not tested on a partial map
    for name in RECORDING_FILES:
        assert (out / name).is_file(), name
    slam = read_tum(out / "slam.tum")
    assert len(slam.stamps_s) == result["observations"]
    assert np.allclose(slam.stamps_s, _bag_scan_stamps(4.0)[: result["observations"]])
    state = json.loads((out / "state.json").read_text())
    assert state["completed"] is False and state["reason"] == result["reason"]
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    [error] = [e for e in events if e["event"] == "error"]
    assert events[-1]["event"] == "stopped" and events[-1]["reason"] == result["reason"]
    assert any("add_keyframe" in line for line in error["traceback"])  # where it came from
    grid, _ = read_map_server(out / "map.yaml")
    assert (grid.data == 100).sum() > 50  # the walls seen before the failure


def test_replay_ctrl_c_stops_at_the_next_observation_with_partial_results(
    tmp_path: Path, capsys, monkeypatch, default_sigint
) -> None:
    """SIGINT during a replay: the command's handler stops the run at the next observation;
    the files hold what was read and the exit code is 1. A second signal (here: Python's
    default KeyboardInterrupt, no handler installed) is turned into partial results too."""
    import signal

    from mission.hardware.bag import BagRobot

    real = BagRobot.observations

    def observations(self):
        for i, obs in enumerate(real(self)):
            if i == 12:
                signal.raise_signal(signal.SIGINT)  # a real Ctrl-C, to the command's handler
            yield obs

    monkeypatch.setattr(BagRobot, "observations", observations)
    bag = write_bag(tmp_path / "room", duration_s=4.0)
    out = tmp_path / "rec"
    assert main(["replay", str(bag), "--out", str(out), "--json"]) == 1
    result = json.loads(capsys.readouterr().out)
    assert result["completed"] is False and result["reason"] == "interrupted (SIGINT)"
    assert result["observations"] == 13
    assert len((out / "slam.tum").read_text().splitlines()) == 13
    assert (out / "map.yaml").is_file() and (out / "graph.g2o").is_file()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored

    # without the command's handler (library use): KeyboardInterrupt, partial results
    res = replay_bag(bag, tmp_path / "lib")
    assert res.completed is False and res.reason.startswith("interrupted")
    assert res.observations == 12 and (tmp_path / "lib" / "slam.tum").is_file()


def test_replay_contains_a_real_solver_failure_and_completes(tmp_path: Path, monkeypatch) -> None:
    """A real GTSAM failure half-way (the solver-failure fault's ill-posed factors) is
    contained by SLAM: the replay completes and its result lists the event."""
    from perception.world_model import WorldModel

    real = WorldModel.update
    n = [0]

    def update(self, obs):
        n[0] += 1
        if n[0] == 20:
            self.inject_solver_failure()
        return real(self, obs)

    monkeypatch.setattr(WorldModel, "update", update)
    bag = write_bag(tmp_path / "room", duration_s=4.0)
    seen: list[tuple[int, int | None]] = []
    res = replay_bag(bag, tmp_path / "rec", progress=lambda done, total: seen.append((done, total)))
    assert res.completed is True and res.observations == 40
    assert seen == [(i, 40) for i in range(1, 41)]  # the command's progress bar
    assert len(res.slam_failures) == 1
    ev = res.slam_failures[0]
    assert ev["event"] == "slam_solver_failure" and ev["recovered"] is True
    assert "Indeterminate" in ev["error"] and ev["factors"]
    assert res.consistent is True  # the recovered map is still right

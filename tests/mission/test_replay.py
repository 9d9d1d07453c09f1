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

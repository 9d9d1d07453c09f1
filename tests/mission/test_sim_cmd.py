"""``ariadne sim drive``: the acceptance command, recording, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mission.cli import main

ACCEPTANCE = "0.4,0,20;0,0.5,3;0.4,0,20"


def test_acceptance_drive_json(capsys) -> None:
    args = ["sim", "drive", "--world", "office", "--seed", "1", "--commands", ACCEPTANCE, "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("distance_m", "odometry_error_m", "heading_error_rad", "collisions", "duration_s"):
        assert key in out
    assert out["duration_s"] == pytest.approx(43.0)
    assert 14.0 < out["distance_m"] < 16.5  # 2 x 8 m minus the acceleration ramps
    assert out["collisions"] == 0  # the start faces the corridor, the turn enters the cross one
    assert 0.0 < out["odometry_error_m"] < 0.05 * out["distance_m"] + 0.3


def test_drive_record(tmp_path: Path, capsys) -> None:
    import open3d as o3d

    rec = tmp_path / "rec"
    args = [
        "sim",
        "drive",
        "--world",
        "cave",
        "--seed",
        "2",
        "--commands",
        "0.3,0.1,1.5",
        "--record",
        str(rec),
    ]
    assert main(args) == 0
    assert "cave seed 2" in capsys.readouterr().out
    odo = np.loadtxt(rec / "odometry.tum")
    gt = np.loadtxt(rec / "ground_truth.tum")
    assert odo.shape == gt.shape == (16, 8)
    assert np.allclose(np.linalg.norm(odo[:, 4:8], axis=1), 1.0)
    index = [json.loads(line) for line in (rec / "clouds" / "index.jsonl").read_text().splitlines()]
    assert len(index) == 4  # t = 0, 0.5, 1.0, 1.5 at 2 Hz
    pcd = o3d.t.io.read_point_cloud(str(rec / "clouds" / index[0]["file"]))
    assert pcd.point.positions.shape[0] > 1000


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--world", "office", "--commands", "0.4,0"], "segment 1"),
        (["--world", "office", "--commands", "0.4,0,x"], "not a number"),
        (["--world", "office", "--commands", "0.4,0,-1"], "seconds >= 0"),
        (["--world", "moon", "--commands", "0.4,0,1"], "unknown world 'moon'"),
        (["--world", "/no/such/world.yaml", "--commands", "0.4,0,1"], "world.yaml"),
    ],
)
def test_drive_bad_input(capsys, args: list[str], needle: str) -> None:
    assert main(["sim", "drive", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err


def test_drive_unknown_config_key(capsys, tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("simulator:\n  gravity: 9.8\n")
    assert main(["sim", "drive", "--config", str(f), "--commands", "0.1,0,1"]) == 2
    err = capsys.readouterr().err
    assert "simulator.gravity" in err and err.count("\n") == 1

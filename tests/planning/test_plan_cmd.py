"""``ariadne plan`` on map_server maps: JSON fields, plot, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mission.cli import main
from perception.grid import GridMap, write_map_server
from planning.config import PlanningConfig


@pytest.fixture
def corridor_map(tmp_path: Path) -> Path:
    data = np.zeros((40, 200), dtype=np.int8)  # 10 m x 2 m at 5 cm
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    data[:28, 100:102] = 100  # a wall with a 0.55 m gap at the top
    yaml_path, _ = write_map_server(GridMap(data, 0.05, (-1.0, -1.0)), tmp_path / "m.yaml")
    return yaml_path


def test_plan_json(corridor_map: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    png = tmp_path / "plan.png"
    code = main(
        [
            "plan", str(corridor_map), "--from", "0,-0.5", "--to", "8,-0.5",
            "--robot-radius", "0.2", "--json", "--plot", str(png),
        ]
    )  # fmt: skip
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert {"length_m", "time_s", "expanded_cells", "path"} <= set(out)
    path = np.array(out["path"])
    assert path[0] == pytest.approx([0.0, -0.5]) and path[-1] == pytest.approx([8.0, -0.5])
    # has to go up through the gap (y > 0.3 m) and back: longer than 8 m
    assert path[:, 1].max() > 0.3 and out["length_m"] > 8.5
    assert out["time_s"] >= out["search_time_s"] > 0
    assert png.stat().st_size > 1000


def test_plan_human_summary_and_errors(
    corridor_map: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    ok = ["plan", str(corridor_map), "--from", "0,-0.5", "--to", "8,-0.5", "--robot-radius", "0.15"]
    assert main(ok) == 0
    assert "path" in capsys.readouterr().out
    assert main(ok[:-2]) == 1  # the default 0.3 m robot (0.6 m wide) cannot pass the 0.55 m gap
    assert "unreachable" in capsys.readouterr().err
    assert main(["plan", str(corridor_map), "--from", "0,-0.5", "--to", "80,0"]) == 2
    assert "outside the map" in capsys.readouterr().err
    assert main(["plan", str(corridor_map), "--from", "0;1", "--to", "8,0"]) == 2
    assert "--from: expected X,Y" in capsys.readouterr().err
    cfg = tmp_path / "c.yaml"
    cfg.write_text("planning:\n  snap_radius_m: 0.1\n")
    wall = ["plan", str(corridor_map), "--from", "0,-0.5", "--to", "4.05,-0.5"]
    assert main([*wall, "--config", str(cfg)]) == 2
    assert "in an obstacle and no free cell lies within 0.10 m" in capsys.readouterr().err
    assert main(wall) == 0  # the default 0.5 m snap radius finds free space beside the wall
    assert "snapped: goal" in capsys.readouterr().out


@pytest.mark.data
def test_plan_on_real_map(data_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    yaml_path = data_dir / "ros2" / "mac_1st_floor_final.yaml"
    args = ["plan", str(yaml_path), "--from", "0,0", "--to", "19,-36", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    # the corridor runs about 47 m from the start room to the south end
    assert 44.0 < out["length_m"] < 52.0
    assert out["expanded_cells"] > 1000 and len(out["path"]) > 100


def test_point_robot_plans_without_margin_unless_given(
    corridor_map: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--robot-radius 0 is a point: no safety margin unless --safety-margin; the JSON says
    which margin was used."""
    base = ["plan", str(corridor_map), "--from", "0,-0.5", "--to", "8,-0.5", "--json"]

    def run(*extra: str) -> dict:
        assert main([*base, *extra]) == 0
        return json.loads(capsys.readouterr().out)

    point = run("--robot-radius", "0")
    assert (point["safety_margin_m"], point["safety_margin_source"]) == (0.0, "point robot")
    margin = run("--robot-radius", "0", "--safety-margin", "0.3")
    assert (margin["safety_margin_m"], margin["safety_margin_source"]) == (0.3, "option")
    default = run("--robot-radius", "0.1")
    assert default["safety_margin_source"] == "config"
    assert default["safety_margin_m"] == PlanningConfig().safety_margin_m
    # the 0.65 m gap passes a point close to its edge; a 0.3 m margin keeps it off the wall
    assert point["length_m"] < margin["length_m"]
    assert main([*base, "--safety-margin", "-1"]) == 2
    assert "--safety-margin" in capsys.readouterr().err

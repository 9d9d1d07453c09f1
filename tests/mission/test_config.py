"""Configuration: defaults, YAML, environment overrides, errors, dump round trip."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from mission.config import AriadneConfig, dump_config, load_config
from mission.errors import ConfigError


def test_dump_reloads_to_equal_object(tmp_path: Path) -> None:
    cfg = load_config(environ={})
    f = tmp_path / "c.yaml"
    f.write_text(dump_config(cfg))
    assert load_config(f, environ={}) == cfg


def test_modified_dump_round_trips(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text(
        "consistency:\n  alpha: 0.05\nsimulator:\n  world: cave\n  faults: [false-loop-closure@150:1.0]\n"
    )
    cfg = load_config(f, environ={})
    assert cfg.consistency.alpha == 0.05
    g = tmp_path / "d.yaml"
    g.write_text(dump_config(cfg))
    assert load_config(g, environ={}) == cfg


def test_unknown_key_names_file_line_and_path(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("robot:\n  radius_m: 0.3\n  wheels: 4\n")
    with pytest.raises(ConfigError) as err:
        load_config(f, environ={})
    msg = str(err.value)
    assert f"{f}:3" in msg and "robot.wheels" in msg and "unknown key" in msg


def test_invalid_value_names_reason(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("consistency:\n  alpha: 2.0\n")
    with pytest.raises(ConfigError, match=r"bad.yaml:2: consistency.alpha: .*less than 1"):
        load_config(f, environ={})


def test_environment_overrides_file(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("consistency:\n  alpha: 0.05\n")
    cfg = load_config(f, environ={"ARIADNE_CONSISTENCY__ALPHA": "0.02", "HOME": "/x"})
    assert cfg.consistency.alpha == 0.02


def test_unknown_environment_variable_is_an_error() -> None:
    with pytest.raises(ConfigError, match="ARIADNE_ROBOT__WHEELS"):
        load_config(environ={"ARIADNE_ROBOT__WHEELS": "4"})


def test_bad_yaml_reports_line(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("robot:\n  radius_m: [0.3\n")
    with pytest.raises(ConfigError, match=r"c.yaml:\d+:\d+: invalid YAML"):
        load_config(f, environ={})


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config("/nonexistent/ariadne.yaml", environ={})


def test_dump_is_plain_yaml() -> None:
    data = yaml.safe_load(dump_config(AriadneConfig()))
    assert set(data) >= {
        "robot",
        "sensors",
        "simulator",
        "mapping",
        "consistency",
        "planning",
        "rewind",
        "executive",
    }


def test_overrides_leave_out_what_was_not_given() -> None:
    from mission.config import overrides

    assert overrides() == {}
    assert overrides("office", None, executive={"tree": None}) == {"simulator": {"world": "office"}}
    got = overrides(None, 0, simulator={"faults": ["x@1"]}, sensors={"depth_cameras": []})
    assert got == {"simulator": {"seed": 0, "faults": ["x@1"]}, "sensors": {"depth_cameras": []}}
    cfg = load_config(environ={}, overrides=overrides("cave", 3, executive={"tick_hz": 20.0}))
    assert (cfg.simulator.world, cfg.simulator.seed, cfg.executive.tick_hz) == ("cave", 3, 20.0)


def test_rewind_sensor_settings_follow_the_robots_sensors(tmp_path: Path) -> None:
    """The rewind's scan height comes from the lidar's mount, and a robot without depth
    cameras aligns its scans alone; a value given in the file is kept."""
    cfg = load_config(environ={})
    assert cfg.rewind.scan_height_m == cfg.sensors.lidar.height_m
    assert cfg.rewind.scan_only is False
    f = tmp_path / "lidar_only.yaml"
    f.write_text("sensors:\n  depth_cameras: []\n  lidar:\n    height_m: 0.45\n")
    cfg = load_config(f, environ={})
    assert cfg.rewind.scan_only is True and cfg.rewind.scan_height_m == 0.45
    f.write_text("sensors:\n  depth_cameras: []\nrewind:\n  scan_only: false\n")
    assert load_config(f, environ={}).rewind.scan_only is False

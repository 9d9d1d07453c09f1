"""CLI basics: help, version, start-up time, config dump, error exit codes."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import yaml

from mission.cli import main


def test_version(capsys) -> None:
    assert main(["--version"]) == 0
    assert "ariadne 0.1.0" in capsys.readouterr().out


def test_help_lists_groups(capsys) -> None:
    assert main(["--help"]) == 0
    assert "config" in capsys.readouterr().out


def test_help_starts_fast() -> None:
    # `ariadne --help` must not import open3d/gtsam/rclpy; check by module list, not by time.
    code = (
        "import sys; from mission.cli import main; main(['--help']);"
        "heavy = [m for m in ('open3d', 'gtsam', 'rclpy', 'py_trees', 'matplotlib', 'scipy', 'numba') if m in sys.modules];"
        "print('HEAVY', heavy)"
    )
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    elapsed = time.perf_counter() - t0
    assert "HEAVY []" in out
    assert elapsed < 5.0  # generous: the real figure (~0.2 s) is in the benchmarks


def test_config_dump_reloads(capsys, tmp_path: Path) -> None:
    assert main(["config", "dump"]) == 0
    text = capsys.readouterr().out
    assert yaml.safe_load(text)["robot"]["radius_m"] == 0.3


def test_bad_config_exits_2(capsys, tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("planning:\n  flying: true\n")
    assert main(["config", "dump", "--config", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "planning.flying" in err and "Traceback" not in err

"""CLI basics: help, version, start-up time, config dump, error exit codes."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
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


def _number_options() -> list[tuple[str, object]]:
    """(command path, parameter) of every int/float option of every command."""
    import typer

    from mission.cli import app

    out: list[tuple[str, object]] = []

    def walk(cmd: object, path: list[str]) -> None:
        for name, sub in (getattr(cmd, "commands", None) or {}).items():
            walk(sub, [*path, name])
        for p in getattr(cmd, "params", []):
            if p.bare_type() in ("int", "float", int, float):
                out.append((" ".join(path), p))

    walk(typer.main.get_command(app), [])
    return out


def test_every_number_option_declares_its_range() -> None:
    """A new int/float option needs a range (min/max) and floats a finiteness check, so bad
    values are one-line errors, never a traceback from deep inside (``--seed -1`` once was)."""
    from mission.commands.common import finite, positive

    options = _number_options()
    assert len(options) >= 16
    for command, p in options:
        name = f"{command} {p.opts[0]}"  # type: ignore[attr-defined]
        cb = getattr(p.callback, "__wrapped__", p.callback)  # type: ignore[attr-defined]
        checked = cb in (finite, positive)
        if p.bare_type() in ("float", float):  # type: ignore[attr-defined]
            assert checked, f"{name}: give callback=finite (with min/max) or positive"
        else:
            assert p.min is not None or p.max is not None, f"{name}: give min/max"  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("argv", "command", "option"),
    [
        (["sim", "drive", "--seed", "-1", "--commands", "0.1,0,1"], "sim drive", "--seed"),
        (["run", "--seed", "x"], "run", "--seed"),
        (["run", "--explore-time", "nan"], "run", "--explore-time"),
        (["run", "--explore-time", "-1"], "run", "--explore-time"),
        (["campaign", "--jobs", "0"], "campaign", "--jobs"),
        (["campaign", "--timeout", "inf"], "campaign", "--timeout"),
        (["sim", "serve", "--ros2", "--rate", "0"], "sim serve", "--rate"),
        (["sim", "serve", "--ros2", "--domain-id", "233"], "sim serve", "--domain-id"),
        (["check", "x.log", "--max-range", "-8"], "check", "--max-range"),
        (
            ["map", "evaluate", "a.tum", "b.relations", "--tolerance", "0"],
            "map evaluate",
            "--tolerance",
        ),
        (["world", "show", "office", "--seed", "-2"], "world show", "--seed"),
        (["sim", "drive", "--no-such-option"], "sim drive", "--no-such-option"),
    ],
)
def test_bad_numbers_are_one_line_errors(capsys, argv, command, option) -> None:
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"ariadne: error: {command}: ") and option in lines[0]
    assert captured.out == ""

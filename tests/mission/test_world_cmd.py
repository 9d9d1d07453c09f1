"""``ariadne world list|show``."""

from __future__ import annotations

import json
from pathlib import Path

from mission.cli import main


def test_world_list(capsys) -> None:
    assert main(["world", "list", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["generators"]) == {"office", "catacomb", "cave", "tunnels", "levels"}
    assert out["options"]["tunnels"] == {"width": 1.0}


def test_world_show_png(capsys, tmp_path: Path) -> None:
    png = tmp_path / "w.png"
    assert main(["world", "show", "cave", "--seed", "3", "--out", str(png), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["name"] == "cave" and out["seed"] == 3
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_world_show_bad_input(capsys, tmp_path: Path) -> None:
    assert main(["world", "show", "moon"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown world 'moon'" in err
    bad = tmp_path / "w.yaml"
    bad.write_text("image: w.pgm\n")
    assert main(["world", "show", str(bad)]) == 2
    assert "resolution" in capsys.readouterr().err

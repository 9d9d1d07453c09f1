"""`ariadne run` input errors (exit 2 before anything moves) and recording directories."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from mission.cli import main
from mission.executive import default_record_dir


def test_bad_fault_spec_exits_2(capsys, tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    assert main(["run", "--fault", "meteor@10", "--record", str(rec), "--json"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ariadne: error:") and "meteor" in err and err.count("\n") == 1
    assert not rec.exists()


def test_non_empty_record_dir_exits_2(capsys, tmp_path: Path) -> None:
    (tmp_path / "old.txt").write_text("x")
    assert main(["run", "--record", str(tmp_path), "--json"]) == 2
    assert "not empty" in capsys.readouterr().err


def test_unknown_robot_backend_exits_2(capsys, tmp_path: Path) -> None:
    assert main(["run", "--robot", "hovercraft", "--record", str(tmp_path / "r")]) == 2
    assert "hovercraft" in capsys.readouterr().err


def test_default_record_dirs_are_unique_even_in_parallel(tmp_path: Path) -> None:
    with ThreadPoolExecutor(8) as pool:
        dirs = list(pool.map(lambda _: default_record_dir("office", 1, tmp_path), range(16)))
    assert len(set(dirs)) == 16 and all(d.is_dir() for d in dirs)
    assert all(d.name.split(".")[0].endswith("-office-1") for d in dirs)

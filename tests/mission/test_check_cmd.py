"""``ariadne check``: JSON keys, human summary, path-local run, plot, recordings, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mission.cli import main


def _room(n: int = 30, shift_from: int | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """Poses along y = 0 in the box [-1, 11] x [-2, 2]; 360 beams of 1 deg (exact ranges)."""
    ang = np.deg2rad(np.arange(-180.0, 180.0))
    poses = np.column_stack([np.linspace(0, 10, n), np.zeros(n), np.zeros(n)])
    ranges = []
    for x, y, _ in poses:
        c, s = np.cos(ang), np.sin(ang)
        with np.errstate(divide="ignore"):
            tx = np.where(c > 0, (11 - x) / c, np.where(c < 0, (-1 - x) / c, np.inf))
            ty = np.where(s > 0, (2 - y) / s, np.where(s < 0, (-2 - y) / s, np.inf))
        ranges.append(np.round(np.minimum(tx, ty), 3))
    if shift_from is not None:
        poses = poses.copy()
        poses[shift_from:, 1] += 0.5
    return poses, ranges


def _write_recording(root: Path, shift_from: int | None = None) -> Path:
    poses_true, ranges = _room()
    poses_map, _ = _room(shift_from=shift_from)
    (root / "keyframes").mkdir(parents=True)
    ang = np.deg2rad(np.arange(-180.0, 180.0))
    with open(root / "keyframes" / "index.jsonl", "w") as fh:
        for k, (pm, po, r) in enumerate(zip(poses_map, poses_true, ranges, strict=True)):
            rec = {
                "id": k,
                "stamp_s": float(k),
                "odom": po.tolist(),
                "slam": pm.tolist(),
                "scan": {
                    "angles_rad": ang.tolist(),
                    "ranges_m": r.tolist(),
                    "range_min_m": 0.05,
                    "range_max_m": 30.0,
                },
                "cloud": None,
            }
            fh.write(json.dumps(rec) + "\n")
    return root


def _run_json(capsys, args: list[str]) -> dict:
    assert main(["check", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_recording_consistent_and_broken(capsys, tmp_path: Path) -> None:
    good = _write_recording(tmp_path / "good")
    out = _run_json(capsys, [str(good), "--max-range", "6"])
    for key in ("consistent", "scans", "pairs_tested", "pairs_failed", "inconsistent_scans"):
        assert key in out
    assert out["consistent"] is True
    assert (
        out["kind"] == "recording" and out["scans"] == 15
    )  # 30 keyframes 0.34 m apart, 0.5 m subsampling
    assert out["time_s"] > 0 and out["pairs_tested"] > 50
    bad = _write_recording(tmp_path / "bad", shift_from=15)
    out = _run_json(capsys, [str(bad), "--max-range", "6"])
    assert out["consistent"] is False and len(out["inconsistent_scans"]) >= 5
    # human summary
    assert main(["check", str(bad), "--max-range", "6"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("INCONSISTENT:") and "recording" in text


def test_path_local_and_plot(capsys, tmp_path: Path) -> None:
    bad = _write_recording(tmp_path / "bad", shift_from=15)
    png = tmp_path / "fig.png"
    cfg = tmp_path / "c.yaml"
    cfg.write_text("consistency:\n  path_margin_factor: 0.25\n")
    out = _run_json(
        capsys,
        [str(bad), "--max-range", "6", "--from", "0,0", "--to", "1.5,0", "--config", str(cfg),
         "--plot", str(png)],
    )  # fmt: skip
    assert out["consistent"] is True  # scans within 1.5 m of a path in the good part
    assert 0 < out["scans"] < 15
    assert out["path_length_m"] == pytest.approx(1.5, abs=0.3)
    assert len(out["path_xy"]) >= 2
    assert png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_input_exits_2(capsys, tmp_path: Path) -> None:
    assert main(["check", str(tmp_path / "missing.log")]) == 2
    assert "no such file" in capsys.readouterr().err
    empty = tmp_path / "empty.log"
    empty.write_text("")
    assert main(["check", str(empty)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "empty log" in err
    rec = _write_recording(tmp_path / "r")
    assert main(["check", str(rec), "--from", "1;2"]) == 2
    assert "--from expects X,Y" in capsys.readouterr().err
    assert main(["check", str(rec), "--max-range", "-1"]) == 2


def test_carmen_log_with_garbage_lines(capsys, tmp_path: Path) -> None:
    poses, ranges = _room(12)
    lines = []
    for k, (p, r) in enumerate(zip(poses, ranges, strict=True)):
        half = r[90:270]  # the 180 beams in front, -90 .. 89 deg
        vals = " ".join(f"{v:.3f}" for v in half)
        lines.append(f"FLASER 180 {vals} {p[0]} {p[1]} {p[2]} {p[0]} {p[1]} {p[2]} {k} host {k}\n")
    lines.insert(3, "FLASER 180 1.0 2.0\n")  # truncated
    lines.insert(5, "FLASER 180 " + "x " * 180 + "0 0 0 0 0 0 1 h 1\n")  # garbled
    log = tmp_path / "room.log"
    log.write_text("".join(lines))
    out = _run_json(capsys, [str(log), "--max-range", "6"])
    assert out["kind"] == "carmen-raw" and out["skip_reasons"] == {"truncated": 1, "garbled": 1}
    assert out["consistent"] is True and out["scans_in_dataset"] == 12
    assert math.isfinite(out["time_s"])


@pytest.mark.data
def test_aces_corrected_json(capsys, data_dir: Path) -> None:
    out = _run_json(capsys, [str(data_dir / "carmen" / "aces-corrected.log.gz")])
    assert out["consistent"] is True
    assert out["scans"] == 437 and out["inconsistent_scans"] == []
    assert out["max_range_m"] == 8.0 and out["kind"] == "carmen-corrected"


@pytest.mark.slow
def test_figure_2_from_a_simulated_mission(capsys, tmp_path: Path) -> None:
    """Homing paper Fig. 2 from a simulated mission: office world, seed 1, a false loop
    closure (1 m) injected at 70 s of a 90 s exploration bends the middle of the corridor;
    the way back doubles its walls there. Path-local checks on the recording (virtual scans,
    4.5 m, scans within 9 m of the A* path): A->B near the start is consistent, C->D through
    the middle is not."""
    pytest.importorskip("mission.hardware.sim.robot")
    from mission.runner import RunOptions, run_mission

    rec = tmp_path / "rec"
    run_mission(
        RunOptions(
            world="office",
            seed=1,
            faults=["false-loop-closure@70:1.0"],
            explore_time_s=90.0,
            record_dir=rec,
        )
    )
    full = _run_json(capsys, [str(rec)])
    assert full["kind"] == "recording" and full["max_range_m"] == 4.5
    assert full["consistent"] is False
    a_b = _run_json(capsys, [str(rec), "--from", "0,0", "--to", "4,0"])
    assert a_b["consistent"] is True and a_b["scans"] >= 20  # measured 32
    c_d = _run_json(capsys, [str(rec), "--from", "12,0", "--to", "18,0"])
    assert c_d["consistent"] is False and c_d["inconsistent_scans"]


def test_g2o_with_scans(capsys, tmp_path: Path) -> None:
    """VERTEX_SE2 + ROBOTLASER1 data lines (g2o's format: the laser line follows its vertex)."""
    poses, ranges = _room(16)
    lines = []
    for k, (p, r) in enumerate(zip(poses, ranges, strict=True)):
        vals = " ".join(f"{v:.3f}" for v in r)
        lines.append(f"VERTEX_SE2 {k} {p[0]} {p[1]} {p[2]}\n")
        lines.append(
            f"ROBOTLASER1 0 {-math.pi} {2 * math.pi} {math.radians(1)} 30 0.01 0 360 {vals} 0 "
            f"{p[0]} {p[1]} {p[2]} {p[0]} {p[1]} {p[2]} 0 0 0 0 0 {k} host {k}\n"
        )
        if k:
            lines.append(f"EDGE_SE2 {k - 1} {k} 0.67 0 0 1 0 0 1 0 1\n")
    g2o = tmp_path / "room.g2o"
    g2o.write_text("".join(lines))
    out = _run_json(capsys, [str(g2o), "--max-range", "6"])
    assert out["kind"] == "g2o" and out["scans_in_dataset"] == 16
    assert out["consistent"] is True and out["pairs_tested"] > 20

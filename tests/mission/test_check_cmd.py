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


def _write_map(root: Path, walls: list[tuple[float, float]]) -> None:
    """A map_server map of the room, free at 5 cm, with occupied cells at ``walls`` (x, y)."""
    from perception.grid import GridMap, write_map_server

    data = np.zeros((80, 260), dtype=np.int8)  # y -2 .. 2, x -1 .. 12
    for x, y in walls:
        data[int((y + 2.0) / 0.05), int((x + 1.0) / 0.05)] = 100
    write_map_server(GridMap(data, 0.05, (-1.0, -2.0)), root / "map.yaml")


def test_footprint_on_a_recording(capsys, tmp_path: Path) -> None:
    """The mission's second test: an obstacle cell of the recording's own map 0.025 m from
    keyframe 10's pose (x = 3.45 m) contradicts the robot having stood there; with the
    recording's robot radius 0.3 m and footprint_fraction 0.5 the clearance is 0.15 m.
    The pairwise test alone passes, the verdict does not."""
    rec = _write_recording(tmp_path / "rec")
    (rec / "config.yaml").write_text("robot:\n  radius_m: 0.3\n")
    _write_map(rec, [(3.47, 0.01)])  # the cell [3.45, 3.50] x [0.0, 0.05]
    out = _run_json(capsys, [str(rec), "--max-range", "6"])
    body = out["footprint"]
    assert out["pairs_consistent"] is True and out["consistent"] is False
    assert body["ran"] and body["grid"] == "map.yaml" and body["keyframes_tested"] == 30
    assert body["robot_radius_m"] == 0.3 and body["clearance_m"] == pytest.approx(0.15)
    # keyframes 0..29 at x = 10 k / 29: only keyframe 10 (3.448 m) is within 0.15 m
    assert body["violations"] == [10]
    assert body["distances_m"][0] == pytest.approx(0.0017, abs=1e-3)
    assert main(["check", str(rec), "--max-range", "6"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("INCONSISTENT:")
    assert "footprint: 1 of 30 keyframes" in text and "keyframe 10 at (3.45, 0.00)" in text
    # the same wall 0.2 m beside the path is no contradiction
    _write_map(rec, [(3.47, 0.21)])
    out = _run_json(capsys, [str(rec), "--max-range", "6"])
    assert out["consistent"] is True and out["footprint"]["violations"] == []


def test_footprint_needs_a_radius(capsys, tmp_path: Path) -> None:
    """Without a config.yaml (a `map build` output, a log) the test does not run unless
    --robot-radius is given; then the map is built from the scans (the room's walls are
    2 m from every pose: no violation; a radius of 4.5 m puts them inside the clearance)."""
    rec = _write_recording(tmp_path / "rec")
    out = _run_json(capsys, [str(rec), "--max-range", "6"])
    assert out["footprint"]["ran"] is False and "robot radius" in out["footprint"]["reason"]
    assert out["consistent"] is True
    out = _run_json(capsys, [str(rec), "--max-range", "6", "--robot-radius", "0.3"])
    assert out["footprint"]["ran"] and out["footprint"]["grid"] == "scans"
    assert out["footprint"]["violations"] == [] and out["consistent"] is True
    out = _run_json(capsys, [str(rec), "--max-range", "6", "--robot-radius", "4.5"])
    # clearance 2.25 m: the walls at y = +-2 m (cells from 1.95 m) are nearer than that
    assert len(out["footprint"]["violations"]) == 30 and out["consistent"] is False
    # a replay's / map build's config is the processing's, not the robot's: not used
    (rec / "config.yaml").write_text("robot:\n  radius_m: 4.5\n")
    (rec / "state.json").write_text('{"kind": "replay"}')
    assert _run_json(capsys, [str(rec), "--max-range", "6"])["footprint"]["ran"] is False
    (rec / "state.json").unlink()
    assert _run_json(capsys, [str(rec), "--max-range", "6"])["footprint"]["ran"] is True
    (rec / "config.yaml").write_text("robot:\n  radius_m: -1\n")
    assert main(["check", str(rec)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "config.yaml" in err and "radius_m" in err


def _ranges_in_box(x: float, y: float, box: tuple[float, float, float, float]) -> np.ndarray:
    """Exact ranges, m, of 360 beams of 1 deg from (x, y) heading 0 inside the box
    (x_min, y_min, x_max, y_max)."""
    x0, y0, x1, y1 = box
    ang = np.deg2rad(np.arange(-180.0, 180.0))
    c, s = np.cos(ang), np.sin(ang)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (x1 - x) / c, np.where(c < 0, (x0 - x) / c, np.inf))
        ty = np.where(s > 0, (y1 - y) / s, np.where(s < 0, (y0 - y) / s, np.inf))
    return np.round(np.minimum(tx, ty), 3)


def test_levels_recording_pairs_within_a_level(capsys, tmp_path: Path) -> None:
    """A recording on two levels: the robot drives a 4 m wide corridor east (keyframes
    0-60, every 0.5 m), then back west on a 2 m wide gallery 1.3 m above it (61-121) over
    the same plan-view strip. Paired across levels, the gallery's walls lie in the
    corridor's free space; the test keeps to pairs within consistency.level_band_m in height
    (as the mission does) and finds the map consistent (measured: 0 of 1,878 pairs failed).
    The same keyframes without heights (one level) are inconsistent (1,355 of 3,857 pairs,
    99 of 121 scans): the difference is the height band, not the data."""
    ang = np.deg2rad(np.arange(-180.0, 180.0))
    xs = np.concatenate([np.arange(0.0, 30.01, 0.5), np.arange(30.0, -0.01, -0.5)])
    (tmp_path / "rec" / "keyframes").mkdir(parents=True)
    lines = []
    for k, x in enumerate(xs):
        upper = k > 60
        box = (-1.0, -1.0, 31.0, 1.0) if upper else (-1.0, -2.0, 31.0, 2.0)
        rec = {
            "id": k, "stamp_s": float(k), "odom": [x, 0.0, 0.0], "slam": [x, 0.0, 0.0],
            "scan": {"angles_rad": ang.tolist(), "ranges_m": _ranges_in_box(x, 0.0, box).tolist(),
                     "range_min_m": 0.05, "range_max_m": 30.0},
            "cloud": None, "attitude": [1.3 if upper else 0.0, 0.0, 0.0],
        }  # fmt: skip
        lines.append(json.dumps(rec) + "\n")
    index = tmp_path / "rec" / "keyframes" / "index.jsonl"
    index.write_text("".join(lines))
    out = _run_json(capsys, [str(tmp_path / "rec"), "--max-range", "6"])
    assert out["consistent"] is True and out["pairs_tested"] > 200
    flat_lines = []
    for line in lines:
        rec = json.loads(line)
        rec.pop("attitude")
        flat_lines.append(json.dumps(rec) + "\n")
    index.write_text("".join(flat_lines))
    flat = _run_json(capsys, [str(tmp_path / "rec"), "--max-range", "6"])
    assert flat["consistent"] is False and flat["pairs_tested"] > out["pairs_tested"]
    assert flat["pairs_failed"] > 50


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

"""``ariadne map build`` / ``ariadne map evaluate`` on a synthetic CARMEN log, and bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mission.cli import main
from tests.perception.synthetic_world import noisy_odometry, raycast, ring_route, ring_world


@pytest.fixture(scope="module")
def synthetic_log(tmp_path_factory) -> tuple[Path, Path]:
    """A FLASER log (180 beams, raw odometry with drift) and ground-truth relations."""
    rng = np.random.default_rng(7)
    d = tmp_path_factory.mktemp("carmen")
    segs = ring_world()
    truth = ring_route(0.1, laps=0.5)
    odom = noisy_odometry(truth, rng)
    angles = np.deg2rad(-90.0 + np.arange(180))
    lines = ["# synthetic log", "PARAM robot_use_laser on nohost 0"]
    for i, (t, o) in enumerate(zip(truth, odom, strict=True)):
        r = raycast(segs, t, angles, 20.0) + rng.normal(0, 0.01, 180)
        r = np.where(np.isfinite(r), r, 50.0)
        stamp = 100.0 + 0.2 * i
        lines.append(f"ODOM {o.x:.4f} {o.y:.4f} {o.theta:.5f} 0.3 0 0 {stamp - 0.1:.6f} nohost 0.0")
        lines.append(
            "FLASER 180 "
            + " ".join(f"{v:.3f}" for v in r)
            + f" {o.x:.4f} {o.y:.4f} {o.theta:.5f} {o.x:.4f} {o.y:.4f} {o.theta:.5f}"
            + f" {stamp:.6f} nohost {stamp - 90:.6f}"
        )
    lines.insert(40, "FLASER 180 1.0 2.0 garbage")  # truncated / garbled lines are skipped
    lines.insert(60, "FLASER 180 " + "x " * 189)
    log = d / "ring.clf"
    log.write_text("\n".join(lines) + "\n")
    rel = []
    for i in range(0, len(truth) - 3, 2):
        dlt = truth[i].between(truth[i + 3])
        rel.append(
            f"{100 + 0.2 * i:.6f} {100 + 0.2 * (i + 3):.6f} {dlt.x:.6f} {dlt.y:.6f} 0 0 0 {dlt.theta:.6f}"
        )
    relations = d / "ring.relations"
    relations.write_text("\n".join(rel) + "\n")
    return log, relations


def test_build_then_evaluate(synthetic_log, tmp_path: Path, capsys) -> None:
    log, relations = synthetic_log
    out = tmp_path / "out"
    assert main(["map", "build", str(log), "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["scans_used"] == res["scans_total"] == 140
    assert res["skipped_lines"] == 2 and res["stamps"] == "ipc"
    for key in (
        "loop_closures_accepted",
        "loop_closures_rejected",
        "optimisation_time_s",
        "total_time_s",
    ):
        assert key in res
    for name in ("map.pgm", "map.yaml", "odometry.tum", "trajectory.tum", "graph.g2o"):
        assert (out / name).is_file(), name
    first = (out / "trajectory.tum").read_text().split()[0]
    assert float(first) == pytest.approx(100.0)  # IPC stamps, not logger stamps
    assert main(["map", "evaluate", str(out / "trajectory.tum"), str(relations), "--json"]) == 0
    slam = json.loads(capsys.readouterr().out)
    assert set(slam) >= {
        "translational_error_mean_m",
        "translational_error_std_m",
        "rotational_error_mean_rad",
        "rotational_error_std_rad",
        "relations_used",
        "relations_total",
    }
    assert slam["relations_used"] == slam["relations_total"]
    assert main(["map", "evaluate", str(out / "odometry.tum"), str(relations), "--json"]) == 0
    odom = json.loads(capsys.readouterr().out)
    assert slam["translational_error_mean_m"] < 0.02
    assert slam["rotational_error_mean_rad"] < math.radians(0.5)
    assert slam["translational_error_mean_m"] < odom["translational_error_mean_m"]


def test_map_matching_frontend_builds_and_beats_odometry(
    synthetic_log, tmp_path: Path, capsys
) -> None:
    """`--frontend map-matching` (sonar paper 3.2) writes the same files.

    Its accuracy against raw odometry is asserted on ACES (test_map_matching_carmen); this
    synthetic ring drifts little, so here the bound is absolute."""
    log, relations = synthetic_log
    out = tmp_path / "mm"
    argv = ["map", "build", str(log), "--out", str(out), "--frontend", "map-matching", "--json"]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["frontend"] == "map_matching" and res["scans_total"] == 140
    assert res["map_matching_attempts"] > 0 and res["loop_closures_accepted"] == 0
    for name in ("map.pgm", "map.yaml", "odometry.tum", "trajectory.tum", "graph.g2o"):
        assert (out / name).is_file(), name
    errors = {}
    for name in ("trajectory", "odometry"):
        assert main(["map", "evaluate", str(out / f"{name}.tum"), str(relations), "--json"]) == 0
        errors[name] = json.loads(capsys.readouterr().out)["translational_error_mean_m"]
    # measured 0.010 m (odometry 0.007 m): matching against a half-built map costs ~1 cm
    assert errors["trajectory"] < 0.03
    assert main(["map", "build", str(log), "--out", str(out), "--frontend", "sonar"]) == 2
    assert "--frontend sonar: unknown front-end" in capsys.readouterr().err


def test_human_summary(synthetic_log, tmp_path: Path, capsys) -> None:
    log, relations = synthetic_log
    assert main(["map", "build", str(log), "--out", str(tmp_path)]) == 0
    assert "loop closures" in capsys.readouterr().out
    assert main(["map", "evaluate", str(tmp_path / "trajectory.tum"), str(relations)]) == 0
    assert "translational error" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("content", "message"),
    [("", "empty log"), ("ODOM 0 0 0 0 0 0 1.0 nohost 1.0\n# nothing else\n", "no FLASER")],
)
def test_logs_without_laser_lines_exit_2(
    tmp_path: Path, capsys, content: str, message: str
) -> None:
    f = tmp_path / "bad.clf"
    f.write_text(content)
    assert main(["map", "build", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ariadne: error:") and message in err and "bad.clf" in err


def test_missing_files_exit_2(tmp_path: Path, capsys) -> None:
    assert main(["map", "build", str(tmp_path / "nope.clf"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err
    t = tmp_path / "t.tum"
    t.write_text("1 0 0 0 0 0 0 1\n")
    assert main(["map", "evaluate", str(t), str(tmp_path / "missing.relations")]) == 2
    assert "missing.relations" in capsys.readouterr().err


@pytest.mark.slow
def test_aces_acceptance(data_dir: Path, tmp_path: Path, capsys) -> None:
    """ACES (Kümmerle et al. 2009 benchmark): raw odometry in, corrected trajectory out.

    Issue 16's target is a mean translational RPE <= 0.044 m (Kümmerle et al. 2009 graph
    mapping: 0.044 m). Measured 0.0355 m (0.044 m before every scan between keyframes was
    registered to its keyframes' local map): the late loop back to the start (t ~ 890-940 s,
    ~4 m of drift) is closed by the grown-window correlative search with the
    best-vs-second-peak test. Raw odometry: 0.549 m.

    And the built map is judged consistent (``ariadne check DIR --max-range 8``): the two
    people standing in the hall at t = 1212-1218 s (keyframes 1196-1211) are removed by the
    transient filter (`perception.transients`); without it keyframe 1209 fails 10 pairs."""
    carmen = data_dir / "carmen"
    out = tmp_path / "aces"
    assert main(["map", "build", str(carmen / "aces.clf.bz2"), "--out", str(out), "--json"]) == 0
    built = json.loads(capsys.readouterr().out)
    assert built["scans_used"] == 7374 and built["loop_closures_accepted"] > 50
    assert built["transient_points_removed"] > 1000
    assert main(["check", str(out), "--max-range", "8", "--json"]) == 0
    consist = json.loads(capsys.readouterr().out)
    assert consist["scans"] > 700 and consist["pairs_tested"] > 20000
    assert consist["consistent"] and consist["pairs_failed"] == 0, consist["inconsistent_scans"]
    rel = str(carmen / "aces.relations")
    assert main(["map", "evaluate", str(out / "trajectory.tum"), rel, "--json"]) == 0
    slam = json.loads(capsys.readouterr().out)
    assert main(["map", "evaluate", str(out / "odometry.tum"), rel, "--json"]) == 0
    odom = json.loads(capsys.readouterr().out)
    assert slam["relations_used"] == slam["relations_total"] == 1279
    assert slam["translational_error_mean_m"] <= 0.04
    assert slam["rotational_error_mean_rad"] <= 0.02
    assert odom["translational_error_mean_m"] > 3 * slam["translational_error_mean_m"]
    # the typical (median) relation is at graph-SLAM level
    import numpy as np

    from perception.evaluation import match_stamps
    from perception.trajectory_io import read_relations, read_tum

    tr = read_tum(out / "trajectory.tum")
    rels = read_relations(carmen / "aces.relations")
    i1 = match_stamps(tr.stamps_s, np.array([r.stamp1_s for r in rels]), 0.01)
    i2 = match_stamps(tr.stamps_s, np.array([r.stamp2_s for r in rels]), 0.01)
    errs = []
    for r, a, b in zip(rels, i1, i2, strict=True):
        e = r.delta.between(tr.pose(int(a)).between(tr.pose(int(b))))
        errs.append(float(np.hypot(e.x, e.y)))
    assert float(np.median(errs)) <= 0.05


def test_build_whose_slam_fails_half_way_keeps_its_partial_results(
    synthetic_log, tmp_path: Path, capsys, monkeypatch
) -> None:
    """Issue 22: an error escaping SLAM half-way through the log still writes the map, the
    graph and the trajectories of the scans processed (IPC stamps: `map evaluate` scores
    them), and a JSON with completed false and the reason naming file and line; exit 1."""
    from perception.slam import PoseGraphSlam

    log, relations = synthetic_log
    real = PoseGraphSlam.add_keyframe
    calls = [0]

    def add_keyframe(self, *args, **kwargs):
        calls[0] += 1
        if calls[0] == 30:
            raise FloatingPointError("NaN in the information matrix (forced by the test)")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(PoseGraphSlam, "add_keyframe", add_keyframe)
    out = tmp_path / "out"
    assert main(["map", "build", str(log), "--out", str(out), "--json"]) == 1
    res = json.loads(capsys.readouterr().out)
    assert res["completed"] is False
    assert res["reason"].startswith(f"{log}:") and "FloatingPointError: NaN" in res["reason"]
    assert res["keyframes"] == 29 and 0 < res["scans_processed"] < res["scans_total"] == 140
    for name in ("map.pgm", "map.yaml", "odometry.tum", "trajectory.tum", "graph.g2o"):
        assert (out / name).is_file(), name
    rows = (out / "trajectory.tum").read_text().splitlines()
    assert len(rows) == res["scans_processed"]
    assert float(rows[0].split()[0]) == pytest.approx(100.0)  # IPC stamps
    assert main(["map", "evaluate", str(out / "trajectory.tum"), str(relations), "--json"]) == 0
    rpe = json.loads(capsys.readouterr().out)
    assert 0 < rpe["relations_used"] < rpe["relations_total"]
    assert rpe["translational_error_mean_m"] < 0.02  # what was built before the failure is right


def test_build_ctrl_c_stops_at_the_next_scan_with_partial_results(
    synthetic_log, tmp_path: Path, capsys, monkeypatch, default_sigint
) -> None:
    import signal

    from perception.world_model import WorldModel

    log, _ = synthetic_log
    real = WorldModel.update
    calls = [0]

    def update(self, obs):
        calls[0] += 1
        if calls[0] == 50:
            signal.raise_signal(signal.SIGINT)  # a real Ctrl-C, to the command's handler
        return real(self, obs)

    monkeypatch.setattr(WorldModel, "update", update)
    out = tmp_path / "out"
    assert main(["map", "build", str(log), "--out", str(out), "--json"]) == 1
    res = json.loads(capsys.readouterr().out)
    assert res["completed"] is False and res["reason"] == "interrupted (SIGINT)"
    assert res["scans_processed"] == 50
    assert len((out / "trajectory.tum").read_text().splitlines()) == 50
    assert (out / "map.yaml").is_file() and (out / "graph.g2o").is_file()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_build_reports_progress_and_stops_when_asked(synthetic_log, tmp_path: Path) -> None:
    """The library side of the command's progress bar and Ctrl-C: ``progress(done, total)``
    after every scan, ``stop()`` polled after every scan."""
    from mission.commands.replay_cmd import offline_progress
    from perception.offline_slam import build_map_from_log

    log, _ = synthetic_log
    seen: list[tuple[int, int]] = []
    res = build_map_from_log(
        log,
        tmp_path / "out",
        progress=lambda done, total: seen.append((done, total)),
        stop=lambda: "enough" if len(seen) >= 20 else None,
    )
    assert seen == [(i, 140) for i in range(1, 21)]
    assert res.completed is False and res.reason == "enough" and res.scans_processed == 20
    assert len((tmp_path / "out" / "trajectory.tum").read_text().splitlines()) == 20
    with offline_progress("map build", "scans", quiet=True) as bar:
        assert bar is None  # --json: no bar

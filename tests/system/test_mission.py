"""End-to-end missions in the simulator: map homing, fault -> rewind, kill + resume.

Short exploration budgets keep the suite fast; the 20-seed acceptance sweep is
``scripts/mission_sweep.py`` (numbers in the executive's report).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.system.cli import run_command

pytest.importorskip("mission.hardware.sim.robot")

from mission.cli import main
from mission.recording import read_events, read_state
from mission.runner import RunOptions, resume_mission, run_mission

pytestmark = [pytest.mark.slow]

EXPLORE_S = 60.0
# late in the exploration: the map around the robot, where the way home starts, is bent
FAULT = "false-loop-closure@50:1.0"


def _check_recording(rec: Path) -> None:
    for name in (
        "config.yaml",
        "tree.yaml",
        "events.jsonl",
        "odometry.tum",
        "slam.tum",
        "ground_truth.tum",
        "graph.g2o",
        "map.pgm",
        "map.yaml",
        "state.json",
        "keyframes/index.jsonl",
    ):
        assert (rec / name).is_file(), name
    assert list((rec / "keyframes").glob("*.pcd"))
    kinds = {e["event"] for e in read_events(rec)}
    assert {"mission_started", "status", "consistency_check", "homing_decision"} <= kinds
    assert "sim" in read_state(rec)


def test_office_seed1_goes_home_by_map(capsys, tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    code = main(
        [
            "run",
            "--world",
            "office",
            "--seed",
            "1",
            "--explore-time",
            f"{EXPLORE_S:g}",
            "--record",
            str(rec),
            "--json",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 0, out
    assert out["outcome"] == "home" and out["homing_mode"] == "map"
    assert out["final_distance_to_start_m"] <= 0.5  # ground truth; home tolerance 0.3 m
    assert out["collisions"] == 0
    assert out["consistency_checks"] and all(c["consistent"] for c in out["consistency_checks"])
    assert out["rewind"] is None and out["keyframes"] > 20
    assert out["mission_time_s"] > EXPLORE_S
    _check_recording(rec)


def test_office_false_loop_closure_is_detected_and_rewound(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    r = run_mission(
        RunOptions(world="office", seed=1, faults=[FAULT], explore_time_s=EXPLORE_S, record_dir=rec)
    )
    assert r.fault_detected, r.consistency_checks
    assert r.homing_mode == "rewind" and r.outcome == "home", r.reason
    assert r.final_distance_to_start_m is not None and r.final_distance_to_start_m <= 1.0
    assert r.collisions == 0
    assert r.rewind is not None and r.rewind["steps"] > 0
    assert r.rewind["mean_deviation_m"] is not None and r.rewind["mean_deviation_m"] < 0.5
    decisions = [e for e in read_events(rec) if e["event"] == "homing_decision"]
    assert decisions[-1]["mode"] == "rewind"


def test_office_solver_failure_is_contained_and_the_robot_comes_home(
    capsys, tmp_path: Path
) -> None:
    """Issue 22: a real GTSAM failure ("Indeterminate linear system") in the middle of the
    exploration is contained in SLAM; the mission goes on and comes home; its JSON and the
    event log name the factors dropped."""
    rec = tmp_path / "rec"
    argv = ["run", "--world", "office", "--seed", "1", "--explore-time", f"{EXPLORE_S:g}"]
    code = main([*argv, "--fault", "solver-failure@40", "--record", str(rec), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["outcome"] == "home", out["reason"]
    assert out["final_distance_to_start_m"] <= 0.5 and out["collisions"] == 0
    [failure] = out["slam_failures"]
    assert failure["t"] >= 40.0 and failure["recovered"] is True
    assert "Indeterminate linear system" in failure["error"]
    assert [f["action"] for f in failure["factors"]] == ["dropped", "replaced by odometry"]
    events = [e for e in read_events(rec) if e["event"] == "slam_solver_failure"]
    assert len(events) == 1 and events[0]["keyframe"] == failure["keyframe"]
    assert [f["kind"] for f in out["faults"]] == ["solver-failure"]


def test_killed_during_homing_then_resumed_gets_home(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    cmd = run_command(
        "office", 1, "--fault", FAULT, "--explore-time", f"{EXPLORE_S:g}", "--record", str(rec)
    )
    # 25 s into the rewind: os._exit, no cleanup (like SIGKILL)
    cmd += ["--json", "--crash-at", f"{EXPLORE_S + 25:g}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 137, proc.stderr[-2000:]
    state = read_state(rec)
    assert state["outcome"] is None and state["homing_mode"] == "rewind"
    assert state["rewind_state"].get("last_keyframe_id") is not None
    assert state["sim"]["time_s"] >= EXPLORE_S + 20
    r = resume_mission(rec)
    assert r.resumed and r.outcome == "home", r.reason
    assert r.homing_mode == "rewind"
    # it continued from where the robot really was: no second exploration, home soon
    assert r.mission_time_s < EXPLORE_S + 200
    assert r.final_distance_to_start_m is not None and r.final_distance_to_start_m <= 1.0
    assert r.collisions == 0
    kinds = [e["event"] for e in read_events(rec)]
    assert "mission_resumed" in kinds and kinds[-1] == "mission_ended"
    assert main(["resume", str(rec)]) == 2  # the mission has ended: nothing to resume


def test_a_resumed_mission_reports_the_solver_failures_of_the_first_run(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    cmd = run_command("office", 1)
    cmd += ["--fault", "solver-failure@20", "--explore-time", "30", "--record", str(rec)]
    cmd += ["--json", "--crash-at", "40"]  # during homing: os._exit, no cleanup
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 137, proc.stderr[-2000:]
    [first] = read_state(rec)["slam_failures"]
    assert first["recovered"] is True and first["t"] >= 20.0
    r = resume_mission(rec)
    assert r.resumed and r.outcome == "home", r.reason
    assert r.slam_failures == [first]  # replayed into the graph, not contained a second time
    events = [e for e in read_events(rec) if e["event"] == "slam_solver_failure"]
    assert len(events) == 1


def test_ctrl_c_stops_the_robot_and_flushes_the_recording(tmp_path: Path) -> None:
    import signal
    import time

    rec = tmp_path / "rec"
    cmd = run_command("catacomb", 3)
    cmd += ["--explore-time", "300", "--record", str(rec), "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:  # wait until it is exploring (10 s mission time)
            try:
                if read_state(rec)["mission_time_s"] >= 10.0:
                    break
            except Exception:
                pass
            time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err[-2000:]
    result = json.loads(out)
    assert result["outcome"] == "aborted" and "Ctrl-C" in result["reason"]
    state = read_state(rec)
    assert state["outcome"] == "aborted"
    assert state["sim"]["command"] == [0.0, 0.0]  # stopped
    events = list(read_events(rec))
    assert events[-1]["event"] == "mission_ended" and events[-1]["outcome"] == "aborted"
    assert (rec / "map.pgm").is_file() and (rec / "graph.g2o").is_file()


TURN_BACK_TREE = """
sequence:
  name: mission
  memory: true
  children:
    - failure_is_success:
        name: exploration_phase
        child:
          selector:
            name: explore_until_done
            memory: false
            children:
              - TurnBackDue: {name: turn_back}
              - ExplorationComplete: {}
              - Explore: {replan_period_s: 2.0}
    - selector:
        name: go_home
        memory: true
        children:
          - IsHome: {name: already_home}
          - RewindTrajectory: {}
    - Stop: {}
"""


def _turn_back_mission(tmp_path: Path, config: str) -> tuple[Any, dict[str, Any]]:
    """Office seed 1 with TURN_BACK_TREE and ``config``: home by rewind, no collision; the
    result and the ``turn_back`` event."""
    tree, cfg, rec = tmp_path / "t.yaml", tmp_path / "c.yaml", tmp_path / "rec"
    tree.write_text(TURN_BACK_TREE)
    cfg.write_text(config)
    r = run_mission(
        RunOptions(world="office", seed=1, tree=str(tree), config_path=cfg, record_dir=rec)
    )
    assert r.outcome == "home" and r.homing_mode == "rewind", r.reason
    assert r.final_distance_to_start_m is not None and r.final_distance_to_start_m <= 0.5
    assert r.collisions == 0
    (turn,) = [e for e in read_events(rec) if e["event"] == "turn_back"]
    return r, turn


def test_turn_back_leaves_the_rewind_home_inside_the_time_limit(tmp_path: Path) -> None:
    """A mission limit of 160 s and the 300 s exploration budget: the turn-back rule ends the
    exploration while a rewind home (the slowest way home) still fits, and the rewind the
    estimate was made for comes home before the limit."""
    r, turn = _turn_back_mission(tmp_path, "executive:\n  mission_time_limit_s: 160\n")
    assert 40.0 < turn["elapsed_s"] < 160.0 - 30.0  # well before the 300 s budget
    assert r.homing_started_s == pytest.approx(turn["elapsed_s"], abs=0.2)
    rewind_s = r.mission_time_s - turn["elapsed_s"]
    # the estimate with the default margin (1.2) covers the rewind, and is not far above it
    assert turn["rewind"]["duration_s"] * 1.2 >= rewind_s >= 0.7 * turn["rewind"]["duration_s"]
    assert r.mission_time_s < 160.0


def test_turn_back_by_the_battery_arrives_with_the_reserve(tmp_path: Path) -> None:
    """A battery of 250 s (the simulator drains it linearly; the mission limit 1800 s): the
    turn-back rule measures the drain and ends the exploration while the rewind home leaves
    the reserve (10 %) in the battery."""
    r, turn = _turn_back_mission(tmp_path, "executive:\n  battery_capacity_s: 250\n")
    assert turn["limited_by"] == "battery"
    assert 1.0 - r.mission_time_s / 250.0 >= 0.1  # the charge left at home

"""`ariadne calibrate` and the calibration pattern (sonar mapping paper 3.1)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mission.calibration import (
    SynchroArcRobot,
    calibrate_robot,
    drive_calibration_pattern,
    simulator_synchro_available,
)
from mission.cli import main
from perception.config import OdometryCalibrationConfig
from perception.geometry import normalize_angle
from perception.odometry import fit_calibration, load_calibration

A, B, C = 0.015, -2.2, 0.004


def _robot(seed: int) -> SynchroArcRobot:
    return SynchroArcRobot(
        A, B, C, np.random.default_rng(seed), distance_noise=0.01, heading_noise_radps=0.002
    )


def test_pattern_legs_measure_the_true_arc() -> None:
    robot = SynchroArcRobot(A, B, 0.0)  # noise-free
    cfg = OdometryCalibrationConfig(directions=6, repetitions=1, method="endpoint")
    samples = drive_calibration_pattern(robot, cfg)
    assert len(samples) == 12
    for s in samples:
        assert s.curvature_per_m == pytest.approx(A * math.sin(s.direction_rad + B), abs=2e-4)
    # forward and back: the robot ends near where it started
    assert math.hypot(robot.ground_truth().x, robot.ground_truth().y) < 0.1


@pytest.mark.parametrize("method", ["endpoint", "heading"])
def test_calibration_recovers_sine_and_cuts_drift_5x(method: str) -> None:
    cfg = OdometryCalibrationConfig(method=method)
    result = calibrate_robot(
        lambda: _robot(1),
        cfg,
        true_parameters={"amplitude_per_m": A, "phase_rad": B, "offset_per_m": C},
        drift_robot=lambda: _robot(2),
    )
    assert result.relative_errors is not None and result.drift is not None
    assert result.relative_errors["amplitude"] < 0.10
    assert result.relative_errors["phase"] < 0.10
    assert result.calibration["offset_per_m"] == pytest.approx(C, abs=0.1 * A)
    assert result.drift["length_m"] == 50.0
    assert abs(result.drift["raw_heading_error_rad"]) > 0.5
    assert result.drift["reduction"] >= 5.0


# A synchro robot as in the paper: the heading error is dominated by the arcs (radius 100 m
# at worst), not by the random walk. At the simulator's tracked-robot default heading noise
# (0.006 rad/sqrt(m)) a 50 m drive wanders ~0.04 rad at random, a fifth of the default arcs'
# 0.2 rad, so neither the 10 % fit nor the 5x reduction is measurable there.
SYNCHRO_PROFILE = """\
robot:
  synchro_curvature_amplitude_per_m: 0.01
  synchro_curvature_phase_rad: 0.6
simulator:
  noise:
    heading_sigma: 0.001
"""


@pytest.mark.skipif(not simulator_synchro_available(), reason="simulator synchro drive missing")
@pytest.mark.parametrize("method", ["heading", "endpoint"])
def test_cli_simulator_calibration(method: str, capsys, tmp_path: Path) -> None:
    cfg = tmp_path / "synchro.yaml"
    cfg.write_text(SYNCHRO_PROFILE)
    out = tmp_path / "calib.yaml"
    code = main(["calibrate", "--world", "office", "--seed", "3", "--method", method,
                 "--config", str(cfg), "--out", str(out), "--json"])  # fmt: skip
    assert code == 0
    res = json.loads(capsys.readouterr().out)
    assert res["source"] == "simulator:office:3"
    assert res["true_parameters"]["amplitude_per_m"] == 0.01
    # acceptance: the simulator's true sine parameters within 10 %, drift cut >= 5x
    assert res["relative_errors"]["amplitude"] < 0.10
    assert res["relative_errors"]["phase"] < 0.10
    assert res["drift"]["length_m"] == 50.0
    assert abs(res["drift"]["raw_heading_error_rad"]) > 0.4
    assert res["drift"]["reduction"] >= 5.0
    cal = load_calibration(out)
    assert cal.amplitude_per_m == pytest.approx(res["calibration"]["amplitude_per_m"])
    assert abs(normalize_angle(cal.phase_rad - 0.6)) < 0.1 * math.pi / 2


@pytest.mark.skipif(not simulator_synchro_available(), reason="simulator synchro drive missing")
def test_calibration_file_corrects_the_simulated_odometry(tmp_path: Path) -> None:
    """The written file, loaded through the config, is what the corrected odometry uses."""
    from mission.calibration import _hall_world, heading_drift
    from mission.config import load_config
    from mission.hardware.sim.robot import SimRobot
    from perception.odometry import OdometryCalibration, calibration_from_config

    (tmp_path / "synchro.yaml").write_text(SYNCHRO_PROFILE + "  seed: 7\n")
    cfg = load_config(tmp_path / "synchro.yaml")
    cfg.robot.drive = "synchro"
    cfg.sensors.depth_cameras = []
    cfg.sensors.lidar.enabled = False
    OdometryCalibration(0.0098, 0.61, 0.0).write(tmp_path / "c.yaml")
    cal = calibration_from_config(
        OdometryCalibrationConfig(enabled=True, calibration_file=str(tmp_path / "c.yaml"))
    )
    assert cal is not None
    direction = math.pi / 2 - 0.6  # where the arcs are tightest
    robot = SimRobot(cfg, _hall_world(50.0, -direction, 7))
    drift = heading_drift(robot, cal, 50.0, direction)
    assert abs(drift.raw_heading_error_rad) > 0.4
    assert drift.reduction >= 5.0
    assert drift.corrected_position_error_m < 0.2 * drift.raw_position_error_m


def test_cli_reference_robot_fallback(monkeypatch, capsys) -> None:
    import mission.calibration as calib

    monkeypatch.setattr(calib, "simulator_synchro_available", lambda: False)
    assert main(["calibrate", "--seed", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert "reference" in res["source"] and res["notes"]
    assert res["relative_errors"]["amplitude"] < 0.10
    assert res["drift"]["reduction"] >= 5.0


def test_cli_csv(capsys, tmp_path: Path) -> None:
    f = tmp_path / "drives.csv"
    rows = ["direction_deg,d,alpha"]
    for deg in range(0, 360, 30):
        k = A * math.sin(math.radians(deg) + B)
        rows.append(f"{deg},3.0,{3.0 * k:.6f}")
    f.write_text("\n".join(rows) + "\n")
    out = tmp_path / "c.yaml"
    assert main(["calibrate", "--csv", str(f), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "12 drives" in text and "wrote" in text
    cal = load_calibration(out)
    assert cal.amplitude_per_m == pytest.approx(A, rel=1e-3)
    assert cal.phase_rad == pytest.approx(B, abs=1e-3)


def test_cli_errors_exit_2(capsys, tmp_path: Path) -> None:
    assert main(["calibrate", "--method", "laser"]) == 2
    assert "--method" in capsys.readouterr().err
    f = tmp_path / "bad.csv"
    f.write_text("direction,dx,dy\n0,1,x\n")
    assert main(["calibrate", "--csv", str(f)]) == 2
    err = capsys.readouterr().err
    assert "bad.csv:2" in err and err.count("\n") == 1


def test_fit_from_pattern_matches_cli_model() -> None:
    cfg = OdometryCalibrationConfig(method="heading", directions=8, repetitions=1)
    fit = fit_calibration(drive_calibration_pattern(_robot(5), cfg))
    assert fit.amplitude_per_m == pytest.approx(A, rel=0.1)

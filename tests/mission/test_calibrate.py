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


def test_cli_simulator_calibration(capsys, tmp_path: Path) -> None:
    out = tmp_path / "calib.yaml"
    code = main(["calibrate", "--world", "office", "--seed", "3", "--method", "heading",
                 "--out", str(out), "--json"])  # fmt: skip
    assert code == 0
    res = json.loads(capsys.readouterr().out)
    assert res["relative_errors"]["amplitude"] < 0.10
    assert res["relative_errors"]["phase"] < 0.10
    assert res["drift"]["reduction"] >= 5.0
    if not simulator_synchro_available():
        assert "reference" in res["source"] and res["notes"]
    cal = load_calibration(out)
    assert cal.amplitude_per_m == pytest.approx(res["calibration"]["amplitude_per_m"])
    assert abs(normalize_angle(cal.phase_rad - res["true_parameters"]["phase_rad"])) < 0.16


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

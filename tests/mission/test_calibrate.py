"""`ariadne calibrate` and the calibration pattern (sonar mapping paper 3.1)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from mission.calibration import (
    SynchroArcRobot,
    calibrate_robot,
    drive_calibration_pattern,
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


# Out of the box: the default configuration with the synchro drive (A = 0.004 1/m,
# B = 0.6 rad, NoiseConfig's synchro profile), exactly what a user runs. The seeds are the
# weakest of scripts/calibration_sweep.py over seeds 1-10 (seed 2: lowest drift reduction,
# 5: largest amplitude error); the sweep measured A <= 3.7 %, B <= 2.4 %, reduction >= 11x.
@pytest.mark.parametrize("seed", [2, 5])
@pytest.mark.parametrize("method", ["heading", "endpoint"])
def test_cli_simulator_calibration_out_of_the_box(
    method: str, seed: int, capsys, tmp_path: Path
) -> None:
    out = tmp_path / "calib.yaml"
    config = tmp_path / "synchro.yaml"
    config.write_text("robot:\n  drive: synchro\n")  # the drive only: no noise overrides
    code = main(["calibrate", "--world", "office", "--seed", str(seed), "--method", method,
                 "--config", str(config), "--out", str(out), "--json"])  # fmt: skip
    assert code == 0
    res = json.loads(capsys.readouterr().out)
    assert res["source"] == f"simulator:office:{seed}"
    assert not any("robot.drive" in n or "standard errors" in n for n in res["notes"])
    assert res["true_parameters"] == {"amplitude_per_m": 0.004, "phase_rad": 0.6,
                                      "offset_per_m": 0.0}  # fmt: skip
    # acceptance: the simulator's true sine parameters within 10 %, drift cut >= 5x
    assert res["relative_errors"]["amplitude"] < 0.10
    assert res["relative_errors"]["phase"] < 0.10
    assert res["drift"]["length_m"] == 50.0
    assert abs(res["drift"]["raw_heading_error_rad"]) > 0.15  # ~A * 50 m
    assert res["drift"]["reduction"] >= 5.0
    # the least squares' own error estimate: repeated until A, B are known to 2 %
    c = res["calibration"]
    assert 0.0 < c["amplitude_stderr_per_m"] <= 0.02 * c["amplitude_per_m"]
    assert 0.0 < c["phase_stderr_rad"] <= 0.02 * math.pi / 2
    # every round drives the whole pattern once more: each direction forwards and backwards,
    # repeated as often as the note says (short legs: more repetitions)
    reps = [re.search(r"legs [0-9.]+ m, (\d+) repetitions", n) for n in res["notes"]]
    (repetitions,) = [int(m.group(1)) for m in reps if m]
    per_round = 2 * OdometryCalibrationConfig().directions * repetitions
    assert res["rounds"] >= 1 and res["samples"] == per_round * res["rounds"]
    cal = load_calibration(out)
    assert cal.amplitude_per_m == pytest.approx(c["amplitude_per_m"])
    assert cal.amplitude_stderr_per_m == pytest.approx(c["amplitude_stderr_per_m"])
    assert abs(normalize_angle(cal.phase_rad - 0.6)) < 0.1 * math.pi / 2


def test_synchro_noise_profile_defaults() -> None:
    """The synchro drive's random errors are a fraction of the tracks' (tracked unchanged)."""
    from mission.config import NoiseConfig

    n = NoiseConfig()
    assert n.drive_profile("tracked") == (0.02, 0.05, 0.006, 0.01)
    lin, ang, head, scale = n.drive_profile("synchro")
    assert head == pytest.approx(0.001) and ang == pytest.approx(0.05 / 6)
    assert lin == pytest.approx(0.005) and scale == pytest.approx(0.0025)
    quiet = NoiseConfig(slip_linear_sigma=0, slip_angular_sigma=0, heading_sigma=0, scale_bias=0)
    assert quiet.drive_profile("synchro") == (0.0, 0.0, 0.0, 0.0)
    assert NoiseConfig(synchro_heading_factor=1.0).drive_profile("synchro")[2] == 0.006


def test_drift_drive_is_independent_of_the_calibration_drives(monkeypatch) -> None:
    import mission.hardware.sim.robot as sim_robot
    from mission.calibration import DRIFT_SEED_OFFSET, calibrate_in_simulator

    seeds: list[int] = []
    real = sim_robot.SimRobot

    def recording(config, world=None):
        seeds.append(config.simulator.seed)
        assert config.robot.drive == "synchro"
        return real(config, world)

    monkeypatch.setattr(sim_robot, "SimRobot", recording)
    res = calibrate_in_simulator("office", 4, "heading")  # default config: drive tracked
    assert seeds == [4, 4 + DRIFT_SEED_OFFSET]  # the same noise model, another stream
    assert any("robot.drive is 'tracked'" in n for n in res.notes)
    assert res.drift is not None and res.drift["reduction"] >= 5.0


def test_pattern_is_repeated_until_the_fit_is_precise() -> None:
    from mission.calibration import MAX_ROUNDS

    cfg = OdometryCalibrationConfig(method="heading", directions=8, repetitions=1)

    def weak() -> SynchroArcRobot:  # no arcs at all: A never becomes known to 2 %
        return SynchroArcRobot(0.0, 0.0, 0.0, np.random.default_rng(3), 0.01, 0.002)

    res = calibrate_robot(weak, cfg)
    assert res.rounds == MAX_ROUNDS and res.samples == MAX_ROUNDS * 16
    assert any("standard errors" in n for n in res.notes)
    res = calibrate_robot(lambda: SynchroArcRobot(A, B, C), cfg)  # noise-free: one round
    assert res.rounds == 1 and res.samples == 16 and not res.notes
    res = calibrate_robot(weak, cfg, target_rel_stderr=None)
    assert res.rounds == 1


def test_calibration_file_corrects_the_simulated_odometry(tmp_path: Path) -> None:
    """The written file, loaded through the config, is what the corrected odometry uses."""
    from mission.calibration import _hall_world, heading_drift
    from mission.config import load_config
    from mission.hardware.sim.robot import SimRobot
    from perception.odometry import OdometryCalibration, calibration_from_config

    cfg = load_config(None, environ={})
    cfg.robot.drive = "synchro"  # defaults: A = 0.004 1/m, B = 0.6 rad
    cfg.simulator.seed = 7
    cfg.sensors.depth_cameras = []
    cfg.sensors.lidar.enabled = False
    OdometryCalibration(0.0039, 0.61, 0.0).write(tmp_path / "c.yaml")
    cal = calibration_from_config(
        OdometryCalibrationConfig(enabled=True, calibration_file=str(tmp_path / "c.yaml"))
    )
    assert cal is not None
    direction = math.pi / 2 - 0.6  # where the arcs are tightest
    robot = SimRobot(cfg, _hall_world(50.0, -direction, 7))
    drift = heading_drift(robot, cal, 50.0, direction)
    assert abs(drift.raw_heading_error_rad) > 0.15
    assert drift.reduction >= 5.0
    assert drift.corrected_position_error_m < 0.2 * drift.raw_position_error_m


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
    # real measurements with a bad row: one line naming file:line, exit 2
    good = "".join(f"{d},3.0,0.01\n" for d in range(0, 360, 60))
    cases = {
        "0,1,x\n": 2,  # not a number
        "0,1\n": 2,  # missing column
        "0,1,nan\n": 2,  # not finite
        "0,0,0\n": 2,  # end point == start point
        good + '"7\n",1,0.1\n1,2,y\n': 10,  # quoted field over two lines: physical line
    }
    for body, line in cases.items():
        f.write_text("direction,dx,dy\n" + body)
        assert main(["calibrate", "--csv", str(f)]) == 2
        err = capsys.readouterr().err
        assert f"bad.csv:{line}:" in err and err.count("\n") == 1, err
    f.write_bytes(b"direction,dx,dy\n0,1,0.01\n1,1,\xff\n")
    assert main(["calibrate", "--csv", str(f)]) == 2
    err = capsys.readouterr().err
    assert "bad.csv:3: not UTF-8" in err and err.count("\n") == 1
    f.write_text("direction_deg,d,alpha\n0,3,0.01\n90,3,0.02\n")
    assert main(["calibrate", "--csv", str(f)]) == 2
    err = capsys.readouterr().err
    assert "bad.csv: need at least 4" in err and err.count("\n") == 1


def test_fit_from_pattern_matches_cli_model() -> None:
    cfg = OdometryCalibrationConfig(method="heading", directions=8, repetitions=1)
    fit = fit_calibration(drive_calibration_pattern(_robot(5), cfg))
    assert fit.amplitude_per_m == pytest.approx(A, rel=0.1)

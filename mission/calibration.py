"""Drive the odometry calibration pattern of the sonar mapping paper (3.1) on a robot.

The pattern: at each of ``directions`` evenly spaced drive directions (relative to the
chassis) the robot turns in place, drives ``drive_length_m`` straight by odometry and back
again. Each leg is one measurement: its end point in the leg's start frame (method 1) or its
path length and heading change (method 2), taken from the robot's ground truth the way a
person with a tape measure / protractor would take it on a real robot. The samples are fitted
with `perception.odometry.fit_calibration` (length-weighted, residual outlier rejection,
standard errors), and the pattern is driven again until the standard errors of A and B are
small (`calibrate_robot`). The 50 m heading-drift check is an independent test drive on a
robot with its own noise stream, not one of the calibration drives.

`SynchroArcRobot` is a minimal reference synchro-drive (Robot protocol + ``ground_truth``):
commanded straight drives are arcs with ``1/r = A sin(phi + B) + C``, phi the drive direction
relative to the chassis. It is used by the tests and as the kinematic reference for the
simulator's synchro option.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from perception.config import OdometryCalibrationConfig
from perception.errors import DataError, InputError
from perception.geometry import Pose2, normalize_angle
from perception.observation import Observation
from perception.odometry import (
    CalibrationSample,
    CorrectedOdometry,
    OdometryCalibration,
    fit_calibration,
    read_calibration_csv,
)

if TYPE_CHECKING:
    from mission.config import AriadneConfig

log = logging.getLogger(__name__)


class CalibrationRobot(Protocol):
    """What the pattern needs: the Robot protocol plus ground truth in the start frame."""

    def read(self) -> Observation: ...
    def command(self, linear_mps: float, angular_radps: float) -> None: ...
    def step(self, dt_s: float) -> None: ...
    def stop(self) -> None: ...
    def ground_truth(self) -> Pose2 | None: ...


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


class SynchroArcRobot:
    """Reference synchro-drive kinematics (sonar mapping paper 3.1, Fig. 1-2).

    Commanded rotation turns the wheels (the drive direction relative to the chassis,
    ``torsion``) and the heading; commanded translation follows an arc of curvature
    ``A sin(torsion + B) + C``. Odometry integrates the commands (straight lines) with
    optional Gaussian noise; the truth integrates the arcs exactly.

    :param amplitude_per_m: A, 1/m. :param phase_rad: B. :param offset_per_m: C, 1/m.
    :param rng: noise generator (None: noise-free).
    :param distance_noise: odometry distance sigma, fraction of each step.
    :param heading_noise_radps: true heading random walk, rad per sqrt(s) while driving.
    """

    def __init__(
        self,
        amplitude_per_m: float,
        phase_rad: float,
        offset_per_m: float = 0.0,
        rng: np.random.Generator | None = None,
        distance_noise: float = 0.0,
        heading_noise_radps: float = 0.0,
        initial_torsion_rad: float = 0.0,
    ) -> None:
        self.A, self.B, self.C = amplitude_per_m, phase_rad, offset_per_m
        self.rng = rng
        self.distance_noise = distance_noise
        self.heading_noise = heading_noise_radps
        self.clock = _Clock()
        self.torsion = initial_torsion_rad
        self._true = Pose2()
        self._odom = Pose2()
        self._v = 0.0
        self._w = 0.0

    def curvature_per_m(self, torsion_rad: float) -> float:
        return self.A * math.sin(torsion_rad + self.B) + self.C

    def read(self) -> Observation:
        return Observation(stamp_s=self.clock.now(), T_odom_base=self._odom)

    def command(self, linear_mps: float, angular_radps: float) -> None:
        self._v, self._w = float(linear_mps), float(angular_radps)

    def stop(self) -> None:
        self._v = self._w = 0.0

    def close(self) -> None:
        self.stop()

    def ground_truth(self) -> Pose2:
        return self._true

    def step(self, dt_s: float) -> None:
        ds = self._v * dt_s
        dth = self._w * dt_s
        kappa = self.curvature_per_m(self.torsion + 0.5 * dth)
        alpha = kappa * ds
        noise_th = 0.0
        ds_odom = ds
        if self.rng is not None and ds != 0.0:
            noise_th = self.heading_noise * math.sqrt(dt_s) * float(self.rng.standard_normal())
            ds_odom = ds * (1.0 + self.distance_noise * float(self.rng.standard_normal()))
        # truth: the arc (exact chord), odometry: a straight line
        chord = ds * float(np.sinc(alpha / (2.0 * math.pi)))
        t = self._true
        a = t.theta + 0.5 * dth + 0.5 * alpha
        self._true = Pose2(
            t.x + chord * math.cos(a), t.y + chord * math.sin(a), t.theta + dth + alpha + noise_th
        )
        o = self._odom
        a = o.theta + 0.5 * dth
        self._odom = Pose2(o.x + ds_odom * math.cos(a), o.y + ds_odom * math.sin(a), o.theta + dth)
        self.torsion = normalize_angle(self.torsion + dth)
        self.clock.t += dt_s


# --- the pattern ----------------------------------------------------------------------------
def _settle(robot: CalibrationRobot, dt_s: float, max_steps: int = 400) -> None:
    """Stop and step until the odometry no longer moves (the robot has decelerated)."""
    robot.stop()
    prev = robot.read().T_odom_base
    for _ in range(max_steps):
        robot.step(dt_s)
        cur = robot.read().T_odom_base
        if prev.is_close(cur, 1e-6, 1e-7):
            break
        prev = cur


def _turn_to(
    robot: CalibrationRobot, heading_rad: float, rate: float, dt_s: float, accel: float = 2.0
) -> None:
    """Rotate in place until the ODOMETRY heading is ``heading_rad`` (open loop on odometry).

    The speed follows a braking profile ``sqrt(2 accel |err|)`` so a robot with acceleration
    limits does not overshoot.
    """
    for _ in range(100000):
        err = normalize_angle(heading_rad - robot.read().T_odom_base.theta)
        if abs(err) < 2e-4:
            break
        w = min(rate, math.sqrt(2.0 * accel * abs(err)), abs(err) / dt_s)
        robot.command(0.0, math.copysign(w, err))
        robot.step(dt_s)
    _settle(robot, dt_s)


def _drive(
    robot: CalibrationRobot, length_m: float, speed: float, dt_s: float, accel: float = 0.8
) -> float:
    """Drive straight by odometry (negative length = backwards); returns the odometry length.

    The length includes the braking distance once the robot has come to rest.
    """
    travelled = 0.0
    prev = robot.read().T_odom_base
    for _ in range(1000000):
        remaining = abs(length_m) - travelled
        if remaining < 1e-4:
            break
        v = min(speed, math.sqrt(2.0 * accel * remaining), remaining / dt_s)
        robot.command(math.copysign(v, length_m), 0.0)
        robot.step(dt_s)
        cur = robot.read().T_odom_base
        travelled += prev.distance_to(cur)
        prev = cur
    _settle(robot, dt_s)
    return travelled + prev.distance_to(robot.read().T_odom_base)


def _measure(
    method: str, direction: float, start: Pose2, end: Pose2, d_odom: float
) -> CalibrationSample:
    rel = start.between(end)
    if method == "endpoint":
        # paper Fig. 3: (dx, dy) in the frame of the robot at the start (dx < 0 backwards)
        return CalibrationSample.from_endpoint(direction, rel.x, rel.y)
    # paper eq. 8: signed path length (odometry is accurate in distance), heading change
    return CalibrationSample.from_heading(direction, d_odom, rel.theta)


def drive_calibration_pattern(
    robot: CalibrationRobot,
    config: OdometryCalibrationConfig,
    dt_s: float = 0.05,
    initial_torsion_rad: float = 0.0,
    drive_length_m: float | None = None,
    first_repetition: int = 0,
) -> list[CalibrationSample]:
    """Drive the pattern (forward and back at each direction) and measure every leg.

    :param initial_torsion_rad: drive direction relative to the chassis at odometry heading 0.
    :param drive_length_m: leg length (default ``config.drive_length_m``).
    :param first_repetition: index of the first repetition (a continued pattern keeps the
        interleaving of directions).
    :raises RuntimeError: the robot offers no ground truth to measure against.
    """
    length = config.drive_length_m if drive_length_m is None else drive_length_m
    samples: list[CalibrationSample] = []
    for rep in range(first_repetition, first_repetition + config.repetitions):
        for k in range(config.directions):
            # interleave repetitions by half a step so more directions are sampled
            direction = 2.0 * math.pi * (k + 0.5 * (rep % 2)) / config.directions
            _turn_to(robot, direction - initial_torsion_rad, config.turn_speed_radps, dt_s)
            for backwards in (False, True):
                start = robot.ground_truth()
                if start is None:
                    raise RuntimeError("calibration needs a robot with ground_truth()")
                d = _drive(robot, -length if backwards else length, config.drive_speed_mps, dt_s)
                end = robot.ground_truth()
                assert end is not None
                signed = -d if backwards else d
                samples.append(_measure(config.method, direction, start, end, signed))
    return samples


@dataclass
class DriftResult:
    """Heading error after a long straight drive, raw vs calibrated odometry."""

    length_m: float
    direction_rad: float
    raw_heading_error_rad: float
    corrected_heading_error_rad: float
    raw_position_error_m: float
    corrected_position_error_m: float

    @property
    def reduction(self) -> float:
        return abs(self.raw_heading_error_rad) / max(abs(self.corrected_heading_error_rad), 1e-9)


def heading_drift(
    robot: CalibrationRobot,
    calibration: OdometryCalibration,
    length_m: float = 50.0,
    direction_rad: float = 0.0,
    speed_mps: float = 0.4,
    dt_s: float = 0.05,
    initial_torsion_rad: float = 0.0,
) -> DriftResult:
    """Drive ``length_m`` straight at one drive direction; heading error of raw vs corrected.

    The robot must start at the origin of its start frame with the given torsion.
    """
    _turn_to(robot, direction_rad - initial_torsion_rad, 0.6, dt_s)
    odo = CorrectedOdometry(calibration, initial_torsion_rad)
    start_raw = robot.read().T_odom_base
    start_true = robot.ground_truth()
    assert start_true is not None
    odo.reset(start_raw, start_true)  # both estimates start at the true pose
    offset = start_true @ start_raw.inverse()  # raw odometry expressed in the start frame
    travelled = 0.0
    prev = start_raw
    while length_m - travelled > 1e-4:
        v = min(speed_mps, (length_m - travelled) / dt_s)
        robot.command(v, 0.0)
        robot.step(dt_s)
        cur = robot.read().T_odom_base
        travelled += prev.distance_to(cur)
        prev = cur
        odo.update(cur)
    robot.stop()
    truth = robot.ground_truth()
    assert truth is not None
    raw = offset @ prev
    return DriftResult(
        length_m=length_m,
        direction_rad=direction_rad,
        raw_heading_error_rad=normalize_angle(raw.theta - truth.theta),
        corrected_heading_error_rad=normalize_angle(odo.pose.theta - truth.theta),
        raw_position_error_m=raw.distance_to(truth),
        corrected_position_error_m=odo.pose.distance_to(truth),
    )


# --- simulator driving (the `ariadne calibrate` library call) -------------------------------
@dataclass
class CalibrateResult:
    """What `calibrate_in_simulator` / `calibrate_from_csv` return (and the CLI prints)."""

    calibration: dict[str, Any]
    source: str
    samples: int
    method: str
    true_parameters: dict[str, float] | None = None
    relative_errors: dict[str, float] | None = None
    drift: dict[str, float] | None = None
    out: str | None = None
    notes: list[str] = field(default_factory=list)
    rounds: int = 1


# Adaptive repetition of the pattern (see `calibrate_robot`): 2 % standard error puts the
# issue's 10 % acceptance at 5 sigma; 4 rounds bound the time for a robot without arcs.
TARGET_REL_STDERR = 0.02
MAX_ROUNDS = 4
# The 50 m drift check runs on a robot seeded apart from the calibration robot (seed +
# DRIFT_SEED_OFFSET), so its random walk is independent of the calibration drives' noise.
DRIFT_SEED_OFFSET = 1_000_003


def _precise(fit: OdometryCalibration, target_rel: float) -> bool:
    """Both A and B known to ``target_rel`` (A relative, B as a fraction of pi/2)."""
    return (
        fit.amplitude_stderr_per_m <= target_rel * fit.amplitude_per_m
        and fit.phase_stderr_rad <= target_rel * math.pi / 2.0
    )


def relative_parameter_errors(
    fit: OdometryCalibration, amplitude_per_m: float, phase_rad: float
) -> dict[str, float]:
    """|A_fit - A| / A and the phase error as a fraction of a quarter period (pi/2)."""
    return {
        "amplitude": abs(fit.amplitude_per_m - amplitude_per_m) / max(abs(amplitude_per_m), 1e-12),
        "phase": abs(normalize_angle(fit.phase_rad - phase_rad)) / (math.pi / 2.0),
    }


def calibrate_from_csv(
    csv_path: str | Path, config: OdometryCalibrationConfig, out: str | Path | None = None
) -> CalibrateResult:
    """Fit real measurements from a CSV (see `read_calibration_csv`) and write the file."""
    samples = read_calibration_csv(csv_path)
    try:
        fit = fit_calibration(samples, fit_offset=config.fit_offset)
    except InputError as exc:  # too few drives / one direction only: name the file
        raise DataError(f"{csv_path}: {exc}") from None
    written = str(fit.write(out)) if out is not None else None
    return CalibrateResult(
        calibration=fit.to_dict(),
        source=f"csv:{csv_path}",
        samples=len(samples),
        method=fit.method,
        out=written,
    )


def calibrate_robot(
    make_robot: Callable[[], CalibrationRobot],
    config: OdometryCalibrationConfig,
    true_parameters: dict[str, float] | None = None,
    drift_robot: Callable[[], CalibrationRobot] | None = None,
    drift_length_m: float = 50.0,
    dt_s: float = 0.05,
    drive_length_m: float | None = None,
    initial_torsion_rad: float = 0.0,
    out: str | Path | None = None,
    source: str = "robot",
    target_rel_stderr: float | None = TARGET_REL_STDERR,
    max_rounds: int = MAX_ROUNDS,
) -> CalibrateResult:
    """Drive the pattern on a fresh robot, fit, optionally measure the 50 m heading drift.

    The measurement is repeated (paper 3.1 samples every direction several times, Fig. 4):
    after the first round of ``config.repetitions`` the pattern is driven again, up to
    ``max_rounds`` rounds in all, while the least-squares standard error of A exceeds
    ``target_rel_stderr * A`` or that of B exceeds ``target_rel_stderr * pi / 2`` (None: one
    round). A robot whose arcs are weak against its random walk thus measures longer
    instead of returning a fit that is mostly noise; a note says when the target was missed.

    :param true_parameters: ``{"amplitude_per_m", "phase_rad"[, "offset_per_m"]}`` when known
        (simulation), to report the fit errors.
    :param drift_robot: factory of a robot with room for a ``drift_length_m`` straight drive;
        the drive goes in the direction of the largest true (or fitted) curvature. It should
        have noise independent of the calibration robot's (the drift check is a test drive,
        not one of the calibration drives).
    """
    robot = make_robot()
    samples: list[CalibrationSample] = []
    rounds = 0
    while True:
        samples += drive_calibration_pattern(
            robot,
            config,
            dt_s,
            initial_torsion_rad,
            drive_length_m=drive_length_m,
            first_repetition=rounds * config.repetitions,
        )
        rounds += 1
        fit = fit_calibration(samples, fit_offset=config.fit_offset)
        precise = target_rel_stderr is None or _precise(fit, target_rel_stderr)
        if precise or rounds >= max_rounds:
            break
    result = CalibrateResult(
        calibration=fit.to_dict(), source=source, samples=len(samples), method=config.method
    )
    result.rounds = rounds
    if not precise:
        result.notes.append(
            f"standard errors A {fit.amplitude_stderr_per_m:.2e} 1/m, B "
            f"{fit.phase_stderr_rad:.3f} rad after {rounds} rounds: above the target "
            f"{target_rel_stderr:.0%} (arcs weak against the random heading walk)"
        )
    if fit.outlier_indices:
        result.notes.append(
            f"rejected {len(fit.outlier_indices)} outlier drive(s) by their residuals"
        )
    ref = fit
    if true_parameters is not None:
        result.true_parameters = dict(true_parameters)
        result.relative_errors = relative_parameter_errors(
            fit, true_parameters["amplitude_per_m"], true_parameters["phase_rad"]
        )
        ref = OdometryCalibration(
            true_parameters["amplitude_per_m"],
            true_parameters["phase_rad"],
            true_parameters.get("offset_per_m", 0.0),
        )
    if drift_robot is not None:
        # worst case: the drive direction where |A sin(phi + B) + C| is largest
        direction = normalize_angle(
            math.copysign(math.pi / 2.0, ref.offset_per_m or 1.0) - ref.phase_rad
        )
        drift = heading_drift(
            drift_robot(),
            fit,
            drift_length_m,
            direction,
            dt_s=dt_s,
            initial_torsion_rad=initial_torsion_rad,
        )
        result.drift = {
            "length_m": drift.length_m,
            "direction_rad": drift.direction_rad,
            "raw_heading_error_rad": drift.raw_heading_error_rad,
            "corrected_heading_error_rad": drift.corrected_heading_error_rad,
            "raw_position_error_m": drift.raw_position_error_m,
            "corrected_position_error_m": drift.corrected_position_error_m,
            "reduction": drift.reduction,
        }
    if out is not None:
        result.out = str(fit.write(out))
    return result


def _open_spot(world: Any) -> tuple[float, float, float]:
    """World-frame (x, y) of the free cell farthest from any wall and that clearance (m)."""
    clearance = world.clearance_m()
    r, c = np.unravel_index(int(np.argmax(clearance)), clearance.shape)
    xy = world.grid.cell_to_world(np.array([[r, c]]))[0]
    return float(xy[0]), float(xy[1]), float(clearance[r, c])


def _hall_world(length_m: float, heading_rad: float, seed: int) -> Any:
    """An empty walled square field with room for a ``length_m`` drive (world frame).

    Square, so that an arc of radius down to ~``length_m / 2`` still fits. The robot starts
    at the middle of the left side with heading ``heading_rad``, so that after turning to
    the drift test's drive direction it points along +x.
    """
    from mission.hardware.sim.world import World
    from perception.grid import GridMap

    res = 0.1
    n = round((length_m + 10.0) / res)
    data = np.zeros((n, n), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    return World(
        "calibration-field", GridMap(data, res), 2.0, Pose2(3.0, n * res / 2, heading_rad), seed
    )


def calibrate_in_simulator(
    world: str,
    seed: int,
    method: str,
    config: AriadneConfig | None = None,
    out: str | Path | None = None,
    drift_length_m: float = 50.0,
    drift: bool = True,
) -> CalibrateResult:
    """`ariadne calibrate --world W --seed N`: the paper 3.1 pattern on the synchro robot.

    The robot is placed at the most open spot of the world (the paper needs "a reasonably
    large area"); legs are shortened to fit its clearance. The 50 m drift test runs in an
    empty hall.

    :param config: the configuration (default: defaults); its ``odometry_calibration``
        section sets the pattern.
    """
    from mission.config import AriadneConfig
    from mission.hardware.sim.robot import SimRobot
    from mission.hardware.sim.world import World, load_world

    cfg = (config or AriadneConfig()).model_copy(deep=True)
    cal_cfg = cfg.odometry_calibration.model_copy()
    cal_cfg.method = method  # type: ignore[assignment]
    notes: list[str] = []
    if cfg.robot.drive != "synchro":
        notes.append(
            f"robot.drive is {cfg.robot.drive!r}: calibrated the simulator's synchro drive "
            "(the paper 3.1 arc model); set robot.drive: synchro to drive it in missions"
        )
    cfg.robot.drive = "synchro"
    cfg.simulator.world = world
    cfg.simulator.seed = seed
    cfg.sensors.depth_cameras = []
    cfg.sensors.lidar.enabled = False
    cfg.sensors.sonar.enabled = False
    w = load_world(world, seed)
    x, y, clearance = _open_spot(w)
    leg = min(cal_cfg.drive_length_m, clearance - cfg.robot.radius_m - 0.3)
    if leg < 0.5:
        from mission.errors import WorldError

        raise WorldError(
            f"world {world!r}: no open spot for calibration (clearance {clearance:.2f} m)"
        )
    spot = World(w.name, w.grid, w.wall_height_m, Pose2(x, y, w.start.theta), seed)
    # shorter legs measure 1/r less well: keep the total driven length of the pattern
    reps = max(cal_cfg.repetitions, math.ceil(cal_cfg.repetitions * cal_cfg.drive_length_m / leg))
    cal_cfg.repetitions = reps
    notes.append(f"calibrated at world ({x:.2f}, {y:.2f}), legs {leg:.2f} m, {reps} repetitions")
    A = float(cfg.robot.synchro_curvature_amplitude_per_m)
    B = float(cfg.robot.synchro_curvature_phase_rad)
    # the simulator's synchro arcs have no constant term (its curvature bias is tracked-only)
    true = {"amplitude_per_m": A, "phase_rad": B, "offset_per_m": 0.0}
    direction = normalize_angle(math.pi / 2 - B)

    # the drift robot: same configuration and noise, independent noise stream
    drift_cfg = cfg.model_copy(deep=True)
    drift_cfg.simulator.seed = seed + DRIFT_SEED_OFFSET

    def make() -> CalibrationRobot:
        return SimRobot(cfg, spot)

    def make_drift() -> CalibrationRobot:
        return SimRobot(drift_cfg, _hall_world(drift_length_m, -direction, seed))

    source = f"simulator:{world}:{seed}"
    result = calibrate_robot(
        make,
        cal_cfg,
        true_parameters=true,
        drift_robot=make_drift if drift else None,
        drift_length_m=drift_length_m,
        dt_s=float(cfg.simulator.dt_s),
        drive_length_m=leg,
        out=out,
        source=source,
    )
    result.notes += notes
    return result

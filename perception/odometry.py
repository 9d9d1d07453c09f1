"""Systematic odometry calibration of a synchro-drive robot (sonar mapping paper, 3.1).

A synchro-drive robot commanded to drive straight really drives a circular arc whose
curvature depends on the drive direction ``phi`` relative to the chassis (the wheels'
position w.r.t. the drive direction changes as the robot turns, paper Fig. 2 right). The
paper samples ``1/r`` at several directions with one of two measurement methods and fits a
sine to it (Fig. 4):

- method 1, end point: drive straight, measure the end point ``(dx, dy)`` in the start frame;
  the circle through (0, 0) tangent to x with centre (0, r) gives ``r = (dx^2 + dy^2) / (2 dy)``
  (paper eq. 6-7);
- method 2, heading: measure the path length ``d`` and the heading change ``alpha``;
  ``r = d / alpha`` (paper eq. 2, 8).

Convention: ``phi`` is the wheel (drive) direction relative to the chassis and distances are
signed along it, so driving backwards retraces the arc of the same curvature
(``alpha = kappa(phi) d`` with ``d < 0``); for the pure sine this is the same as a forward
drive in direction ``phi + pi``, and it keeps a constant bias ``C`` meaningful.

We fit the curvature ``kappa = 1/r`` (finite for straight drives) as
``kappa(phi) = A sin(phi + B) + C``, linearised as ``a sin(phi) + b cos(phi) + c`` with
``A = hypot(a, b)``, ``B = atan2(b, a)``; ``C`` (a constant curvature bias, e.g. of a
tracked robot) is optional.

The corrected odometry update (paper 3.1, Fig. 2 left): an odometry step of length ``d`` in
drive direction ``phi`` is really an arc of curvature ``kappa(phi)``, turning the heading by
``alpha = kappa d``; it is replaced by its chord, ``d' = 2 r sin(alpha / 2)`` in direction
``phi' = phi + alpha / 2``, and the heading is corrected by ``alpha``. Two angles are kept
(paper): the heading ``theta`` in the external frame (changes with rotation and, through the
arc, with translation) and the torsion of the chassis against the wheels, which changes only
with rotation and selects ``kappa``. For a synchro drive the raw odometry heading is that
torsion (plus its value at start).

Frames: odometry frame as in `perception.geometry` (``T_odom_base``); angles in radians,
curvatures in 1/m, distances in m.
"""

from __future__ import annotations

import csv
import io
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
import yaml

from perception.errors import DataError, InputError
from perception.geometry import FloatArray, Pose2, normalize_angle

if TYPE_CHECKING:
    from perception.config import OdometryCalibrationConfig

log = logging.getLogger(__name__)

Method = Literal["endpoint", "heading"]


# --- the two measurement methods (paper 3.1) ----------------------------------------------
def curvature_from_endpoint(dx_m: float, dy_m: float) -> float:
    """Arc curvature ``1/r`` from a straight drive's end point in its start frame.

    Paper eq. 7: ``r = (dx^2 + dy^2) / (2 dy)``, so ``1/r = 2 dy / (dx^2 + dy^2)``
    (positive = the robot turned left, counter-clockwise). The same formula holds for a
    drive backwards (``dx < 0``) along an arc of the same signed curvature.

    :raises InputError: the end point is the start point.
    """
    d2 = dx_m * dx_m + dy_m * dy_m
    if not (math.isfinite(d2) and d2 > 0.0):
        raise InputError(f"end point ({dx_m}, {dy_m}) must differ from the start point")
    return 2.0 * dy_m / d2


def curvature_from_heading(path_length_m: float, alpha_rad: float) -> float:
    """Arc curvature ``1/r`` from path length ``d`` and heading change ``alpha``.

    Paper eq. 8: ``r = d / alpha``, so ``1/r = alpha / d``.

    The path length is signed (negative for a drive backwards, which retraces the arc of
    the same curvature).

    :raises InputError: zero or non-finite path length.
    """
    if not (math.isfinite(path_length_m) and path_length_m != 0.0):
        raise InputError(f"path length must be non-zero, got {path_length_m}")
    return normalize_angle(alpha_rad) / path_length_m


@dataclass(frozen=True, slots=True)
class CalibrationSample:
    """One straight calibration drive.

    :param direction_rad: drive direction relative to the chassis, radians.
    :param curvature_per_m: measured ``1/r``, 1/m (positive = left turn).
    :param method: how it was measured.
    :param a_m: ``dx`` (endpoint) or path length ``d`` (heading), m.
    :param b: ``dy`` in m (endpoint) or ``alpha`` in rad (heading).
    """

    direction_rad: float
    curvature_per_m: float
    method: Method
    a_m: float
    b: float

    @staticmethod
    def from_endpoint(direction_rad: float, dx_m: float, dy_m: float) -> CalibrationSample:
        return CalibrationSample(
            normalize_angle(direction_rad),
            curvature_from_endpoint(dx_m, dy_m),
            "endpoint",
            dx_m,
            dy_m,
        )

    @staticmethod
    def from_heading(direction_rad: float, d_m: float, alpha_rad: float) -> CalibrationSample:
        return CalibrationSample(
            normalize_angle(direction_rad),
            curvature_from_heading(d_m, alpha_rad),
            "heading",
            d_m,
            alpha_rad,
        )


@dataclass(frozen=True)
class OdometryCalibration:
    """The fitted arc model ``1/r = A sin(phi + B) + C`` (paper 3.1, Fig. 4).

    :param amplitude_per_m: A >= 0, 1/m.
    :param phase_rad: B, radians in (-pi, pi].
    :param offset_per_m: C, 1/m (0 when not fitted).
    :param residual_rms_per_m: rms of the inliers' residuals, 1/m.
    :param residuals_per_m: (N,) measured minus fitted curvature of each sample (outliers
        included), 1/m.
    :param amplitude_stderr_per_m: standard error of A from the least squares, 1/m.
    :param phase_stderr_rad: standard error of B, rad.
    :param offset_stderr_per_m: standard error of C, 1/m (0 when not fitted).
    :param outlier_indices: samples rejected by the residual test (not in the fit).
    """

    amplitude_per_m: float = 0.0
    phase_rad: float = 0.0
    offset_per_m: float = 0.0
    method: str = "none"
    samples: int = 0
    residual_rms_per_m: float = 0.0
    residuals_per_m: list[float] = field(default_factory=list)
    amplitude_stderr_per_m: float = 0.0
    phase_stderr_rad: float = 0.0
    offset_stderr_per_m: float = 0.0
    outlier_indices: list[int] = field(default_factory=list)

    def curvature_per_m(self, direction_rad: float | FloatArray) -> float | FloatArray:
        """``kappa(phi) = A sin(phi + B) + C`` for drive direction(s) relative to the chassis."""
        kappa: float | FloatArray = self.amplitude_per_m * np.sin(
            np.asarray(direction_rad) + self.phase_rad
        ) + (self.offset_per_m)
        return kappa

    def to_dict(self) -> dict[str, object]:
        return {
            "model": "1/r = A sin(phi + B) + C (sonar mapping paper 3.1)",
            "amplitude_per_m": float(self.amplitude_per_m),
            "phase_rad": float(self.phase_rad),
            "offset_per_m": float(self.offset_per_m),
            "method": self.method,
            "samples": int(self.samples),
            "residual_rms_per_m": float(self.residual_rms_per_m),
            "amplitude_stderr_per_m": float(self.amplitude_stderr_per_m),
            "phase_stderr_rad": float(self.phase_stderr_rad),
            "offset_stderr_per_m": float(self.offset_stderr_per_m),
            "outlier_indices": [int(i) for i in self.outlier_indices],
            "residuals_per_m": [float(r) for r in self.residuals_per_m],
        }

    def write(self, path: str | Path) -> Path:
        """Write the calibration file (YAML) that `load_calibration` reads."""
        p = Path(path)
        p.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))
        return p


def load_calibration(path: str | Path) -> OdometryCalibration:
    """Read a calibration YAML written by :meth:`OdometryCalibration.write`.

    :raises DataError: unreadable file or missing / non-numeric parameters.
    """
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise DataError(f"{p}: cannot read calibration: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise DataError(f"{p}: invalid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise DataError(f"{p}: a calibration file must be a mapping")
    try:
        values = {k: float(data[k]) for k in ("amplitude_per_m", "phase_rad")}
        offset = float(data.get("offset_per_m", 0.0))
    except KeyError as exc:
        raise DataError(f"{p}: missing key {exc.args[0]!r}") from None
    except (TypeError, ValueError):
        raise DataError(f"{p}: amplitude_per_m/phase_rad/offset_per_m must be numbers") from None
    if not all(math.isfinite(v) for v in [*values.values(), offset]):
        raise DataError(f"{p}: calibration parameters must be finite")
    try:  # fit statistics: informative only, optional in hand-written files
        return OdometryCalibration(
            amplitude_per_m=values["amplitude_per_m"],
            phase_rad=normalize_angle(values["phase_rad"]),
            offset_per_m=offset,
            method=str(data.get("method", "file")),
            samples=int(data.get("samples", 0)),
            residual_rms_per_m=float(data.get("residual_rms_per_m", 0.0)),
            residuals_per_m=[float(r) for r in data.get("residuals_per_m", []) or []],
            amplitude_stderr_per_m=float(data.get("amplitude_stderr_per_m", 0.0)),
            phase_stderr_rad=float(data.get("phase_stderr_rad", 0.0)),
            offset_stderr_per_m=float(data.get("offset_stderr_per_m", 0.0)),
            outlier_indices=[int(i) for i in data.get("outlier_indices", []) or []],
        )
    except (TypeError, ValueError):
        raise DataError(
            f"{p}: fit statistics (samples, residuals, stderr) must be numbers"
        ) from None


def calibration_from_config(config: OdometryCalibrationConfig) -> OdometryCalibration | None:
    """The calibration named by an `OdometryCalibrationConfig` (file first), or None if off."""
    if not config.enabled:
        return None
    if config.calibration_file:
        return load_calibration(config.calibration_file)
    return OdometryCalibration(
        amplitude_per_m=float(config.amplitude_per_m),
        phase_rad=float(config.phase_rad),
        offset_per_m=float(config.offset_per_m),
        method="config",
    )


# --- least-squares sine fit (paper 3.1, Fig. 4 "best match sine curve") --------------------
def _drive_length_m(s: CalibrationSample) -> float:
    """Length of a calibration drive: path length (heading) or chord (endpoint), m."""
    return abs(s.a_m) if s.method == "heading" else math.hypot(s.a_m, s.b)


def _weighted_fit(
    M: FloatArray, kappa: FloatArray, w: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Weighted least squares: (coefficients, residuals of all rows, covariance)."""
    sw = np.sqrt(w)
    coef = np.asarray(np.linalg.lstsq(M * sw[:, None], kappa * sw, rcond=None)[0], np.float64)
    residuals = kappa - M @ coef
    dof = max(len(kappa) - M.shape[1], 1)
    s2 = float(np.sum(w * residuals**2)) / dof
    cov = s2 * np.linalg.pinv(M.T @ (M * w[:, None]))
    return coef, residuals, cov


def fit_calibration(
    samples: Sequence[CalibrationSample],
    fit_offset: bool = True,
    outlier_threshold: float | None = 3.5,
    max_outlier_fraction: float = 0.2,
) -> OdometryCalibration:
    """Robust least-squares fit of ``1/r = a sin(phi) + b cos(phi) [+ c]`` to the samples.

    Each drive is weighted by its length: the robot's own random heading walk makes the
    curvature error of a drive of length d shrink like 1/sqrt(d) (paper 3.1: "with
    increasing distance d the resulting error in the radius r is decreasing"; equal legs:
    plain least squares). Gross errors (a mistyped measurement, a bump during a drive) are
    rejected by their residuals: refit without samples whose weighted residual exceeds
    ``outlier_threshold`` robust standard deviations (1.4826 MAD), at most
    ``max_outlier_fraction`` of them (None disables). The standard errors of A, B, C come
    from the least-squares covariance ``s^2 (M^T W M)^-1``, propagated through
    ``A = hypot(a, b)``, ``B = atan2(b, a)``.

    :raises InputError: fewer samples than parameters, or all in (nearly) one direction.
    """
    n_par = 3 if fit_offset else 2
    if len(samples) < n_par + 1:
        raise InputError(f"need at least {n_par + 1} calibration drives, got {len(samples)}")
    phi = np.array([s.direction_rad for s in samples], dtype=np.float64)
    kappa = np.array([s.curvature_per_m for s in samples], dtype=np.float64)
    length = np.array([_drive_length_m(s) for s in samples], dtype=np.float64)
    w = length / np.mean(length) if np.all(length > 0) else np.ones_like(length)
    cols = [np.sin(phi), np.cos(phi)] + ([np.ones_like(phi)] if fit_offset else [])
    M = np.column_stack(cols)
    if np.linalg.matrix_rank(M, tol=1e-6 * len(samples)) < n_par:
        raise InputError("calibration drives must span several directions to fit a sine")
    inlier = np.ones(len(samples), dtype=bool)
    coef, residuals, cov = _weighted_fit(M, kappa, w)
    max_out = int(max_outlier_fraction * len(samples))
    for _ in range(10 if outlier_threshold is not None else 0):
        assert outlier_threshold is not None
        z = np.abs(residuals) * np.sqrt(w)
        # robust scale of the inliers; floored so exact data does not reject round-off
        scale = max(
            1.4826 * float(np.median(z[inlier])), 1e-9 * float(np.sqrt(np.mean(kappa**2))), 1e-15
        )
        candidate = z <= outlier_threshold * scale
        if np.array_equal(candidate, inlier):
            break
        if np.count_nonzero(~candidate) > max_out:
            break  # not a sine with a few gross errors: keep the current set
        keep = M[candidate]
        if len(keep) < n_par + 1 or np.linalg.matrix_rank(keep, tol=1e-6 * len(keep)) < n_par:
            break
        inlier = candidate
        c_in, _, cov = _weighted_fit(M[inlier], kappa[inlier], w[inlier])
        coef, residuals = c_in, kappa - M @ c_in
    if not np.all(inlier):
        log.info("calibration fit: rejected %d outlier drive(s)", int(np.count_nonzero(~inlier)))
    a, b = float(coef[0]), float(coef[1])
    c = float(coef[2]) if fit_offset else 0.0
    amp = math.hypot(a, b)
    # A sin(phi + B) = A cos(B) sin(phi) + A sin(B) cos(phi)  =>  a = A cos B, b = A sin B
    cov_ab = cov[:2, :2]
    if amp > 0.0:
        j_amp = np.array([a, b]) / amp
        j_phase = np.array([-b, a]) / amp**2
        amp_se = math.sqrt(max(float(j_amp @ cov_ab @ j_amp), 0.0))
        phase_se = math.sqrt(max(float(j_phase @ cov_ab @ j_phase), 0.0))
    else:
        amp_se, phase_se = math.sqrt(max(float(np.trace(cov_ab)) / 2.0, 0.0)), math.pi
    methods = {s.method for s in samples}
    return OdometryCalibration(
        amplitude_per_m=amp,
        phase_rad=normalize_angle(math.atan2(b, a)),
        offset_per_m=c,
        method=methods.pop() if len(methods) == 1 else "mixed",
        samples=len(samples),
        residual_rms_per_m=float(np.sqrt(np.mean(residuals[inlier] ** 2))),
        residuals_per_m=[float(r) for r in residuals],
        amplitude_stderr_per_m=amp_se,
        phase_stderr_rad=min(phase_se, math.pi),
        offset_stderr_per_m=math.sqrt(max(float(cov[2, 2]), 0.0)) if fit_offset else 0.0,
        outlier_indices=[int(i) for i in np.flatnonzero(~inlier)],
    )


# --- CSV of real measurements ---------------------------------------------------------------
_DIRECTION_COLS = {"direction": 1.0, "direction_rad": 1.0, "direction_deg": math.pi / 180.0}
_ALPHA_COLS = {"alpha": 1.0, "alpha_rad": 1.0, "alpha_deg": math.pi / 180.0}


def read_calibration_csv(path: str | Path) -> list[CalibrationSample]:
    """Read measured calibration drives from a CSV with a header row.

    Columns: a direction (``direction`` / ``direction_rad`` in radians or ``direction_deg``)
    and either ``dx, dy`` (or ``dx_m, dy_m``; method 1, metres) or ``d, alpha`` (or ``d_m``,
    ``alpha_rad`` / ``alpha_deg``; method 2). Blank lines and lines starting with ``#`` are
    skipped.

    :raises DataError: unreadable file, unknown layout, or a bad value (names file:line).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")  # spreadsheets often write a BOM
    except OSError as exc:
        raise DataError(f"{p}: cannot read CSV: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        line = _line_of_offset(p.read_bytes(), exc.start)
        raise DataError(f"{p}:{line}: not UTF-8 text") from None
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    rows = []
    try:
        for row in reader:  # reader.line_num: the physical line a row ends on
            if row and any(c.strip() for c in row) and not row[0].lstrip().startswith("#"):
                rows.append((reader.line_num, row))
    except csv.Error as exc:
        raise DataError(f"{p}:{reader.line_num}: malformed CSV: {exc}") from None
    if not rows:
        raise DataError(f"{p}: empty calibration CSV")
    header_line, header = rows[0]
    names = [h.strip().lower() for h in header]
    dir_col = next((c for c in names if c in _DIRECTION_COLS), None)
    if dir_col is None:
        raise DataError(f"{p}:{header_line}: header needs a direction/direction_deg column")
    dir_scale = _DIRECTION_COLS[dir_col]
    method: Method
    if {"dx", "dy"} <= set(names) or {"dx_m", "dy_m"} <= set(names):
        method = "endpoint"
        ia = names.index("dx" if "dx" in names else "dx_m")
        ib = names.index("dy" if "dy" in names else "dy_m")
        b_scale = 1.0
    elif ("d" in names or "d_m" in names) and any(c in _ALPHA_COLS for c in names):
        method = "heading"
        ia = names.index("d" if "d" in names else "d_m")
        alpha_col = next(c for c in names if c in _ALPHA_COLS)
        ib = names.index(alpha_col)
        b_scale = _ALPHA_COLS[alpha_col]
    else:
        raise DataError(f"{p}:{header_line}: header needs columns dx, dy or d, alpha")
    idir = names.index(dir_col)
    samples = []
    for line, row in rows[1:]:
        try:
            direction = float(row[idir]) * dir_scale
            a = float(row[ia])
            b = float(row[ib]) * b_scale
        except (IndexError, ValueError):
            raise DataError(
                f"{p}:{line}: expected numbers in columns {', '.join(header)}, "
                f"got {','.join(row)!r}"
            ) from None
        if not all(math.isfinite(v) for v in (direction, a, b)):
            raise DataError(f"{p}:{line}: values must be finite")
        try:
            if method == "endpoint":
                samples.append(CalibrationSample.from_endpoint(direction, a, b))
            else:
                samples.append(CalibrationSample.from_heading(direction, a, b))
        except InputError as exc:
            raise DataError(f"{p}:{line}: {exc}") from None
    if not samples:
        raise DataError(f"{p}: no measurements after the header")
    return samples


def _line_of_offset(data: bytes, offset: int) -> int:
    """1-based line number of byte ``offset`` in ``data``."""
    return data.count(b"\n", 0, offset) + 1


# --- corrected odometry update (paper 3.1, Fig. 2 left) -------------------------------------
def chord_substitution(d_m: float, curvature_per_m: float) -> tuple[float, float]:
    """Chord of an arc of length ``d`` and curvature ``kappa``: ``(d', alpha)``.

    ``alpha = kappa d`` is the heading change along the arc (paper eq. 2), the chord is
    ``d' = 2 r sin(alpha / 2) = d sinc(alpha / 2)`` and points ``alpha / 2`` to the left
    of the initial drive direction (``phi' = phi + alpha / 2``).
    """
    alpha = curvature_per_m * d_m
    # np.sinc(x) = sin(pi x) / (pi x): well defined for the straight case alpha -> 0
    return float(d_m * np.sinc(alpha / (2.0 * math.pi))), float(alpha)


class CorrectedOdometry:
    """Raw synchro-drive odometry in, calibrated odometry out (paper 3.1).

    Feed every raw odometry pose in order with :meth:`update`; each increment is split into
    a translation of length ``d`` in drive direction ``phi`` (relative to the chassis) and a
    rotation; the translation is replaced by the chord of the calibrated arc and the heading
    corrected by ``alpha``. The corrected pose starts equal to the first raw pose.

    :param calibration: the arc model.
    :param initial_torsion_rad: drive direction relative to the chassis when the raw
        odometry heading is 0 (the chassis torsion at start).
    """

    def __init__(self, calibration: OdometryCalibration, initial_torsion_rad: float = 0.0):
        self.calibration = calibration
        self.initial_torsion_rad = initial_torsion_rad
        self._raw: Pose2 | None = None
        self._pose: Pose2 | None = None

    def reset(self, raw: Pose2, corrected: Pose2 | None = None) -> None:
        self._raw = raw
        self._pose = raw if corrected is None else corrected

    @property
    def pose(self) -> Pose2:
        """The corrected ``T_odom_base`` (identity before the first update)."""
        return self._pose if self._pose is not None else Pose2()

    def update(self, T_odom_base_raw: Pose2) -> Pose2:
        """Advance with the next raw odometry pose; returns the corrected pose."""
        if self._raw is None or self._pose is None:
            self.reset(T_odom_base_raw)
            return self.pose
        delta = self._raw.between(T_odom_base_raw)
        d = math.hypot(delta.x, delta.y)
        pose = self._pose
        if d > 0.0:
            beta = math.atan2(delta.y, delta.x)  # drive direction w.r.t. the raw heading
            if abs(beta) > 0.5 * math.pi:  # backwards: signed distance along the wheels
                d, beta = -d, normalize_angle(beta - math.pi)
            # the torsion follows the raw heading, which only changes with rotation
            phi = normalize_angle(self.initial_torsion_rad + self._raw.theta + beta)
            kappa = float(self.calibration.curvature_per_m(phi))
            d_chord, alpha = chord_substitution(d, kappa)
            phi_chord = pose.theta + beta + 0.5 * alpha  # phi' = phi + alpha / 2 (d' signed)
            pose = Pose2(
                pose.x + d_chord * math.cos(phi_chord),
                pose.y + d_chord * math.sin(phi_chord),
                pose.theta + alpha + delta.theta,  # heading correction by alpha
            )
        else:
            pose = Pose2(pose.x, pose.y, pose.theta + delta.theta)
        self._raw = T_odom_base_raw
        self._pose = pose
        return pose

    def correct_trajectory(self, raw_poses: Sequence[Pose2]) -> list[Pose2]:
        """Corrected poses of a whole raw trajectory (resets first)."""
        self._raw = self._pose = None
        return [self.update(p) for p in raw_poses]

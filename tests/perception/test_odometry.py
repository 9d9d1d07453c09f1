"""Odometry calibration (sonar mapping paper 3.1) on synthetic arcs with known A, B."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from perception.config import OdometryCalibrationConfig
from perception.errors import DataError, InputError
from perception.geometry import Pose2, normalize_angle
from perception.odometry import (
    CalibrationSample,
    CorrectedOdometry,
    OdometryCalibration,
    calibration_from_config,
    chord_substitution,
    curvature_from_endpoint,
    curvature_from_heading,
    fit_calibration,
    load_calibration,
    read_calibration_csv,
)

A_TRUE, B_TRUE = 0.02, 0.7  # 1/r = A sin(phi + B): radii down to 50 m


def arc_end(d_m: float, kappa: float) -> Pose2:
    """End pose of an arc of length d and curvature kappa from the origin (heading 0)."""
    a = kappa * d_m
    if abs(kappa) < 1e-12:
        return Pose2(d_m, 0.0, 0.0)
    return Pose2(math.sin(a) / kappa, (1.0 - math.cos(a)) / kappa, a)


def test_measurement_methods_invert_an_arc() -> None:
    for kappa in (0.05, -0.01, 1e-4):
        for d in (3.0, -2.0):
            end = arc_end(d, kappa)
            # paper eq. 7 (end point) and eq. 8 (path length + heading change)
            assert curvature_from_endpoint(end.x, end.y) == pytest.approx(kappa, rel=1e-9)
            assert curvature_from_heading(d, end.theta) == pytest.approx(kappa, rel=1e-9)
    assert curvature_from_endpoint(2.0, 0.0) == 0.0
    with pytest.raises(InputError):
        curvature_from_endpoint(0.0, 0.0)
    with pytest.raises(InputError):
        curvature_from_heading(0.0, 0.1)


def _samples(method: str, rng: np.random.Generator, n: int = 24) -> list[CalibrationSample]:
    out = []
    for phi in np.linspace(-math.pi, math.pi, n, endpoint=False):
        kappa = A_TRUE * math.sin(phi + B_TRUE)
        end = arc_end(3.0, kappa)
        if method == "endpoint":  # tape measure, ~5 mm
            dx, dy = end.x + rng.normal(0, 0.005), end.y + rng.normal(0, 0.005)
            out.append(CalibrationSample.from_endpoint(phi, dx, dy))
        else:  # path length ~1 cm, protractor ~0.3 degree
            d = 3.0 + rng.normal(0, 0.01)
            alpha = end.theta + rng.normal(0, math.radians(0.3))
            out.append(CalibrationSample.from_heading(phi, d, alpha))
    return out


@pytest.mark.parametrize("method", ["endpoint", "heading"])
@pytest.mark.parametrize("fit_offset", [True, False])
def test_fit_recovers_sine_within_10_percent(method: str, fit_offset: bool, rng) -> None:
    fit = fit_calibration(_samples(method, rng), fit_offset=fit_offset)
    assert fit.amplitude_per_m == pytest.approx(A_TRUE, rel=0.10)
    assert abs(normalize_angle(fit.phase_rad - B_TRUE)) < 0.1 * math.pi / 2
    assert abs(fit.offset_per_m) < 0.1 * A_TRUE
    assert fit.samples == 24 and len(fit.residuals_per_m) == 24
    assert fit.method == method
    # residuals are those of the measurement noise, far below the amplitude
    assert 0.0 < fit.residual_rms_per_m < 0.2 * A_TRUE


def test_fit_recovers_offset_and_is_exact_without_noise() -> None:
    samples = [
        CalibrationSample(phi, 0.01 * math.sin(phi - 2.0) + 0.003, "heading", 1.0, 0.0)
        for phi in np.linspace(0, 2 * math.pi, 8, endpoint=False)
    ]
    fit = fit_calibration(samples)
    assert fit.amplitude_per_m == pytest.approx(0.01, rel=1e-9)
    assert fit.phase_rad == pytest.approx(-2.0, abs=1e-9)
    assert fit.offset_per_m == pytest.approx(0.003, abs=1e-12)
    assert fit.residual_rms_per_m < 1e-12


def test_fit_rejects_degenerate_patterns() -> None:
    with pytest.raises(InputError, match="at least"):
        fit_calibration([CalibrationSample(0.0, 0.0, "heading", 1.0, 0.0)] * 2)
    with pytest.raises(InputError, match="directions"):
        fit_calibration([CalibrationSample(0.3, 0.01, "heading", 1.0, 0.0)] * 6)


def test_chord_substitution() -> None:
    d_chord, alpha = chord_substitution(3.0, 0.1)
    end = arc_end(3.0, 0.1)
    assert alpha == pytest.approx(0.3)
    assert d_chord == pytest.approx(math.hypot(end.x, end.y), rel=1e-12)
    # phi' = phi + alpha / 2
    assert math.atan2(end.y, end.x) == pytest.approx(alpha / 2, rel=1e-12)
    assert chord_substitution(2.0, 0.0) == (2.0, 0.0)


def _synchro_truth(
    legs: list[tuple[float, float]], cal: OdometryCalibration, step_m: float = 0.05
) -> tuple[list[Pose2], list[Pose2]]:
    """Raw (straight) odometry and the true arcs of (turn_rad, distance_m) legs."""
    raw, true = [Pose2()], [Pose2()]
    torsion = 0.0
    for turn, dist in legs:
        torsion = normalize_angle(torsion + turn)
        raw.append(Pose2(raw[-1].x, raw[-1].y, raw[-1].theta + turn))
        true.append(Pose2(true[-1].x, true[-1].y, true[-1].theta + turn))
        n = max(1, round(abs(dist) / step_m))
        ds = dist / n
        kappa = float(cal.curvature_per_m(torsion))
        for _ in range(n):
            raw.append(raw[-1] @ Pose2(ds, 0.0, 0.0))
            true.append(true[-1] @ arc_end(ds, kappa))
    return raw, true


def test_corrected_odometry_follows_the_true_arcs() -> None:
    cal = OdometryCalibration(A_TRUE, B_TRUE, 0.002)
    legs = [(0.0, 5.0), (1.2, 4.0), (-2.0, -3.0), (2.5, 6.0), (0.7, 2.0)]
    raw, true = _synchro_truth(legs, cal)
    corrected = CorrectedOdometry(cal).correct_trajectory(raw)
    raw_err = max(abs(normalize_angle(r.theta - t.theta)) for r, t in zip(raw, true, strict=True))
    err_xy = max(c.distance_to(t) for c, t in zip(corrected, true, strict=True))
    err_th = max(
        abs(normalize_angle(c.theta - t.theta)) for c, t in zip(corrected, true, strict=True)
    )
    assert raw_err > 0.1  # the uncorrected heading drifts visibly
    assert err_xy < 1e-9 and err_th < 1e-9  # exact with the true model


def test_corrected_odometry_with_a_null_calibration_is_raw() -> None:
    raw, _ = _synchro_truth([(0.0, 3.0), (1.0, 2.0)], OdometryCalibration(0.01, 0.0))
    out = CorrectedOdometry(OdometryCalibration()).correct_trajectory(raw)
    assert all(o.is_close(r, 1e-9, 1e-9) for o, r in zip(out, raw, strict=True))


def test_calibration_file_round_trip(tmp_path: Path, rng) -> None:
    fit = fit_calibration(_samples("heading", rng))
    path = fit.write(tmp_path / "calib.yaml")
    back = load_calibration(path)
    assert back.amplitude_per_m == pytest.approx(fit.amplitude_per_m)
    assert back.phase_rad == pytest.approx(fit.phase_rad)
    assert back.offset_per_m == pytest.approx(fit.offset_per_m)
    assert back.samples == 24

    loaded = calibration_from_config(
        OdometryCalibrationConfig(enabled=True, calibration_file=str(path))
    )
    assert loaded is not None and loaded.amplitude_per_m == pytest.approx(fit.amplitude_per_m)
    (tmp_path / "bad.yaml").write_text("phase_rad: 1.0\n")
    with pytest.raises(DataError, match="amplitude_per_m"):
        load_calibration(tmp_path / "bad.yaml")


def test_csv_both_layouts(tmp_path: Path, rng) -> None:
    lines = ["direction_deg,dx,dy"]
    lines_h = ["# measured with a protractor", "direction,d,alpha_deg"]
    for phi in np.linspace(0, 2 * math.pi, 12, endpoint=False):
        end = arc_end(3.0, A_TRUE * math.sin(phi + B_TRUE))
        lines.append(f"{math.degrees(phi):.3f},{end.x:.5f},{end.y:.5f}")
        lines_h.append(f"{phi:.6f},3.0,{math.degrees(end.theta):.5f}")
    (tmp_path / "e.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "h.csv").write_text("\n".join(lines_h) + "\n\n")
    for name, method in (("e.csv", "endpoint"), ("h.csv", "heading")):
        samples = read_calibration_csv(tmp_path / name)
        assert len(samples) == 12 and {s.method for s in samples} == {method}
        fit = fit_calibration(samples)
        assert fit.amplitude_per_m == pytest.approx(A_TRUE, rel=0.01)
        assert fit.phase_rad == pytest.approx(B_TRUE, abs=0.01)


def test_csv_errors_name_file_and_line(tmp_path: Path) -> None:
    f = tmp_path / "bad.csv"
    f.write_text("direction,dx,dy\n0.0,3.0,0.01\n1.0,three,0.0\n")
    with pytest.raises(DataError, match=r"bad\.csv:3"):
        read_calibration_csv(f)
    f.write_text("heading,x,y\n")
    with pytest.raises(DataError, match=r"bad\.csv:1"):
        read_calibration_csv(f)
    f.write_text("direction,dx,dy\n0.0,0.0,0.0\n")
    with pytest.raises(DataError, match=r"bad\.csv:2"):
        read_calibration_csv(f)


def test_fit_rejects_gross_outliers(rng) -> None:
    samples = _samples("heading", rng, n=36)
    # two mistyped measurements (e.g. degrees entered as radians, a bump on the floor)
    samples[5] = CalibrationSample.from_heading(samples[5].direction_rad, 3.0, 0.3)
    samples[20] = CalibrationSample.from_heading(samples[20].direction_rad, 3.0, -0.2)
    fit = fit_calibration(samples)
    assert fit.outlier_indices == [5, 20]
    assert fit.amplitude_per_m == pytest.approx(A_TRUE, rel=0.05)
    assert abs(normalize_angle(fit.phase_rad - B_TRUE)) < 0.05
    assert len(fit.residuals_per_m) == 36 and abs(fit.residuals_per_m[5]) > 0.05
    assert fit.residual_rms_per_m < 0.2 * A_TRUE  # inliers only
    plain = fit_calibration(samples, outlier_threshold=None)
    assert plain.outlier_indices == [] and plain.residual_rms_per_m > 5 * fit.residual_rms_per_m
    # clean data loses nothing (threshold 3.5 robust sigma)
    assert fit_calibration(_samples("endpoint", rng, n=36)).outlier_indices == []


def test_fit_standard_errors_match_the_scatter() -> None:
    """The least-squares standard errors of A, B, C predict the spread of repeated fits."""
    gen = np.random.default_rng(7)
    phis = np.linspace(-math.pi, math.pi, 24, endpoint=False)
    fits = []
    for _ in range(300):
        kappa = A_TRUE * np.sin(phis + B_TRUE) + 0.001 + gen.normal(0, 0.004, phis.size)
        fits.append(
            fit_calibration(
                [
                    CalibrationSample(p, k, "heading", 3.0, 3.0 * k)
                    for p, k in zip(phis, kappa, strict=True)
                ],
                outlier_threshold=None,
            )
        )
    amp = np.array([f.amplitude_per_m for f in fits])
    phase = np.array([f.phase_rad for f in fits])
    off = np.array([f.offset_per_m for f in fits])
    for values, se in (
        (amp, [f.amplitude_stderr_per_m for f in fits]),
        (phase, [f.phase_stderr_rad for f in fits]),
        (off, [f.offset_stderr_per_m for f in fits]),
    ):
        assert float(np.std(values)) == pytest.approx(float(np.mean(se)), rel=0.15)
    # analytically: sigma sqrt(2 / N) for a, b (24 even directions) -> 0.004 / sqrt(12)
    assert float(np.mean([f.amplitude_stderr_per_m for f in fits])) == pytest.approx(
        0.004 / math.sqrt(12), rel=0.05
    )


def test_fit_weights_drives_by_length() -> None:
    """A long drive's curvature counts more (its random error shrinks like 1/sqrt(d))."""
    phis = np.linspace(0, 2 * math.pi, 12, endpoint=False)
    kappa = A_TRUE * np.sin(phis + B_TRUE)
    samples = [
        CalibrationSample.from_heading(p, 4.0, 4.0 * k) for p, k in zip(phis, kappa, strict=True)
    ]
    # a short drive at phi = 0 with a curvature off by 0.004 1/m (1 cm of protractor error)
    samples.append(CalibrationSample.from_heading(0.0, 0.4, 0.4 * (kappa[0] + 0.004)))
    weighted = fit_calibration(samples, outlier_threshold=None)
    samples[-1] = CalibrationSample.from_heading(0.0, 4.0, 4.0 * (kappa[0] + 0.004))
    as_long = fit_calibration(samples, outlier_threshold=None)
    err_w = abs(weighted.amplitude_per_m - A_TRUE) + abs(weighted.offset_per_m)
    err_l = abs(as_long.amplitude_per_m - A_TRUE) + abs(as_long.offset_per_m)
    assert err_w < 0.15 * err_l


def test_fit_statistics_round_trip(tmp_path: Path, rng) -> None:
    samples = _samples("endpoint", rng)
    samples[3] = CalibrationSample.from_endpoint(samples[3].direction_rad, 3.0, 0.5)
    fit = fit_calibration(samples)
    assert fit.outlier_indices == [3] and fit.amplitude_stderr_per_m > 0
    back = load_calibration(fit.write(tmp_path / "c.yaml"))
    assert back.amplitude_stderr_per_m == pytest.approx(fit.amplitude_stderr_per_m)
    assert back.phase_stderr_rad == pytest.approx(fit.phase_stderr_rad)
    assert back.offset_stderr_per_m == pytest.approx(fit.offset_stderr_per_m)
    assert back.outlier_indices == [3]
    # hand-written files need only A and B
    (tmp_path / "h.yaml").write_text("amplitude_per_m: 0.01\nphase_rad: 0.5\n")
    assert load_calibration(tmp_path / "h.yaml").amplitude_stderr_per_m == 0.0
    (tmp_path / "b.yaml").write_text("amplitude_per_m: 0.01\nphase_rad: 0.5\nsamples: many\n")
    with pytest.raises(DataError, match=r"b\.yaml: fit statistics"):
        load_calibration(tmp_path / "b.yaml")


def test_csv_spreadsheet_quirks_and_bad_rows(tmp_path: Path) -> None:
    f = tmp_path / "m.csv"
    rows = "".join(f"{d},3.0,{0.03 * math.sin(math.radians(d)):.5f}\n" for d in range(0, 360, 45))
    f.write_text("\ufeffdirection_deg,d,alpha\n" + rows)  # BOM from a spreadsheet export
    assert len(read_calibration_csv(f)) == 8
    bad = {
        "0,3.0\n": (2, "expected numbers"),
        "0,3.0,inf\n": (2, "finite"),
        "0,0.0,0.01\n": (2, "non-zero"),
        '# comment\n\n"0\n",3.0,0.01\n45,3,?\n': (6, "expected numbers"),
    }
    for body, (line, what) in bad.items():
        f.write_text("direction_deg,d,alpha\n" + body)
        with pytest.raises(DataError, match=rf"m\.csv:{line}: .*{what}") as exc:
            read_calibration_csv(f)
        assert "\n" not in str(exc.value)
    f.write_bytes(b"direction,d,alpha\n0,3,0.01\n\xe9,3,0.0\n")
    with pytest.raises(DataError, match=r"m\.csv:3: not UTF-8"):
        read_calibration_csv(f)
    f.write_text('direction,d,alpha\n0,3,"0.01\n')  # unterminated quote
    with pytest.raises(DataError, match=r"m\.csv:\d+"):
        read_calibration_csv(f)

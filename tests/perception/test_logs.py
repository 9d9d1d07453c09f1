"""CARMEN / g2o log readers (perception/logs.py)."""

from __future__ import annotations

import bz2
import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from perception.errors import DataError
from perception.geometry import Pose2
from perception.logs import flaser_angles, interpolate_poses, read_carmen, read_g2o_scans


def _flaser(ranges: list[float], pose=(1.0, 2.0, 0.5), odom=(0.1, 0.2, 0.3), t=10.0) -> str:
    r = " ".join(f"{v}" for v in ranges)
    return (
        f"FLASER {len(ranges)} {r} {pose[0]} {pose[1]} {pose[2]} "
        f"{odom[0]} {odom[1]} {odom[2]} {t + 100} host {t}\n"
    )


def _robotlaser(ranges: list[float], laser=(1.0, 0.0, 0.0), robot=(0.9, 0.0, 0.0), t=5.0) -> str:
    r = " ".join(f"{v}" for v in ranges)
    return (
        f"ROBOTLASER1 0 -1.5707963 3.1415926 0.5 30.0 0.01 0 {len(ranges)} {r} 0 "
        f"{laser[0]} {laser[1]} {laser[2]} {robot[0]} {robot[1]} {robot[2]} "
        f"0 0 0 0 0 {t + 1} host {t}\n"
    )


GOOD = (
    "# comment\nPARAM robot_use_laser on nohost 0\n"
    "ODOM 0 0 0 0 0 0 9.0 host 9.0\n"
    + _flaser([1.0, 2.0, 81.91, 0.0], t=10.0)
    + "ODOM 1 0 0.2 0 0 0 11.0 host 11.0\n"
    + _flaser([3.0, math.nan, 4.0, 5.0], t=12.0)
)


@pytest.mark.parametrize("compress", ["plain", "gz", "bz2"])
def test_read_carmen_formats(tmp_path: Path, compress: str) -> None:
    data = GOOD.encode()
    path = tmp_path / f"log.{compress}"
    path.write_bytes(
        {"plain": data, "gz": gzip.compress(data), "bz2": bz2.compress(data)}[compress]
    )
    log = read_carmen(path)
    assert len(log.scans) == 2
    assert len(log.odometry) == 2
    rec = log.scans[0]
    assert rec.stamp_s == pytest.approx(10.0)  # logger timestamp
    assert rec.pose == Pose2(1.0, 2.0, 0.5)
    assert rec.odom_pose == Pose2(0.1, 0.2, 0.3)
    # 4 beams (no CARMEN default for the count): evenly over [-90, +90] deg
    np.testing.assert_allclose(np.rad2deg(rec.scan.angles_rad), [-90.0, -30.0, 30.0, 90.0])
    # 81.91 ("no return") and 0 are invalid, the others valid
    np.testing.assert_array_equal(rec.scan.valid_mask(), [True, True, False, False])
    assert log.nonfinite_ranges == 1
    np.testing.assert_array_equal(log.scans[1].scan.valid_mask(), [True, False, True, True])
    assert log.skipped_lines == 0


@pytest.mark.parametrize(
    ("n", "first", "step", "last"),
    [(180, -90.0, 1.0, 89.0), (181, -90.0, 1.0, 90.0), (360, -90.0, 0.5, 89.5),
     (361, -90.0, 0.5, 90.0), (401, -50.0, 0.25, 50.0)],
)  # fmt: skip
def test_flaser_beam_angles_as_carmen(n: int, first: float, step: float, last: float) -> None:
    """CARMEN's readlog.c geometry by beam count: a 361-beam SICK scan (MIT CSAIL) spans
    [-90, +90] deg at 0.5 deg; 180 n-ths of a degree would put its last beam at +89.5 deg,
    0.5 deg (7 cm at 8 m) off."""
    a = np.rad2deg(flaser_angles(n))
    assert a.shape == (n,)
    assert a[0] == pytest.approx(first) and a[-1] == pytest.approx(last)
    np.testing.assert_allclose(np.diff(a), step)


def test_flaser_geometry_from_param_lines(tmp_path: Path, caplog) -> None:
    ranges = [1.0] * 101
    ok = "PARAM laser_front_laser_fov 100 h 0\nPARAM laser_front_laser_resolution 1.0 h 0\n"
    path = tmp_path / "param.log"
    path.write_text(ok + _flaser(ranges))
    a = np.rad2deg(read_carmen(path).scans[0].scan.angles_rad)
    np.testing.assert_allclose(a[[0, 1, -1]], [-50.0, -49.0, 50.0])
    # a resolution that cannot fit the beams in the field of view: warned, then the guess
    bad = tmp_path / "bad_param.log"
    bad.write_text("PARAM laser_front_laser_resolution 1.0 h 0\n" + _flaser([1.0] * 361))
    a = np.rad2deg(read_carmen(bad).scans[0].scan.angles_rad)
    np.testing.assert_allclose(a[[0, 1, -1]], [-90.0, -89.5, 90.0])
    assert "does not fit 361 beams" in caplog.text
    garbled = tmp_path / "garbled_param.log"
    garbled.write_text("PARAM laser_front_laser_fov wide h 0\n" + _flaser([1.0] * 181))
    log = read_carmen(garbled)
    assert log.skip_reasons == {"garbled": 1}
    assert np.rad2deg(log.scans[0].scan.angles_rad[-1]) == pytest.approx(90.0)


def test_skipped_lines_counted_by_reason(tmp_path: Path) -> None:
    good = _flaser([1.0, 2.0, 3.0])
    truncated = good[: len(good) // 2] + "\n"
    garbled = good.replace("2.0", "x.y", 1)
    bad_pose = _flaser([1.0, 2.0], pose=(math.nan, 0.0, 0.0))
    path = tmp_path / "bad.log"
    path.write_text(good + truncated + garbled + bad_pose + "ODOM 1 2\n")
    log = read_carmen(path)
    assert len(log.scans) == 1
    assert log.skip_reasons == {"truncated": 2, "garbled": 1, "nonfinite_pose": 1}
    assert log.skipped_lines == 4


def test_saturation_marker_is_no_return(tmp_path: Path) -> None:
    # ACES-style: the scanner writes exactly 50.00 for no return
    lines = "".join(_flaser([50.0, 1.0, 2.0, 50.0], t=float(i)) for i in range(20))
    path = tmp_path / "sat.log"
    path.write_text(lines)
    scan = read_carmen(path).scans[0].scan
    assert scan.range_max_m == pytest.approx(50.0)
    np.testing.assert_array_equal(scan.valid_mask(), [False, True, True, False])


def test_empty_and_laserless_logs_raise(tmp_path: Path) -> None:
    empty = tmp_path / "empty.log"
    empty.write_text("")
    with pytest.raises(DataError, match=r"empty\.log: empty log"):
        read_carmen(empty)
    odom_only = tmp_path / "odom.log"
    odom_only.write_text("ODOM 0 0 0 0 0 0 1 h 1\n")
    with pytest.raises(DataError, match="no FLASER/ROBOTLASER1 line"):
        read_carmen(odom_only)
    with pytest.raises(DataError, match="no such file"):
        read_carmen(tmp_path / "missing.log")
    corrupt = tmp_path / "corrupt.gz"
    corrupt.write_bytes(b"\x1f\x8b\x08garbage")
    with pytest.raises(DataError, match=r"corrupt\.gz"):
        read_carmen(corrupt)


def test_robotlaser1(tmp_path: Path) -> None:
    path = tmp_path / "rl.log"
    path.write_text(
        _robotlaser([1.0, 2.0, 30.0, 0.5], laser=(1.0, 0.0, 0.0), robot=(0.9, 0.0, 0.0))
    )
    rec = read_carmen(path).scans[0]
    np.testing.assert_allclose(rec.scan.angles_rad, -math.pi / 2 + 0.5 * np.arange(4), atol=1e-6)
    np.testing.assert_array_equal(rec.scan.valid_mask(), [True, True, False, True])
    assert rec.laser_offset.x == pytest.approx(0.1)
    assert rec.stamp_s == pytest.approx(5.0)


def test_g2o_scans_attach_to_previous_vertex(tmp_path: Path) -> None:
    text = (
        _robotlaser([1.0, 1.0])  # before any vertex: skipped
        + "VERTEX_SE2 0 0 0 0\n"
        + _robotlaser([1.0, 1.0], laser=(0.1, 0.0, 0.0), robot=(0.0, 0.0, 0.0))
        + "VERTEX_SE2 1 5 5 1.5707963267948966\n"
        + _robotlaser([2.0, 2.0], laser=(3.1, 0.0, 0.0), robot=(3.0, 0.0, 0.0), t=6.0)
        + "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n"
    )
    path = tmp_path / "g.g2o"
    path.write_text(text)
    log = read_g2o_scans(path)
    assert [r.vertex_id for r in log.scans] == [0, 1]
    assert log.skip_reasons == {"no_vertex": 1}
    p = log.scans[1].pose  # vertex (5, 5, 90 deg) composed with offset (0.1, 0, 0)
    assert (p.x, p.y, p.theta) == pytest.approx((5.0, 5.1, math.pi / 2))
    assert log.scans[1].odom_pose.x == pytest.approx(3.0)
    (tmp_path / "none.g2o").write_text("VERTEX_SE2 0 0 0 0\n")
    with pytest.raises(DataError, match=r"none.g2o: no ROBOTLASER1 line"):
        read_g2o_scans(tmp_path / "none.g2o")


def test_interpolate_poses_wraps_heading() -> None:
    t = np.array([0.0, 1.0, 2.0])
    track = np.array([[0, 0, 3.0], [1, 0, -3.0], [2, 0, -2.9]])
    out = interpolate_poses(t, track, np.array([0.5, -1.0, 5.0]))
    assert out[0, 0] == pytest.approx(0.5)
    # halfway between 3.0 and -3.0 across the +-pi seam is pi
    assert abs(abs(out[0, 2]) - math.pi) < 1e-9
    np.testing.assert_allclose(out[1], [0, 0, 3.0])
    np.testing.assert_allclose(out[2], [2, 0, -2.9])


@pytest.mark.data
def test_real_logs(data_dir: Path) -> None:
    corrected = read_carmen(data_dir / "carmen" / "aces-corrected.log.gz")
    assert len(corrected.scans) == 440
    assert corrected.skipped_lines == 0
    scan = corrected.scans[0].scan
    assert len(scan.ranges_m) == 180
    assert scan.range_max_m == pytest.approx(50.0)  # the PLS saturation marker
    # corrected logs repeat the corrected pose in the odom fields
    assert corrected.scans[5].pose == corrected.scans[5].odom_pose


def test_laser_lines_back_in_time_are_warned_and_read_in_file_order(tmp_path: Path, caplog) -> None:
    path = tmp_path / "reordered.log"
    path.write_text(
        _flaser([1.0] * 4, t=10.0) + _flaser([2.0] * 4, t=12.0) + _flaser([3.0] * 4, t=11.0)
    )
    log = read_carmen(path)
    np.testing.assert_array_equal(log.stamps(), [10.0, 12.0, 11.0])  # file order kept
    assert "1 laser line(s) earlier than the one before (first at line 3: 11.000 s after" in (
        caplog.text
    )
    caplog.clear()
    in_order = tmp_path / "ordered.log"
    in_order.write_text(_flaser([1.0] * 4, t=10.0) + _flaser([2.0] * 4, t=10.0))
    read_carmen(in_order)  # equal stamps are not "earlier"
    assert "earlier than the one before" not in caplog.text

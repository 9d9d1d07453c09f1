"""Readers for 2D laser logs: CARMEN logs (FLASER, ODOM, ROBOTLASER1) and g2o files with scans.

CARMEN line formats (see ../shared/data/README.md)::

    FLASER n r1 ... rn  x y theta  odom_x odom_y odom_theta  ipc_timestamp host logger_timestamp
    ODOM x y theta tv rv accel  ipc_timestamp host logger_timestamp
    ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode
        n r1 ... rn  m rem1 ... remm  laser_x laser_y laser_theta  robot_x robot_y robot_theta
        tv rv forward_safety side_safety turn_axis  ipc_timestamp host logger_timestamp

FLASER lines carry no beam geometry; as CARMEN's own reader does (``readlog.c``,
``carmen_laser_guess_angle_increment``), beam ``i`` of an ``n``-beam scan points at
``-90 deg + i * step``, ``step`` 1 deg for 180/181 beams, 0.5 deg for 360/361 and
``180 deg / (n - 1)`` otherwise (400/401 beams: SICK's 100 deg mode, 0.25 deg from -50 deg).
So a 181- or 361-beam scan spans [-90, +90] deg (MIT CSAIL), a 180- or 360-beam one stops
one step short of +90 (ACES, FR079). The log's ``PARAM laser_front_laser_resolution`` and
``PARAM laser_front_laser_fov`` (degrees, the scan centred ahead) override the guess; a
resolution that does not fit the beam count in the field of view is ignored with a warning.

"No return" readings stay recognisable: CARMEN writes them as ~81.9 m (SICK LMS), as the
saturation value of the scanner (e.g. exactly 50.00 m for the PLS in the ACES log), or as 0.
The reader sets each scan's ``range_max_m`` at or below that marker and ``range_min_m`` above
0, so ``LaserScan.valid_mask()`` is False for them; NaN/inf readings are stored as NaN
(invalid). Consumers that need "real long reading" vs "no return" (the consistency test)
treat valid readings beyond their own maximum range as long readings and invalid ones as no
return.

Timestamps: ``stamp_s`` is the logger timestamp (the last field) when present, otherwise the
IPC timestamp; corrected logs carry the raw log's logger timestamps, rounded.

Files may be plain text, gzip or bzip2 (detected from the magic bytes, not the name).
Unreadable lines are skipped and counted by reason; a log without any laser line raises
:class:`~perception.errors.DataError` with a one-line message naming the file.
"""

from __future__ import annotations

import bz2
import gzip
import logging
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from perception.errors import DataError
from perception.geometry import FloatArray, Pose2
from perception.observation import LaserScan

log = logging.getLogger(__name__)

#: CARMEN's "no return" marker for SICK LMS scanners is 81.91 m; anything at or above this is
#: treated as no return.
CARMEN_NO_RETURN_M = 81.0
#: Readings at or below this are "no return" (CARMEN writes 0).
CARMEN_RANGE_MIN_M = 1e-3
#: A log's largest reading is taken as the scanner's saturation marker ("no return") when at
#: least this fraction of all beams carry exactly that value (ACES: 50.00 m on 0.8 % of beams).
_SATURATION_FRACTION = 0.002
_SATURATION_MIN_COUNT = 20


@dataclass(slots=True)
class LaserRecord:
    """One laser scan of a log.

    :param stamp_s: timestamp in seconds (logger timestamp when the log has one).
    :param pose: the laser pose as written in the log (raw odometry in a raw CARMEN log,
        SLAM-corrected in a corrected one; for g2o: vertex pose composed with the laser offset).
    :param odom_pose: the robot's odometry pose as written in the log (FLASER odom fields;
        ROBOTLASER1 robot pose). In corrected CARMEN logs these fields equal ``pose``.
    :param scan: the scan in the laser frame.
    :param laser_offset: robot-to-laser transform when the line states it (ROBOTLASER1),
        identity otherwise.
    :param vertex_id: the g2o vertex the scan is attached to (g2o files only).
    :param line: 1-based line number in the file.
    :param ipc_stamp_s: the line's IPC timestamp, s (what ``.relations`` files refer to);
        ``None`` when it is not a finite number.
    """

    stamp_s: float
    pose: Pose2
    odom_pose: Pose2
    scan: LaserScan
    laser_offset: Pose2 = field(default_factory=Pose2.identity)
    vertex_id: int | None = None
    line: int = 0
    ipc_stamp_s: float | None = None


@dataclass(slots=True)
class CarmenLog:
    """The parsed content of a laser log.

    :param path: the file read.
    :param scans: laser records in file order.
    :param odometry: ODOM messages as ``(stamp_s, pose)`` in file order.
    :param skipped_lines: number of malformed lines skipped.
    :param skip_reasons: counts of skipped lines per reason (``truncated``, ``garbled``,
        ``nonfinite_pose``, ``no_vertex``).
    :param nonfinite_ranges: number of NaN/inf range readings (stored as NaN, invalid).
    """

    path: Path
    scans: list[LaserRecord]
    odometry: list[tuple[float, Pose2]]
    skipped_lines: int = 0
    skip_reasons: dict[str, int] = field(default_factory=dict)
    nonfinite_ranges: int = 0
    odometry_lines: list[int] = field(default_factory=list)

    def poses_array(self) -> FloatArray:
        """Laser poses as (N, 3) ``[x, y, theta]``."""
        return np.array([r.pose.as_array() for r in self.scans], dtype=np.float64).reshape(-1, 3)

    def odom_poses_array(self) -> FloatArray:
        """Odometry poses of the laser records (FLASER odom fields) as (N, 3)."""
        return np.array([r.odom_pose.as_array() for r in self.scans], dtype=np.float64).reshape(
            -1, 3
        )

    def stamps(self) -> FloatArray:
        """Scan timestamps (N,), seconds."""
        return np.array([r.stamp_s for r in self.scans], dtype=np.float64)

    def odometry_array(self) -> FloatArray:
        """ODOM messages as (M, 4) ``[stamp_s, x, y, theta]``."""
        return np.array(
            [[t, p.x, p.y, p.theta] for t, p in self.odometry], dtype=np.float64
        ).reshape(-1, 4)


def interpolate_poses(stamps_s: FloatArray, track: FloatArray, query_s: FloatArray) -> FloatArray:
    """Linearly interpolate a pose track at ``query_s`` (clamped at both ends).

    :param stamps_s: (M,) track timestamps (sorted internally; duplicates keep the first).
    :param track: (M, 3) poses ``[x, y, theta]`` at ``stamps_s``.
    :param query_s: (N,) query times.
    :returns: (N, 3) poses; headings interpolated on the unwrapped angle, then wrapped.
    """
    order = np.argsort(stamps_s, kind="stable")
    t, p = stamps_s[order], track[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, p = t[keep], p[keep]
    if len(t) == 0:
        raise ValueError("cannot interpolate an empty pose track")
    theta = np.unwrap(p[:, 2])
    out = np.column_stack(
        [
            np.interp(query_s, t, p[:, 0]),
            np.interp(query_s, t, p[:, 1]),
            np.interp(query_s, t, theta),
        ]
    )
    out[:, 2] = np.remainder(out[:, 2] + np.pi, 2 * np.pi) - np.pi
    out[:, 2] = np.where(out[:, 2] <= -np.pi, out[:, 2] + 2 * np.pi, out[:, 2])
    return out


def _open_text(path: Path) -> str:
    try:
        with open(path, "rb") as fh:
            magic = fh.read(3)
        if magic[:2] == b"\x1f\x8b":
            raw = gzip.decompress(path.read_bytes())
        elif magic == b"BZh":
            raw = bz2.decompress(path.read_bytes())
        else:
            raw = path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (OSError, EOFError, ValueError) as exc:
        raise DataError(f"{path}: cannot read or decompress ({exc})") from None
    return raw.decode("ascii", errors="replace")


class _Skip(Exception):
    def __init__(self, reason: str) -> None:
        self.reason = reason


def _floats(tokens: list[str]) -> list[float]:
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise _Skip("garbled") from None


def _pose(values: list[float]) -> Pose2:
    if not all(math.isfinite(v) for v in values):
        raise _Skip("nonfinite_pose")
    return Pose2(values[0], values[1], values[2])


def _ipc_stamp(tokens: list[str], ipc_index: int) -> float | None:
    try:
        t = float(tokens[ipc_index])
    except (IndexError, ValueError):
        return None
    return t if math.isfinite(t) else None


def _stamp(tokens: list[str], ipc_index: int) -> float:
    """Logger timestamp (ipc_index + 2) when present, else the IPC one."""
    idx = ipc_index + 2 if len(tokens) > ipc_index + 2 else ipc_index
    try:
        t = float(tokens[idx])
    except ValueError:
        raise _Skip("garbled") from None
    if not math.isfinite(t):
        raise _Skip("garbled")
    return t


def _count(tokens: list[str], index: int) -> int:
    try:
        n = int(tokens[index])
    except (ValueError, IndexError):
        raise _Skip("garbled") from None
    if n <= 0 or n > 100_000:
        raise _Skip("garbled")
    return n


@dataclass(slots=True)
class _RawLaser:
    stamp_s: float
    pose: Pose2
    odom_pose: Pose2
    ranges: FloatArray
    angles: FloatArray | None  # None: FLASER rule
    range_max_m: float | None  # from ROBOTLASER1
    laser_offset: Pose2
    line: int
    ipc_stamp_s: float | None = None


def _parse_flaser(tokens: list[str], lineno: int) -> _RawLaser:
    n = _count(tokens, 1)
    if len(tokens) < n + 9:
        raise _Skip("truncated")
    ranges = np.array(_floats(tokens[2 : 2 + n]), dtype=np.float64)
    vals = _floats(tokens[2 + n : 8 + n])
    pose, odom = _pose(vals[0:3]), _pose(vals[3:6])
    stamp = _stamp(tokens, 8 + n)
    return _RawLaser(
        stamp, pose, odom, ranges, None, None, Pose2.identity(), lineno, _ipc_stamp(tokens, 8 + n)
    )


def _parse_robotlaser1(tokens: list[str], lineno: int) -> _RawLaser:
    if len(tokens) < 10:
        raise _Skip("truncated")
    params = _floats(tokens[2:7])
    start_angle, _fov, resolution, max_range = params[0], params[1], params[2], params[3]
    n = _count(tokens, 8)
    if len(tokens) < 9 + n + 1:
        raise _Skip("truncated")
    ranges = np.array(_floats(tokens[9 : 9 + n]), dtype=np.float64)
    try:
        m = int(tokens[9 + n])
    except ValueError:
        raise _Skip("garbled") from None
    if m < 0:
        raise _Skip("garbled")
    base = 10 + n + m
    if len(tokens) < base + 12:  # poses + tv rv fsd ssd turn_axis + ipc timestamp
        raise _Skip("truncated")
    vals = _floats(tokens[base : base + 6])
    laser, robot = _pose(vals[0:3]), _pose(vals[3:6])
    if not (math.isfinite(start_angle) and math.isfinite(resolution)):
        raise _Skip("garbled")
    angles = start_angle + resolution * np.arange(n, dtype=np.float64)
    stamp = _stamp(tokens, base + 11)
    offset = robot.inverse() @ laser
    rmax = max_range if math.isfinite(max_range) and max_range > 0 else None
    ipc = _ipc_stamp(tokens, base + 11)
    return _RawLaser(stamp, laser, robot, ranges, angles, rmax, offset, lineno, ipc)


def _parse_odom(tokens: list[str]) -> tuple[float, Pose2]:
    if len(tokens) < 8:
        raise _Skip("truncated")
    vals = _floats(tokens[1:4])
    pose = _pose(vals)
    return _stamp(tokens, 7), pose


#: CARMEN's beam step and field of view by beam count for FLASER lines (readlog.c), degrees
_CARMEN_STEP_FOV_DEG = {
    180: (1.0, 180.0), 181: (1.0, 180.0), 360: (0.5, 180.0), 361: (0.5, 180.0),
    400: (0.25, 100.0), 401: (0.25, 100.0),
}  # fmt: skip


def flaser_angles(
    n: int, resolution_deg: float | None = None, fov_deg: float | None = None
) -> FloatArray:
    """Beam angles (n,) in rad of an ``n``-beam FLASER scan: ``start + i * step`` with the
    step ``resolution_deg`` when given, else CARMEN's guess from the beam count (module
    docstring; ``fov / (n - 1)`` for other counts), and the start ``-fov_deg / 2`` when the
    field of view is given, else half CARMEN's guessed one (-90 deg; -50 deg for the
    100 deg mode of 400/401 beams)."""
    guess_step, guess_fov = _CARMEN_STEP_FOV_DEG.get(n, (None, 180.0))
    fov = guess_fov if fov_deg is None else fov_deg
    if resolution_deg is not None:
        step = resolution_deg
    else:
        step = guess_step if guess_step is not None else fov / max(n - 1, 1)
    return np.deg2rad(-0.5 * fov + step * np.arange(n, dtype=np.float64))


@dataclass(slots=True)
class FlaserGeometry:
    """The FLASER beam geometry a log's ``PARAM`` lines state (``None``: not stated).

    :param resolution_deg: ``laser_front_laser_resolution``, degrees between beams.
    :param fov_deg: ``laser_front_laser_fov``, degrees (centred ahead).
    """

    resolution_deg: float | None = None
    fov_deg: float | None = None

    def angles(self, n: int, where: str = "") -> FloatArray:
        """:func:`flaser_angles` with the stated settings, the resolution only when ``n``
        beams at it fit the field of view (else a warning and CARMEN's guess)."""
        res, fov = self.resolution_deg, self.fov_deg
        span = 180.0 if fov is None else fov
        if res is not None and (n - 1) * res > span + 1e-6:
            log.warning(
                "%s: PARAM laser_front_laser_resolution %g deg does not fit %d beams in "
                "%g deg; beam angles guessed from the beam count", where, res, n, span,
            )  # fmt: skip
            res = None
        return flaser_angles(n, res, fov)


def _parse_param(tokens: list[str], geometry: FlaserGeometry) -> None:
    """``PARAM name value ...``: the front laser's resolution / field of view, degrees."""
    if len(tokens) < 3 or tokens[1] not in (
        "laser_front_laser_resolution",
        "laser_front_laser_fov",
    ):
        return
    try:
        v = float(tokens[2])
    except ValueError:
        raise _Skip("garbled") from None
    if not (math.isfinite(v) and v > 0):
        raise _Skip("garbled")
    if tokens[1] == "laser_front_laser_resolution":
        geometry.resolution_deg = v
    else:
        geometry.fov_deg = v


def _saturation_marker(raws: list[_RawLaser]) -> float:
    """The "no return" threshold for FLASER scans of one log (see module docstring)."""
    all_r = np.concatenate([r.ranges for r in raws])
    all_r = all_r[np.isfinite(all_r) & (all_r < CARMEN_NO_RETURN_M) & (all_r > 0)]
    if len(all_r) == 0:
        return CARMEN_NO_RETURN_M
    top = float(all_r.max())
    n_top = np.count_nonzero(all_r == top)
    if n_top >= max(_SATURATION_MIN_COUNT, _SATURATION_FRACTION * len(all_r)):
        return top  # readings exactly at `top` are the scanner's saturation value
    return CARMEN_NO_RETURN_M


def _to_records(
    raws: list[_RawLaser], geometry: FlaserGeometry | None = None, where: str = ""
) -> tuple[list[LaserRecord], int]:
    geometry = geometry or FlaserGeometry()
    angles_of: dict[int, FloatArray] = {}
    flaser = [r for r in raws if r.angles is None]
    marker = _saturation_marker(flaser) if flaser else CARMEN_NO_RETURN_M
    records: list[LaserRecord] = []
    nonfinite = 0
    for r in raws:
        ranges = r.ranges
        bad = ~np.isfinite(ranges)
        if bad.any():
            nonfinite += int(bad.sum())
            ranges = ranges.copy()
            ranges[bad] = np.nan
        n = len(ranges)
        if r.angles is None:
            if n not in angles_of:
                angles_of[n] = geometry.angles(n, where)
            angles = angles_of[n]
            rmax = marker
        else:
            angles = r.angles
            rmax = min(r.range_max_m or CARMEN_NO_RETURN_M, CARMEN_NO_RETURN_M)
        scan = LaserScan(angles, ranges, CARMEN_RANGE_MIN_M, rmax)
        records.append(
            LaserRecord(
                r.stamp_s, r.pose, r.odom_pose, scan, r.laser_offset, None, r.line, r.ipc_stamp_s
            )
        )
    return records, nonfinite


def read_carmen(path: str | Path) -> CarmenLog:
    """Read a CARMEN log (plain, .gz or .bz2).

    :param path: the log file.
    :returns: the scans (FLASER and ROBOTLASER1 lines, file order), the ODOM messages and the
        counts of skipped lines by reason.
    :raises DataError: unreadable file, or no laser line at all.
    """
    p = Path(path)
    text = _open_text(p)
    raws: list[_RawLaser] = []
    odometry: list[tuple[float, Pose2]] = []
    odom_lines: list[int] = []
    reasons: Counter[str] = Counter()
    geometry = FlaserGeometry()
    for lineno, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        kind = tokens[0]
        try:
            if kind == "PARAM":
                _parse_param(tokens, geometry)
            elif kind == "FLASER":
                raws.append(_parse_flaser(tokens, lineno))
            elif kind == "ROBOTLASER1":
                raws.append(_parse_robotlaser1(tokens, lineno))
            elif kind == "ODOM":
                odometry.append(_parse_odom(tokens))
                odom_lines.append(lineno)
        except _Skip as skip:
            reasons[skip.reason] += 1
    if not raws:
        what = "empty log" if not text.strip() else "no FLASER/ROBOTLASER1 line"
        raise DataError(f"{p}: {what} ({sum(reasons.values())} malformed lines skipped)")
    records, nonfinite = _to_records(raws, geometry, str(p))
    if reasons:
        log.warning("%s: skipped %d malformed lines %s", p, sum(reasons.values()), dict(reasons))
    _warn_time_order(p, records)
    return CarmenLog(
        p, records, odometry, sum(reasons.values()), dict(reasons), nonfinite, odom_lines
    )


def _warn_time_order(path: Path, records: Sequence[LaserRecord]) -> None:
    """Say so when laser lines go back in time (two logs concatenated, lines reordered by
    an edit): they are still read in file order, which is what the odometry chain follows,
    but a user should know the timestamps and the relations' pairing may not agree."""
    stamps = np.array([r.stamp_s for r in records], dtype=np.float64)
    back = np.flatnonzero(np.diff(stamps) < 0)
    if back.size:
        i = int(back[0]) + 1
        log.warning(
            "%s: %d laser line(s) earlier than the one before (first at line %d: %.3f s after "
            "%.3f s); read in file order",
            path, back.size, records[i].line, stamps[i], stamps[i - 1],
        )  # fmt: skip


def read_g2o_scans(path: str | Path) -> CarmenLog:
    """Read a g2o file whose ``VERTEX_SE2`` lines are followed by ``ROBOTLASER1`` data lines.

    As in g2o's loader, a data line belongs to the vertex read last. Each record's ``pose`` is
    the laser pose in the graph frame (vertex pose composed with the laser offset of the
    line), ``odom_pose`` the robot odometry pose of the line, ``vertex_id`` the vertex.
    Edges and other lines are ignored.

    :raises DataError: unreadable file or no scan attached to a vertex.
    """
    p = Path(path)
    text = _open_text(p)
    reasons: Counter[str] = Counter()
    raws: list[_RawLaser] = []
    vertex_of: list[int] = []
    current: tuple[int, Pose2] | None = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        try:
            if tokens[0] == "VERTEX_SE2":
                if len(tokens) < 5:
                    raise _Skip("truncated")
                try:
                    vid = int(tokens[1])
                except ValueError:
                    raise _Skip("garbled") from None
                current = (vid, _pose(_floats(tokens[2:5])))
            elif tokens[0] == "ROBOTLASER1":
                raw = _parse_robotlaser1(tokens, lineno)
                if current is None:
                    raise _Skip("no_vertex")
                raw.pose = current[1] @ raw.laser_offset
                raws.append(raw)
                vertex_of.append(current[0])
        except _Skip as skip:
            reasons[skip.reason] += 1
    if not raws:
        what = "empty file" if not text.strip() else "no ROBOTLASER1 line after a VERTEX_SE2"
        raise DataError(f"{p}: {what} ({sum(reasons.values())} malformed lines skipped)")
    records, nonfinite = _to_records(raws)
    for rec, vid in zip(records, vertex_of, strict=True):
        rec.vertex_id = vid
    return CarmenLog(p, records, [], sum(reasons.values()), dict(reasons), nonfinite)


# --------------------------------------------------------------------------------------------
# Odometry of the scans (for the consistency test's incremental map)
# --------------------------------------------------------------------------------------------
def _relative_motions(poses: FloatArray) -> FloatArray:
    """(N-1, 3) motions between consecutive poses, in the frame of the first of each pair."""
    d = poses[1:, :2] - poses[:-1, :2]
    c, s = np.cos(poses[:-1, 2]), np.sin(poses[:-1, 2])
    dth = np.remainder(poses[1:, 2] - poses[:-1, 2] + np.pi, 2 * np.pi) - np.pi
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], dth])


def odometry_at_scans(log: CarmenLog) -> tuple[FloatArray, str, bool]:
    """Laser poses by odometry alone at each scan (N, 3), their source, and whether the
    log's laser poses are corrected (not odometry).

    - FLASER odometry fields differ from the laser pose: a raw log (laser pose = odometry
      composed with the laser offset); the laser poses are the odometry;
    - the fields repeat the laser pose (corrected logs, and raw logs without laser offset
      such as ACES): the odometry chain is rebuilt from the ODOM lines. Corrected CARMEN
      logs re-anchor it at each scan: an ODOM line with timestamp 0 carries the corrected
      pose and the following ODOM lines continue from it with the raw increments, so
      chaining the increments and skipping the jumps at the re-anchoring lines recovers the
      raw odometry (checked on ACES against the raw log: < 0.2 mm between scans). The pose at
      a scan is interpolated in time between the ODOM lines before and after it in file
      order (timestamps of corrected logs are rounded). Without re-anchoring lines, if the
      chain moves like the laser poses the log is raw;
    - no ODOM lines: the logged poses (the noise estimate then comes from the map itself).
    """
    poses = log.poses_array()
    if not all(r.pose == r.odom_pose for r in log.scans):
        return poses, "raw laser poses", False
    stamps = np.array([t for t, _ in log.odometry], dtype=np.float64)
    anchor = stamps <= 0.0
    if len(stamps) < 2 or anchor.all():
        return poses, "logged poses (no odometry in the log)", False
    chain = np.zeros((len(stamps), 3))
    cur = Pose2.identity()
    prev: Pose2 | None = None
    for k, (_, pose) in enumerate(log.odometry):
        if anchor[k]:
            prev = pose  # re-anchored here: increments continue from this pose
            chain[k] = cur.as_array()
            continue
        if prev is not None:
            cur = cur @ prev.between(pose)
        chain[k] = cur.as_array()
        prev = pose
    lines = np.asarray(log.odometry_lines, dtype=np.int64)
    real = np.flatnonzero(~anchor)
    out = np.empty((len(log.scans), 3))
    for i, rec in enumerate(log.scans):
        after = int(np.searchsorted(lines[real], rec.line))
        b = real[min(after, len(real) - 1)]
        a = real[max(after - 1, 0)]
        ta, tb = stamps[a], stamps[b]
        w = 0.0 if tb <= ta else float(np.clip((rec.stamp_s - ta) / (tb - ta), 0.0, 1.0))
        out[i] = Pose2.from_array(chain[a]).interpolate(Pose2.from_array(chain[b]), w).as_array()
    reanchored = int(anchor.sum()) >= max(1, len(log.scans) // 2)  # one per scan
    if not reanchored and len(out) > 1:
        # no re-anchoring lines: a raw log if its laser poses move like the ODOM chain (ACES
        # raw: median 3 mm / 2 mrad between scans from the ODOM timing; corrected: 3 cm)
        diff = np.abs(_relative_motions(out) - _relative_motions(poses))
        if float(np.median(diff[:, :2])) < 0.01 and float(np.median(diff[:, 2])) < 0.005:
            return poses, "raw laser poses (= ODOM)", False
    return out, "odometry rebuilt from the corrected log's ODOM lines", True


def match_scans(target: CarmenLog, source: CarmenLog, tolerance_s: float = 0.06) -> np.ndarray:
    """For each scan of ``target``, the index of the scan of ``source`` with identical ranges
    within ``tolerance_s`` (nearest in time among those), or -1.

    Matching by nearest timestamp alone picks the wrong scan in parts of the shared logs
    (out-of-order stamps, near-duplicate scans); identical ranges do not.
    """
    by_ranges: dict[bytes, list[int]] = {}
    for j, rec in enumerate(source.scans):
        by_ranges.setdefault(np.nan_to_num(rec.scan.ranges_m, nan=-1.0).tobytes(), []).append(j)
    src_t = source.stamps()
    out = np.full(len(target.scans), -1, dtype=np.int64)
    for i, rec in enumerate(target.scans):
        cands = by_ranges.get(np.nan_to_num(rec.scan.ranges_m, nan=-1.0).tobytes(), [])
        best = tolerance_s
        for j in cands:
            dt = abs(src_t[j] - rec.stamp_s)
            if dt <= best:
                best, out[i] = dt, j
    return out


@dataclass(slots=True)
class ScanDataset:
    """Scans with map and odometry poses, ready for the consistency test.

    :param path: the dataset read.
    :param kind: ``carmen-raw``, ``carmen-corrected``, ``g2o`` or ``recording``.
    :param poses_map: (N, 3) laser poses in the map frame.
    :param poses_odom: (N, 3) laser poses by odometry alone (incremental map).
    :param scans: N scans in the laser frame.
    :param ids: N ids (scan index in the log, g2o vertex id, keyframe id).
    :param odometry_source: how ``poses_odom`` was obtained.
    :param skipped_lines, skip_reasons, nonfinite_ranges: from the reader.
    :param virtual_scans: the scans are depth clouds' virtual scans (recordings), not laser
        scans (the consistency test's range differs: `perception.offline_slam.
        offline_consistency_config`).
    :param heights_m: (N,) the scans' base heights in the map frame, m, for a recording of a
        robot on levels (keyframes with a 6D pose); ``None`` for one level.
    """

    path: Path
    kind: str
    poses_map: FloatArray
    poses_odom: FloatArray
    scans: list[LaserScan]
    ids: list[int]
    odometry_source: str
    skipped_lines: int = 0
    skip_reasons: dict[str, int] = field(default_factory=dict)
    nonfinite_ranges: int = 0
    virtual_scans: bool = False
    heights_m: FloatArray | None = None


def load_scan_dataset(
    path: str | Path, odometry_log: str | Path | None = None, source: str = "auto"
) -> ScanDataset:
    """Load a CARMEN log, a g2o file with ROBOTLASER1 scans or an Ariadne recording.

    :param path: ``*.g2o`` file, a recording directory (``keyframes/index.jsonl``) or a CARMEN
        log (any other file; plain/.gz/.bz2).
    :param odometry_log: for a corrected CARMEN log, the raw log to take the odometry from
        (scans matched by identical ranges within 0.06 s); by default the odometry is rebuilt
        from the corrected log's own ODOM lines (:func:`odometry_at_scans`).
    :param source: recordings only: ``virtual`` (depth virtual scans, homing paper III-B),
        ``scan`` (the lidar scans) or ``auto`` (virtual when >= 90 % of keyframes have one).
    :raises DataError: unreadable or empty dataset, or unmatched scans.
    """
    p = Path(path)
    if p.is_dir():
        return _load_recording(p, source)
    if not p.exists():
        raise DataError(f"{p}: no such file or directory")
    if p.suffix == ".g2o":
        g = read_g2o_scans(p)
        odom = np.array([(r.odom_pose @ r.laser_offset).as_array() for r in g.scans])
        return ScanDataset(
            p, "g2o", g.poses_array(), odom.reshape(-1, 3), [r.scan for r in g.scans],
            [int(r.vertex_id or 0) for r in g.scans], "ROBOTLASER1 odometry poses",
            g.skipped_lines, g.skip_reasons, g.nonfinite_ranges,
        )  # fmt: skip
    log_ = read_carmen(p)
    odom, how, corrected = odometry_at_scans(log_)
    if odometry_log is not None:
        raw = read_carmen(odometry_log)
        idx = match_scans(log_, raw)
        missing = np.flatnonzero(idx < 0)
        if len(missing):
            raise DataError(
                f"{odometry_log}: {len(missing)} of {len(idx)} scans of {p} have no identical "
                f"scan within 0.06 s (first: line {log_.scans[int(missing[0])].line})"
            )
        odom = raw.poses_array()[idx]
        how = f"raw laser poses of {Path(odometry_log).name} (scans matched by ranges)"
    return ScanDataset(
        p, "carmen-corrected" if corrected else "carmen-raw", log_.poses_array(), odom,
        [r.scan for r in log_.scans], list(range(len(log_.scans))), how,
        log_.skipped_lines, log_.skip_reasons, log_.nonfinite_ranges,
    )  # fmt: skip


def _load_recording(directory: Path, source: str) -> ScanDataset:
    from perception.keyframes import KeyframeStore

    if source not in ("auto", "virtual", "scan"):
        raise DataError(f"source must be auto, virtual or scan, got {source!r}")
    kfs = list(KeyframeStore.open(directory))
    if not kfs:
        raise DataError(f"{directory}: the recording has no keyframes")
    n_virtual = sum(k.virtual_scan is not None for k in kfs)
    use_virtual = source == "virtual" or (source == "auto" and n_virtual >= 0.9 * len(kfs))
    sel = [k for k in kfs if k.virtual_scan is not None] if use_virtual else kfs
    if not sel:
        raise DataError(f"{directory}: no keyframe has a virtual scan")
    scans = [k.virtual_scan if use_virtual else k.scan for k in sel]
    on_levels = any(k.attitude is not None for k in sel)
    return ScanDataset(
        directory, "recording",
        np.array([k.T_map_base.as_array() for k in sel]).reshape(-1, 3),
        np.array([k.T_odom_base.as_array() for k in sel]).reshape(-1, 3),
        [s for s in scans if s is not None], [k.id for k in sel],
        "keyframe odometry poses" + (" (virtual scans)" if use_virtual else " (lidar scans)"),
        virtual_scans=bool(use_virtual),
        heights_m=np.array([k.z_m for k in sel]) if on_levels else None,
    )  # fmt: skip

"""Trajectory files: TUM (``stamp x y z qx qy qz qw``) and Kümmerle ``.relations``.

Planar poses are written at ``z = 0`` with the yaw as the quaternion
``(0, 0, sin(theta/2), cos(theta/2))``; reading projects back to the plane (yaw from the
quaternion). Non-numeric or short lines are reported with ``file:line``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from perception.errors import DataError
from perception.geometry import FloatArray, Pose2


@dataclass(slots=True)
class Trajectory:
    """Timestamped planar poses.

    :param stamps_s: (N,) seconds, non-decreasing.
    :param poses: (N, 3) ``[x, y, theta]`` (metres, radians) in the trajectory's frame.
    """

    stamps_s: FloatArray
    poses: FloatArray

    def __len__(self) -> int:
        return int(self.stamps_s.shape[0])

    def pose(self, i: int) -> Pose2:
        return Pose2.from_array(self.poses[i])


@dataclass(slots=True)
class Relation:
    """A ground-truth relative pose between the poses at two stamps (Kümmerle et al. 2009).

    ``delta`` is ``T(t1)^-1 @ T(t2)`` projected to the plane.
    """

    stamp1_s: float
    stamp2_s: float
    delta: Pose2


def write_tum(path: str | Path, stamps_s: Sequence[float] | FloatArray, poses: FloatArray) -> Path:
    """Write ``(N, 3)`` planar poses with their stamps as a TUM trajectory file."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    st = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
    ps = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if st.shape[0] != ps.shape[0]:
        raise ValueError(f"{st.shape[0]} stamps but {ps.shape[0]} poses")
    lines = [
        f"{t:.6f} {x:.6f} {y:.6f} 0.000000 0.000000 0.000000 "
        f"{math.sin(th / 2):.9f} {math.cos(th / 2):.9f}"
        for t, (x, y, th) in zip(st.tolist(), ps.tolist(), strict=True)
    ]
    p.write_text("\n".join(lines) + ("\n" if lines else ""))
    return p


def append_tum_line(handle: IO[str], stamp_s: float, pose: Pose2) -> None:
    """Append one pose to an open text file in TUM format (for recordings written live)."""
    handle.write(
        f"{stamp_s:.6f} {pose.x:.6f} {pose.y:.6f} 0.000000 0.000000 0.000000 "
        f"{math.sin(pose.theta / 2):.9f} {math.cos(pose.theta / 2):.9f}\n"
    )


def _numeric_rows(path: Path, min_cols: int) -> Iterable[tuple[int, list[float]]]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise DataError(f"{path}: not a text file") from None
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) < min_cols:
            raise DataError(f"{path}:{lineno}: expected {min_cols} numbers, got {len(parts)}")
        try:
            vals = [float(v) for v in parts[:min_cols]]
        except ValueError:
            raise DataError(f"{path}:{lineno}: non-numeric value") from None
        if not all(math.isfinite(v) for v in vals):
            raise DataError(f"{path}:{lineno}: non-finite value")
        yield lineno, vals


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory, projected to the plane; sorted by stamp.

    :raises DataError: unreadable file, malformed line (``file:line``) or no poses.
    """
    p = Path(path)
    rows = [vals for _, vals in _numeric_rows(p, 8)]
    if not rows:
        raise DataError(f"{p}: no poses in TUM file")
    a = np.array(rows, dtype=np.float64)
    qx, qy, qz, qw = a[:, 4], a[:, 5], a[:, 6], a[:, 7]
    # yaw of a unit quaternion (ZYX convention)
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    order = np.argsort(a[:, 0], kind="stable")
    poses = np.column_stack([a[:, 1], a[:, 2], yaw])[order]
    return Trajectory(a[order, 0].copy(), poses)


def read_relations(path: str | Path) -> list[Relation]:
    """Read a ``.relations`` file: ``t1 t2 x y z roll pitch yaw`` per line.

    :raises DataError: unreadable file, malformed line (``file:line``) or no relations.
    """
    p = Path(path)
    out = [Relation(v[0], v[1], Pose2(v[2], v[3], v[7])) for _, v in _numeric_rows(p, 8)]
    if not out:
        raise DataError(f"{p}: no relations in file")
    return out

"""Keyframes: the nodes of the pose graph, with their clouds on disk (homing paper IV).

"Each node in the graph corresponds to a pose of the robot at time t ... each node stores
the original odometry pose p_t and the corresponding 3D point cloud c_t ... the pose graph
itself is kept in memory but the corresponding point clouds are stored on disk and are
loaded on demand" (homing paper IV). A :class:`Keyframe` keeps the small things (poses,
the 2D scans) in memory and only the path of its PCD file.

On-disk layout (TEAM.md recording layout)::

    DIR/keyframes/000000.pcd       cloud in the base frame (float32 PCD, binary_compressed)
    DIR/keyframes/index.jsonl      one JSON object per keyframe (see :func:`_record`)

Clouds are stored compact (:func:`compact_cloud`): voxel-downsampled to the voxel the
rewind aligns them at (``cloud_voxel_m``: the registration's voxel, with the same Open3D
call, so the rewind uses the stored points as they are instead of downsampling again) and
rounded to ``cloud_quantum_m`` (1/1024 m: a power of two, so the float32 mantissas end in
zeros that PCD's LZF compression squeezes; at most 0.5 mm off), about 16 KB a keyframe
instead of 330 KB. The record says so (``cloud_voxel_m``, ``cloud_quantum_m``; absent =
the full cloud, as older recordings hold). The store keeps the full clouds of the last
``keep_full`` keyframes in memory (:meth:`KeyframeStore.full_cloud`) for the live mission's
map rebuilds.

``index.jsonl`` is append-only between compactions, so a recording is readable whenever the
process dies: :meth:`KeyframeStore.add` appends the keyframe's full record (the
documented fields: id, stamp_s, odom, slam, scan, cloud, virtual_scan, and for a robot on
levels attitude: [z, roll, pitch] completing slam to a 6D pose);
:meth:`KeyframeStore.flush` appends one small pose-update line ``{"id": k, "slam": [x, y,
theta]}`` per keyframe whose SLAM pose changed since it was last written, then fsyncs. Scans
never change after a keyframe is added, so a flush costs O(new + moved keyframes), not
O(all keyframes) (the old full rewrite made a mission's flushing quadratic in its length).
When the pose-update lines outgrow ``compact_ratio`` of the full records, the index is
compacted (one full line per keyframe, current poses) through write-temp, fsync, rename; the
compaction copies each record's scan bytes from the old file instead of re-serialising them.
Readers (:meth:`KeyframeStore.open`) take, per id, the last full record and then apply the
``slam`` of every later pose-update line.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
import weakref
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perception.errors import DataError
from perception.geometry import FloatArray, Pose2, Pose3
from perception.observation import LaserScan

log = logging.getLogger(__name__)

INDEX_NAME = "index.jsonl"


def finite_points(points: FloatArray | None) -> FloatArray:
    """Drop rows with NaN/inf; ``None`` -> empty (0, 3). Returns float64 (N, 3)."""
    if points is None:
        return np.zeros((0, 3))
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise DataError(f"a point cloud must have shape (N, 3), got {p.shape}")
    # the whole-array test first (one vectorised pass; clouds are almost always finite),
    # the per-row mask only when something is not
    fin = np.isfinite(p)
    if fin.all():
        return p
    return p[fin.all(axis=1)]


def virtual_scan(
    cloud_base: FloatArray,
    height_m: float,
    band_m: float,
    bins: int,
    max_range_m: float,
    fov_rad: float = math.pi / 2,
    min_range_m: float = 0.05,
) -> LaserScan:
    """A 2D range scan from a 3D cloud (homing paper III-B).

    Every point within ``band_m`` of the scan line height ``height_m`` gets the bearing
    ``alpha = atan2(y, x)`` and the virtual range ``hypot(x, y)`` from the robot centre;
    points are binned by bearing over ``[-fov/2, fov/2)`` and each bin keeps its nearest
    point (the first surface along that bearing). Bins without a point read ``inf``
    (no return). NaN/inf points are dropped.

    :param cloud_base: (N, 3) points in the base frame (z = height above the floor), m.
    :param fov_rad: angular span of the bins; the paper's two cameras give about pi/2.
    :returns: a :class:`LaserScan` with ``bins`` beams at the bin centres.
    """
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    p = finite_points(cloud_base)
    half = fov_rad / 2.0
    width = fov_rad / bins
    angles = -half + (np.arange(bins) + 0.5) * width
    ranges = np.full(bins, np.inf)
    if p.shape[0]:
        band = np.abs(p[:, 2] - height_m) <= band_m
        q = p[band]
        r = np.hypot(q[:, 0], q[:, 1])
        a = np.arctan2(q[:, 1], q[:, 0])
        k = np.floor((a + half) / width).astype(np.int64)
        ok = (k >= 0) & (k < bins) & (r >= min_range_m) & (r < max_range_m)
        np.minimum.at(ranges, k[ok], r[ok])
    return LaserScan(angles.astype(np.float64), ranges, float(min_range_m), float(max_range_m))


@dataclass(slots=True)
class Keyframe:
    """One pose-graph node.

    :param id: dense index, 0..N-1, equal to the graph key.
    :param stamp_s: observation time, s.
    :param T_odom_base: raw odometry pose at ``stamp_s``.
    :param T_map_base: current SLAM estimate (updated by :meth:`KeyframeStore.set_map_poses`).
    :param scan: the 2D scan used for mapping/SLAM (lidar, or the virtual scan), base frame.
    :param virtual_scan: the virtual scan of the depth cloud (homing III-B), or ``None``.
    :param cloud_path: PCD of the base-frame cloud, or ``None`` when the keyframe has none.
    :param cloud_voxel_m: voxel the stored cloud was downsampled to (:func:`compact_cloud`),
        m; 0 = the full cloud.
    :param attitude: ``(z, roll, pitch)`` completing ``T_map_base`` to a 6D pose (a robot
        on ramps and levels: height in the map frame, IMU roll and pitch), m and rad;
        ``None`` for a planar robot (all zero).
    """

    id: int
    stamp_s: float
    T_odom_base: Pose2
    T_map_base: Pose2
    scan: LaserScan
    virtual_scan: LaserScan | None = None
    cloud_path: Path | None = None
    cloud_voxel_m: float = 0.0
    attitude: tuple[float, float, float] | None = None

    @property
    def T_map_base3(self) -> Pose3:
        """``T_map_base`` in 6D (`attitude`; the planar pose at z = 0 without one)."""
        z, roll, pitch = self.attitude if self.attitude is not None else (0.0, 0.0, 0.0)
        return Pose3.from_pose2(self.T_map_base, z, roll, pitch)

    @property
    def z_m(self) -> float:
        """Height of the base in the map frame, m (0 for a planar robot)."""
        return 0.0 if self.attitude is None else self.attitude[0]

    def load_cloud(self) -> FloatArray:
        """The keyframe's cloud, (N, 3) float64 in the base frame; (0, 3) if it has none."""
        if self.cloud_path is None:
            return np.zeros((0, 3))
        return read_pcd(self.cloud_path)


#: stored coordinates are multiples of this, m (a power of two: exact in float32)
CLOUD_QUANTUM_M = 2.0**-10


def compact_cloud(points: FloatArray, voxel_m: float, quantum_m: float = 0.0) -> FloatArray:
    """The cloud as stored: one point per ``voxel_m`` voxel (the mean, Open3D's
    ``voxel_down_sample`` as `perception.registration.prepare_cloud` calls it, on the
    float32 coordinates a full PCD would hold), rounded to multiples of ``quantum_m``.

    :param points: (N, 3) finite points, m. ``voxel_m`` / ``quantum_m`` 0: kept as they are.
    :returns: (M, 3) float64, M <= N.
    """
    if voxel_m > 0 and len(points):
        from perception.voxels import voxel_down_sample

        # Open3D's points in Open3D's order, of the points rounded to float32
        pts = voxel_down_sample(points, voxel_m, float32=True)
    else:
        pts = np.asarray(points, dtype=np.float32).astype(np.float64)
    if quantum_m > 0:
        pts = np.round(pts / quantum_m) * quantum_m
    return pts


def stored_cloud_voxel_m(mapping: Any, registration: Any) -> float:
    """The voxel keyframe clouds are stored at: ``mapping.keyframe_cloud_voxel_m``, or when
    it is unset the registration's voxel (what the rewind aligns), m; 0 = full clouds."""
    voxel = getattr(mapping, "keyframe_cloud_voxel_m", None)
    return float(registration.voxel_size_m if voxel is None else voxel)


def write_pcd(path: Path, points: FloatArray, compressed: bool = False) -> None:
    """Write (N, 3) points as a float32 PCD through Open3D (``binary``, or
    ``binary_compressed`` with ``compressed``: LZF, readable by PCL and Open3D)."""
    import open3d as o3d

    pts = np.ascontiguousarray(points, dtype=np.float32)
    pc = o3d.t.geometry.PointCloud(o3d.core.Tensor.from_numpy(pts))
    if not o3d.t.io.write_point_cloud(str(path), pc, compressed=compressed):  # type: ignore[arg-type]
        raise DataError(f"{path}: cannot write point cloud")


def read_pcd(path: Path) -> FloatArray:
    """Read a PCD (or any Open3D cloud format) as (N, 3) float64; NaN/inf rows dropped."""
    import open3d as o3d

    if not Path(path).is_file():
        raise DataError(f"{path}: keyframe cloud not found")
    pc = o3d.t.io.read_point_cloud(str(path))  # type: ignore[arg-type]
    if "positions" not in pc.point:
        return np.zeros((0, 3))
    return finite_points(pc.point.positions.numpy().astype(np.float64))


def _ranges_list(r: NDArray[Any]) -> list[float | None]:
    """``[float(v) if math.isfinite(v) else None for v in r.tolist()]``, the non-finite
    entries found by numpy instead of a test per beam."""
    out: list[float | None] = r.tolist()
    for i in np.flatnonzero(~np.isfinite(r)).tolist():
        out[i] = None
    return out


def _scan_to_json(scan: LaserScan, angles: bool = True) -> dict[str, Any]:
    """The scan's JSON object (``angles``: with its ``angles_rad`` list, else its key's
    place kept with None, for :func:`_record_tail` to fill in)."""
    r = np.round(np.asarray(scan.ranges_m, dtype=np.float64), 4)
    rec: dict[str, Any] = {
        "angles_rad": (
            np.round(np.asarray(scan.angles_rad, dtype=np.float64), 6).tolist() if angles else None
        ),
        # JSON has no inf/NaN: a missing return is null ...
        "ranges_m": _ranges_list(r),
        "range_min_m": float(scan.range_min_m),
        "range_max_m": float(scan.range_max_m),
    }
    invalid = np.flatnonzero(np.isnan(r))
    if len(invalid):  # ... and an invalid beam (NaN: e.g. a removed transient) is listed, so
        # that it is not read back as a "no return" that carves free space
        rec["invalid_beams"] = invalid.tolist()
    return rec


def _scan_from_json(d: Mapping[str, Any], where: str) -> LaserScan:
    try:
        angles = np.asarray(d["angles_rad"], dtype=np.float64)
        ranges = np.array(
            [np.inf if v is None else float(v) for v in d["ranges_m"]], dtype=np.float64
        )
        invalid = np.asarray(d.get("invalid_beams", []), dtype=np.int64).reshape(-1)
        scan = LaserScan(angles, ranges, float(d["range_min_m"]), float(d["range_max_m"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{where}: malformed scan ({exc})") from None
    if angles.shape != ranges.shape:
        raise DataError(f"{where}: scan has {angles.size} angles but {ranges.size} ranges")
    if len(invalid):
        if invalid.min() < 0 or invalid.max() >= ranges.size:
            raise DataError(f"{where}: invalid_beams index out of range for {ranges.size} beams")
        ranges[invalid] = np.nan
    return scan


def _record(kf: Keyframe, base: Path) -> dict[str, Any]:
    """A keyframe's full record (the documented fields). The store writes the same bytes as
    ``json.dumps(_record(kf, base))`` from :func:`_record_head`, :func:`_slam_json` and
    :func:`_record_tail`, so that only the small head is re-encoded when a pose changes."""
    rec: dict[str, Any] = {
        "id": kf.id,
        "stamp_s": kf.stamp_s,
        "odom": [kf.T_odom_base.x, kf.T_odom_base.y, kf.T_odom_base.theta],
        "slam": [kf.T_map_base.x, kf.T_map_base.y, kf.T_map_base.theta],
        "scan": _scan_to_json(kf.scan),
        "cloud": None if kf.cloud_path is None else os.path.relpath(kf.cloud_path, base),
    }
    rec.update(_cloud_format(kf))
    if kf.virtual_scan is not None:
        rec["virtual_scan"] = _scan_to_json(kf.virtual_scan)
    if kf.attitude is not None:
        rec["attitude"] = list(kf.attitude)
    return rec


def _cloud_format(kf: Keyframe) -> dict[str, float]:
    """The stored cloud's voxel and quantum, when it is compact (absent: a full cloud)."""
    if kf.cloud_path is None or kf.cloud_voxel_m <= 0:
        return {}
    return {"cloud_voxel_m": kf.cloud_voxel_m, "cloud_quantum_m": CLOUD_QUANTUM_M}


def _slam_json(pose: Pose2) -> str:
    # repr floats: the on-disk pose is bit-identical to the in-memory one
    return json.dumps([pose.x, pose.y, pose.theta], allow_nan=False)


def _record_head(kf: Keyframe) -> str:
    """``{"id": .., "stamp_s": .., "odom": [..], "slam": `` (the slam value follows)."""
    head = json.dumps(
        {
            "id": kf.id,
            "stamp_s": kf.stamp_s,
            "odom": [kf.T_odom_base.x, kf.T_odom_base.y, kf.T_odom_base.theta],
        },
        allow_nan=False,
    )
    return head[:-1] + ', "slam": '


#: stand-ins for the bearings' JSON in a record being encoded (`_record_tail`): strings
#: no scan, path or number encodes to (a NUL is escaped), replaced by the cached text
_ANGLES_MARK = ("\x00angles0\x00", "\x00angles1\x00")
#: the JSON text of bearings met before (raw float64 bytes -> text): a sensor's bearings are
#: the same every scan, and they are half of a keyframe record's encoding
_angles_text: dict[bytes, str] = {}


def _angles_json(angles_rad: Any) -> str:
    """``json.dumps`` of :func:`_scan_to_json`'s ``angles_rad`` list, cached by value."""
    a = np.asarray(angles_rad, dtype=np.float64)
    key = a.tobytes()
    text = _angles_text.get(key)
    if text is None:
        text = json.dumps(np.round(a, 6).tolist(), allow_nan=False)
        if len(_angles_text) >= 16:  # a few sensors' bearings; never grows without bound
            _angles_text.clear()
        _angles_text[key] = text
    return text


def _record_tail(kf: Keyframe, base: Path) -> str:
    """``, "scan": {..}, "cloud": .., "virtual_scan": {..}}``: what never changes.

    ``_record_head + _slam_json + _record_tail`` is byte-identical to
    ``json.dumps(_record(kf, base))`` (same keys, order and separators as before; the
    bearings' text comes from :func:`_angles_json`, a test compares the bytes)."""
    scan = _scan_to_json(kf.scan, angles=False)
    scan["angles_rad"] = _ANGLES_MARK[0]
    rec: dict[str, Any] = {
        "scan": scan,
        "cloud": None if kf.cloud_path is None else os.path.relpath(kf.cloud_path, base),
    }
    rec.update(_cloud_format(kf))
    if kf.virtual_scan is not None:
        vscan = _scan_to_json(kf.virtual_scan, angles=False)
        vscan["angles_rad"] = _ANGLES_MARK[1]
        rec["virtual_scan"] = vscan
    if kf.attitude is not None:
        rec["attitude"] = list(kf.attitude)
    text = json.dumps(rec, allow_nan=False)
    text = text.replace(json.dumps(_ANGLES_MARK[0]), _angles_json(kf.scan.angles_rad), 1)
    if kf.virtual_scan is not None:
        vtext = _angles_json(kf.virtual_scan.angles_rad)
        text = text.replace(json.dumps(_ANGLES_MARK[1]), vtext, 1)
    return ", " + text[1:]


def _pose_line(kf: Keyframe) -> str:
    return f'{{"id": {kf.id}, "slam": {_slam_json(kf.T_map_base)}}}\n'


class KeyframeStore:
    """All keyframes of a mission; clouds on disk, everything else in memory.

    :param directory: the ``keyframes/`` directory (created); ``None`` uses a private
        temporary directory removed when the store is garbage-collected, so memory stays
        bounded by the graph either way. An ``index.jsonl`` already there is replaced at the
        first write (use :meth:`open` to continue a recording's store).
    :param compact_ratio: compact the index when the pose-update lines written since the
        last compaction exceed this fraction of the full records' bytes (the file stays
        within ``1 + compact_ratio`` of its compact size; the amortised compaction cost per
        pose-update byte is ``1 / compact_ratio``).

    :param cloud_voxel_m: store clouds voxel-downsampled to this and quantized
        (:func:`compact_cloud`, compressed PCD), m; 0 = full clouds, binary PCD.
    :param keep_full: full clouds of this many most recent keyframes with a cloud kept in
        memory (:meth:`full_cloud`).

    Memory per keyframe: the :class:`Keyframe` (poses, scans) plus two ints (where its
    record's scan bytes are in the index); no serialised text and no cloud is kept (but
    the ``keep_full`` most recent full clouds).
    """

    def __init__(
        self,
        directory: Path | str | None = None,
        *,
        compact_ratio: float = 0.25,
        cloud_voxel_m: float = 0.0,
        keep_full: int = 0,
    ) -> None:
        if not compact_ratio > 0.0:
            raise ValueError(f"compact_ratio must be > 0, got {compact_ratio}")
        if not (math.isfinite(cloud_voxel_m) and cloud_voxel_m >= 0):
            raise ValueError(f"cloud_voxel_m must be >= 0, got {cloud_voxel_m}")
        self.compact_ratio = float(compact_ratio)
        self.cloud_voxel_m = float(cloud_voxel_m)
        self.keep_full = max(int(keep_full), 0)
        self._full: dict[int, FloatArray] = {}
        self._last_stored: tuple[int, FloatArray] | None = None  # stored_cloud
        #: bytes of the clouds this store has written
        self.cloud_bytes_written = 0
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        if directory is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="ariadne-keyframes-")
            self.directory = Path(self._tmp.name)
            weakref.finalize(self, self._tmp.cleanup)
        else:
            self.directory = Path(directory)
            self.directory.mkdir(parents=True, exist_ok=True)
        self._frames: list[Keyframe] = []
        # (capacity, 3) SLAM poses of the keyframes, rows [:len] valid: map_poses() is read
        # every tick (the world model's sync and keyframe_poses); building it from the
        # Pose2 objects each time was O(N) Python per call, quadratic over a mission
        self._poses = np.zeros((0, 3))
        self._index = self.directory / INDEX_NAME
        # the index as this store wrote it: per keyframe, (offset, length) of the bytes of its
        # full record after the slam value (scan, cloud, virtual scan: they never change),
        # and the pose object last written for it (frozen Pose2: identity = unchanged)
        self._tail_at: list[tuple[int, int] | None] = []
        self._disk_pose: list[Pose2 | None] = []
        self._own_file = False  # False until this store has (re)written the index itself
        self._record_bytes = 0  # bytes of full records in the index
        self._update_bytes = 0  # bytes of pose-update lines since the last compaction
        self._unsynced = False  # appended since the last fsync
        #: bytes this store has written to ``index.jsonl`` (appends and compactions)
        self.bytes_written = 0
        #: compactions done (full rewrites of the index)
        self.compactions = 0

    # --- sequence protocol ----------------------------------------------------------
    def __len__(self) -> int:
        return len(self._frames)

    def __getitem__(self, i: int) -> Keyframe:
        return self._frames[i]

    def __iter__(self) -> Iterator[Keyframe]:
        return iter(self._frames)

    @property
    def last(self) -> Keyframe | None:
        return self._frames[-1] if self._frames else None

    # --- mutation -------------------------------------------------------------------
    def add(
        self,
        stamp_s: float,
        T_odom_base: Pose2,
        T_map_base: Pose2,
        scan: LaserScan,
        cloud_base: FloatArray | None = None,
        virtual_scan: LaserScan | None = None,
        cloud_voxel_m: float = 0.0,
        attitude: tuple[float, float, float] | None = None,
    ) -> Keyframe:
        """Append a keyframe; its cloud (NaN/inf rows dropped) goes to ``<id:06d>.pcd``
        (compact when the store's ``cloud_voxel_m`` > 0).

        :param cloud_voxel_m: ``cloud_base`` is already compact at this voxel (a recorded
            keyframe fed again): stored as it is, not downsampled a second time.
        """
        kid = len(self._frames)
        path: Path | None = None
        voxel = 0.0
        pts = finite_points(cloud_base) if cloud_base is not None else None
        if pts is not None and len(pts) == 0:
            # a depth frame with no finite point (a gallery longer than the cameras' range,
            # a blinded camera): the keyframe has no cloud, like one taken without a frame
            # (a PCD cannot hold zero points: Open3D refuses to write its header)
            pts = None
        if pts is not None:
            path = self.directory / f"{kid:06d}.pcd"
            if cloud_voxel_m > 0 or self.cloud_voxel_m > 0:
                voxel = cloud_voxel_m if cloud_voxel_m > 0 else self.cloud_voxel_m
                to_do = 0.0 if cloud_voxel_m > 0 else voxel
                stored = compact_cloud(pts, to_do, CLOUD_QUANTUM_M)
                write_pcd(path, stored, compressed=True)
            else:
                stored = pts
                write_pcd(path, pts)
            self._last_stored = (kid, stored)
            self.cloud_bytes_written += path.stat().st_size
            if self.keep_full:
                self._full[kid] = pts
                if len(self._full) > self.keep_full:
                    del self._full[min(self._full)]
        kf = Keyframe(
            kid, float(stamp_s), T_odom_base, T_map_base, scan, virtual_scan, path, voxel,
            None if attitude is None else (float(attitude[0]), float(attitude[1]), float(attitude[2])),
        )  # fmt: skip
        head = _record_head(kf)
        slam = _slam_json(kf.T_map_base)
        tail = _record_tail(kf, self.directory)  # the only time this keyframe's scans are encoded
        if not self._own_file:
            # a previous index there is not this store's (or, after open(), not as this
            # store writes it): rewrite it from the keyframes held so far
            self._compact()
        line = (head + slam + tail + "\n").encode()
        with self._index.open("ab") as fh:
            start = fh.tell()
            fh.write(line)
        self._frames.append(kf)
        self._set_pose_row(kid, kf.T_map_base)
        # ensure_ascii JSON: characters are bytes
        self._tail_at.append((start + len(head) + len(slam), len(tail)))
        self._disk_pose.append(kf.T_map_base)
        self._record_bytes += len(line)
        self.bytes_written += len(line)
        self._unsynced = True
        return kf

    def stored_cloud(self, kid: int) -> FloatArray | None:
        """The cloud exactly as stored for ``kid`` (compact at its ``cloud_voxel_m``), (N, 3)
        float64 in the base frame, while ``kid`` is the last keyframe added with a cloud
        (kept in memory until the next one: the telemetry shows it instead of downsampling
        the full cloud a second time); ``None`` for any other keyframe."""
        last = self._last_stored
        return last[1] if last is not None and last[0] == kid else None

    def full_cloud(self, kid: int) -> FloatArray:
        """Keyframe ``kid``'s full cloud when it is among the ``keep_full`` most recent, else
        the stored one (:meth:`Keyframe.load_cloud`), (N, 3) float64 in the base frame."""
        full = self._full.get(kid)
        return full if full is not None else self._frames[kid].load_cloud()

    def set_map_poses(self, poses: Mapping[int, Pose2]) -> None:
        """Update the SLAM poses (after an optimisation); ids not in the store are errors.

        In memory only; the next :meth:`flush` writes the changed ones."""
        for kid, pose in poses.items():
            self._frames[kid].T_map_base = pose
            self._set_pose_row(kid, pose)

    def _set_pose_row(self, kid: int, pose: Pose2) -> None:
        if kid >= self._poses.shape[0]:
            grown = np.zeros((max(2 * self._poses.shape[0], kid + 1, 64), 3))
            grown[: self._poses.shape[0]] = self._poses
            self._poses = grown
        row = self._poses[kid]
        row[0], row[1], row[2] = pose.x, pose.y, pose.theta

    def set_scan(self, kid: int, scan: LaserScan) -> None:
        """Replace keyframe ``kid``'s scan (e.g. cleaned of transient points, offline); the
        next :meth:`flush` rewrites the index with it (a compaction: records never change
        otherwise)."""
        self._frames[kid].scan = scan
        self._tail_at[kid] = None  # re-encode it
        self._own_file = False  # the index on disk no longer is as this store holds it

    def map_poses(self) -> FloatArray:
        """(N, 3) current SLAM poses (a copy; poses change through :meth:`set_map_poses`)."""
        return self._poses[: len(self._frames)].copy()

    def odom_poses(self) -> FloatArray:
        """(N, 3) raw odometry poses."""
        return np.array([[k.T_odom_base.x, k.T_odom_base.y, k.T_odom_base.theta] for k in self])

    def flush(self) -> Path:
        """Make ``index.jsonl`` hold the current SLAM poses, durably (fsync).

        Appends a pose-update line for each keyframe whose pose changed since it was last
        written (compared exactly, whatever changed it), or compacts the index when the
        update lines would outgrow ``compact_ratio`` of the records. Cost: O(changed
        keyframes) bytes, plus the amortised compaction. A process killed mid-flush leaves
        a readable index: every appended line holds one keyframe's complete pose (a
        truncated last line is skipped by :meth:`open`, that keyframe keeps its previous
        pose), and a compaction replaces the file only once the new one is complete.
        """
        if not self._own_file:
            self._compact()
            return self._index
        moved = [
            kf
            for kf, disk in zip(self._frames, self._disk_pose, strict=True)
            if kf.T_map_base is not disk and kf.T_map_base != disk
        ]
        if moved:
            lines = "".join(_pose_line(kf) for kf in moved).encode()
            if self._update_bytes + len(lines) > self.compact_ratio * self._record_bytes:
                self._compact()
                return self._index
            with self._index.open("ab") as fh:
                fh.write(lines)  # one write: the lines of a flush go out together
                fh.flush()
                os.fsync(fh.fileno())
            for kf in moved:
                self._disk_pose[kf.id] = kf.T_map_base
            self._update_bytes += len(lines)
            self.bytes_written += len(lines)
            self._unsynced = False
        elif self._unsynced:
            with self._index.open("ab") as fh:
                os.fsync(fh.fileno())
            self._unsynced = False
        return self._index

    def compact(self) -> Path:
        """Rewrite ``index.jsonl`` as one full record per keyframe at the current poses
        (write-temp, fsync, rename: atomic). :meth:`flush` calls it when needed; call it
        at the end of a mission for a compact file."""
        self._compact()
        return self._index

    def _compact(self) -> None:
        tmp = self._index.with_suffix(".jsonl.tmp")
        old = None
        if self._own_file and any(t is not None for t in self._tail_at):
            old = os.open(self._index, os.O_RDONLY)
        tails: list[tuple[int, int] | None] = []
        size = 0
        try:
            with tmp.open("wb") as fh:
                for kf, at in zip(self._frames, self._tail_at, strict=True):
                    head = _record_head(kf)
                    slam = _slam_json(kf.T_map_base)
                    if at is not None and old is not None:
                        tail = os.pread(old, at[1], at[0])  # the bytes written at add()
                        if len(tail) != at[1]:
                            raise DataError(f"{self._index}: shorter than this store wrote it")
                    else:  # a record this store did not write (open()): encode it once
                        tail = _record_tail(kf, self.directory).encode()
                    line_start = size + len(head) + len(slam)
                    fh.write((head + slam).encode())
                    fh.write(tail)
                    fh.write(b"\n")
                    tails.append((line_start, len(tail)))
                    size = line_start + len(tail) + 1
                fh.flush()
                os.fsync(fh.fileno())
        finally:
            if old is not None:
                os.close(old)
        os.replace(tmp, self._index)
        _fsync_dir(self.directory)
        self._tail_at = tails
        self._disk_pose = [kf.T_map_base for kf in self._frames]
        self._own_file = True
        self._record_bytes = size
        self._update_bytes = 0
        self._unsynced = False
        self.bytes_written += size
        self.compactions += 1

    # --- reading a recording ----------------------------------------------------------
    @classmethod
    def open(cls, directory: Path | str) -> KeyframeStore:
        """Read a recording's keyframes: ``directory`` is ``DIR/keyframes`` or ``DIR``.

        Later full records of the same id replace earlier ones; a pose-update line
        ``{"id", "slam"}`` (see :meth:`flush`) replaces the SLAM pose of the id's record
        read so far. A truncated last line (process killed mid-write) is skipped with a
        warning.

        :raises DataError: no index, malformed line (``file:line``), ids not dense.
        """
        d = Path(directory)
        if not (d / INDEX_NAME).is_file() and (d / "keyframes" / INDEX_NAME).is_file():
            d = d / "keyframes"
        index = d / INDEX_NAME
        if not index.is_file():
            raise DataError(f"{index}: keyframe index not found")
        store = cls(d)
        by_id: dict[int, Keyframe] = {}
        lines = index.read_text().splitlines()
        for lineno, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            where = f"{index}:{lineno}"
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                if lineno == len(lines):
                    log.warning("%s: truncated last line skipped", where)
                    continue
                raise DataError(f"{where}: invalid JSON") from None
            if isinstance(rec, dict) and "scan" not in rec and set(rec) == {"id", "slam"}:
                try:
                    kid, pose = int(rec["id"]), Pose2.from_array(rec["slam"])
                except (TypeError, ValueError) as exc:
                    raise DataError(f"{where}: malformed pose update ({exc})") from None
                if kid not in by_id:
                    raise DataError(f"{where}: pose update for keyframe {kid} before its record")
                by_id[kid].T_map_base = pose
                continue
            try:
                kid = int(rec["id"])
                kf = Keyframe(
                    id=kid,
                    stamp_s=float(rec["stamp_s"]),
                    T_odom_base=Pose2.from_array(rec["odom"]),
                    T_map_base=Pose2.from_array(rec["slam"]),
                    scan=_scan_from_json(rec["scan"], where),
                    virtual_scan=(
                        _scan_from_json(rec["virtual_scan"], where)
                        if rec.get("virtual_scan")
                        else None
                    ),
                    cloud_path=(d / rec["cloud"]) if rec.get("cloud") else None,
                    cloud_voxel_m=float(rec.get("cloud_voxel_m") or 0.0),
                    attitude=(
                        (
                            float(rec["attitude"][0]),
                            float(rec["attitude"][1]),
                            float(rec["attitude"][2]),
                        )
                        if rec.get("attitude") is not None
                        else None
                    ),
                )
            except (KeyError, TypeError, ValueError) as exc:
                raise DataError(f"{where}: malformed keyframe record ({exc})") from None
            by_id[kid] = kf
        ids = sorted(by_id)
        if ids != list(range(len(ids))):
            raise DataError(f"{index}: keyframe ids are not 0..{len(ids) - 1}")
        store._frames = [by_id[i] for i in ids]
        for kf in store._frames:
            store._set_pose_row(kf.id, kf.T_map_base)
        # the file may not be as this store would write it (older writer, a truncated last
        # line): the first write compacts it, encoding each record once
        store._tail_at = [None] * len(ids)
        store._disk_pose = [None] * len(ids)
        return store


def _fsync_dir(directory: Path) -> None:
    """Make a rename in ``directory`` durable (best effort: not every OS/fs allows it)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)

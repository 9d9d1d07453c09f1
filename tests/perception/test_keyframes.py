"""Keyframes: virtual scans (homing III-B), disk-backed clouds, index.jsonl round trip."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from perception.errors import DataError
from perception.geometry import Pose2
from perception.keyframes import KeyframeStore, _record, virtual_scan
from perception.observation import LaserScan


def _wall_cloud(x_m: float, rng: np.random.Generator, n: int = 20000) -> np.ndarray:
    """Points on a wall x = x_m, y in [-3, 3], z in [0, 2] (base frame)."""
    return np.column_stack([np.full(n, x_m), rng.uniform(-3, 3, n), rng.uniform(0, 2, n)])


def test_virtual_scan_of_a_wall_gives_planar_ranges(rng: np.random.Generator) -> None:
    cloud = _wall_cloud(2.0, rng)
    s = virtual_scan(cloud, height_m=0.3, band_m=0.05, bins=90, max_range_m=4.5)
    assert s.angles_rad.shape == (90,)
    assert s.angles_rad.min() > -math.pi / 4 and s.angles_rad.max() < math.pi / 4
    m = np.isfinite(s.ranges_m)
    assert m.sum() >= 85
    # nearest point of a bin lies within the bin: range >= 2 / cos(bin edge nearest 0)
    expected = 2.0 / np.cos(s.angles_rad[m])
    assert np.allclose(s.ranges_m[m], expected, atol=0.05)


def test_virtual_scan_uses_only_the_height_band(rng: np.random.Generator) -> None:
    wall_far = _wall_cloud(3.0, rng)
    # a box face at x = 1 below the band (z < 0.2): must not appear in the scan at 0.3 m
    low = np.column_stack([np.full(5000, 1.0), rng.uniform(-3, 3, 5000), rng.uniform(0, 0.2, 5000)])
    s = virtual_scan(np.vstack([wall_far, low]), 0.3, 0.05, 45, 4.5)
    m = np.isfinite(s.ranges_m)
    assert np.all(s.ranges_m[m] >= 2.99)


def test_virtual_scan_drops_nan_and_inf_points(rng: np.random.Generator) -> None:
    cloud = _wall_cloud(2.0, rng, 2000)
    cloud[::7] = np.nan
    cloud[1::7, 0] = np.inf
    s = virtual_scan(cloud, 0.3, 0.1, 30, 4.5)
    assert np.all(np.isfinite(s.ranges_m) | np.isinf(s.ranges_m))
    assert np.nanmin(s.ranges_m) >= 2.0 - 1e-9


def _scan() -> LaserScan:
    a = np.linspace(-1, 1, 5)
    return LaserScan(a, np.array([1.0, np.inf, 2.0, np.nan, 3.0]), 0.1, 8.0)


def test_store_writes_clouds_to_disk_and_reads_them_back(tmp_path: Path, rng) -> None:
    store = KeyframeStore(tmp_path / "keyframes")
    cloud = rng.normal(size=(100, 3))
    cloud[0] = np.nan  # dropped
    kf = store.add(1.5, Pose2(1, 2, 0.3), Pose2(1.1, 2, 0.3), _scan(), cloud, None)
    kf2 = store.add(2.0, Pose2(2, 2, 0.3), Pose2(2.1, 2, 0.3), _scan(), None, None)
    assert kf.cloud_path == tmp_path / "keyframes" / "000000.pcd" and kf.cloud_path.is_file()
    assert kf2.cloud_path is None and kf2.load_cloud().shape == (0, 3)
    back = kf.load_cloud()
    assert back.shape == (99, 3)
    assert np.allclose(back, cloud[1:], atol=1e-6)  # float32 on disk
    lines = (tmp_path / "keyframes" / "index.jsonl").read_text().splitlines()
    rec = json.loads(lines[0])
    assert set(rec) >= {"id", "stamp_s", "odom", "slam", "scan", "cloud"}
    assert rec["scan"]["ranges_m"][1] is None  # no inf in JSON
    assert rec["scan"]["ranges_m"][3] is None and rec["scan"]["invalid_beams"] == [3]  # NaN


@pytest.mark.parametrize("voxel", [0.0, 0.1])
def test_a_depth_frame_without_any_finite_point_makes_a_keyframe_without_cloud(
    tmp_path: Path, voxel: float
) -> None:
    # a gallery longer than the cameras' range (every pixel NaN or filtered): Open3D cannot
    # write a PCD of zero points, which ended `--world tunnels --seed 1` with a fault at
    # keyframe 325 ("cannot write point cloud", exit 2)
    store = KeyframeStore(tmp_path / "keyframes", cloud_voxel_m=voxel)
    for i, cloud in enumerate([np.zeros((0, 3)), np.full((50, 3), np.nan)]):
        kf = store.add(i, Pose2(i, 0, 0), Pose2(i, 0, 0), _scan(), cloud, None)
        assert kf.cloud_path is None and kf.load_cloud().shape == (0, 3)
    store.flush()
    back = KeyframeStore.open(tmp_path)
    assert len(back) == 2 and all(k.cloud_path is None for k in back)


def test_store_open_round_trip_with_updated_poses(tmp_path: Path, rng) -> None:
    store = KeyframeStore(tmp_path / "keyframes")
    for i in range(3):
        store.add(i, Pose2(i, 0, 0), Pose2(i, 0, 0), _scan(), rng.normal(size=(10, 3)), _scan())
    store.set_map_poses({1: Pose2(1.0, 0.5, 0.1)})
    store.flush()
    back = KeyframeStore.open(tmp_path)  # DIR or DIR/keyframes
    assert len(back) == 3
    assert back[1].T_map_base.is_close(Pose2(1.0, 0.5, 0.1), 1e-9, 1e-9)
    assert back[2].virtual_scan is not None
    r = back[0].scan.ranges_m
    assert np.isinf(r[1]) and np.isnan(r[3]) and r[4] == 3.0  # no return / invalid beam
    assert back[2].load_cloud().shape == (10, 3)


def test_open_skips_truncated_last_line_and_rejects_garbage(tmp_path: Path, rng) -> None:
    store = KeyframeStore(tmp_path / "keyframes")
    store.add(0.0, Pose2(), Pose2(), _scan())
    idx = tmp_path / "keyframes" / "index.jsonl"
    idx.write_text(idx.read_text() + '{"id": 1, "stamp_')
    assert len(KeyframeStore.open(tmp_path)) == 1
    idx.write_text('garbage\n{"id": 0}\n')
    with pytest.raises(DataError, match=r"index\.jsonl:1"):
        KeyframeStore.open(tmp_path)


def test_memory_store_uses_a_temporary_directory(rng) -> None:
    store = KeyframeStore(None)
    kf = store.add(0.0, Pose2(), Pose2(), _scan(), rng.normal(size=(50, 3)))
    assert kf.cloud_path is not None and kf.cloud_path.is_file()
    assert kf.load_cloud().shape == (50, 3)


# --- incremental index (issue 3: flush cost bounded, not quadratic in the mission) -----------


def _lines(store: KeyframeStore) -> list[str]:
    return (store.directory / "index.jsonl").read_text().splitlines()


def _legacy_text(store: KeyframeStore) -> str:
    """What the old full-rewrite flush wrote: one json.dumps(_record) line per keyframe."""
    return "".join(json.dumps(_record(k, store.directory), allow_nan=False) + "\n" for k in store)


def _assert_same(a: KeyframeStore, b: KeyframeStore) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.id == y.id and x.stamp_s == y.stamp_s
        assert x.T_odom_base == y.T_odom_base and x.T_map_base == y.T_map_base  # bit-exact
        assert np.array_equal(x.scan.angles_rad, y.scan.angles_rad)
        # inf (no return) and NaN (invalid beam) both come back as they were
        assert np.array_equal(x.scan.ranges_m, y.scan.ranges_m, equal_nan=True)
        assert (x.virtual_scan is None) == (y.virtual_scan is None)
        assert x.cloud_path == y.cloud_path


def test_flush_appends_pose_updates_only_for_moved_keyframes(tmp_path: Path) -> None:
    store = KeyframeStore(tmp_path / "keyframes")
    for i in range(5):
        store.add(0.1 * i, Pose2(i, 0, 0), Pose2(i, 0, 0), _scan(), None, _scan())
    assert "".join(line + "\n" for line in _lines(store)) == _legacy_text(store)  # same bytes
    store.flush()
    assert len(_lines(store)) == 5  # nothing moved: nothing written
    store.set_map_poses({1: Pose2(1.0, 0.1 + 1e-17, 0.3), 3: Pose2(3.0, 0.0, 0.0)})  # 3 as before
    store.set_map_poses({4: Pose2(4.0, -0.2, 1 / 3)})
    store.flush()
    extra = [json.loads(line) for line in _lines(store)[5:]]
    assert extra == [
        {"id": 1, "slam": [1.0, 0.1 + 1e-17, 0.3]},
        {"id": 4, "slam": [4.0, -0.2, 1 / 3]},
    ]
    _assert_same(store, KeyframeStore.open(tmp_path))
    store.flush()
    assert len(_lines(store)) == 7 and store.compactions == 1  # the first write's (empty) one


def test_compaction_rewrites_one_record_per_keyframe_atomically(tmp_path: Path, rng) -> None:
    store = KeyframeStore(tmp_path / "keyframes", compact_ratio=0.4)
    clouds = 0
    for round_ in range(12):
        for _ in range(3):
            i = len(store)
            cloud = rng.normal(size=(5, 3)) if i % 4 == 0 else None
            clouds += cloud is not None
            store.add(
                0.5 * i, Pose2(i, 0, 0), Pose2(i, 0, 0), _scan(), cloud, _scan() if i % 2 else None
            )
        # a loop closure: every pose moves
        store.set_map_poses({k.id: Pose2(k.id, 0.01 * round_, 0.001 * k.id) for k in store})
        store.flush()
        _assert_same(store, KeyframeStore.open(tmp_path))
    assert store.compactions >= 3  # the first write's, then whenever updates outgrow 0.4
    store.compact()
    assert (tmp_path / "keyframes" / "index.jsonl").read_text() == _legacy_text(store)
    assert not (tmp_path / "keyframes" / "index.jsonl.tmp").exists()
    assert sum(k.cloud_path is not None for k in store) == clouds


def test_flush_bytes_do_not_grow_with_the_number_of_keyframes(tmp_path: Path) -> None:
    """The old flush rewrote every record: 10x the keyframes, 10x the bytes per flush."""
    written = {}
    for n in (200, 2000):
        store = KeyframeStore(tmp_path / f"n{n}")
        for i in range(n):
            store.add(0.1 * i, Pose2(0.25 * i, 0, 0), Pose2(0.25 * i, 0, 0), _scan())
        store.flush()
        b0 = store.bytes_written
        for i in range(n, n + 10):
            store.add(0.1 * i, Pose2(0.25 * i, 0, 0), Pose2(0.25 * i, 0, 0), _scan())
        store.set_map_poses({k: Pose2(0.25 * k, 0.01, 0.0) for k in range(n, n + 10)})
        store.flush()
        written[n] = store.bytes_written - b0
        assert written[n] < 40 * len(_lines(store)[0])  # 10 records + 10 pose lines
        _assert_same(store, KeyframeStore.open(store.directory))
    assert abs(written[2000] - written[200]) <= 0.05 * written[200]


def test_open_applies_pose_updates_and_rejects_orphans(tmp_path: Path) -> None:
    store = KeyframeStore(tmp_path / "keyframes")
    store.add(0.0, Pose2(), Pose2(), _scan())
    idx = tmp_path / "keyframes" / "index.jsonl"
    text = idx.read_text()
    idx.write_text(text + '{"id": 0, "slam": [1.5, 2.0, 0.25]}\n')
    assert KeyframeStore.open(tmp_path)[0].T_map_base == Pose2(1.5, 2.0, 0.25)
    # a killed flush: the truncated last pose line is skipped, the previous pose stands
    idx.write_text(text + '{"id": 0, "slam": [1.5, 2.0, 0.25]}\n{"id": 0, "slam": [9.0, 9')
    assert KeyframeStore.open(tmp_path)[0].T_map_base == Pose2(1.5, 2.0, 0.25)
    # a killed compaction leaves a partial temporary file: the index is untouched
    (tmp_path / "keyframes" / "index.jsonl.tmp").write_text('{"id": 0, "sta')
    assert KeyframeStore.open(tmp_path)[0].T_map_base == Pose2(1.5, 2.0, 0.25)
    idx.write_text('{"id": 3, "slam": [0, 0, 0]}\n' + text)
    with pytest.raises(DataError, match=r"index\.jsonl:1: pose update for keyframe 3"):
        KeyframeStore.open(tmp_path)
    idx.write_text(text + '{"id": 0, "slam": [0, 0]}\n')
    with pytest.raises(DataError, match=r"index\.jsonl:2: malformed pose update"):
        KeyframeStore.open(tmp_path)


def test_a_store_replaces_a_foreign_index_and_an_opened_store_continues(tmp_path: Path) -> None:
    d = tmp_path / "keyframes"
    first = KeyframeStore(d)
    for i in range(3):
        first.add(float(i), Pose2(i, 0, 0), Pose2(i, 0, 0), _scan())
    idx = d / "index.jsonl"
    idx.write_text(idx.read_text() + '{"id": 3, "stamp')  # killed mid-add
    again = KeyframeStore.open(tmp_path)  # continue the recording
    again.add(3.0, Pose2(3, 0, 0), Pose2(3, 0, 0), _scan())  # compacts first: no glued line
    again.set_map_poses({0: Pose2(0, 1, 0)})
    again.flush()
    back = KeyframeStore.open(tmp_path)
    _assert_same(again, back)
    assert back[0].T_map_base == Pose2(0, 1, 0) and len(back) == 4
    fresh = KeyframeStore(d)  # a new store in the same directory: the old index is not its
    fresh.add(0.0, Pose2(), Pose2(), _scan())
    assert len(KeyframeStore.open(d)) == 1 and len(_lines(fresh)) == 1


_FLUSH_LOOP = """
import sys
from perception.geometry import Pose2
from perception.keyframes import KeyframeStore
from perception.observation import LaserScan
import numpy as np

store = KeyframeStore(sys.argv[1], compact_ratio=0.05)
scan = LaserScan(np.linspace(-1, 1, 90), np.full(90, 2.0), 0.1, 8.0)
r = 0
while True:
    r += 1
    for _ in range(5):
        i = len(store)
        store.add(0.1 * i, Pose2(i, 0, 0), Pose2(i, 0, 0), scan)
    store.set_map_poses({k.id: Pose2(k.id, 1e-3 * r, 0.0) for k in store})
    store.flush()
    if r == 20:
        print("flushing", flush=True)
"""


def test_a_process_killed_while_flushing_leaves_a_readable_index(tmp_path: Path) -> None:
    d = tmp_path / "keyframes"
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(root))
    p = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(_FLUSH_LOOP), str(d)],
        stdout=subprocess.PIPE,
        env=env,
        cwd=root,
    )
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == b"flushing"
        p.send_signal(signal.SIGKILL)  # mid-add, mid-flush or mid-compaction
    finally:
        p.wait(10)
    back = KeyframeStore.open(d)
    assert len(back) >= 100
    # every pose is one of the flushed estimates (round r: y = 1e-3 r) or the initial one
    ys = np.array([k.T_map_base.y for k in back])
    assert np.allclose(ys * 1e3, np.round(ys * 1e3), atol=1e-9)
    assert all(k.T_map_base.x == k.id for k in back)


def test_set_scan_rewrites_the_record_at_the_next_flush(tmp_path: Path) -> None:
    store = KeyframeStore(tmp_path / "keyframes")
    for i in range(3):
        store.add(i, Pose2(i, 0, 0), Pose2(i, 0, 0), _scan(), None, None)
    store.flush()
    a = np.linspace(-1, 1, 5)
    clean = LaserScan(a, np.array([np.nan, 1.5, 2.0, np.nan, 3.0]), 0.1, 8.0)
    store.set_scan(1, clean)
    store.flush()
    back = KeyframeStore.open(tmp_path)
    assert np.array_equal(back[1].scan.ranges_m, clean.ranges_m, equal_nan=True)
    assert np.array_equal(back[0].scan.ranges_m, _scan().ranges_m, equal_nan=True)
    _assert_same(store, back)


def _room_cloud(rng: np.random.Generator, n: int = 27000) -> np.ndarray:
    """A depth frame's worth of points: two walls and a floor, 1 cm noise, base frame."""
    k = n // 3
    wall = np.column_stack([np.full(k, 3.0), rng.uniform(-2, 2, k), rng.uniform(0, 2, k)])
    side = np.column_stack([rng.uniform(0.5, 3, k), np.full(k, 1.8), rng.uniform(0, 2, k)])
    floor = np.column_stack([rng.uniform(0.5, 3, k), rng.uniform(-2, 1.8, k), np.zeros(k)])
    return np.vstack([wall, side, floor]) + rng.normal(0, 0.01, (3 * k, 3))


def test_compact_clouds_are_the_rewind_voxels_compressed(tmp_path: Path, rng) -> None:
    """A compact store keeps per keyframe what the rewind aligns: the registration's voxel
    downsampling of the cloud (same points to 0.5 mm), as a binary_compressed PCD a
    fraction of the full cloud's size; the full cloud of recent keyframes stays in memory."""
    from perception.config import RegistrationConfig
    from perception.keyframes import CLOUD_QUANTUM_M, compact_cloud
    from perception.registration import prepare_cloud

    cfg = RegistrationConfig()
    full_store = KeyframeStore(tmp_path / "full")
    store = KeyframeStore(tmp_path / "compact", cloud_voxel_m=cfg.voxel_size_m, keep_full=2)
    clouds = [_room_cloud(rng) for _ in range(3)]
    for i, c in enumerate(clouds):
        scan = virtual_scan(c, 0.3, 0.05, 90, 4.5)
        full_store.add(float(i), Pose2(i, 0, 0), Pose2(i, 0, 0), scan, c)
        store.add(float(i), Pose2(i, 0, 0), Pose2(i, 0, 0), scan, c)
    kf = store[0]
    assert kf.cloud_voxel_m == cfg.voxel_size_m
    assert kf.cloud_path is not None and b"DATA binary_compressed" in kf.cloud_path.read_bytes()
    full_size = full_store[0].cloud_path.stat().st_size  # type: ignore[union-attr]
    assert kf.cloud_path.stat().st_size < full_size / 12
    stored = kf.load_cloud()
    assert np.array_equal(stored, compact_cloud(clouds[0], cfg.voxel_size_m, CLOUD_QUANTUM_M))
    assert np.all(np.round(stored / CLOUD_QUANTUM_M) * CLOUD_QUANTUM_M == stored)
    # the rewind's prepared cloud: the same voxels as from the full cloud, within 0.5 mm
    from_full = prepare_cloud(full_store[0].load_cloud(), cfg)
    from_stored = prepare_cloud(stored, cfg, downsampled_m=kf.cloud_voxel_m)
    assert from_stored.points.shape == from_full.points.shape
    assert np.abs(from_stored.points - from_full.points).max() <= CLOUD_QUANTUM_M / 2 + 1e-9
    normals_full = np.asarray(from_full.pcd.normals)
    normals_stored = np.asarray(from_stored.pcd.normals)
    assert np.median(np.abs((normals_full * normals_stored).sum(axis=1))) > 0.999
    # the record says what is stored; reopened, the store knows it
    rec = json.loads((tmp_path / "compact" / "index.jsonl").read_text().splitlines()[0])
    assert rec["cloud_voxel_m"] == cfg.voxel_size_m and rec["cloud_quantum_m"] == CLOUD_QUANTUM_M
    assert "cloud_voxel_m" not in json.loads(
        (tmp_path / "full" / "index.jsonl").read_text().splitlines()[0]
    )
    assert KeyframeStore.open(tmp_path / "compact")[0].cloud_voxel_m == cfg.voxel_size_m
    # full clouds of the 2 most recent keyframes in memory, the stored one before that
    assert np.array_equal(store.full_cloud(2), clouds[2])
    assert np.array_equal(store.full_cloud(0), stored)
    # the last keyframe's cloud as stored stays in memory (the telemetry shows it), no other
    assert np.array_equal(store.stored_cloud(2), store[2].load_cloud())
    assert store.stored_cloud(1) is None and store.stored_cloud(0) is None
    np.testing.assert_allclose(full_store.stored_cloud(2), clouds[2])  # full: the cloud
    # fed again as already compact (a resumed mission): stored as it is
    again = KeyframeStore(tmp_path / "again", cloud_voxel_m=cfg.voxel_size_m)
    again.add(0.0, Pose2(0, 0, 0), Pose2(0, 0, 0), kf.scan, stored, None, kf.cloud_voxel_m)
    assert np.array_equal(again[0].load_cloud(), stored)


def test_map_poses_follow_adds_updates_and_open(tmp_path: Path) -> None:
    """map_poses() (kept as an array, not rebuilt per call) equals the keyframes' poses."""
    store = KeyframeStore(tmp_path / "keyframes")
    assert store.map_poses().shape == (0, 3)
    for i in range(70):  # past the first growth of the array
        store.add(i, Pose2(i, 0, 0), Pose2(i, 0.5 * i, 0.01 * i), _scan())
    store.set_map_poses({3: Pose2(-1.0, 2.0, 0.5), 69: Pose2(7.0, 8.0, -0.25)})
    want = np.array([[k.T_map_base.x, k.T_map_base.y, k.T_map_base.theta] for k in store])
    got = store.map_poses()
    assert np.array_equal(got, want)  # bit-exact
    got[0] = 99.0  # a copy: the caller cannot change the store
    assert store.map_poses()[0, 0] == 0.0
    store.flush()
    assert np.array_equal(KeyframeStore.open(tmp_path).map_poses(), want)


def test_attitude_completes_the_pose_to_6d_and_survives_the_index(tmp_path) -> None:
    import json

    from perception.geometry import Pose2
    from perception.keyframes import KeyframeStore
    from perception.observation import LaserScan

    scan = LaserScan(np.array([0.0, 0.1]), np.array([1.0, 2.0]), 0.1, 8.0)
    store = KeyframeStore(tmp_path / "keyframes")
    store.add(0.0, Pose2(), Pose2(), scan)
    kf = store.add(1.0, Pose2(1, 0, 0.1), Pose2(1, 0, 0.1), scan, attitude=(1.3, 0.01, -0.26))
    assert kf.T_map_base3.z == 1.3 and kf.T_map_base3.pitch == pytest.approx(-0.26)
    assert store[0].attitude is None and store[0].T_map_base3.z == 0.0
    store.flush()
    lines = [
        json.loads(x) for x in (tmp_path / "keyframes" / "index.jsonl").read_text().splitlines()
    ]
    assert "attitude" not in lines[0] and lines[1]["attitude"] == [1.3, 0.01, -0.26]
    back = KeyframeStore.open(tmp_path)
    assert back[1].attitude == (1.3, 0.01, -0.26) and back[0].attitude is None


def test_records_are_the_legacy_bytes_with_cached_bearings(tmp_path: Path, rng) -> None:
    """A keyframe's record (its bearings' JSON text cached by value, the non-finite ranges
    found by numpy) is byte for byte json.dumps of `_record`: bearings repeated and new,
    no returns (null) and invalid beams (listed), with and without a virtual scan,
    attitude and cloud."""
    store = KeyframeStore(tmp_path / "keyframes", cloud_voxel_m=0.05)
    lidar = np.linspace(-math.pi, math.pi, 360, endpoint=False) + 1e-7 / 3
    bins = np.linspace(-0.7, 0.7, 180)
    for i in range(12):
        angles = lidar if i % 3 else rng.uniform(-3, 3, 50)  # repeated, and one-off bearings
        r = rng.uniform(0.2, 8.0, angles.size)
        r[rng.random(angles.size) < 0.2] = np.inf
        if i % 4 == 1:
            r[rng.integers(0, angles.size, 3)] = np.nan
        scan = LaserScan(angles.copy(), r, 0.1, 10.0)
        vr = rng.uniform(0.5, 4.5, bins.size)
        vr[: i % 5] = np.inf
        vscan = LaserScan(bins.copy(), vr, 0.5, 4.5) if i % 2 else None
        cloud = rng.normal(size=(200, 3)) if i % 3 != 2 else None
        att = (0.1 * i, 0.01, -0.02) if i % 5 == 0 else None
        pose = Pose2(*rng.normal(size=3))
        store.add(0.5 * i, pose, pose, scan, cloud, vscan, attitude=att)
    assert "".join(line + "\n" for line in _lines(store)) == _legacy_text(store)
    assert len(KeyframeStore.open(tmp_path / "keyframes")) == 12

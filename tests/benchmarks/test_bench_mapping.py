"""Mapping/SLAM speed and memory (run with ``--benchmark-enable`` for figures).

- one keyframe insertion (2D occupancy + OctoMap + projection) at the default camera
  resolution (two 160 x 120 depth images), target <= 20 ms;
- optimising a 1,000-keyframe pose graph (the first 1,000 poses of manhattanOlson3500 and
  the constraints among them), target <= 100 ms;
- memory of a 5,000-keyframe store (resident-set growth and peak growth): clouds live on
  disk, so it is bounded by the graph (scans, poses), not by the clouds.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from perception.config import MappingConfig
from perception.g2o_io import PoseGraph2D, read_g2o
from perception.geometry import Pose2
from perception.keyframes import KeyframeStore
from perception.observation import LaserScan
from perception.occupancy import OccupancyGrid2D
from perception.octomap3d import OctoMap3D


def _camera_cloud(rng: np.random.Generator, width: int = 160, height: int = 120) -> np.ndarray:
    """Two forward depth images (58 x 45 deg, yawed +-16 deg, 0.4 m high) of a room: floor,
    walls 2-4 m away, a low box; (2 * width * height, 3) base frame."""
    pts = []
    for yaw in (math.radians(16), math.radians(-16)):
        az = np.linspace(-math.radians(29), math.radians(29), width)
        el = np.linspace(-math.radians(22.5), math.radians(22.5), height)
        A, E = np.meshgrid(az + yaw, el)
        d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(
            -1, 3
        )
        o = np.array([0.0, 0.0, 0.4])
        t_wall = np.where(d[:, 0] > 1e-6, 3.0 / np.maximum(d[:, 0], 1e-6), np.inf)
        t_side = np.where(np.abs(d[:, 1]) > 1e-6, 2.0 / np.maximum(np.abs(d[:, 1]), 1e-6), np.inf)
        t_floor = np.where(d[:, 2] < -1e-6, 0.4 / np.maximum(-d[:, 2], 1e-6), np.inf)
        t = np.minimum(np.minimum(t_wall, t_side), t_floor)
        t = np.where(t <= 4.5, t + rng.normal(0, 0.0012 * t**2), np.nan)
        pts.append(o + d * t[:, None])
    return np.vstack(pts)


def _lidar_scan(beams: int = 360) -> LaserScan:
    a = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    r = np.minimum(
        3.0 / np.maximum(np.abs(np.cos(a)), 1e-9), 2.0 / np.maximum(np.abs(np.sin(a)), 1e-9)
    )
    return LaserScan(a, r, 0.1, 8.0)


def test_bench_keyframe_insertion(benchmark, rng) -> None:
    cfg = MappingConfig()
    cloud = _camera_cloud(rng)
    assert cloud.shape == (2 * 160 * 120, 3)
    scan = _lidar_scan()
    occ = OccupancyGrid2D.from_config(cfg)
    om = OctoMap3D.from_config(cfg)
    occ.insert_scan(Pose2(), scan)  # warm-up: numba, Open3D
    om.insert_cloud(Pose2(), cloud)
    k = iter(range(10**6))
    cpu_s: list[float] = []

    def insert() -> None:
        i = next(k)
        pose = Pose2(0.05 * (i % 40), 0.0, 0.01 * (i % 40))
        t0 = time.process_time()
        occ.insert_scan(pose, scan)
        om.insert_cloud(pose, cloud)
        cpu_s.append(time.process_time() - t0)

    benchmark.pedantic(insert, rounds=20, iterations=1, warmup_rounds=2)
    assert om.obstacle_cells_xy().shape[0] > 0
    # the machine is shared: CPU time (all threads of this process) is the fair figure
    benchmark.extra_info["cpu_ms_min"] = 1e3 * min(cpu_s)
    benchmark.extra_info["cpu_ms_median"] = 1e3 * float(np.median(cpu_s))


def _first_vertices(g: PoseGraph2D, n: int) -> PoseGraph2D:
    keep = set(sorted(g.vertices)[:n])
    return PoseGraph2D(
        {k: g.vertices[k] for k in keep}, [e for e in g.edges if e.i in keep and e.j in keep]
    )


def test_bench_optimise_1000_keyframe_graph(benchmark, data_dir: Path) -> None:
    """Batch LM (the back end's :func:`~perception.slam.lm_params`) on 1,000 poses with 438
    loop closures (0.44 per keyframe; the ACES build accepts 0.24), from the file's initial
    estimate. Building the GTSAM graph is setup, not timed: only ``optimize()`` is."""
    import gtsam

    from perception.slam import lm_params, optimize_factors, pose_graph_factors

    g = _first_vertices(read_g2o(data_dir / "posegraphs" / "manhattanOlson3500.g2o"), 1000)
    loops = sum(abs(e.j - e.i) > 1 for e in g.edges)
    assert len(g.vertices) == 1000 and loops > 400  # loop closures included
    factors, values = pose_graph_factors(g)
    params = lm_params(max_iterations=100)
    cpu_s: list[float] = []
    out: list[tuple[gtsam.Values, int]] = []

    def setup() -> tuple[tuple, dict]:
        # a fresh copy of the initial values per round (LM does not modify them, but the
        # timed call must not depend on an earlier round)
        return (factors, gtsam.Values(values), params), {}

    def run(f, v, p) -> None:
        t0 = time.process_time()
        out.append(optimize_factors(f, v, p))
        cpu_s.append(time.process_time() - t0)

    benchmark.pedantic(run, setup=setup, rounds=5, iterations=1, warmup_rounds=1)
    est, iterations = out[-1]
    e0, e1 = factors.error(values), factors.error(est)
    assert e1 < 0.05 * e0 and iterations <= 10
    # the machine is shared: CPU time of the optimisation alone is the fair figure
    benchmark.extra_info["cpu_ms_min"] = 1e3 * min(cpu_s)
    benchmark.extra_info["cpu_ms_median"] = 1e3 * float(np.median(cpu_s))
    benchmark.extra_info["lm_iterations"] = iterations
    benchmark.extra_info["loop_closures"] = loops


def _rss_bytes() -> int:
    """Current resident set size of this process (Linux /proc), bytes."""
    import os

    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def test_bench_memory_of_5000_keyframes(benchmark, tmp_path: Path, rng) -> None:
    cloud = rng.normal(size=(1000, 3))
    scan = _lidar_scan(90)  # small, so the single run stays short; memory scales linearly

    def run() -> tuple[int, int, int]:
        import resource

        store = KeyframeStore(tmp_path / f"kf{rng.integers(1 << 30)}")
        for _ in range(50):  # warm-up: Open3D's first writes allocate its I/O machinery
            store.add(0.0, Pose2(), Pose2(), scan, cloud, None)
        rss0 = _rss_bytes()
        peak0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        for i in range(4950):
            p = Pose2(0.25 * i, 0.0, 0.0)
            store.add(0.1 * i, p, p, scan, cloud, None)
        grown = _rss_bytes() - rss0
        peak_grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - peak0
        return grown, peak_grown, len(store)

    grown, peak_grown, n = benchmark.pedantic(run, rounds=1, iterations=1)
    assert n == 5000
    cloud_bytes = 5000 * cloud.nbytes  # 120 MB if the clouds were kept
    # the store keeps scans and poses (5000 x 90 x 2 float64 = 7 MB); clouds are on disk
    assert grown < 40e6 and peak_grown < 40e6, f"RSS +{grown / 1e6:.1f} MB"
    assert grown < 0.3 * cloud_bytes
    benchmark.extra_info["rss_growth_mb"] = grown / 1e6
    benchmark.extra_info["peak_rss_growth_mb"] = peak_grown / 1e6


@pytest.mark.parametrize("n", [1000])
def test_bench_isam2_increment_at_1000_keyframes(benchmark, n: int) -> None:
    """One incremental SLAM update on a 1,000-node graph (odometry + scan-matching edges)."""
    from perception.config import SlamConfig
    from perception.slam import PoseGraphSlam

    slam = PoseGraphSlam(SlamConfig(scan_matching=False, loop_closure=False))
    for i in range(n):
        slam.add_keyframe(Pose2(0.25 * i, 0.0, 0.0), np.zeros((0, 2)))
    k = iter(range(n, 10**6))
    benchmark.pedantic(
        lambda: slam.add_keyframe(Pose2(0.25 * next(k), 0, 0), np.zeros((0, 2))),
        rounds=20,
        iterations=1,
    )


def _grown_store(directory: Path, n: int) -> KeyframeStore:
    """A store of ``n`` keyframes with a 360-beam lidar scan and a 180-bin virtual scan each
    (the mission's index records, ~10 kB each), flushed."""
    lidar, vscan = _lidar_scan(360), _lidar_scan(180)
    store = KeyframeStore(directory)
    for i in range(n):
        p = Pose2(0.25 * i, 0.0, 0.0)
        store.add(0.1 * i, p, p, lidar, None, vscan)
    store.flush()
    return store


def _grow_and_flush(store: KeyframeStore, moved: int = 10) -> tuple[int, float]:
    """The recorder's ~30 s step: 10 new keyframes, the last ``moved`` poses re-estimated,
    one flush. Returns (bytes the flush wrote to index.jsonl, its CPU time in s)."""
    lidar, vscan = _lidar_scan(360), _lidar_scan(180)
    n = len(store)
    for i in range(n, n + 10):
        p = Pose2(0.25 * i, 0.0, 0.0)
        store.add(0.1 * i, p, p, lidar, None, vscan)
    m = len(store)
    store.set_map_poses({k: Pose2(0.25 * k, 0.02, 0.001) for k in range(m - moved, m)})
    b0, t0 = store.bytes_written, time.process_time()
    store.flush()
    return store.bytes_written - b0, time.process_time() - t0


def test_bench_keyframe_index_flush_at_2000_keyframes(benchmark, tmp_path: Path) -> None:
    """Issue 3: a flush costs O(new + moved keyframes), not O(all): the same bytes at 200
    and 2,000 keyframes (the old full rewrite wrote ~10 kB x N per flush: 20 MB at 2,000)."""
    small = _grown_store(tmp_path / "n200", 200)
    large = _grown_store(tmp_path / "n2000", 2000)
    small_bytes, _ = _grow_and_flush(small)
    large_bytes, cpu_s = benchmark.pedantic(lambda: _grow_and_flush(large), rounds=1, iterations=1)
    record = (large.directory / "index.jsonl").stat().st_size / len(large)
    assert abs(large_bytes - small_bytes) <= 0.1 * small_bytes  # 10 pose lines (longer ids)
    assert large_bytes < 0.1 * record  # not even one record re-written
    # a loop closure moving all 2,010 poses: ~70 B each, not a 10 kB record each
    loop_bytes, loop_cpu_s = _grow_and_flush(large, moved=len(large) + 10)
    assert loop_bytes < 0.02 * record * len(large)
    back = KeyframeStore.open(large.directory)
    assert [k.T_map_base for k in back] == [k.T_map_base for k in large]
    benchmark.extra_info["flush_bytes_200"] = small_bytes
    benchmark.extra_info["flush_bytes_2000"] = large_bytes
    benchmark.extra_info["flush_cpu_ms_2000"] = cpu_s * 1e3
    benchmark.extra_info["loop_flush_bytes_2000"] = loop_bytes
    benchmark.extra_info["loop_flush_cpu_ms_2000"] = loop_cpu_s * 1e3
    benchmark.extra_info["record_bytes"] = record

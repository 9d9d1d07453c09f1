"""The loop-closure pre-check (issue 16, `PoseGraphSlam._verify`): a candidate pair whose
local maps overlap too little at the estimate, within a gate made from the drift of the
path that ties the pair in the graph, is not registered by ICP. It must decide only what
the full verification would: the same graph and estimate with and without it."""

from __future__ import annotations

import bz2
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from perception.geometry import Pose2
from perception.scan_matching import MatchTarget
from perception.slam import PoseGraphSlam, _graph_distances
from tests.conftest import DATA_DIR


@pytest.mark.parametrize("gate_m", [0.1, 0.3, 0.8])
def test_overlap_is_the_fraction_within_the_gate(rng: np.random.Generator, gate_m: float) -> None:
    """`MatchTarget.overlap` counts what a KD-tree's bounded query counts, for gates within
    ICP's grid cells and wider (its own grid)."""
    from scipy.spatial import cKDTree

    tgt = rng.uniform(-5, 5, size=(400, 2))
    src = rng.uniform(-5, 5, size=(300, 2))
    pose = Pose2(0.3, -0.2, 0.1)
    target = MatchTarget.build(tgt, lazy=True)
    d, _ = cKDTree(tgt).query(pose.transform_points(src))
    assert target.overlap(src, pose, gate_m) == pytest.approx(np.mean(d < gate_m), abs=1e-12)
    assert target.grid is not None and target.grid.cell_m <= max(0.3, target.grid.cell_m)


def test_lazy_normals_are_the_eager_ones(rng: np.random.Generator) -> None:
    pts = rng.uniform(-3, 3, size=(200, 2))
    lazy = MatchTarget.build(pts, lazy=True)
    lazy.overlap(pts, Pose2.identity(), 0.8)  # a wider grid first: the normals unchanged
    np.testing.assert_array_equal(lazy.normals, MatchTarget.build(pts).normals)


def test_graph_distances_take_the_closures() -> None:
    """Ten nodes 1 m apart, a closure 0 <-> 8: from node 9, node 0 is 1 m away (via 8), node
    3 is 4 m (via 8 and 0; the chain: 6 m), node 4 5 m either way; beyond the reach, inf."""
    path = np.arange(10, dtype=np.float64)
    u, v = np.array([0, 8]), np.array([8, 0])
    order = np.argsort(u, kind="stable")
    ptr = np.searchsorted(u[order], np.arange(11)).astype(np.int64)
    to, every = v[order].astype(np.int64), np.zeros(0, dtype=np.int64)
    d = _graph_distances(path, ptr, to, 9, 5.0, every)
    np.testing.assert_array_equal(d, [1, 2, 3, 4, 5, 4, 3, 2, 1, 0])
    d = _graph_distances(path, ptr, to, 9, 2.5, every)
    assert d[0] == 1 and d[1] == 2 and np.isinf(d[3]) and np.isinf(d[5])
    # stopped once the targets are settled: theirs exact, the rest at most an upper bound
    d = _graph_distances(path, ptr, to, 9, 5.0, np.array([0, 1]))
    assert d[0] == 1 and d[1] == 2


#: FR079's first lines: its first loops, where passes behind walls are candidates
FR079_LINES = 4000


def _build(log: Path, out: Path, precheck: bool) -> tuple[Any, PoseGraphSlam]:
    from perception import offline_slam
    from perception.offline_slam import build_map_from_log

    runs: list[offline_slam.OfflineSlam] = []
    real_init = offline_slam.OfflineSlam.__init__
    mp = pytest.MonkeyPatch()

    def init(self: offline_slam.OfflineSlam, *args: Any, **kwargs: Any) -> None:
        real_init(self, *args, **kwargs)
        runs.append(self)

    mp.setattr(offline_slam.OfflineSlam, "__init__", init)
    if not precheck:
        mp.setattr(PoseGraphSlam, "_precheck_gate", lambda self, tie_m: None)
    try:
        res = build_map_from_log(log, out)
    finally:
        mp.undo()
    return res, runs[-1].world.slam


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, ...]:
    data = DATA_DIR / "carmen" / "fr079.clf.bz2"
    if not data.is_file():
        pytest.skip(f"shared robot data not found at {data}")
    tmp = tmp_path_factory.mktemp("precheck")
    head = tmp / "fr079_head.clf"
    lines = bz2.decompress(data.read_bytes()).decode("ascii", "replace").splitlines()
    head.write_text("\n".join(lines[:FR079_LINES]) + "\n")
    return (*_build(head, tmp / "on", True), *_build(head, tmp / "off", False))


def test_the_precheck_decides_as_the_verification(runs: Any) -> None:
    """FR079's first loops, with and without the pre-check: the same closures, online and
    in the global passes, the same files to the bit (trajectory, graph), fewer ICP runs."""
    res, s, res0, s0 = runs
    assert s.stats.loop_closures_prechecked > 5 and s0.stats.loop_closures_prechecked == 0
    assert s.stats.loop_closures_accepted == s0.stats.loop_closures_accepted > 10
    assert [(e.i, e.j, e.kind) for e in s.edges] == [(e.i, e.j, e.kind) for e in s0.edges]
    for name in ("trajectory.tum", "graph.g2o"):
        a, b = Path(res.out_dir) / name, Path(res0.out_dir) / name
        assert a.read_bytes() == b.read_bytes(), name
    assert s.stats.icp_runs < s0.stats.icp_runs


def test_failed_verifications_are_kept_for_the_window_only(runs: Any) -> None:
    """`PoseGraphSlam._failed` holds the verifications of the last loop_closure_window
    keyframes that recorded one (those `_failed_nearby` reads), not the whole run's."""
    s = runs[1]
    recs = [k2 for v in s._failed.values() for k2, _, _ in v]
    assert recs and len(s._failed_order) == len(recs)
    assert max(recs) - min(recs) < s.config.loop_closure_window

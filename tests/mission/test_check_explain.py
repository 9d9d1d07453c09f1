"""``ariadne check --explain``: every failing pair explained (points, distances, z-score),
checked against the full test on the raw ACES log's first 1,500 lines (raw odometry: a few
pairs fail)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mission.cli import main
from perception.config import ConsistencyConfig
from perception.consistency import check_consistency
from perception.logs import load_scan_dataset
from tests.mission.test_bag import one_line_error
from tests.perception.test_slam import _log_head


@pytest.fixture
def raw_head(data_dir: Path, tmp_path: Path) -> Path:
    return _log_head(data_dir / "carmen" / "aces.clf.bz2", 1500, tmp_path)


def _full_test(log: Path):  # the test as a library user runs it: Consist's 8 m for lasers
    d = load_scan_dataset(log)
    return check_consistency(
        d.poses_map, d.scans, d.poses_odom, ConsistencyConfig(max_range_m=8.0), ids=d.ids
    )


def test_explain_lists_the_full_tests_failing_pairs(raw_head: Path, tmp_path: Path, capsys):
    full = _full_test(raw_head)
    assert not full.consistent and full.pairs_failed >= 3  # measured 6 of 1,895
    out = tmp_path / "explain"
    assert main(["check", str(raw_head), "--explain", str(out), "--max-plots", "3", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    listed = doc["explain"]["failing_pairs"]
    assert {tuple(p["scans"]) for p in listed} == {tuple(map(int, p)) for p in full.failed_pairs}
    assert len(listed) == full.pairs_failed == doc["pairs_failed"]
    # each recomputed from the points: over the cut-off, with its points and distances
    for p in listed:
        assert p["failed"] is True and p["z"] > p["z_threshold"] == pytest.approx(2.326, abs=1e-3)
        assert p["occluding_points"] >= 10 and p["points_used"] == p["occluding_points"] - 10
        assert p["a_in_b"] + p["b_in_a"] == p["occluding_points"]
        assert (
            p["mean_distance_m"] > p["noise_mean_m"] and p["max_distance_m"] >= p["mean_distance_m"]
        )
    assert [p["z"] for p in listed] == sorted((p["z"] for p in listed), reverse=True)
    written = json.loads((out / "explain.json").read_text())
    assert written["failing_pairs"] == listed and written["plots_left_out"] == len(listed) - 3
    for name in written["plots"]:
        assert (out / name).stat().st_size > 20_000  # a real figure
    assert len(written["plots"]) == 3


def test_explain_one_scan_gives_its_pairs(raw_head: Path, tmp_path: Path, capsys):
    """--scan N: every pair of N the test tested (r of the cascade) with its points; the
    failed ones are the test's k for N."""
    full = _full_test(raw_head)
    st = full.scan_stats
    assert st is not None
    bad = full.inconsistent_scans[0]
    k = st.ids.index(bad)
    out = tmp_path / "one"
    assert (
        main(
            ["check", str(raw_head), "--explain", str(out), "--scan", str(bad), "--max-plots", "1"]
        )
        == 0
    )
    assert f"explain: {out}/explain.json" in capsys.readouterr().out
    doc = json.loads((out / "explain.json").read_text())
    pairs = doc["scan_pairs"]
    assert len(pairs) == int(st.pairs[k])
    assert sum(p["failed"] for p in pairs) == int(st.failed[k]) > int(st.cutoff[k])
    assert all(p["scans"][0] == bad for p in pairs)
    first = pairs[0]
    pts = np.array(first["a_in_b_points"] + first["b_in_a_points"])
    assert pts.shape == (first["occluding_points"], 3)
    assert pts[:, 2].max() == pytest.approx(first["max_distance_m"])
    assert doc["plots"] == [f"pair_{bad}_{first['scans'][1]}.png"]  # the largest z first
    assert doc["plots_left_out"] == len(pairs) - 1


def test_explain_bad_input(raw_head: Path, tmp_path: Path, capsys):
    err = one_line_error(capsys, ["check", str(raw_head), "--scan", "3"])
    assert "--scan N needs --explain" in err
    err = one_line_error(
        capsys, ["check", str(raw_head), "--explain", str(tmp_path / "x"), "--scan", "100000"]
    )
    assert "scan 100000 was not tested" in err

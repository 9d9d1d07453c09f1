"""Campaigns of real missions: process per mission, Dask LocalCluster, kill and resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission.campaign import (
    CampaignSettings,
    deterministic_view,
    expand,
    load_results,
    run_campaign,
)

EXPLORE_S = 15.0


@pytest.mark.slow
def test_local_pool_and_dask_cluster_give_identical_results(tmp_path: Path) -> None:
    from dask.distributed import Client, LocalCluster

    specs = expand(["default"], ["office"], [1, 2], ["none"])
    settings = CampaignSettings(explore_time_s=EXPLORE_S, timeout_s=300)
    local = run_campaign(specs, settings, tmp_path / "local", jobs=2)
    with (
        LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        Client(cluster) as client,
    ):
        dask = run_campaign(specs, settings, tmp_path / "dask", scheduler=client)
    assert [r["status"] for r in local] == ["ok", "ok"], [r.get("error") for r in local]
    assert [deterministic_view(r) for r in local] == [deterministic_view(r) for r in dask]
    # The recordings are the missions' own, one folder each.
    assert all(Path(r["recording"]).is_dir() for r in local + dask)


@pytest.mark.slow
def test_killed_campaign_resumes_only_missing_missions(tmp_path: Path) -> None:
    out = tmp_path / "c"
    cmd = [
        sys.executable,
        "-m",
        "mission.cli",
        "campaign",
        "--trees",
        "default",
        "--worlds",
        "office",
        "--seeds",
        "1-3",
        "--jobs",
        "1",
        "--explore-time",
        f"{EXPLORE_S:g}",
        "--out",
        str(out),
        "--no-report",
        "--json",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    results = out / "results.jsonl"
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and len(load_results(results)) < 1:
            time.sleep(0.5)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    first = load_results(results)
    assert len(first) == 1, "the campaign should have been killed after its first mission"

    done = subprocess.run(cmd, capture_output=True, text=True, timeout=400, check=True)
    summary = json.loads(done.stdout)
    rows = load_results(results)
    assert [r["key"] for r in rows].count(first[0]["key"]) == 1  # not run again
    assert sorted(r["seed"] for r in rows) == [1, 2, 3]
    assert rows[0] == first[0]
    assert summary["missions"] == 3 and summary["trees"]["default"]["missions"] == 3

"""Campaign mechanics: parsing, statistics, streaming results and resuming.

The missions here are replaced by a deterministic function so the bookkeeping is tested
alone; real missions across processes and a Dask LocalCluster are in
tests/system/test_campaign_system.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mission.campaign import (
    CampaignSettings,
    MissionSpec,
    expand,
    load_results,
    parse_seeds,
    run_campaign,
    summarize,
    wilson_interval,
)
from perception.errors import InputError


def fake_runner(spec: MissionSpec, settings: CampaignSettings, out_dir: str | None) -> dict:
    faulty = spec.fault != "none"
    home = not (spec.tree == "map_only" and faulty)
    return {
        "key": spec.key,
        "tree": spec.tree,
        "world": spec.world,
        "seed": spec.seed,
        "fault": spec.fault,
        "status": "ok",
        "outcome": "home" if home else "failed",
        "homing_mode": "rewind" if faulty and spec.tree != "map_only" else "map",
        "consistency_checks": [{"t": 10.0, "consistent": not faulty, "scans": 5, "time_s": 0.01}],
        "collisions": 0,
        "final_distance_to_start_m": 0.1 * spec.seed,
        "mission_time_s": 100.0,
        "rewind": {"mean_deviation_m": 0.01 * spec.seed} if faulty else None,
        "recording": str(out_dir),
    }


def test_parse_seeds() -> None:
    assert parse_seeds("1-3,7,5-6") == [1, 2, 3, 7, 5, 6]
    assert parse_seeds("4,4") == [4]
    for bad in ("", "a", "5-2", "1-"):
        with pytest.raises(InputError, match="--seeds"):
            parse_seeds(bad)


def test_wilson_interval_known_values() -> None:
    # 19/20: Wilson 95 % interval is about [0.764, 0.991] (hand-computed with z = 1.96).
    lo, hi = wilson_interval(19, 20)
    assert lo == pytest.approx(0.7639, abs=1e-3) and hi == pytest.approx(0.9911, abs=1e-3)
    assert wilson_interval(0, 10)[0] == pytest.approx(0.0, abs=1e-12)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0, abs=1e-12)


def test_cross_product_and_keys() -> None:
    specs = expand(["default", "paper"], ["office"], [1, 2], ["none", "false-loop-closure@150:1.0"])
    assert len(specs) == 8 and len({s.key for s in specs}) == 8
    assert specs[0].key == "default__office__s1__none"


def test_summary_shows_expected_differences(tmp_path: Path) -> None:
    specs = expand(
        ["default", "map_only"],
        ["office", "catacomb"],
        [1, 2],
        ["none", "false-loop-closure@150:1.0"],
    )
    rows = run_campaign(specs, CampaignSettings(), tmp_path, jobs=2, runner=fake_runner)
    s = summarize(rows)["trees"]
    assert s["default"]["home_rate"] == 1.0 and s["map_only"]["home_rate"] == 0.5
    assert s["default"]["fault_detection_rate"] == 1.0 and s["default"]["false_alarm_rate"] == 0.0
    assert s["default"]["homing_modes"] == {"map": 4, "rewind": 4}
    assert s["default"]["rewind_deviation_median_m"] == pytest.approx(0.015)
    assert len(load_results(tmp_path / "results.jsonl")) == len(specs)


def test_resume_runs_only_missing(tmp_path: Path) -> None:
    specs = expand(["default"], ["office"], [1, 2, 3, 4], ["none"])
    run_campaign(specs[:2], CampaignSettings(), tmp_path, runner=fake_runner)
    # A campaign killed while writing leaves a truncated last line: it must be ignored.
    with (tmp_path / "results.jsonl").open("a") as fh:
        fh.write('{"key": "default__office__s3__none", "outc')
    ran: list[str] = []

    def counting(spec: MissionSpec, settings: CampaignSettings, out: str | None) -> dict:
        ran.append(spec.key)
        return fake_runner(spec, settings, out)

    rows = run_campaign(specs, CampaignSettings(), tmp_path, runner=counting)
    assert sorted(ran) == ["default__office__s3__none", "default__office__s4__none"]
    assert [r["seed"] for r in rows] == [1, 2, 3, 4]


def test_crashing_mission_is_recorded(tmp_path: Path) -> None:
    # A mission process that dies prints no JSON: recorded as crashed, the campaign goes on.
    from mission import campaign

    settings = CampaignSettings(extra_args=["--no-such-option"])
    row = campaign.run_mission(MissionSpec("default", "office", 1), settings, str(tmp_path))
    assert row["status"] == "crashed" and row["outcome"] == "failed" and row["error"]
    json.dumps(row)


def test_forked_missions_are_fresh_processes_with_the_same_results(tmp_path: Path) -> None:
    """A mission forked from the warmed-up server gives the row a new interpreter gives
    (machine-dependent fields aside); a hang is killed at the time limit and recorded."""
    from mission import campaign
    from mission.campaign import deterministic_view

    spec = MissionSpec("default", "office", 2)
    forked = campaign.run_mission(spec, CampaignSettings(explore_time_s=3), str(tmp_path / "a"))
    fresh = campaign.run_mission(
        spec, CampaignSettings(explore_time_s=3, fork_server=False), str(tmp_path / "b")
    )
    assert forked["status"] == fresh["status"] == "ok"
    assert deterministic_view(forked) == deterministic_view(fresh)
    hung = campaign.run_mission(spec, CampaignSettings(timeout_s=0.5), str(tmp_path / "c"))
    assert hung["status"] == "timeout" and hung["outcome"] == "failed"
    crashed = campaign.run_mission(
        spec, CampaignSettings(extra_args=["--no-such-option"]), str(tmp_path / "d")
    )
    assert crashed["status"] == "crashed" and "no-such-option" in crashed["error"]


def test_a_fault_never_applied_is_not_a_missed_detection() -> None:
    """A mission that ended before its fault's time had nothing to detect (cave missions
    with 60 s of exploration end at 75-127 s; a fault at 150 s never fires): counted apart."""
    fault = "false-loop-closure@150:1.0"

    def row(seed: int, applied_at: float | None, detected: bool) -> dict:
        spec = {"kind": "false-loop-closure", "time_s": 150.0, "value": 1.0}
        return {
            "tree": "default", "world": "cave", "seed": seed, "fault": fault,
            "outcome": "home", "faults": [{**spec, "applied_at_s": applied_at}],
            "fault_detected": detected, "false_alarm": False,
        }  # fmt: skip

    rows = [row(1, 150.1, True), row(2, 150.1, False), row(3, None, False), row(4, None, False)]
    s = summarize(rows)["trees"]["default"]
    assert s["fault_missions"] == 4 and s["faults_not_applied"] == 2
    assert s["fault_detected"] == 1 and s["fault_detection_rate"] == 0.5  # of the 2 applied
    # older results without the faults list count as applied, as before
    old = [{k: v for k, v in r.items() if k != "faults"} for r in rows]
    s = summarize(old)["trees"]["default"]
    assert s["faults_not_applied"] == 0 and s["fault_detection_rate"] == 0.25

"""Planning acceptance in the simulator (short, deterministic versions).

Long versions with the reported numbers: ``scripts/planning_acceptance.py`` (office seed 1
exploration to completion, a 5-minute MCL drive, the dynamic obstacle).
"""

from __future__ import annotations

import pytest

pytest.importorskip("mission.hardware.sim.robot")

from mission.trials.exploration import run_exploration
from mission.trials.grids import mini_office
from mission.trials.navigation import run_dynamic_obstacle, run_mcl_drive

pytestmark = pytest.mark.slow


def test_frontier_exploration_covers_reachable_space_before_completion() -> None:
    r = run_exploration(mini_office(), seed=1, max_time_s=300.0)
    assert r.complete, f"not complete after {r.sim_time_s:.0f} s: {r.coverage_over_time}"
    assert r.final_coverage >= 0.90, r.coverage_over_time
    assert r.collisions == 0
    cov = [c for _, c in r.coverage_over_time]
    assert cov[-1] > cov[0] + 0.5  # it explored, not just looked around


def test_dynamic_obstacle_on_the_path_triggers_exactly_one_replan() -> None:
    r = run_dynamic_obstacle("office", seed=1)
    assert r.reasons == ["initial", "path blocked"], r.reasons
    assert r.replans == 1
    assert r.reached and r.collisions == 0
    assert r.min_clearance_to_box_m > 0.3  # robot radius: it drove around the box


def test_mcl_tracks_the_robot_in_the_office() -> None:
    r = run_mcl_drive("office", seed=1, duration_s=30.0)
    assert r.distance_m > 7.0
    assert r.mean_m <= 0.10, f"mean {r.mean_m:.3f} m std {r.std_m:.3f} m"
    assert r.errors_m.max() <= 0.4
    assert r.collisions == 0

"""The one footprint model: bands, costs, speed limits (planning.footprint)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.config import PlanningConfig
from planning.errors import PlanningInputError
from planning.footprint import Footprint


def test_bands_split_at_the_radius_and_the_margin() -> None:
    fp = Footprint(radius_m=0.3, safety_margin_m=0.1)
    d = np.array([0.0, 0.29, 0.30, 0.35, 0.3999, 0.40, 1.0, np.nan])
    assert fp.in_collision(d).tolist() == [True, True, False, False, False, False, False, True]
    assert fp.in_margin(d).tolist() == [False, False, True, True, True, False, False, False]
    assert [fp.zone(float(x)) for x in d[:7]] == [
        "collision",
        "collision",
        "margin",
        "margin",
        "margin",
        "clear",
        "clear",
    ]
    assert fp.inflated_radius_m == pytest.approx(0.4)


def test_cost_is_continuous_monotone_and_at_least_one() -> None:
    fp = Footprint(
        radius_m=0.3,
        safety_margin_m=0.1,
        clearance_distance_m=0.5,
        clearance_weight=1.0,
        margin_weight=10.0,
    )
    d = np.linspace(0.3, 1.5, 1201)
    c = fp.cost(d)
    assert np.all(np.isfinite(c)) and np.all(c >= 1.0)
    assert np.all(np.diff(c) <= 1e-12)  # never cheaper closer to a wall
    assert np.max(np.abs(np.diff(c))) < 0.2  # no jump (steps of 1 mm)
    # the closed-form values at the band edges
    assert fp.cost(0.3) == pytest.approx(12.0)
    assert fp.cost(0.35) == pytest.approx(7.0)
    assert fp.cost(0.4) == pytest.approx(2.0)
    assert fp.cost(0.65) == pytest.approx(1.5)
    assert fp.cost(0.9) == pytest.approx(1.0)
    assert math.isinf(float(fp.cost(0.2999)))


def test_without_shaping_the_cost_is_one_outside_collision() -> None:
    fp = Footprint(radius_m=0.3, safety_margin_m=0.0, clearance_weight=0.0, margin_weight=0.0)
    c = fp.cost(np.array([0.1, 0.3, 0.31, 5.0]))
    assert math.isinf(c[0]) and c[1:].tolist() == [1.0, 1.0, 1.0]


def test_speed_limit_falls_inside_the_margin() -> None:
    fp = Footprint(radius_m=0.3, safety_margin_m=0.1, margin_speed_fraction=0.4)
    assert fp.speed_limit(0.5, 0.5) == pytest.approx(0.5)
    assert fp.speed_limit(0.4, 0.5) == pytest.approx(0.5)
    assert fp.speed_limit(0.35, 0.5) == pytest.approx(0.5 * 0.7)
    assert fp.speed_limit(0.3, 0.5) == pytest.approx(0.2)
    assert fp.speed_limit(0.25, 0.5) == 0.0


def test_from_config_reads_the_planning_section() -> None:
    cfg = PlanningConfig.model_validate(
        {"safety_margin_m": 0.15, "clearance_weight": 2.0, "margin_weight": 5.0}
    )
    fp = Footprint.from_config(0.25, cfg)
    assert (fp.radius_m, fp.safety_margin_m, fp.clearance_weight, fp.margin_weight) == (
        0.25,
        0.15,
        2.0,
        5.0,
    )
    assert "collision" in fp.describe(0.2) and "margin" in fp.describe(0.3)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"radius_m": -0.1},
        {"safety_margin_m": math.nan},
        {"margin_weight": -1.0},
        {"margin_speed_fraction": 0.0},
    ],
)
def test_bad_parameters_are_rejected(kwargs: dict[str, float]) -> None:
    with pytest.raises(PlanningInputError):
        Footprint(**kwargs)

"""`planning.costmap.validate_grid`'s value check by reductions rejects what the full mask
rejected, with the same message (issue 19)."""

from __future__ import annotations

import numpy as np
import pytest

from perception.grid import GridMap
from planning.costmap import validate_grid
from planning.errors import PlanningInputError


def test_valid_values_pass() -> None:
    data = np.array([[-1, 0, 100], [50, 1, 99]], dtype=np.int8)
    validate_grid(GridMap(data, 0.05, (0.0, 0.0)))


@pytest.mark.parametrize("bad", [-2, -128, 101, 127])
def test_values_outside_are_rejected_with_the_first_cell(bad: int) -> None:
    data = np.zeros((4, 5), dtype=np.int8)
    data[2, 3] = bad
    data[3, 1] = bad
    with pytest.raises(PlanningInputError) as exc:
        validate_grid(GridMap(data, 0.05, (0.0, 0.0)), "the map")
    assert str(exc.value) == (
        f"the map has 2 cells outside -1/0..100 (first at row 2, col 3: {bad})"
    )

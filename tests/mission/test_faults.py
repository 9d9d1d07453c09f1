"""Fault specs."""

from __future__ import annotations

import pytest

from mission.faults import FaultSpec, parse_fault
from perception.errors import InputError


def test_parse_defaults_and_values() -> None:
    assert parse_fault("false-loop-closure@150") == FaultSpec("false-loop-closure", 150.0, 1.0)
    assert parse_fault("false-loop-closure@150:2.5").value == 2.5
    assert parse_fault("sensor-dropout@60") == FaultSpec("sensor-dropout", 60.0, 5.0)
    f = parse_fault(" slip-burst@90:4 ")
    assert f == FaultSpec("slip-burst", 90.0, 4.0)
    assert f.active(90.0) and f.active(93.9) and not f.active(94.0) and not f.active(89.9)
    s = parse_fault("solver-failure@120")
    assert s.kind == "solver-failure" and s.time_s == 120.0
    assert s.end_s == 120.0 and not s.active(120.0)  # an instant, applied by the executive


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("slip-burst", "KIND@TIME_S"),
        ("earthquake@10", "unknown kind 'earthquake'"),
        ("slip-burst@soon", "time 'soon'"),
        ("slip-burst@-1", ">= 0"),
        ("sensor-dropout@5:x", "value 'x'"),
        ("sensor-dropout@5:0", "> 0"),
        ("solver-failure@5:1", "takes no value"),
    ],
)
def test_parse_errors(spec: str, needle: str) -> None:
    with pytest.raises(InputError, match=needle) as exc:
        parse_fault(spec)
    assert "\n" not in str(exc.value)

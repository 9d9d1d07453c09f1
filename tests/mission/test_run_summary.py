"""The words `ariadne run` prints at a mission's end."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from mission.commands.run_cmd import _summary


def _result(**kw: Any) -> SimpleNamespace:
    base: dict[str, Any] = {
        "outcome": "home", "reason": "tree succeeded", "homing_mode": "map",
        "final_distance_to_start_m": 0.2, "mission_time_s": 126.0, "wall_time_s": 9.0,
        "collisions": 0, "distance_travelled_m": 40.0, "keyframes": 120,
        "consistency_checks": [{"consistent": True}], "rewind": None, "arrival": [],
        "levels": None, "recording": "R", "faults": [], "fault_detected": None,
    }  # fmt: skip
    return SimpleNamespace(**{**base, **kw})


def test_a_fault_that_never_fired_is_said_so() -> None:
    spec = {"kind": "false-loop-closure", "time_s": 150.0, "value": 1.0}
    text = _summary(_result(faults=[{**spec, "applied_at_s": None}]))
    assert "fault false-loop-closure at 150.0 s: not applied (the mission ended at 126.0 s)" in text
    text = _summary(
        _result(faults=[{**spec, "applied_at_s": 150.1}], fault_detected=True, mission_time_s=300.0)
    )
    assert "fault false-loop-closure at 150.0 s: applied at 150.1 s, detected" in text
    text = _summary(_result(faults=[{**spec, "applied_at_s": 150.1}], fault_detected=False))
    assert "applied at 150.1 s, not detected by a consistency check" in text
    assert "fault " not in _summary(_result())

"""Registry: built-ins, duplicate names, third-party behaviours through the entry point."""

from __future__ import annotations

import pytest
from py_trees.common import Status

from behaviors import registry
from behaviors.base import AriadneBehaviour
from behaviors.params import BehaviourParams


class _Beep(AriadneBehaviour):
    """A plugin leaf. Reads ``robot``. SUCCESS always, never FAILURE."""

    kind = "Beep"

    class Params(BehaviourParams):
        times: int = 1

    READS = ("robot",)

    def update(self) -> Status:
        return self.succeed(f"beep x{self.params.times}")  # type: ignore[attr-defined]


class _EntryPoint:
    name = "Beep"
    value = "plugin_pkg.leaves:Beep"

    def load(self):
        return _Beep


class _Broken:
    name = "Broken"
    value = "missing.module:Broken"

    def load(self):
        raise ImportError("no module named missing")


@pytest.fixture
def plugin_registry(monkeypatch):
    monkeypatch.setattr(registry, "_loaded", False)
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.setattr(registry, "entry_points", lambda group: [_EntryPoint(), _Broken()])
    yield
    registry._REGISTRY.pop("Beep", None)


def test_builtins_are_registered() -> None:
    names = set(registry.behaviours())
    assert {
        "Explore",
        "PlanPathHome",
        "CheckPathConsistency",
        "FollowPath",
        "RewindTrajectory",
        "IsHome",
        "MissionTimeExceeded",
        "BatteryBelow",
        "ExplorationComplete",
        "ExplorationStuck",
        "PathHomeConsistent",
        "BackUp",
        "Spin",
        "Wait",
        "Stop",
    } <= names


def test_entry_point_behaviour_is_usable_from_yaml(plugin_registry, caplog) -> None:
    from behaviors.loader import build, tree_from_text
    from behaviors.schema import tree_schema

    assert registry.get("Beep") is _Beep
    assert "cannot be loaded" in caplog.text  # a broken plugin is skipped with a warning
    node = build(tree_from_text("Beep: {times: 3}"))
    assert isinstance(node, _Beep) and node.params.times == 3
    kinds = [
        next(iter(v.get("properties", {"": 0}))) for v in tree_schema()["$defs"]["node"]["oneOf"]
    ]
    assert "Beep" in kinds


def test_duplicate_name_is_an_error() -> None:
    class Other(AriadneBehaviour):
        """Reads nothing. SUCCESS, FAILURE: never."""

        kind = "Stop"

    with pytest.raises(ValueError, match="already registered"):
        registry.register(Other)

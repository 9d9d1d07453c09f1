"""Frontiers of other levels remembered during exploration (worlds with height)."""

from __future__ import annotations

from types import SimpleNamespace

from planning.level_frontiers import LevelFrontierMemory


def _f(x: float, y: float, size: float = 1.0, reachable: bool = True) -> SimpleNamespace:
    return SimpleNamespace(goal_xy=(x, y) if reachable else None, size_m=size)


def test_each_level_keeps_its_latest_frontiers_and_others_are_offered_nearest_first() -> None:
    m = LevelFrontierMemory(band_m=0.5)
    m.remember([_f(14.5, 5.5), _f(0.0, 4.8), _f(9.0, 9.0, reachable=False)], z_m=0.0)
    m.remember([_f(15.0, 7.1)], z_m=1.3)  # on the gallery: the lower ones stay
    assert [f.xy for f in m.others((10.0, 5.0), z_m=1.3)] == [(14.5, 5.5), (0.0, 4.8)]
    assert [f.xy for f in m.others((10.0, 5.0), z_m=0.05)] == [(15.0, 7.1)]
    m.remember([], z_m=1.28)  # the gallery seen again with nothing left: replaced
    assert m.others((0.0, 0.0), z_m=0.0) == []
    m.forget((14.4, 5.5))
    assert [f.xy for f in m.others((0.0, 0.0), z_m=1.3)] == [(0.0, 4.8)]

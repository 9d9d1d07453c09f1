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


def test_the_explorers_blacklist_is_that_of_the_level_the_robot_is_on() -> None:
    m = LevelFrontierMemory(band_m=0.5)
    blacklist: list[tuple[float, float]] = []
    m.own_blacklist(blacklist, z_m=0.0)
    blacklist.append((3.0, 1.0))  # blacklisted on the lower level
    m.own_blacklist(blacklist, z_m=0.02)
    assert blacklist == [(3.0, 1.0)]
    m.own_blacklist(blacklist, z_m=1.3)  # up on the gallery: not this level's
    assert blacklist == []
    blacklist.append((0.0, 4.8))  # a lower frontier given up from the gallery
    m.own_blacklist(blacklist, z_m=1.31)
    assert blacklist == [(0.0, 4.8)]
    m.own_blacklist(blacklist, z_m=0.0)  # down again: the lower level's own only
    assert blacklist == [(3.0, 1.0)]


def test_a_levels_last_frontiers_vanishing_far_from_the_robot_are_kept_until_visited() -> None:
    m = LevelFrontierMemory(band_m=0.5, seen_m=2.0)
    m.remember([_f(22.65, 5.25), _f(3.0, 1.0)], z_m=0.05, robot_xy=(22.7, 0.6))
    m.remember([], z_m=0.08, robot_xy=(22.76, 0.88))  # gone for one selection
    # the ramp top 4.4 m away and the frontier 19.7 m away are both kept, nearest first
    assert [f.xy for f in m.vanished_on((22.76, 0.88), z_m=0.05)] == [(22.65, 5.25), (3.0, 1.0)]
    assert m.vanished_on((22.76, 0.88), z_m=1.3) == []  # not the upper level's
    m.remember([], z_m=0.05, robot_xy=(22.76, 0.88))  # still none: nothing added twice
    assert len(m.vanished) == 2
    m.remember([_f(22.6, 4.9)], z_m=0.05, robot_xy=(22.7, 1.0))  # back on the map
    assert [f.xy for f in m.vanished] == [(3.0, 1.0)]
    m.forget((3.1, 1.0))  # reached
    assert m.vanished == []


def test_frontiers_vanishing_next_to_the_robot_were_seen_explored() -> None:
    m = LevelFrontierMemory(band_m=0.5, seen_m=2.0)
    m.remember([_f(5.0, 0.0)], z_m=0.0, robot_xy=(3.5, 0.0))  # 1.5 m ahead
    m.remember([], z_m=0.0, robot_xy=(3.6, 0.0))
    assert m.vanished == []

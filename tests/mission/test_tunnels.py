"""The ``tunnels`` world family: tight galleries, pockets, doorways, pillars, loops."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import ndimage

from mission.campaign import MissionSpec
from mission.errors import WorldError
from mission.hardware.sim.generators import tunnels
from mission.hardware.sim.world import load_world, parse_world_spec
from perception.grid import FREE, write_map_server

ROBOT_RADIUS_M = 0.3
RES = 0.1


def _runs(free: np.ndarray) -> np.ndarray:
    """Lengths of the free runs along each row that are bounded by rock on both sides."""
    out = []
    for row in free:
        edges = np.flatnonzero(np.diff(np.concatenate([[0], row.astype(np.int8), [0]])))
        out.extend((edges[1::2] - edges[::2]).tolist())
    return np.asarray(out)


def test_deterministic_for_seed_and_width() -> None:
    a, b = tunnels(4), tunnels(4)
    assert np.array_equal(a.grid.data, b.grid.data) and a.start == b.start
    assert a.features == b.features
    assert not np.array_equal(a.grid.data, tunnels(5).grid.data)
    assert not np.array_equal(a.grid.data, tunnels(4, 1.2).grid.data)


@pytest.mark.parametrize(("seed", "width"), [(1, 1.0), (2, 0.9), (3, 1.2), (6, 1.1)])
def test_galleries_have_the_width_asked_and_all_is_drivable(seed: int, width: float) -> None:
    w = tunnels(seed, width)
    n = round(width / RES)
    free = w.free_mask()
    # Across a gallery, the free run is exactly `width`: it is the commonest run both ways.
    for runs in (_runs(free), _runs(free.T)):
        values, counts = np.unique(runs, return_counts=True)
        assert values[np.argmax(counts)] == n
    assert w.features["width_m"] == pytest.approx(n * RES)
    assert 30.0 <= max(w.grid.width_m, w.grid.height_m) <= 60.0
    # The start is free; everything carved is drivable for the 0.3 m robot, from the start.
    assert w.start_clearance_m() >= ROBOT_RADIUS_M + 0.1
    drivable = w.clearance_m() >= ROBOT_RADIUS_M
    labels, _ = ndimage.label(drivable)
    rc = w.grid.world_to_cell(np.array([[w.start.x, w.start.y]]))[0]
    reach = labels == labels[rc[0], rc[1]]
    assert reach.sum() >= 0.99 * drivable.sum()
    grown = ndimage.binary_dilation(reach, iterations=int(ROBOT_RADIUS_M / RES) + 1)
    assert (grown & free).sum() >= 0.99 * free.sum()


@pytest.mark.parametrize("seed", [1, 2, 3, 7])
def test_pockets_doorways_junctions_pillars_straights(seed: int) -> None:
    w = tunnels(seed, 1.0)
    f = w.features
    g = w.grid
    free = w.free_mask()

    def cells(box: list[float]) -> tuple[slice, slice]:
        x0, y0, x1, y1 = (round(v / RES) for v in box)
        return slice(y0, y1), slice(x0, x1)

    assert 6 <= len(f["pockets"]) <= 10
    for box in f["pockets"]:
        x0, y0, x1, y1 = box
        short, long_ = sorted((x1 - x0, y1 - y0))
        assert 0.8 - 1e-9 <= short <= 1.0 + 1e-9 and 1.0 - 1e-9 <= long_ <= 3.0 + 1e-9
        rows, cols = cells(box)
        assert free[rows, cols].all()
        # a dead end: rock on three sides (0.3 m), open on one short side only
        r0, r1, c0, c1 = rows.start, rows.stop, cols.start, cols.stop
        sides = {
            "south": free[r0 - 3 : r0, c0:c1],
            "north": free[r1 : r1 + 3, c0:c1],
            "west": free[r0:r1, c0 - 3 : c0],
            "east": free[r0:r1, c1 : c1 + 3],
        }
        open_sides = [k for k, v in sides.items() if v.any()]
        assert len(open_sides) == 1
        assert sides[open_sides[0]].all()  # it opens fully onto its gallery
    assert 2 <= len(f["doorways"]) <= 4
    for box in f["doorways"]:
        x0, y0, x1, y1 = box
        assert sorted((round((x1 - x0) / RES), round((y1 - y0) / RES))) == [2, 8]  # 0.2 x 0.8 m
        rows, cols = cells(box)
        assert free[rows, cols].all()
        # the wall either side of the opening narrows the gallery
        if x1 - x0 < y1 - y0:
            assert not free[rows.start - 1, cols].any() or not free[rows.stop, cols].any()
        else:
            assert not free[rows, cols.start - 1].any() or not free[rows, cols.stop].any()
    assert f["junctions"]["T"] >= 1 and f["junctions"]["X"] >= 1
    assert f["loops"] >= 1 and f["dead_ends"] >= 0
    assert 10.0 <= f["long_straight_m"] <= 13.0
    assert len(f["pillars"]) >= 1
    for box in f["pillars"]:
        rows, cols = cells(box)
        assert not free[rows, cols].any()
        # passages around a pillar are at least a gallery wide
        assert free[rows.start - 10 : rows.start, cols].all()
    assert g.resolution_m == RES


def test_world_spec_options_and_errors() -> None:
    assert parse_world_spec("tunnels") == ("tunnels", {})
    assert parse_world_spec("tunnels:width=0.9") == ("tunnels", {"width": 0.9})
    assert parse_world_spec("tunnels:width=1") == ("tunnels", {"width": 1.0})
    assert parse_world_spec("maps/my.yaml") is None
    w = load_world("tunnels:width=0.9", 3)
    assert w.name == "tunnels:width=0.9"
    assert np.array_equal(w.grid.data, tunnels(3, 0.9).grid.data)
    for bad, needle in [
        ("tunnels:depth=2", "unknown option 'depth'"),
        ("tunnels:width", "expected key=value"),
        ("tunnels:width=wide", "must be float"),
        ("tunnels:width=true", "must be float"),
        ("tunnels:", "no option"),
        ("tunnels:width=0.5", r"width must be in \[0.8, 2.5\]"),
        ("office:width=1.0", "unknown option 'width'"),
    ]:
        with pytest.raises(WorldError, match=needle):
            load_world(bad, 1)


def test_campaign_keys_keep_world_options_apart() -> None:
    keys = {MissionSpec("default", f"tunnels:width={w}", 1).key for w in ("0.9", "1.0", "1.2")}
    assert len(keys) == 3
    assert MissionSpec("trees/x.yaml", "maps/m.yaml", 2).key == "x__m__s2__none"


def test_map_server_copy_of_a_tight_world(tmp_path: Path) -> None:
    """The catacomb-like map of the issue as a map_server file: same walls, same start."""
    w = tunnels(2, 1.0)
    s = w.start
    yml, _ = write_map_server(w.grid, tmp_path / "tight.yaml", {"start": [s.x, s.y, s.theta]})
    m = load_world(str(yml), 0)
    assert np.array_equal(m.grid.data == FREE, w.free_mask())
    assert m.start == s and m.grid.origin_xy == w.grid.origin_xy


def test_a_slow_robot_keeps_after_a_receding_frontier(tmp_path: Path) -> None:
    """A robot at 0.2 m/s (0.6 rad/s) driving up a gallery after its frontier: the goal
    point recedes ahead of it, the straight-line distance never shrinks by the progress
    step, and the frontier was blacklisted 44.5 s in while the robot drove after it; with
    no other frontier the exploration ended "complete" after 16 m. Receding counts as
    progress now, on flat worlds too: the robot explores on to the budget's end."""
    from mission.runner import RunOptions, run_mission

    cfg = tmp_path / "slow.yaml"
    cfg.write_text("robot:\n  max_linear_mps: 0.2\n  max_angular_radps: 0.6\n")
    r = run_mission(
        RunOptions(
            world="tunnels", seed=7, tree="explore_only", explore_time_s=60.0,
            config_path=cfg, record_dir=tmp_path / "rec",
        )
    )  # fmt: skip
    statuses = [
        e
        for e in map(json.loads, (tmp_path / "rec" / "events.jsonl").open())
        if e.get("event") == "status" and e.get("node") == "Explore"
    ]
    ended = [e for e in statuses if e["status"] != "RUNNING" and e["status"] != "INVALID"]
    # the budget ends it (INVALID: pre-empted at 60 s), not a "complete" at 44.5 s
    assert not ended, ended
    # 60 s at 0.2 m/s is at most 12 m; the blacklisted run had stopped at 9 m
    assert r.distance_travelled_m is not None and r.distance_travelled_m > 10.0


@pytest.mark.slow
def test_a_rewind_round_a_bend_of_a_gallery_barely_wider_than_the_robot(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """0.8 m galleries, a 0.6 m robot, a false loop closure at 50 s: the map is broken, the
    robot rewinds. At a bend the outbound run turned in place at, the rewind turns back by
    whole 0.5 rad rotation waypoints and starts the next drive 0.5 rad off the path's
    tangent; pure pursuit's 0.5 m chord then cuts the bend into the contact margin, the
    safety layer holds the translation and the follower, aligned with its chord, asks for
    no turn. Without a nearer aim it stood there 4 s at a time: 3 back-offs and then
    failed 5.7 m from home (or got past at the first retry, as chance placed it). With
    the look-ahead halved while blocked it drives round: home, no incident."""
    from mission.runner import RunOptions, run_mission

    def run(tag: str) -> Any:
        return run_mission(
            RunOptions(
                world="tunnels:width=0.8", seed=11, explore_time_s=120.0,
                faults=["false-loop-closure@50:1.0"], record_dir=tmp_path / tag,
            )
        )  # fmt: skip

    r = run("tight")
    assert r.outcome == "home" and r.homing_mode == "rewind", r.reason
    assert r.final_distance_to_start_m is not None and r.final_distance_to_start_m <= 0.3
    assert r.collisions == 0
    assert r.rewind is not None and r.rewind["incidents"] == []
    monkeypatch.setattr("planning.rewind._TIGHTEN_LEVELS", 0)
    r0 = run("chord")
    assert r0.rewind is not None
    blocked = [i for i in r0.rewind["incidents"] if i["cause"] == "blocked"]
    assert blocked, "the bend no longer needs a nearer aim: the test is moot"

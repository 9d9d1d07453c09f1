"""Transient-point filter (perception.transients): people removed, walls kept."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.config import MappingConfig, TransientFilterConfig
from perception.geometry import poses_to_array
from perception.observation import LaserScan
from perception.transients import remove_transient_points, transient_mask
from tests.perception.synthetic_world import make_scan, raycast, ring_route, ring_world

#: a person-like blob (0.3 m square, x, y, side) near the outer wall of the bottom corridor
PERSON = (3.8, -1.65, 0.3)
#: present only while the robot passes (the first 20 s); no other-time scan confirms it
PRESENT_S = 20.0


def _box(x: float, y: float, w: float, h: float) -> np.ndarray:
    return np.array(
        [(x, y, x + w, y), (x + w, y, x + w, y + h), (x + w, y + h, x, y + h), (x, y + h, x, y)]
    )


def _hits(segs: np.ndarray, blob: np.ndarray, pose, angles) -> np.ndarray:
    """Beams whose return is on ``blob`` (closer than the walls ``segs``)."""
    r_wall = raycast(segs, pose, angles, 8.0)
    r = raycast(np.vstack([segs, blob]), pose, angles, 8.0)
    return np.isfinite(r) & (r < r_wall - 1e-6)


def _two_laps(rng: np.random.Generator):
    """Two laps of the ring (scans 0.2 m and 1 s apart; lap 2 ~140 s after lap 1) with a
    person and a 1.6 m crate (too long for a person) present for the first 20 s only."""
    walls = ring_world()
    person = _box(*PERSON, PERSON[2])
    crate = _box(0.0, -1.75, 1.6, 0.3)
    route = ring_route(0.2, laps=2.0)
    stamps = np.arange(len(route), dtype=np.float64)
    scans, on_person, on_crate = [], [], []
    for pose, t in zip(route, stamps, strict=True):
        here = t < PRESENT_S
        segs = np.vstack([walls, person, crate]) if here else walls
        s = make_scan(segs, pose, rng, beams=360, max_range=8.0, noise=0.01)
        scans.append(s)
        none = np.zeros(len(s.angles_rad), dtype=bool)
        on_person.append(
            _hits(np.vstack([walls, crate]), person, pose, s.angles_rad) if here else none
        )
        on_crate.append(
            _hits(np.vstack([walls, person]), crate, pose, s.angles_rad) if here else none
        )
    return poses_to_array(route), scans, stamps, on_person, on_crate


@pytest.fixture(scope="module")
def laps() -> tuple:
    return _two_laps(np.random.default_rng(3))


def _total(masks) -> int:
    return sum(int(m.sum()) for m in masks)


def test_person_removed_walls_kept(laps) -> None:
    P, scans, stamps, on_person, on_crate = laps
    clean, removed = remove_transient_points(P, scans, stamps, TransientFilterConfig())
    gone = [np.isnan(c.ranges_m) & ~np.isnan(s.ranges_m) for c, s in zip(clean, scans, strict=True)]
    assert _total(on_person) > 50  # the person is seen by many scans while present
    # every person point within range removed
    assert _total(g & p for g, p in zip(gone, on_person, strict=True)) == _total(on_person)
    # the crate (seen through later, but 1.6 m long) and every wall point are kept
    assert _total(on_crate) > 100
    assert _total(g & c for g, c in zip(gone, on_crate, strict=True)) == 0
    assert int(removed.sum()) == _total(on_person)
    # beam indexing kept; untouched scans are the same objects
    for c, s, n in zip(clean, scans, removed, strict=True):
        assert c.ranges_m.shape == s.ranges_m.shape
        assert np.array_equal(c.angles_rad, s.angles_rad)
        assert (c is s) == (n == 0)
        assert not c.valid_mask()[np.isnan(c.ranges_m)].any()


def test_no_evidence_no_removal(laps) -> None:
    """Evidence only from other times: the same scans with stamps all within 30 s keep all."""
    P, scans, _, _, _ = laps
    masks = transient_mask(P, scans, np.linspace(0.0, 20.0, len(scans)), TransientFilterConfig())
    assert not any(m.any() for m in masks)


def test_run_length_rule(laps) -> None:
    """With runs up to 3 m allowed, the briefly present 1.6 m crate goes too."""
    P, scans, stamps, _, on_crate = laps
    masks = transient_mask(P, scans, stamps, TransientFilterConfig(max_run_length_m=3.0))
    assert _total(m & c for m, c in zip(masks, on_crate, strict=True)) > 0.9 * _total(on_crate)


def test_edge_cases() -> None:
    a = np.linspace(-math.pi / 2, math.pi / 2, 5)
    s = LaserScan(a, np.full(5, np.nan), 0.05, 8.0)
    clean, removed = remove_transient_points(np.zeros((2, 3)), [s, s], np.array([0.0, 100.0]))
    assert removed.tolist() == [0, 0] and clean[0] is s
    with pytest.raises(ValueError, match="2 scans but 1 poses"):
        transient_mask(np.zeros((1, 3)), [s, s], np.zeros(2))
    assert MappingConfig().transients.enabled  # on by default for offline builds


def test_build_map_from_log_removes_the_person(tmp_path) -> None:
    """The pipeline: a CARMEN log of the two laps; the person is gone from the keyframe
    scans written to disk and from the map; the counts are in the result."""
    from perception.grid import read_map_server
    from perception.keyframes import KeyframeStore
    from perception.offline_slam import build_map_from_log

    rng = np.random.default_rng(5)
    walls = ring_world()
    person = _box(*PERSON, PERSON[2])
    route = ring_route(0.25, laps=2.0)
    angles = np.deg2rad(-90.0 + np.arange(180))
    lines = []
    for i, pose in enumerate(route):
        stamp = 100.0 + 1.0 * i
        segs = np.vstack([walls, person]) if i < PRESENT_S else walls
        r = raycast(segs, pose, angles, 20.0) + rng.normal(0, 0.01, 180)
        r = np.where(np.isfinite(r), r, 50.0)
        p = f"{pose.x:.4f} {pose.y:.4f} {pose.theta:.5f}"
        lines.append(
            f"FLASER 180 {' '.join(f'{v:.3f}' for v in r)} {p} {p} {stamp:.3f} h {stamp:.3f}"
        )
    log = tmp_path / "two_laps.clf"
    log.write_text("\n".join(lines) + "\n")
    res = build_map_from_log(log, tmp_path / "on")
    assert res.transient_points_removed > 20 and res.transient_scans_affected > 3
    kfs = list(KeyframeStore.open(tmp_path / "on"))
    px, py, ps = PERSON
    centre = np.array([px + ps / 2, py + ps / 2])

    def near_person(store) -> int:
        n = 0
        for k in store:
            pts = k.T_map_base.transform_points(k.scan.points())
            n += int((np.hypot(*(pts - centre).T) < 0.3).sum())
        return n

    assert near_person(kfs) == 0

    def occupied_at_person(directory) -> int:
        grid, _ = read_map_server(directory / "map.yaml")
        lo = grid.world_to_cell(np.array([[px, py]]))[0]
        hi = grid.world_to_cell(np.array([[px + ps, py + ps]]))[0]
        return int(grid.occupied()[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1].sum())

    assert occupied_at_person(tmp_path / "on") == 0
    off = build_map_from_log(
        log, tmp_path / "off", MappingConfig(use_octomap=False, transients={"enabled": False})
    )
    assert off.transient_points_removed == 0
    assert near_person(KeyframeStore.open(tmp_path / "off")) > 20

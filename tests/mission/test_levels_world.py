"""Worlds with height: the ``levels`` generator, its mesh, the robot's 6D pose, IMU,
odometry along the surface, the multi-level map file format."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mission.config import AriadneConfig, load_config
from mission.errors import WorldError
from mission.hardware.sim.levels_file import write_levels_world
from mission.hardware.sim.robot import SimRobot
from mission.hardware.sim.world import World, load_world
from tests.mission.test_sim import quiet, run


@pytest.fixture(scope="module")
def world() -> World:
    return load_world("levels", 1)


def cfg() -> AriadneConfig:
    return load_config(None, environ={})


def ramp_centre_x(world: World) -> float:
    x0, _, x1, _ = world.features["ramps"][0]["box"]
    return 0.5 * (x0 + x1)


def climb_plan(world: World) -> list[tuple[float, float, float]]:
    """East along the lower corridor to the ramp's axis, turn north, up the ramp."""
    dx = ramp_centre_x(world) - world.start.x
    return [(0.5, 0.0, dx / 0.5), (0.0, math.pi / 4, 2.0), (0.5, 0.0, 16.0)]


def test_generator_is_deterministic_with_two_levels_ramp_and_underpass(world: World) -> None:
    again = load_world("levels", 1)
    t, t2 = world.terrain, again.terrain
    assert t is not None and t2 is not None and len(t.levels) == 2
    for a, b in zip(t.levels, t2.levels, strict=True):
        assert np.array_equal(a.free, b.free) and np.array_equal(a.floor_m, b.floor_m)
    assert not np.array_equal(load_world("levels", 2).terrain.levels[0].free, t.levels[0].free)
    lower, upper = t.levels
    assert np.median(lower.floor_m[lower.free]) == pytest.approx(0.0, abs=0.05)
    assert np.median(upper.floor_m[upper.free]) == pytest.approx(1.3, abs=0.05)
    # the ramp: cells of both levels, rising at the configured incline
    shared = lower.free & upper.free & (np.abs(lower.floor_m - upper.floor_m) < 0.01)
    slope = t.slope_deg(0)[shared]
    assert shared.sum() > 200 and np.median(slope) == pytest.approx(15.0, abs=0.3)
    steep = load_world("levels:incline=25", 1).terrain
    s0, s1 = steep.levels
    both = s0.free & s1.free & (np.abs(s0.floor_m - s1.floor_m) < 0.01)
    assert np.median(steep.slope_deg(0)[both]) == pytest.approx(25.0, abs=0.3)
    # the underpasses: lower cells under the upper loop's two galleries, 1.0 m headroom
    # (the robot is 0.5 m high), inside the boxes the generator reports
    under = t.under_other_level(0)
    assert under.sum() > 20 and not (under & shared).any()
    assert np.allclose(lower.headroom_m[under], 1.0, atol=1e-6)
    low = lower.free & (lower.headroom_m < 1.5)
    assert np.allclose(lower.headroom_m[low], 1.0, atol=1e-6)
    boxes = world.features["underpasses"]
    assert len(boxes) == 2
    rr, cc = np.nonzero(under)
    ux, uy = (cc + 0.5) * t.resolution_m, (rr + 0.5) * t.resolution_m
    inside = np.zeros(len(ux), dtype=bool)
    for b in boxes:
        x0, y0, x1, y1 = b["box"]
        inside |= (ux > x0) & (ux < x1) & (uy > y0) & (uy < y1)
    assert inside.all()
    # uneven floors, within the roughness
    flat = lower.free & ~shared
    assert 0.005 < np.ptp(lower.floor_m[flat]) <= 2 * 0.03 + 1e-9


def test_mesh_has_the_slab_over_the_underpass(world: World) -> None:
    import open3d as o3d

    x0, y0, x1, y1 = world.features["underpasses"][0]["box"]
    t = world.terrain
    lower = t.levels[0]
    # a point in the underpass where both the lower corridor and the gallery above are
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    f0 = t.floor_at(0, cx, cy)
    rays = np.array(
        [
            [cx, cy, f0 + 0.3, 0, 0, 1],  # up: the slab's underside, 1.0 m above the floor
            [cx, cy, 2.5, 0, 0, -1],  # down from above: the gallery's floor at 1.3 m
            [cx, y0 - 1.0, f0 + 0.3, 0, 1, 0],  # along the lower corridor at 0.3 m: under it
        ],
        dtype=np.float32,
    )
    hit = world.raycasting_scene().cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    assert hit[0] == pytest.approx(1.0 - 0.3, abs=0.03)
    assert 2.5 - hit[1] == pytest.approx(t.floor_at(1, cx, cy), abs=0.01)
    assert t.floor_at(1, cx, cy) == pytest.approx(1.3, abs=0.05)
    assert hit[2] > (y1 - y0) + 1.0  # passes under the gallery
    assert lower.free[t.cell(cx, cy)]


def test_robot_climbs_the_ramp_in_6d_with_imu_and_odometry_along_the_surface(
    world: World,
) -> None:
    robot = SimRobot(quiet(cfg()), world)
    assert robot.level == 0 and robot.ground_truth3().z == pytest.approx(0.0, abs=1e-9)
    obs = run(robot, climb_plan(world))
    assert robot.collisions == 0
    assert robot.level == 1  # it left the ramp onto the upper level
    gt = robot.ground_truth3()
    assert gt.z == pytest.approx(1.3, abs=0.06)
    # on the ramp the pitch is the incline (nose up: negative) and the roll small
    pitches = np.array([o.imu.pitch_rad for o in obs])
    assert np.min(pitches) == pytest.approx(-math.radians(15.0), abs=math.radians(0.8))
    last = obs[-1]
    assert last.odom_z_m is not None and last.imu is not None
    # odometry measures along the floor and projects with the IMU pitch: the height and the
    # planar distance stay close to the truth (a planar odometry would over-report the
    # 5 m ramp by 17 cm and know no height)
    assert last.odom_z_m == pytest.approx(gt.z, abs=0.05)
    assert last.T_odom_base.distance_to(robot.ground_truth()) < 0.05
    ramp_len = 1.3 / math.tan(math.radians(15.0))
    assert ramp_len * (1 / math.cos(math.radians(15.0)) - 1) > 0.15


def test_imu_reads_truth_plus_bias_and_noise(world: World) -> None:
    c = cfg()
    robot = SimRobot(c, world)
    readings = [robot.imu_reading() for _ in range(2000)]
    _, roll, pitch = robot._att
    e = np.array([[o.roll_rad - roll, o.pitch_rad - pitch] for o in readings])
    imu = c.sensors.imu
    assert np.allclose(e.std(axis=0), imu.noise_sigma_rad, rtol=0.1)
    assert np.allclose(e.mean(axis=0), robot._imu_bias, atol=4 * imu.noise_sigma_rad / 40)
    assert np.all(np.abs(robot._imu_bias) < 5 * imu.bias_sigma_rad)


def test_flat_worlds_have_planar_odometry_and_no_imu() -> None:
    robot = SimRobot(cfg(), load_world("office", 1))
    obs = robot.read()
    assert obs.odom_z_m is None and obs.imu is None and robot.terrain is None
    assert robot.ground_truth3().z == 0.0 and robot.level == 0


def test_terrain_state_resumes_exactly(world: World) -> None:
    c = cfg()
    a = SimRobot(c, world)
    plan = climb_plan(world)
    run(a, plan[:2])
    state = a.get_state()
    b = SimRobot(c, world)
    b.set_state(state)
    run(a, plan[2:])
    run(b, plan[2:])
    assert a.true_pose3_world() == b.true_pose3_world() and a.level == b.level == 1
    assert a.read().odom_z_m == b.read().odom_z_m


def test_levels_map_file_round_trip(world: World, tmp_path: Path) -> None:
    yp = write_levels_world(world, tmp_path)
    back = load_world(yp)
    assert back.terrain is not None and back.start == world.start
    for a, b in zip(world.terrain.levels, back.terrain.levels, strict=True):
        assert np.array_equal(a.free, b.free)
        assert np.max(np.abs(np.where(a.free, a.floor_m - b.floor_m, 0.0))) < 1e-4
        assert np.max(np.abs(np.where(a.free, a.headroom_m - b.headroom_m, 0.0))) < 1e-4


def _pgm(path: Path, img: np.ndarray) -> None:
    h, w = img.shape
    path.write_bytes(f"P5\n{w} {h}\n255\n".encode() + img.astype(np.uint8).tobytes())


def test_hand_written_levels_file_with_a_ramp(tmp_path: Path) -> None:
    # a 6 x 3 m hall on level 0, a 2 m ramp up to a 1 m high deck (level 1) at its east end
    free = np.zeros((30, 60), dtype=np.uint8)
    free[1:-1, 1:-1] = 254
    deck = np.zeros_like(free)
    deck[1:-1, 40:-1] = 254
    _pgm(tmp_path / "lower.pgm", free[:, :] * (np.arange(60) < 40)[None, :])
    _pgm(tmp_path / "upper.pgm", deck)
    (tmp_path / "w.yaml").write_text(
        "resolution: 0.1\norigin: [0.0, 0.0, 0.0]\nstart: [1.0, 1.5, 0.0]\n"
        "levels:\n"
        "  - {name: hall, image: lower.pgm, floor_m: 0.0, headroom_m: 2.0}\n"
        "  - {name: deck, image: upper.pgm, floor_m: 1.0, headroom_m: 1.5}\n"
        "ramps:\n"
        "  - {box: [2.0, 0.1, 4.0, 2.9], levels: [0, 1], from_m: 0.0, to_m: 1.0,"
        " rises_towards: +x}\n"
    )
    w = load_world(tmp_path / "w.yaml")
    t = w.terrain
    assert t.floor_at(0, 3.0, 1.5) == pytest.approx(0.5, abs=0.03)
    assert t.floor_at(1, 5.0, 1.5) == pytest.approx(1.0, abs=1e-6)
    robot = SimRobot(quiet(cfg()), w)
    run(robot, [(0.5, 0.0, 9.0)])
    assert robot.level == 1 and robot.collisions == 0
    assert robot.ground_truth3().z == pytest.approx(1.0, abs=0.02)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("resolution: 0.1\nlevels: []\n", "levels must be a non-empty list"),
        ("resolution: 0.1\nlevels:\n  - {image: a.pgm, floor_m: 0, headroom_m: 2, colour: 1}\n",
         "unknown key 'colour'"),
        ("resolution: 0.1\nlevels:\n  - {image: missing.pgm, floor_m: 0, headroom_m: 2}\n",
         "not found"),
        ("resolution: 0.1\nlevels:\n  - {image: a.pgm, floor_m: x, headroom_m: 2}\n",
         "levels[0].floor_m must be a number"),
        ("resolution: 0.1\nlevels:\n  - {image: a.pgm, floor_m: 0, headroom_m: 0}\n",
         "headroom_m must be positive"),
        ("resolution: 0.1\nstart: [0.05, 0.05, 0]\nlevels:\n  - {image: a.pgm, floor_m: 0,"
         " headroom_m: 2}\n", "not in free space of level 0"),
        ("resolution: 0.1\nramps: [{box: [0, 0, 1, 1], levels: [3], from_m: 0, to_m: 1}]\n"
         "levels:\n  - {image: a.pgm, floor_m: 0, headroom_m: 2}\n", "no level 3"),
    ],
)  # fmt: skip
def test_bad_levels_files_are_one_line_errors(tmp_path: Path, text: str, needle: str) -> None:
    img = np.zeros((10, 10), dtype=np.uint8)
    img[2:-2, 2:-2] = 254
    _pgm(tmp_path / "a.pgm", img)
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(WorldError) as exc:
        load_world(tmp_path / "bad.yaml")
    msg = str(exc.value)
    assert needle in msg and "bad.yaml" in msg and "\n" not in msg


def test_world_show_and_save_levels(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from mission.cli import main

    assert main(["world", "show", "levels", "--out", str(tmp_path / "l.png")]) == 0
    out = capsys.readouterr().out
    assert "level 0 (lower)" in out and "level 1 (upper)" in out
    assert (tmp_path / "l.png").stat().st_size > 10_000
    assert main(["world", "save", "levels", "--seed", "2", "--out", str(tmp_path / "s")]) == 0
    path = capsys.readouterr().out.strip()
    assert load_world(path).terrain is not None


def test_the_levels_world_declares_its_exploration_budget(tmp_path: Path) -> None:
    # two floors do not fit the default 300 s: the generator's budget applies unless the
    # configuration or --explore-time sets one
    from mission.runner import RunOptions, effective_config

    def budget(world: str, **kw: object) -> float:
        return effective_config(RunOptions(world=world, seed=1, **kw)).executive.explore_time_s  # type: ignore[arg-type]

    assert budget("levels") == 750.0 and budget("levels:incline=12") == 750.0
    assert budget("levels", explore_time_s=60.0) == 60.0
    cfg = tmp_path / "c.yaml"
    cfg.write_text("executive:\n  explore_time_s: 300\n")
    assert budget("levels", config_path=cfg) == 300.0
    assert budget("office") == 300.0  # one floor: the configuration's default


def test_a_saved_world_keeps_its_exploration_budget(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """`world save` writes the generator's budget into the file, so the file explores as
    long as the generated world; a hand-written file may declare one (flat or with levels),
    a bad one is a one-line error naming the file."""
    import yaml

    from mission.cli import main
    from mission.errors import WorldError
    from mission.hardware.sim.world import world_explore_time_s
    from mission.runner import RunOptions, effective_config

    assert main(["world", "save", "levels", "--out", str(tmp_path / "s")]) == 0
    saved = Path(capsys.readouterr().out.strip())
    assert yaml.safe_load(saved.read_text())["explore_time_s"] == 750.0
    cfg = effective_config(RunOptions(world=str(saved), seed=1))
    assert cfg.executive.explore_time_s == 750.0
    assert load_world(saved).terrain is not None  # the key is part of the format
    assert main(["world", "save", "office", "--out", str(tmp_path / "o")]) == 0
    flat = Path(capsys.readouterr().out.strip())
    assert "explore_time_s" not in yaml.safe_load(flat.read_text())  # declares none
    assert world_explore_time_s(str(flat)) is None
    flat.write_text(flat.read_text() + "explore_time_s: 420\n")
    assert world_explore_time_s(str(flat)) == 420.0
    assert load_world(flat).grid.data.size > 0
    flat.write_text(flat.read_text().replace("explore_time_s: 420", "explore_time_s: -5"))
    with pytest.raises(WorldError) as exc:
        world_explore_time_s(str(flat))
    msg = str(exc.value)
    assert flat.name in msg and "explore_time_s" in msg and "\n" not in msg

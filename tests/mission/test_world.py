"""World generators, map_server worlds and the extruded mesh."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from mission.errors import WorldError
from mission.hardware.sim.world import WORLD_GENERATORS, load_world, wall_boxes
from perception.grid import FREE, OCCUPIED, GridMap, write_map_server

ROBOT_RADIUS_M = 0.3


@pytest.mark.parametrize("name", ["office", "catacomb", "cave"])
def test_generator_deterministic_sized_and_drivable(name: str) -> None:
    a = load_world(name, 7)
    b = load_world(name, 7)
    c = load_world(name, 8)
    assert np.array_equal(a.grid.data, b.grid.data) and a.start == b.start
    assert not np.array_equal(a.grid.data, c.grid.data)
    assert 30.0 <= max(a.grid.width_m, a.grid.height_m) <= 60.0
    # The start is free with room for the robot.
    assert a.start_clearance_m() >= ROBOT_RADIUS_M + 0.3
    # Everything carved is reachable from the start for a 0.3 m robot, bar niche tips.
    clear = a.clearance_m()
    drivable = clear >= ROBOT_RADIUS_M
    labels, _ = ndimage.label(drivable)
    rc = a.grid.world_to_cell(np.array([[a.start.x, a.start.y]]))[0]
    reach = labels == labels[rc[0], rc[1]]
    assert reach.sum() >= 0.97 * drivable.sum()
    # Free cells within the robot radius of a reachable centre cover most of the free space.
    grown = ndimage.binary_dilation(reach, iterations=int(ROBOT_RADIUS_M / a.grid.resolution_m) + 1)
    assert (grown & a.free_mask()).sum() >= 0.95 * a.free_mask().sum()


def test_office_start_faces_a_corridor() -> None:
    w = load_world("office", 1)
    # 8 m straight ahead (+x) stays 0.3 m clear of walls, then 8 m to the north is clear too.
    xs = w.start.x + np.linspace(0, 8.0, 81)
    ahead = w.grid.world_to_cell(np.column_stack([xs, np.full_like(xs, w.start.y)]))
    assert (w.clearance_m()[ahead[:, 0], ahead[:, 1]] >= ROBOT_RADIUS_M + 0.3).all()
    ys = w.start.y + np.linspace(0, 8.0, 81)
    north = w.grid.world_to_cell(np.column_stack([np.full_like(ys, xs[-1] + 0.3), ys]))
    assert (w.clearance_m()[north[:, 0], north[:, 1]] >= ROBOT_RADIUS_M + 0.3).all()


def test_wall_boxes_cover_visible_walls() -> None:
    walls = np.ones((6, 7), dtype=bool)
    walls[2:4, 2:5] = False
    boxes = wall_boxes(walls)
    cover = np.zeros_like(walls)
    for r0, c0, r1, c1 in boxes:
        cover[r0:r1, c0:c1] = True
    assert not (cover & ~walls).any()
    assert cover[1:5, 1:6][walls[1:5, 1:6]].all()  # every wall cell touching free space
    assert len(boxes) == 4  # top run, left and right columns (rows merged), bottom run


def test_mesh_ray_cast_hits_wall_at_known_range() -> None:
    import open3d as o3d

    data = np.full((40, 60), OCCUPIED, dtype=np.int8)
    data[1:39, 1:59] = FREE  # free interior [0.1, 5.9] x [0.1, 3.9] at 0.1 m cells
    from mission.hardware.sim.world import World
    from perception.geometry import Pose2

    w = World("box", GridMap(data, 0.1, (0.0, 0.0)), 2.0, Pose2(1.0, 2.0, 0.0))
    rays = o3d.core.Tensor(
        np.array([[1.0, 2.0, 0.5, 1, 0, 0], [1.0, 2.0, 0.5, 0, 0, -1]], dtype=np.float32)
    )
    t = w.raycasting_scene().cast_rays(rays)["t_hit"].numpy()
    assert t[0] == pytest.approx(4.9, abs=1e-4)  # wall face at x = 5.9
    assert t[1] == pytest.approx(0.5, abs=1e-4)  # floor


def test_map_server_world(tmp_path: Path) -> None:
    data = np.full((30, 50), OCCUPIED, dtype=np.int8)
    data[2:28, 2:48] = FREE
    data[0, :] = -1
    y, _ = write_map_server(
        GridMap(data, 0.1, (-1.0, -1.5)),
        tmp_path / "m.yaml",
        {"wall_height_m": 1.5, "start": [0.5, 0.0, 0.3]},
    )
    w = load_world(str(y), 0)
    assert w.wall_height_m == 1.5
    assert w.start.x == 0.5 and w.start.theta == pytest.approx(0.3)
    assert set(np.unique(w.grid.data).tolist()) == {FREE, OCCUPIED}  # unknown -> wall
    assert w.mesh().triangle.indices.shape[0] > 12


@pytest.mark.parametrize(
    ("yaml_text", "needle"),
    [
        ("image: m.pgm\norigin: [0, 0, 0]\n", "resolution"),
        ("image: m.pgm\nresolution: -0.1\n", "resolution"),
        ("image: missing.pgm\nresolution: 0.1\n", "missing.pgm"),
        ("image: bad.pgm\nresolution: 0.1\n", "bad.pgm"),
        ("image: m.pgm\nresolution: 0.1\nstart: [1, 2]\n", "start"),
        ("image: m.pgm\nresolution: 0.1\nstart: [-50, 0, 0]\n", "start"),
        ("image: m.pgm\nresolution: 0.1\nwall_height_m: -1\n", "wall_height_m"),
    ],
)
def test_bad_map_server_world(tmp_path: Path, yaml_text: str, needle: str) -> None:
    data = np.full((10, 10), OCCUPIED, dtype=np.int8)
    data[2:8, 2:8] = FREE
    write_map_server(GridMap(data, 0.1), tmp_path / "m.yaml")
    (tmp_path / "bad.pgm").write_bytes(b"P5\n10 10\n255\n" + b"\x00" * 7)
    f = tmp_path / "w.yaml"
    f.write_text(yaml_text)
    with pytest.raises(WorldError, match=needle):
        load_world(str(f), 0)


def test_unknown_world_name() -> None:
    assert set(WORLD_GENERATORS) == {"office", "catacomb", "cave", "tunnels", "levels"}
    with pytest.raises(WorldError, match="unknown world 'moon'"):
        load_world("moon", 1)


def test_png_map_server_world(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    img = np.zeros((20, 30), dtype=np.uint8)  # black = occupied
    img[2:18, 2:28] = 254  # free (row 0 of the image is the top, highest y)
    mpimg.imsave(tmp_path / "m.png", img, cmap="gray", vmin=0, vmax=255)
    (tmp_path / "m.yaml").write_text(
        "image: m.png\nresolution: 0.2\norigin: [0, 0, 0]\noccupied_thresh: 0.65\n"
        "wall_height_m: 2.5\nstart: [3.0, 2.0, 0.0]\n"
    )
    w = load_world(str(tmp_path / "m.yaml"), 0)
    assert w.grid.shape == (20, 30) and w.grid.resolution_m == 0.2
    assert w.free_mask().sum() == 16 * 26
    assert w.start_clearance_m() > 1.0


def test_free_space_to_the_image_edge_ends_in_a_visible_wall(tmp_path: Path) -> None:
    """A map cropped tight (free cells on the image's edge, as in many map_server maps)
    gets a wall one cell beyond the edge that the sensors see; the clearance was already
    treating the edge as wall, so before this the robot met a wall no sensor showed."""
    data = np.full((30, 50), FREE, dtype=np.int8)  # 5.0 x 3.0 m at 0.1 m, free to the edge
    data[10:20, 20:30] = OCCUPIED  # a pillar
    y, _ = write_map_server(GridMap(data, 0.1, (-1.0, -0.5)), tmp_path / "m.yaml", {})
    w = load_world(str(y), 0)
    assert w.grid.shape == (32, 52)
    assert w.grid.origin_xy == pytest.approx((-1.1, -0.6))
    assert w.free_mask().sum() == (data == FREE).sum()  # the same free cells, same places
    probe = np.array([[-0.95, -0.45], [3.95, 2.45], [1.5, 1.0]])  # corners, the pillar
    rc = w.grid.world_to_cell(probe)
    assert w.grid.data[rc[:, 0], rc[:, 1]].tolist() == [FREE, FREE, OCCUPIED]
    # rays from (0, 1) towards -x, +y and -y meet the walls at the old image's edges
    import open3d as o3d

    rays = np.array(
        [[0.0, 1.0, 0.5, -1, 0, 0], [0.0, 1.0, 0.5, 0, 1, 0], [0.0, 1.0, 0.5, 0, -1, 0]],
        dtype=np.float32,
    )
    t = w.raycasting_scene().cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    assert t == pytest.approx([1.0, 1.5, 1.5], abs=1e-4)
    # a map whose edge is already wall is loaded as drawn
    data[[0, -1], :] = OCCUPIED
    data[:, [0, -1]] = OCCUPIED
    y, _ = write_map_server(GridMap(data, 0.1, (-1.0, -0.5)), tmp_path / "walled.yaml", {})
    assert load_world(str(y), 0).grid.shape == (30, 50)


def test_levels_file_free_to_the_edge_ends_in_rock(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    img = np.full((20, 30), 254, dtype=np.uint8)  # all free, 3.0 x 2.0 m at 0.1 m
    mpimg.imsave(tmp_path / "lower.png", img, cmap="gray", vmin=0, vmax=255)
    (tmp_path / "w.yaml").write_text(
        "resolution: 0.1\norigin: [0, 0, 0]\nstart: [1.5, 1.0, 0.0]\n"
        "levels:\n  - image: lower.png\n    floor_m: 0.0\n    headroom_m: 2.0\n"
    )
    w = load_world(str(tmp_path / "w.yaml"), 0)
    assert w.grid.shape == (22, 32) and w.grid.origin_xy == pytest.approx((-0.1, -0.1))
    assert w.free_mask().sum() == 20 * 30
    assert w.start_clearance_m() == pytest.approx(1.0, abs=0.06)  # the edge, 1.0 m away
    import open3d as o3d

    ray = np.array([[1.5, 1.0, 0.5, 1, 0, 0]], dtype=np.float32)
    t = w.raycasting_scene().cast_rays(o3d.core.Tensor(ray))["t_hit"].numpy()
    assert t[0] == pytest.approx(1.5, abs=0.06)

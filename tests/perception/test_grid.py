"""GridMap coordinates and map_server round trips, including the shared TurtleBot map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from perception.errors import DataError
from perception.grid import FREE, OCCUPIED, UNKNOWN, GridMap, read_map_server, write_map_server


def test_round_trip(tmp_path: Path) -> None:
    data = np.full((4, 6), UNKNOWN, dtype=np.int8)
    data[0, :] = OCCUPIED
    data[1:3, 1:5] = FREE
    g = GridMap(data, 0.05, (-1.0, 2.0))
    y, _ = write_map_server(g, tmp_path / "m.yaml", {"start": [0.0, 0.0, 0.0]})
    g2, meta = read_map_server(y)
    assert np.array_equal(g2.data, g.data)
    assert g2.resolution_m == pytest.approx(0.05)
    assert g2.origin_xy == (-1.0, 2.0)
    assert meta["start"] == [0.0, 0.0, 0.0]


def test_cell_conventions() -> None:
    g = GridMap(np.zeros((10, 20), dtype=np.int8), 0.5, (1.0, -2.0))
    rc = g.world_to_cell(np.array([[1.1, -1.9], [10.9, 2.9]]))
    assert rc.tolist() == [[0, 0], [9, 19]]
    assert np.allclose(g.cell_to_world(rc), [[1.25, -1.75], [10.75, 2.75]])


def test_shared_turtlebot_map(data_dir: Path) -> None:
    g, _meta = read_map_server(data_dir / "ros2" / "mac_1st_floor_final.yaml")
    assert g.data.shape[0] > 50 and g.data.shape[1] > 50
    assert g.occupied().sum() > 100 and g.free().sum() > 1000


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("image: m.pgm\n", "missing required key 'resolution'"),
        ("image: m.pgm\nresolution: -0.05\n", "resolution must be positive"),
        ("image: missing.pgm\nresolution: 0.05\n", "map image not found"),
        ("resolution: [\n", "invalid YAML"),
    ],
)
def test_bad_map_yaml(tmp_path: Path, yaml_text: str, message: str) -> None:
    (tmp_path / "m.pgm").write_bytes(b"P5\n2 2\n255\n\x00\x00\xfe\xfe")
    y = tmp_path / "m.yaml"
    y.write_text(yaml_text)
    with pytest.raises(DataError, match=message):
        read_map_server(y)


def test_corrupt_pgm(tmp_path: Path) -> None:
    (tmp_path / "m.pgm").write_bytes(b"P5\n200 200\n255\n\x00\x00")
    y = tmp_path / "m.yaml"
    y.write_text("image: m.pgm\nresolution: 0.05\n")
    with pytest.raises(DataError, match="truncated PGM"):
        read_map_server(y)

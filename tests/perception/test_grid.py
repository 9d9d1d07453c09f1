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
        ("image: m.pgm\nresolution: 0.05\nmode: fancy\n", "mode must be trinary, scale or raw"),
        (
            "image: m.pgm\nresolution: 0.05\noccupied_thresh: high\n",
            "occupied_thresh must be a number",
        ),
        ("image: m.pgm\nresolution: 0.05\nfree_thresh: 0.7\n", "free_thresh < occupied_thresh"),
        ("image: m.pgm\nresolution: 0.05\nnegate: 2\n", "negate must be 0 or 1"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, .nan, 0]\n", "origin must be finite"),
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


def _pgm(path: Path, pixels: list[int]) -> None:
    path.write_bytes(b"P5\n%d 1\n255\n" % len(pixels) + bytes(pixels))


def test_map_server_modes(tmp_path: Path) -> None:
    # one row of pixels: black, dark grey, mid grey, light grey, white (map_server p = 1 - v/255)
    _pgm(tmp_path / "m.pgm", [0, 40, 128, 230, 254])
    y = tmp_path / "m.yaml"
    y.write_text("image: m.pgm\nresolution: 0.05\n")  # trinary, thresholds 0.65 / 0.196
    assert read_map_server(y)[0].data[0].tolist() == [OCCUPIED, OCCUPIED, UNKNOWN, FREE, FREE]
    y.write_text("image: m.pgm\nresolution: 0.05\nnegate: 1\n")
    assert read_map_server(y)[0].data[0].tolist() == [FREE, FREE, UNKNOWN, OCCUPIED, OCCUPIED]
    # scale: between the thresholds a graded occupancy, p(128) = 0.498 -> 99 * 0.302 / 0.454
    y.write_text("image: m.pgm\nresolution: 0.05\nmode: scale\n")
    assert read_map_server(y)[0].data[0].tolist() == [OCCUPIED, OCCUPIED, 66, FREE, FREE]
    # raw: the pixel is the occupancy percent; above 100 unknown (a "0" pixel is free here)
    _pgm(tmp_path / "r.pgm", [0, 50, 100, 101, 255])
    y.write_text("image: r.pgm\nresolution: 0.05\nmode: raw\n")
    assert read_map_server(y)[0].data[0].tolist() == [0, 50, 100, UNKNOWN, UNKNOWN]


def test_scale_mode_transparent_pixels_are_unknown(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    rgba = np.zeros((1, 3, 4))
    rgba[0, :, :3] = [[0.0] * 3, [1.0] * 3, [1.0] * 3]
    rgba[0, :, 3] = [1.0, 1.0, 0.0]  # the last pixel transparent
    mpimg.imsave(tmp_path / "m.png", rgba)
    y = tmp_path / "m.yaml"
    y.write_text("image: m.png\nresolution: 0.05\nmode: scale\n")
    assert read_map_server(y)[0].data[0].tolist() == [OCCUPIED, FREE, UNKNOWN]
    y.write_text("image: m.png\nresolution: 0.05\n")  # trinary ignores alpha, as map_server
    assert read_map_server(y)[0].data[0].tolist() == [OCCUPIED, FREE, FREE]


def test_origin_yaw_is_reported(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    _pgm(tmp_path / "m.pgm", [0, 254])
    y = tmp_path / "m.yaml"
    y.write_text("image: m.pgm\nresolution: 0.05\norigin: [1.5, -2.0, 0.3]\n")
    with caplog.at_level("WARNING", logger="perception.grid"):
        g, _ = read_map_server(y)
    assert g.origin_xy == (1.5, -2.0)
    assert "origin yaw 0.3 rad is not applied" in caplog.text

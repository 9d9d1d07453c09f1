"""A 2D grid map in the map frame and ROS map_server PGM + YAML input/output.

Cell convention (as ROS ``nav_msgs/OccupancyGrid``): ``data[row, col]`` with row 0 at the
*lowest* y; cell (row, col) covers ``[ox + col*res, ox + (col+1)*res) x [oy + row*res, ...)``
where ``(ox, oy)`` is ``origin``. Values: -1 unknown, 0 free, 100 occupied (0..100 allowed
for probabilities). The PGM image has row 0 at the *top*, so rows flip on input/output.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from perception.errors import DataError

log = logging.getLogger(__name__)

UNKNOWN = -1
FREE = 0
OCCUPIED = 100


@dataclass(slots=True)
class GridMap:
    """Occupancy values on a regular grid.

    :param data: (H, W) int8, -1 unknown / 0 free / 100 occupied (intermediate = probability %).
    :param resolution_m: cell side, metres.
    :param origin_xy: world (map-frame) coordinates of the lower-left corner of cell (0, 0), m.
    """

    data: NDArray[np.int8]
    resolution_m: float
    origin_xy: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.data.ndim != 2:
            raise DataError(f"grid data must be 2-D, got shape {self.data.shape}")
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise DataError(f"grid resolution must be positive, got {self.resolution_m}")
        self.data = np.asarray(self.data, dtype=np.int8)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.data.shape[0]), int(self.data.shape[1]))

    @property
    def width_m(self) -> float:
        return float(self.data.shape[1] * self.resolution_m)

    @property
    def height_m(self) -> float:
        return float(self.data.shape[0] * self.resolution_m)

    def occupied(self, threshold: int = 50) -> NDArray[np.bool_]:
        """Boolean (H, W) mask of cells at or above ``threshold`` percent."""
        return self.data >= threshold

    def free(self, threshold: int = 50) -> NDArray[np.bool_]:
        return (self.data >= 0) & (self.data < threshold)

    def unknown(self) -> NDArray[np.bool_]:
        return self.data < 0

    def world_to_cell(self, xy: NDArray[np.float64]) -> NDArray[np.int64]:
        """(N, 2) world points -> (N, 2) integer ``(row, col)``; may lie outside the grid."""
        p = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        col = np.floor((p[:, 0] - self.origin_xy[0]) / self.resolution_m).astype(np.int64)
        row = np.floor((p[:, 1] - self.origin_xy[1]) / self.resolution_m).astype(np.int64)
        return np.column_stack([row, col])

    def cell_to_world(self, rc: NDArray[np.int64]) -> NDArray[np.float64]:
        """(N, 2) ``(row, col)`` -> (N, 2) world coordinates of the cell centres."""
        c = np.atleast_2d(np.asarray(rc))
        x = self.origin_xy[0] + (c[:, 1] + 0.5) * self.resolution_m
        y = self.origin_xy[1] + (c[:, 0] + 0.5) * self.resolution_m
        return np.column_stack([x, y])

    def in_bounds(self, rc: NDArray[np.int64]) -> NDArray[np.bool_]:
        c = np.atleast_2d(rc)
        h, w = self.data.shape
        return np.asarray((c[:, 0] >= 0) & (c[:, 0] < h) & (c[:, 1] >= 0) & (c[:, 1] < w))


def read_map_server(yaml_path: str | Path) -> tuple[GridMap, dict[str, Any]]:
    """Read a ROS map_server map (YAML + PGM/PNG image).

    Follows map_server's modes. ``trinary`` (default): ``p = (255 - v) / 255`` (or
    ``v / 255`` when ``negate: 1``); ``p > occupied_thresh`` is occupied, ``p < free_thresh``
    is free, the rest unknown. ``scale``: the same, with the rest a graded occupancy 1..99
    and transparent pixels unknown. ``raw``: the pixel value is the occupancy percent, above
    100 unknown. An origin yaw is reported and not applied (the grid is axis-aligned).
    Returns the grid and the YAML mapping (extra keys such as ``start`` or ``wall_height_m``
    are the caller's).

    :raises DataError: missing/corrupt files, missing or invalid ``resolution``/``image``.
    """
    yp = Path(yaml_path)
    try:
        meta = yaml.safe_load(yp.read_text())
    except OSError as exc:
        raise DataError(f"{yp}: cannot read map YAML: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{yp}:{mark.line + 1}" if mark else str(yp)
        raise DataError(f"{where}: invalid YAML: {getattr(exc, 'problem', exc)}") from None
    if not isinstance(meta, dict):
        raise DataError(f"{yp}: a map YAML must be a mapping")
    for key in ("image", "resolution"):
        if key not in meta:
            raise DataError(f"{yp}: missing required key '{key}'")
    try:
        res = float(meta["resolution"])
    except (TypeError, ValueError):
        raise DataError(f"{yp}: resolution must be a number, got {meta['resolution']!r}") from None
    if not (math.isfinite(res) and res > 0):
        raise DataError(f"{yp}: resolution must be positive, got {res}")
    origin = meta.get("origin", [0.0, 0.0, 0.0])
    if not (isinstance(origin, list) and len(origin) >= 2):
        raise DataError(f"{yp}: origin must be [x, y, yaw], got {origin!r}")
    ox, oy = (_number(yp, "origin", v) for v in origin[:2])
    yaw = _number(yp, "origin", origin[2]) if len(origin) >= 3 else 0.0
    if abs(yaw) > 1e-9:
        # GridMap is axis-aligned; map_server's own costmaps ignore the yaw too
        log.warning("%s: origin yaw %g rad is not applied (the map is used axis-aligned)", yp, yaw)
    occ_t = _number(yp, "occupied_thresh", meta.get("occupied_thresh", 0.65))
    free_t = _number(yp, "free_thresh", meta.get("free_thresh", 0.196))
    if not (0.0 <= free_t < occ_t <= 1.0):
        raise DataError(
            f"{yp}: thresholds must satisfy 0 <= free_thresh < occupied_thresh <= 1, got "
            f"free_thresh {free_t}, occupied_thresh {occ_t}"
        )
    negate = meta.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise DataError(f"{yp}: negate must be 0 or 1, got {negate!r}")
    mode = str(meta.get("mode", "trinary")).lower()
    if mode not in ("trinary", "scale", "raw"):
        raise DataError(f"{yp}: mode must be trinary, scale or raw, got {meta.get('mode')!r}")
    img_path = Path(str(meta["image"])).expanduser()
    if not img_path.is_absolute():
        img_path = yp.parent / img_path
    img, alpha = _read_image_with_alpha(img_path)
    data = np.full(img.shape, UNKNOWN, dtype=np.int8)
    if mode == "raw":
        # the pixel value is the occupancy in percent; anything above 100 (255) is unknown
        v = np.rint(img)
        known = v <= 100
        data[known] = v[known].astype(np.int8)
    else:
        p = img / 255.0 if negate else (255.0 - img) / 255.0
        data[p > occ_t] = OCCUPIED
        data[p < free_t] = FREE
        if mode == "scale":
            # map_server's scale mode: between the thresholds a graded occupancy, 1..99;
            # transparent pixels are unknown
            mid = (p >= free_t) & (p <= occ_t)
            data[mid] = np.clip(np.rint(99.0 * (p[mid] - free_t) / (occ_t - free_t)), 1, 99)
            if alpha is not None:
                data[alpha < 0.5] = UNKNOWN
    grid = GridMap(np.flipud(data).copy(), res, (ox, oy))
    return grid, meta


def _number(yp: Path, key: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DataError(f"{yp}: {key} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise DataError(f"{yp}: {key} must be finite, got {value!r}")
    return v


def _read_image(path: Path) -> NDArray[np.float64]:
    """Greyscale image as float64 (H, W) in [0, 255] (`_read_image_with_alpha` without alpha)."""
    return _read_image_with_alpha(path)[0]


def _read_image_with_alpha(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Greyscale image as float64 (H, W) in [0, 255] and its alpha (H, W) in [0, 1] when it
    has one; PGM (P2/P5) natively, PNG via matplotlib."""
    if not path.is_file():
        raise DataError(f"{path}: map image not found")
    suffix = path.suffix.lower()
    if suffix == ".pgm":
        return _read_pgm(path), None
    try:
        import matplotlib.image as mpimg

        arr = np.asarray(mpimg.imread(str(path)), dtype=np.float64)
    except Exception as exc:  # corrupt or unsupported image: one clear line
        raise DataError(f"{path}: cannot decode image: {exc}") from None
    alpha = None
    if arr.ndim == 3:
        scale = 1.0 if arr.max(initial=0) <= 1.0 else 255.0
        if arr.shape[2] in (2, 4):
            alpha = arr[..., -1] / scale
        arr = arr[..., :3].mean(axis=2) if arr.shape[2] >= 3 else arr[..., 0]
    if arr.max(initial=0) <= 1.0:
        arr = arr * 255.0
    return arr, alpha


def _read_pgm(path: Path) -> NDArray[np.float64]:
    raw = path.read_bytes()
    tokens: list[bytes] = []
    i = 0
    # Header: magic, width, height, maxval, separated by whitespace; '#' starts a comment.
    while len(tokens) < 4 and i < len(raw):
        c = raw[i : i + 1]
        if c == b"#":
            while i < len(raw) and raw[i : i + 1] not in (b"\n", b"\r"):
                i += 1
        elif c.isspace():
            i += 1
        else:
            j = i
            while j < len(raw) and not raw[j : j + 1].isspace() and raw[j : j + 1] != b"#":
                j += 1
            tokens.append(raw[i:j])
            i = j
    if len(tokens) < 4 or tokens[0] not in (b"P5", b"P2"):
        raise DataError(f"{path}: not a PGM image (bad header)")
    try:
        w, h, maxval = int(tokens[1]), int(tokens[2]), int(tokens[3])
    except ValueError:
        raise DataError(f"{path}: corrupt PGM header") from None
    if w <= 0 or h <= 0 or not (0 < maxval < 65536):
        raise DataError(f"{path}: corrupt PGM header ({w}x{h}, maxval {maxval})")
    if tokens[0] == b"P5":
        body = raw[i + 1 :]
        dtype = np.uint8 if maxval < 256 else np.dtype(">u2")
        n = w * h * (1 if maxval < 256 else 2)
        if len(body) < n:
            raise DataError(f"{path}: truncated PGM ({len(body)} of {n} bytes)")
        arr = np.frombuffer(body[:n], dtype=dtype).reshape(h, w).astype(np.float64)
    else:
        vals = raw[i:].split()
        if len(vals) < w * h:
            raise DataError(f"{path}: truncated PGM ({len(vals)} of {w * h} values)")
        arr = np.array([int(v) for v in vals[: w * h]], dtype=np.float64).reshape(h, w)
    return arr * (255.0 / maxval)


def write_map_server(
    grid: GridMap, yaml_path: str | Path, extra: dict[str, Any] | None = None
) -> tuple[Path, Path]:
    """Write ``grid`` as map_server YAML + binary PGM (occupied 0, free 254, unknown 205).

    :returns: the YAML and PGM paths.
    """
    yp = Path(yaml_path)
    yp.parent.mkdir(parents=True, exist_ok=True)
    pgm = yp.with_suffix(".pgm")
    img = np.full(grid.data.shape, 205, dtype=np.uint8)
    img[grid.data == FREE] = 254
    known = grid.data >= 0
    # Probabilities map linearly onto grey (p = (255 - v) / 255), as map_server reads them.
    img[known] = np.clip(np.round(255.0 - grid.data[known] * 2.55), 0, 254).astype(np.uint8)
    img[grid.data >= OCCUPIED] = 0
    img = np.flipud(img)
    height, width = grid.shape
    header = f"P5\n{width} {height}\n255\n".encode()
    pgm.write_bytes(header + img.tobytes())
    meta = {
        "image": pgm.name,
        "resolution": float(grid.resolution_m),
        "origin": [float(grid.origin_xy[0]), float(grid.origin_xy[1]), 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        "mode": "trinary",
    }
    if extra:
        meta.update(extra)
    yp.write_text(yaml.safe_dump(meta, sort_keys=False))
    return yp, pgm

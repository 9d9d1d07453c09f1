"""Map files of worlds with height: a YAML naming one image per level (map_server style).

A multi-level world file is a YAML mapping with a ``levels`` list (a flat map_server YAML
has ``image`` instead; `world.load_world` tells them apart by that key)::

    resolution: 0.1                 # m per cell; every image of the file has the same size
    origin: [0.0, 0.0, 0.0]         # world position of the images' lower-left corner (yaw 0)
    start: [2.7, 4.2, 0.0]          # x, y, theta of the start, on start_level
    start_level: 0                  # optional, default 0
    explore_time_s: 750             # optional: the exploration budget the world needs, s
                                    # (`world.world_explore_time_s`; default: the config's)
    levels:
      - name: lower                 # optional
        image: lower.pgm            # free space, map_server convention (negate,
                                    # free_thresh, occupied_thresh as in map_server;
                                    # unknown counts as rock)
        floor_m: 0.0                # floor height: a number, or a height image:
        floor_image: lower_floor.pgm    # 8- or 16-bit PGM/PNG, row 0 at the top:
        floor_range_m: [-0.03, 1.3]     #   floor = lo + value / maxval * (hi - lo)
        headroom_m: 2.2             # ceiling above the floor: a number, or
        headroom_image: ...         #   an image with headroom_range_m, as the floor
      - name: upper
        image: upper.pgm
        floor_m: 1.3
        headroom_m: 2.0
    ramps:                          # optional: floors rising linearly inside a box
      - box: [24.9, 4.9, 26.5, 9.8] # x0, y0, x1, y1 (world frame, m)
        levels: [0, 1]              # the ramp's cells are free on these levels
        from_m: 0.0                 # floor height at the low end ...
        to_m: 1.3                   # ... and at the high end
        rises_towards: +y           # +x, -x, +y or -y
        headroom_m: 2.0             # optional, default: the level's

Where levels overlap in plan view their free intervals ``[floor, floor + headroom]`` must
not intersect unless they are the same surface (a ramp shared by two levels); a lower
ceiling under an upper floor is an underpass. ``ariadne world save levels --out DIR`` writes
a generated world in this format (16-bit floor images, exact to 0.1 mm at these heights);
loading it gives the same terrain.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from mission.errors import WorldError
from mission.hardware.sim.terrain import Level, Terrain
from perception.errors import DataError
from perception.geometry import Pose2
from perception.grid import FREE, OCCUPIED, GridMap

TOP_KEYS = {
    "resolution", "origin", "start", "start_level", "levels", "ramps", "name", "explore_time_s",
}  # fmt: skip
LEVEL_KEYS = {
    "name", "image", "negate", "free_thresh", "occupied_thresh", "floor_m", "floor_image",
    "floor_range_m", "headroom_m", "headroom_image", "headroom_range_m",
}  # fmt: skip
RAMP_KEYS = {"box", "levels", "from_m", "to_m", "rises_towards", "headroom_m"}


def _number(yp: Path, where: str, value: Any, positive: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise WorldError(f"{yp}: {where} must be a number, got {value!r}") from None
    if not math.isfinite(v) or (positive and v <= 0):
        raise WorldError(f"{yp}: {where} must be {'positive' if positive else 'finite'}, got {v}")
    return v


def _unknown_keys(yp: Path, where: str, d: dict, allowed: set[str]) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise WorldError(
            f"{yp}: {where}: unknown key '{extra[0]}' (allowed: {', '.join(sorted(allowed))})"
        )


def _image(yp: Path, where: str, name: Any) -> NDArray[np.float64]:
    """An image as (H, W) values in [0, 1], row 0 at the lowest y."""
    from perception.grid import _read_image

    p = Path(str(name))
    if not p.is_absolute():
        p = yp.parent / p
    try:
        img = _read_image(p)
    except DataError as exc:
        raise WorldError(f"{yp}: {where}: {exc}") from None
    return np.flipud(img / 255.0).copy()


def _field(
    yp: Path, where: str, d: dict, key: str, shape: tuple[int, int], positive: bool
) -> NDArray[np.float64]:
    """A per-cell height: ``key`` (a number) or ``key``'s image with its range."""
    base = key[:-2]  # floor_m -> floor
    img_key, range_key = f"{base}_image", f"{base}_range_m"
    if img_key in d:
        rng = d.get(range_key)
        if not (isinstance(rng, list) and len(rng) == 2):
            raise WorldError(f"{yp}: {where}.{range_key} must be [lo, hi] with {img_key}")
        lo = _number(yp, f"{where}.{range_key}[0]", rng[0])
        hi = _number(yp, f"{where}.{range_key}[1]", rng[1])
        img = _image(yp, f"{where}.{img_key}", d[img_key])
        if img.shape != shape:
            raise WorldError(
                f"{yp}: {where}.{img_key} is {img.shape[1]}x{img.shape[0]}, "
                f"the level image {shape[1]}x{shape[0]}"
            )
        return lo + img * (hi - lo)
    if key not in d:
        raise WorldError(f"{yp}: {where}: needs {key} or {img_key}")
    return np.full(shape, _number(yp, f"{where}.{key}", d[key], positive))


def read_levels_world(yp: Path, meta: dict) -> Any:
    """A `world.World` with terrain from the parsed YAML ``meta`` of file ``yp``.

    :raises WorldError: one line naming the file and the key (unknown keys included).
    """
    from mission.hardware.sim.world import DEFAULT_WALL_HEIGHT_M, World, free_on_edge

    _unknown_keys(yp, "top level", meta, TOP_KEYS)
    res = _number(yp, "resolution", meta.get("resolution"), positive=True)
    origin = meta.get("origin", [0.0, 0.0, 0.0])
    if not (isinstance(origin, list) and len(origin) >= 2):
        raise WorldError(f"{yp}: origin must be [x, y, yaw], got {origin!r}")
    ox, oy = _number(yp, "origin[0]", origin[0]), _number(yp, "origin[1]", origin[1])
    specs = meta.get("levels")
    if not (isinstance(specs, list) and specs):
        raise WorldError(f"{yp}: levels must be a non-empty list")
    levels: list[Level] = []
    shape: tuple[int, int] | None = None
    for k, d in enumerate(specs):
        where = f"levels[{k}]"
        if not isinstance(d, dict):
            raise WorldError(f"{yp}: {where} must be a mapping")
        _unknown_keys(yp, where, d, LEVEL_KEYS)
        if "image" not in d:
            raise WorldError(f"{yp}: {where}: missing required key 'image'")
        img = _image(yp, f"{where}.image", d["image"])
        if shape is None:
            shape = (int(img.shape[0]), int(img.shape[1]))
        elif img.shape != shape:
            raise WorldError(f"{yp}: {where}.image is not the size of levels[0].image")
        p = img if int(d.get("negate", 0)) else 1.0 - img
        free = p < _number(yp, f"{where}.free_thresh", d.get("free_thresh", 0.196))
        floor = _field(yp, where, d, "floor_m", shape, positive=False)
        head = _field(yp, where, d, "headroom_m", shape, positive=True)
        levels.append(Level(str(d.get("name", f"level{k}")), free, floor, head))
    assert shape is not None
    for i, d in enumerate(meta.get("ramps") or []):
        _apply_ramp(yp, i, d, levels, res, (ox, oy))
    if any(free_on_edge(lv.free) for lv in levels):
        # free space to the images' edge ends in rock one cell beyond it, which the sensors
        # see (as `world.load_map_server_world`): the grid grows by a cell on each side
        levels = [
            Level(
                lv.name,
                np.pad(lv.free, 1, constant_values=False),
                np.pad(lv.floor_m, 1, mode="edge"),
                np.pad(lv.headroom_m, 1, mode="edge"),
            )
            for lv in levels
        ]
        ox, oy = ox - res, oy - res
    try:
        terrain = Terrain(levels, res, (ox, oy))
    except WorldError as exc:
        raise WorldError(f"{yp}: {exc}") from None
    union = terrain.union_free()
    if not union.any():
        raise WorldError(f"{yp}: no level has a free cell")
    grid = GridMap(np.where(union, FREE, OCCUPIED).astype(np.int8), res, (ox, oy))
    level0 = int(_number(yp, "start_level", meta.get("start_level", 0)))
    if not (0 <= level0 < len(levels)):
        raise WorldError(f"{yp}: start_level {level0} does not exist ({len(levels)} levels)")
    world = World(yp.stem, grid, DEFAULT_WALL_HEIGHT_M, Pose2(), 0, str(yp))
    world.terrain, world.start_level = terrain, level0
    clear = terrain.clearance_m(level0, 0.0)
    if "start" in meta:
        s = meta["start"]
        if not (isinstance(s, list) and len(s) == 3):
            raise WorldError(f"{yp}: start must be [x, y, theta] numbers, got {s!r}")
        start = Pose2(*(_number(yp, f"start[{i}]", v) for i, v in enumerate(s)))
        r, c = terrain.cell(start.x, start.y)
        if not (terrain.in_bounds(r, c) and clear[r, c] > 0.0):
            raise WorldError(
                f"{yp}: start ({start.x}, {start.y}) is not in free space of level {level0}"
            )
        world.start = start
    else:
        rr, cc = np.unravel_index(int(np.argmax(clear)), clear.shape)
        world.start = Pose2(ox + (int(cc) + 0.5) * res, oy + (int(rr) + 0.5) * res, 0.0)
    world.features = {
        "levels": [
            {"name": lv.name, "floor_m": float(np.median(lv.floor_m[lv.free]))}
            for lv in levels
            if lv.free.any()
        ],
        "ramps": [
            {
                "box": [float(v) for v in d["box"]],
                "rise_m": abs(float(d["to_m"]) - float(d["from_m"])),
            }
            for d in meta.get("ramps") or []
        ],
    }
    return world


def _apply_ramp(
    yp: Path, i: int, d: Any, levels: list[Level], res: float, origin: tuple[float, float]
) -> None:
    where = f"ramps[{i}]"
    if not isinstance(d, dict):
        raise WorldError(f"{yp}: {where} must be a mapping")
    _unknown_keys(yp, where, d, RAMP_KEYS)
    box = d.get("box")
    if not (isinstance(box, list) and len(box) == 4):
        raise WorldError(f"{yp}: {where}.box must be [x0, y0, x1, y1]")
    x0, y0, x1, y1 = (_number(yp, f"{where}.box[{j}]", v) for j, v in enumerate(box))
    if not (x1 > x0 and y1 > y0):
        raise WorldError(f"{yp}: {where}.box must have x1 > x0 and y1 > y0")
    lv_ids = d.get("levels")
    if not (isinstance(lv_ids, list) and lv_ids):
        raise WorldError(f"{yp}: {where}.levels must be a list of level indices")
    z_from = _number(yp, f"{where}.from_m", d.get("from_m"))
    z_to = _number(yp, f"{where}.to_m", d.get("to_m"))
    axis = str(d.get("rises_towards", "+x"))
    if axis not in ("+x", "-x", "+y", "-y"):
        raise WorldError(f"{yp}: {where}.rises_towards must be +x, -x, +y or -y, got {axis!r}")
    h, w = levels[0].free.shape
    xs = origin[0] + (np.arange(w) + 0.5) * res
    ys = origin[1] + (np.arange(h) + 0.5) * res
    X, Y = np.meshgrid(xs, ys)
    inside = (X >= x0) & (X <= x1) & (Y >= y0) & (Y <= y1)
    s = {"+x": (X - x0) / (x1 - x0), "-x": (x1 - X) / (x1 - x0),
         "+y": (Y - y0) / (y1 - y0), "-y": (y1 - Y) / (y1 - y0)}[axis]  # fmt: skip
    z = z_from + np.clip(s, 0.0, 1.0) * (z_to - z_from)
    for j in lv_ids:
        if not (isinstance(j, int) and 0 <= j < len(levels)):
            raise WorldError(f"{yp}: {where}.levels: no level {j!r}")
        lv = levels[j]
        lv.free = lv.free | inside
        lv.floor_m = np.where(inside, z, lv.floor_m)
        if "headroom_m" in d:
            hr = _number(yp, f"{where}.headroom_m", d["headroom_m"], positive=True)
            lv.headroom_m = np.where(inside, hr, lv.headroom_m)


def _write_pgm16(path: Path, values01: NDArray[np.float64]) -> None:
    """A 16-bit binary PGM of values in [0, 1] (row 0 of the array at the bottom)."""
    img = np.flipud(np.clip(np.round(values01 * 65535.0), 0, 65535).astype(">u2"))
    h, w = img.shape
    path.write_bytes(f"P5\n{w} {h}\n65535\n".encode() + img.tobytes())


def write_levels_world(world: Any, out_dir: Path, explore_time_s: float | None = None) -> Path:
    """Write a world with height as ``out_dir/<name>.yaml`` plus one free-space PGM and
    16-bit floor and headroom PGMs per level (and the exploration budget it declares, s,
    when given); returns the YAML path."""
    terrain: Terrain = world.terrain
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in world.name)
    specs = []
    for k, lv in enumerate(terrain.levels):
        name = f"{stem}_level{k}"
        img = np.flipud(np.where(lv.free, 254, 0).astype(np.uint8))
        h, w = img.shape
        (out / f"{name}.pgm").write_bytes(f"P5\n{w} {h}\n255\n".encode() + img.tobytes())
        spec: dict[str, Any] = {"name": lv.name, "image": f"{name}.pgm"}
        for what, arr in (("floor", lv.floor_m), ("headroom", lv.headroom_m)):
            vals = np.where(lv.free, arr, np.nan)
            lo, hi = float(np.nanmin(vals)), float(np.nanmax(vals))
            if hi - lo < 1e-9:
                spec[f"{what}_m"] = round(lo, 6)
                continue
            filled = np.where(lv.free, arr, lo)
            _write_pgm16(out / f"{name}_{what}.pgm", (filled - lo) / (hi - lo))
            spec[f"{what}_image"] = f"{name}_{what}.pgm"
            spec[f"{what}_range_m"] = [lo, hi]
        specs.append(spec)
    s = world.start
    meta = {
        "resolution": float(terrain.resolution_m),
        "origin": [float(terrain.origin_xy[0]), float(terrain.origin_xy[1]), 0.0],
        "start": [float(s.x), float(s.y), float(s.theta)],
        "start_level": int(world.start_level),
        "levels": specs,
    }
    if explore_time_s is not None:
        meta["explore_time_s"] = float(explore_time_s)
    yp = out / f"{stem}.yaml"
    yp.write_text(
        "# Ariadne world with height (format: mission/hardware/sim/levels_file.py)\n"
        + yaml.safe_dump(meta, sort_keys=False)
    )
    return yp

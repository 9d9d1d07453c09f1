"""Simulated worlds: a ground-truth occupancy grid extruded into a triangle mesh.

A `World` is the 2D ground truth (``GridMap``: 100 = wall, 0 = free, row 0 at the lowest y)
plus a wall height and a free start pose, all in the *world* frame. ``World.mesh()`` extrudes
the walls into an Open3D tensor ``TriangleMesh`` (wall cells that touch free space are merged
into axis-aligned boxes, so the mesh stays a few thousand triangles) with a floor quad at
z = 0; ``World.raycasting_scene()`` wraps it in an ``open3d.t.geometry.RaycastingScene`` for
the depth cameras, lidar and sonar. Both are built once and cached.

Worlds come from seeded generators (`WORLD_GENERATORS`, see ``generators.py``) or from ROS
map_server files (image + YAML with ``resolution``, ``origin``, ``occupied_thresh`` and the
Ariadne extras ``wall_height_m`` and ``start: [x, y, theta]``); use `load_world`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from mission.errors import WorldError
from perception.errors import DataError
from perception.geometry import Pose2
from perception.grid import FREE, OCCUPIED, GridMap

DEFAULT_WALL_HEIGHT_M = 2.0


@dataclass(eq=False)
class World:
    """A simulated environment in the world frame.

    :param name: generator name or file stem.
    :param grid: ground truth; 100 = wall, 0 = free (no unknown cells).
    :param wall_height_m: extrusion height of the walls, metres.
    :param start: free start pose of the robot in the world frame.
    :param seed: the generator seed (0 for files).
    :param features: what a generator placed, by kind (e.g. ``tunnels``: ``pockets`` and
        ``doorways`` as ``[x0, y0, x1, y1]`` boxes of free space, ``pillars`` as boxes of
        rock, ``junctions`` ``{"T": n, "X": n}``), world frame, m; empty for files.
    :param terrain: levels with floor heights and headroom (`terrain.Terrain`) for a world
        with height; ``None`` for a flat world (floor at z = 0, walls ``wall_height_m``
        high). With terrain, ``grid`` is the plan view (free on any level) and the mesh is
        the terrain's.
    :param start_level: the level the robot starts on (terrain worlds).
    """

    name: str
    grid: GridMap
    wall_height_m: float
    start: Pose2
    seed: int = 0
    source: str = ""
    features: dict[str, Any] = field(default_factory=dict)
    terrain: Any = None
    start_level: int = 0
    _mesh: Any = field(default=None, init=False, repr=False)
    _scene: Any = field(default=None, init=False, repr=False)
    _clearance: NDArray[np.float64] | None = field(default=None, init=False, repr=False)

    def free_mask(self) -> NDArray[np.bool_]:
        """(H, W) bool: cells the robot's centre may occupy ignoring its radius."""
        return np.asarray(self.grid.data == FREE)

    def wall_mask(self) -> NDArray[np.bool_]:
        return np.asarray(self.grid.data != FREE)

    def clearance_m(self) -> NDArray[np.float64]:
        """(H, W) distance from each cell centre to the nearest wall cell *edge*, metres (cached).

        A circular robot of radius r centred in a cell collides iff ``clearance < r``.
        """
        if self._clearance is None:
            self._clearance = wall_clearance_m(self.wall_mask(), self.grid.resolution_m)
        return self._clearance

    def mesh(self) -> Any:
        """Cached ``open3d.t.geometry.TriangleMesh`` of the extruded walls plus the floor
        (of the terrain's floors, ceilings and walls in a world with height)."""
        if self._mesh is None:
            if self.terrain is not None:
                self._mesh = self.terrain.mesh()
            else:
                self._mesh = extrude_walls(self.grid, self.wall_height_m)
        return self._mesh

    def raycasting_scene(self) -> Any:
        """Cached ``open3d.t.geometry.RaycastingScene`` holding `mesh` (geometry id 0)."""
        if self._scene is None:
            import open3d as o3d

            self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(self.mesh())
        return self._scene

    def start_clearance_m(self) -> float:
        rc = self.grid.world_to_cell(np.array([[self.start.x, self.start.y]]))
        if not self.grid.in_bounds(rc)[0]:
            return -math.inf
        return float(self.clearance_m()[rc[0, 0], rc[0, 1]])


def free_on_edge(free: NDArray[np.bool_]) -> bool:
    """Does free space (H, W) reach the grid's outer rows or columns? A map file's world
    then gets a wall one cell beyond its edge (`load_map_server_world`, `levels_file`)."""
    return bool(free[[0, -1], :].any() or free[:, [0, -1]].any())


def wall_clearance_m(walls: NDArray[np.bool_], resolution_m: float) -> NDArray[np.float64]:
    """Distance from cell centres to the nearest wall cell edge (0 inside walls), metres."""
    # the planner's exact transform (scipy.ndimage.distance_transform_edt bit for bit),
    # which a mission loads anyway: importing scipy.ndimage cost ~0.3 s of start-up
    from planning._edt import distance_cells

    if not walls.any():
        return np.full(walls.shape, np.inf)
    # EDT between cell centres; the wall's face is half a cell nearer than its centre.
    # The grid border counts as wall (pad) so the robot can never leave the map.
    padded = np.pad(~walls, 1, constant_values=False)
    d = distance_cells(~padded)[1:-1, 1:-1] * resolution_m
    return np.asarray(np.maximum(d - 0.5 * resolution_m, 0.0), dtype=np.float64)


def wall_boxes(walls: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Merge the wall cells that touch free space into (K, 4) boxes ``row0, col0, row1, col1``.

    Cells buried inside walls are never seen by a sensor and are left out. Runs along each
    row are merged first, then identical runs in consecutive rows (half-open bounds).
    """
    h, w = walls.shape
    free = ~walls
    near_free = np.zeros_like(walls)
    pf = np.pad(free, 1, constant_values=False)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            near_free |= pf[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]
    visible = walls & near_free
    boxes: list[list[int]] = []
    open_runs: dict[tuple[int, int], int] = {}  # (c0, c1) -> index in boxes
    for r in range(h):
        row = visible[r]
        if row.any():
            diff = np.diff(np.concatenate(([0], row.view(np.int8), [0])))
            starts = np.flatnonzero(diff == 1)
            ends = np.flatnonzero(diff == -1)
            runs = list(zip(starts.tolist(), ends.tolist(), strict=True))
        else:
            runs = []
        new_open: dict[tuple[int, int], int] = {}
        for run in runs:
            idx = open_runs.get(run)
            if idx is not None:
                boxes[idx][2] = r + 1
            else:
                idx = len(boxes)
                boxes.append([r, run[0], r + 1, run[1]])
            new_open[run] = idx
        open_runs = new_open
    return np.asarray(boxes, dtype=np.int64).reshape(-1, 4)


# Unit-cube corners and 12 outward triangles (two per face).
_CUBE_V = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
    dtype=np.float64,
)
_CUBE_T = np.array(
    [
        [0, 2, 1], [0, 3, 2],  # bottom
        [4, 5, 6], [4, 6, 7],  # top
        [0, 1, 5], [0, 5, 4],  # y = 0
        [2, 3, 7], [2, 7, 6],  # y = 1
        [1, 2, 6], [1, 6, 5],  # x = 1
        [3, 0, 4], [3, 4, 7],  # x = 0
    ],
    dtype=np.int64,
)  # fmt: skip


def boxes_to_triangles(
    lo_xyz: NDArray[np.float64], hi_xyz: NDArray[np.float64], bottoms: bool = True
) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """(K, 3) lower and upper box corners -> vertices (8K, 3) float32, triangles (12K, 3)
    int32 (10K without the ``bottoms``: for boxes standing on a floor, which hides them)."""
    k = lo_xyz.shape[0]
    size = hi_xyz - lo_xyz
    verts = lo_xyz[:, None, :] + _CUBE_V[None, :, :] * size[:, None, :]
    faces = _CUBE_T if bottoms else _CUBE_T[2:]
    tris = faces[None, :, :] + 8 * np.arange(k)[:, None, None]
    return verts.reshape(-1, 3).astype(np.float32), tris.reshape(-1, 3).astype(np.int32)


def extrude_walls(grid: GridMap, wall_height_m: float) -> Any:
    """Open3D tensor TriangleMesh: one box per merged wall run plus a floor quad at z = 0.

    The boxes have no bottom faces: they lie in the floor's plane, where no ray from above
    the floor reaches them before a wall's side (or the floor) at the same point. Left in,
    each of those coplanar triangles was tested by every ray that hit the floor (a quarter
    of a depth frame's casting time)."""
    import open3d as o3d

    res = grid.resolution_m
    ox, oy = grid.origin_xy
    b = wall_boxes(grid.data != FREE).astype(np.float64)
    lo = np.column_stack([ox + b[:, 1] * res, oy + b[:, 0] * res, np.zeros(len(b))])
    hi = np.column_stack([ox + b[:, 3] * res, oy + b[:, 2] * res, np.full(len(b), wall_height_m)])
    verts, tris = boxes_to_triangles(lo, hi, bottoms=False)
    w, h = grid.width_m, grid.height_m
    floor_v = np.array(
        [[ox, oy, 0.0], [ox + w, oy, 0.0], [ox + w, oy + h, 0.0], [ox, oy + h, 0.0]],
        dtype=np.float32,
    )
    n = len(verts)
    floor_t = np.array([[n, n + 1, n + 2], [n, n + 2, n + 3]], dtype=np.int32)
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor.from_numpy(
        np.ascontiguousarray(np.vstack([verts, floor_v]))
    )
    mesh.triangle.indices = o3d.core.Tensor.from_numpy(
        np.ascontiguousarray(np.vstack([tris, floor_t]))
    )
    return mesh


# ---------------------------------------------------------------------------------------
# Loading


def __getattr__(name: str) -> Any:
    # ``WORLD_GENERATORS`` (generator name -> ``fn(seed, **options) -> World``: "office",
    # "catacomb", "cave", "tunnels") lives in generators.py, which imports `World` from
    # here; resolve it lazily.
    if name == "WORLD_GENERATORS":
        return _generators()
    raise AttributeError(name)


def _generators() -> dict[str, Callable[..., World]]:
    from mission.hardware.sim.generators import GENERATORS

    return GENERATORS


def generator_options(name: str) -> dict[str, Any]:
    """The options of generator ``name`` and their defaults (its keyword parameters)."""
    import inspect

    fn = _generators()[name]
    return {
        p.name: p.default
        for p in list(inspect.signature(fn).parameters.values())[1:]
        if p.default is not inspect.Parameter.empty
    }


def world_explore_time_s(spec: str) -> float | None:
    """The exploration budget, s, world ``spec`` declares: a generator's
    (`generators.EXPLORE_TIME_S`), a world file's top-level ``explore_time_s`` (a map_server
    or multi-level YAML; ``ariadne world save`` writes the generator's there, so a saved world
    explores as long as the generated one); None when it declares none.

    :raises WorldError: the file's ``explore_time_s`` is not a positive number of seconds.
    """
    from mission.hardware.sim.generators import EXPLORE_TIME_S

    parsed = parse_world_spec(spec)
    if parsed is not None:
        return EXPLORE_TIME_S.get(parsed[0])
    path = Path(spec)
    try:
        head = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError, UnicodeDecodeError):
        return None  # load_world reports the file with its line
    if not isinstance(head, dict) or head.get("explore_time_s") is None:
        return None
    value = head["explore_time_s"]
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise WorldError(
            f"{path}: explore_time_s must be a positive number of seconds, got {value!r}"
        )
    return float(value)


def parse_world_spec(spec: str) -> tuple[str, dict[str, Any]] | None:
    """``"tunnels:width=0.9"`` -> ``("tunnels", {"width": 0.9})``; None for a file path.

    A generator spec is a generator name, optionally followed by ``:key=value`` options
    (several joined by ``:``; commas separate worlds in campaign lists). Values are parsed
    as YAML scalars (numbers, booleans) and must match the option's default's type.

    :raises WorldError: an unknown option, a malformed ``key=value``, a value of the wrong
        type (the message lists the generator's options).
    """
    name, sep, rest = str(spec).partition(":")
    generators = _generators()
    if name not in generators:
        return None
    allowed = generator_options(name)
    options: dict[str, Any] = {}
    listing = ", ".join(f"{k}={v!r}" for k, v in allowed.items()) or "none"
    if sep and not rest:
        raise WorldError(f"world '{spec}': no option after ':' (options of {name}: {listing})")
    for item in rest.split(":") if rest else []:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise WorldError(f"world '{spec}': expected key=value, got '{item}'")
        if key not in allowed:
            raise WorldError(
                f"world '{spec}': unknown option '{key}' (options of {name}: {listing})"
            )
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            value = text
        default = allowed[key]
        if not _same_kind(value, default):
            raise WorldError(
                f"world '{spec}': option '{key}' must be {type(default).__name__}, got '{text}'"
            )
        options[key] = float(value) if isinstance(default, float) else value
    return name, options


def _same_kind(value: Any, default: Any) -> bool:
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, float):
        return isinstance(value, int | float)
    return isinstance(value, type(default))


def is_generated(spec: str) -> bool:
    """``spec`` names a world generator (with or without options), not a file."""
    return str(spec).partition(":")[0] in _generators()


def load_world(
    name_or_path: str | Path, seed: int = 1, wall_height_m: float | None = None
) -> World:
    """A generated world by name (``name[:key=value...]``), or a map_server YAML file.

    :param name_or_path: "office", "catacomb", "cave", "tunnels", optionally with generator
        options (``tunnels:width=0.9``, see `parse_world_spec`), or a path to a map_server
        YAML.
    :param seed: generator seed (ignored for files).
    :param wall_height_m: override the wall height (default: the file's, else 2 m).
    :raises WorldError: unknown name or option, unreadable/corrupt files, bad keys, start
        inside a wall.
    """
    key = str(name_or_path)
    parsed = parse_world_spec(key)
    if parsed is not None:
        name, options = parsed
        world = _generators()[name](int(seed), **options)
        if options:  # the spec names the world in recordings and results
            world.name = key
        if wall_height_m is not None:
            world.wall_height_m = float(wall_height_m)
        return world
    path = Path(key)
    if path.suffix.lower() in (".yaml", ".yml") or path.exists():
        return load_map_server_world(path, wall_height_m)
    names = ", ".join(sorted(_generators()))
    raise WorldError(
        f"unknown world '{key}': expected one of {names} (options as name:key=value)"
        " or a map_server YAML file"
    )


def load_map_server_world(yaml_path: str | Path, wall_height_m: float | None = None) -> World:
    """A world from a ROS map_server YAML (+ PGM/PNG); unknown cells count as walls, and
    free cells on the image's edge get a wall one cell beyond it (the grid grows by a cell
    on each side, its origin moves by one cell: world coordinates are unchanged).

    Extra keys: ``wall_height_m`` (float > 0, default 2 m), ``start: [x, y, theta]``
    (world frame; default: the free cell farthest from any wall, facing +x) and
    ``explore_time_s`` (the exploration budget the world needs, `world_explore_time_s`). A
    YAML with a ``levels`` list is a world with height (`levels_file`).
    """
    from perception.grid import read_map_server

    yp = Path(yaml_path)
    if not yp.is_file():
        raise WorldError(f"{yp}: world file not found")
    try:
        head = yaml.safe_load(yp.read_text())
    except (OSError, yaml.YAMLError):
        head = None  # read_map_server reports it with the line
    if isinstance(head, dict) and "levels" in head:
        # a world with height: one image per level (levels_file.py)
        from mission.hardware.sim.levels_file import read_levels_world

        world = read_levels_world(yp, head)
        return world
    try:
        grid, meta = read_map_server(yp)
    except DataError as exc:
        raise WorldError(str(exc)) from None
    data = np.where(grid.data == FREE, FREE, OCCUPIED).astype(np.int8)
    origin = grid.origin_xy
    if free_on_edge(data == FREE):
        # Free space that runs to the image's edge (a map cropped tight, a building's open
        # side) ends in a wall one cell beyond it: the clearance already treats the border
        # as wall, and a wall the sensors could not see was one the robot drove into (the
        # lidar saw open space, frontiers lay past the edge: collisions at the border).
        data = np.pad(data, 1, constant_values=OCCUPIED)
        res = grid.resolution_m
        origin = (grid.origin_xy[0] - res, grid.origin_xy[1] - res)
    grid = GridMap(data, grid.resolution_m, origin)
    height = meta.get("wall_height_m", DEFAULT_WALL_HEIGHT_M)
    if wall_height_m is not None:
        height = wall_height_m
    try:
        height = float(height)
    except (TypeError, ValueError):
        raise WorldError(f"{yp}: wall_height_m must be a number, got {height!r}") from None
    if not (math.isfinite(height) and height > 0):
        raise WorldError(f"{yp}: wall_height_m must be positive, got {height}")
    world = World(yp.stem, grid, height, Pose2(), 0, str(yp))
    if not (grid.data == FREE).any():
        raise WorldError(f"{yp}: the map has no free cells")
    if "start" in meta:
        s = meta["start"]
        try:
            if not (isinstance(s, list | tuple) and len(s) == 3):
                raise ValueError
            start = Pose2(float(s[0]), float(s[1]), float(s[2]))
        except (TypeError, ValueError):
            raise WorldError(f"{yp}: start must be [x, y, theta] numbers, got {s!r}") from None
        world.start = start
        if world.start_clearance_m() <= 0.0:
            raise WorldError(f"{yp}: start ({start.x}, {start.y}) is not in free space")
    else:
        clear = world.clearance_m()
        r, c = np.unravel_index(int(np.argmax(clear)), clear.shape)
        xy = grid.cell_to_world(np.array([[r, c]]))[0]
        world.start = Pose2(float(xy[0]), float(xy[1]), 0.0)
    return world

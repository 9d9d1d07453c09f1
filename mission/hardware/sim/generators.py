"""Seeded world generators: ``office``, ``catacomb``, ``cave`` and ``tunnels`` (DESIGN.md,
simulator).

Each generator starts from solid rock/wall and carves free space (rectangles, and
polylines of a given width via a distance transform), at 0.1 m cells. Every generator is
deterministic for its seed (and options). ``office``, ``catacomb`` and ``cave`` are sized
generously for the default robot (radius 0.3 m): corridors and tunnels are at least 1.2 m
wide, doors 1.2 m (only the catacomb's niches are 0.9 m). ``tunnels`` is the tight family:
galleries of a chosen width (default 1.0 m, ``tunnels:width=0.9``), 0.8-1.0 m pockets and
0.8 m doorways. Worlds are 30-60 m across, and the start pose is free and faces along a
corridor. Generators take the seed and keyword options (`world.parse_world_spec`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from mission.hardware.sim.world import DEFAULT_WALL_HEIGHT_M, World
from perception.geometry import Pose2
from perception.grid import FREE, OCCUPIED, GridMap

RESOLUTION_M = 0.1


class Carver:
    """Free space carved into a solid block; world frame with the grid origin at (0, 0).

    :param width_m, height_m: extent of the world, metres.
    """

    def __init__(self, width_m: float, height_m: float, resolution_m: float = RESOLUTION_M):
        self.res = resolution_m
        self.w = round(width_m / resolution_m)
        self.h = round(height_m / resolution_m)
        self.free = np.zeros((self.h, self.w), dtype=bool)
        # Pending polylines: width (cm) -> centreline mask, carved together in `finish`.
        self._lines: dict[int, NDArray[np.bool_]] = {}

    def rect(self, x0: float, y0: float, x1: float, y1: float, value: bool = True) -> None:
        """Set the axis-aligned rectangle [x0, x1] x [y0, y1] (metres) free (or wall)."""
        c0, c1 = sorted((round(x0 / self.res), round(x1 / self.res)))
        r0, r1 = sorted((round(y0 / self.res), round(y1 / self.res)))
        self.free[max(r0, 1) : min(r1, self.h - 1), max(c0, 1) : min(c1, self.w - 1)] = value

    def disk(self, x: float, y: float, radius_m: float) -> None:
        self.polyline([(x, y), (x, y)], 2.0 * radius_m)

    def polyline(self, points: Sequence[tuple[float, float]], width_m: float) -> None:
        """Carve a corridor of ``width_m`` along the polyline (metres)."""
        key = round(width_m * 100)
        mask = self._lines.setdefault(key, np.zeros((self.h, self.w), dtype=bool))
        pts = np.asarray(points, dtype=np.float64)
        for a, b in itertools.pairwise(pts):
            n = max(2, int(np.ceil(np.linalg.norm(b - a) / (0.5 * self.res))) + 1)
            s = np.linspace(0.0, 1.0, n)[:, None]
            p = a + s * (b - a)
            cols = np.clip(np.floor(p[:, 0] / self.res).astype(int), 0, self.w - 1)
            rows = np.clip(np.floor(p[:, 1] / self.res).astype(int), 0, self.h - 1)
            mask[rows, cols] = True

    def finish(self) -> NDArray[np.int8]:
        """Grid data (H, W) int8: 0 free, 100 wall, with a solid one-cell border."""
        from planning._edt import distance_cells  # = distance_transform_edt(~mask) exactly

        free = self.free.copy()
        for key, mask in self._lines.items():  # each holds a drawn line's cells
            d = distance_cells(mask) * self.res
            free |= d <= key / 200.0
        free[0, :] = free[-1, :] = False
        free[:, 0] = free[:, -1] = False
        return np.where(free, FREE, OCCUPIED).astype(np.int8)

    def world(self, name: str, seed: int, start: Pose2) -> World:
        grid = GridMap(self.finish(), self.res, (0.0, 0.0))
        return World(name, grid, DEFAULT_WALL_HEIGHT_M, start, seed, f"generator:{name}")


# ---------------------------------------------------------------------------------------
# office: rooms with doors off long, featureless corridors, two corridors joined in a loop


def office(seed: int) -> World:
    """Office: rooms with 1.2 m doors off two long featureless corridors joined in a loop.

    Two long parallel corridors (2.2 m) joined by two cross corridors (3 m) in a loop,
    rooms (3.5-6.5 m wide, 4-5 m deep) with 1.2 m doors on both sides, some rooms joined.

    The start is at the west end of the south corridor facing east (+x); the first cross
    corridor (3 m wide) opens to the north 8.6 m ahead (so "8 m, turn left, 8 m" stays in corridors).
    """
    rng = np.random.default_rng([seed, 101])
    width = float(rng.uniform(44.0, 52.0))
    height = 34.0
    c = Carver(width, height)
    wall = 0.2
    a_lo, a_hi = 13.0, 15.2  # south corridor y range
    b_lo, b_hi = 25.6, 27.8  # north corridor
    x_start = 2.5
    x_west, x_east = 1.5, width - 1.5
    c.rect(x_west, a_lo, x_east, a_hi)
    c.rect(x_west, b_lo, x_east, b_hi)
    cross1 = x_start + 8.6
    half = 1.5  # cross corridor half width
    cross2 = float(rng.uniform(0.6, 0.9)) * width
    crosses = [cross1, cross2]
    for xc in crosses:
        c.rect(xc - half, a_hi - 0.1, xc + half, b_lo + 0.1)

    def room_row(y_corr: float, depth: float, north: bool, skip: Sequence[float]) -> None:
        x = x_west
        prev: tuple[float, float] | None = None
        while x < x_east - 3.5:
            w = float(rng.uniform(3.5, 6.5))
            x1 = min(x + w, x_east)
            hit = [s for s in skip if x - half - 0.1 < s < x1 + half + 0.1]
            if hit:  # leave room for the cross corridor and its wall
                x = max(hit) + half + wall + 0.05
                prev = None
                continue
            if x1 - x < 3.0:
                break
            y0 = y_corr + wall if north else y_corr - wall - depth
            y1 = y0 + depth
            c.rect(x + wall, y0, x1, y1)
            door = float(rng.uniform(x + wall + 0.3, x1 - 1.5))
            ydoor0, ydoor1 = (y_corr - 0.05, y0 + 0.1) if north else (y1 - 0.1, y_corr + 0.05)
            c.rect(door, ydoor0, door + 1.2, ydoor1)
            if prev is not None and rng.random() < 0.3:  # inner door to the previous room
                yd = float(rng.uniform(y0 + 0.3, y1 - 1.5))
                c.rect(x - 0.1, yd, x + wall + 0.1, yd + 1.2)
            prev = (x, x1)
            x = x1

    room_row(a_lo, float(rng.uniform(4.0, 5.0)), north=False, skip=[])
    room_row(a_hi, 4.8, north=True, skip=crosses)  # between the corridors: facing A ...
    room_row(b_lo, 4.6, north=False, skip=crosses)  # ... and facing B
    room_row(b_hi, float(rng.uniform(4.0, 5.0)), north=True, skip=[])
    start = Pose2(x_start, 0.5 * (a_lo + a_hi), 0.0)
    return c.world("office", seed, start)


# ---------------------------------------------------------------------------------------
# catacomb: a jittered lattice maze with loops; narrow winding corridors, dead ends, niches


def catacomb(seed: int) -> World:
    """Catacomb: narrow winding corridors (1.3-1.5 m) with loops, dead ends and niches.

    A maze on a jittered 4 m lattice (randomised depth-first search, ~20 % extra edges for
    loops), corridors 1.3-1.5 m wide bent at a perpendicularly displaced midpoint, leaves as
    dead ends, and 0.9 m wide niches off some corridors. Start: lattice node (0, 0) facing
    along its first corridor.
    """
    rng = np.random.default_rng([seed, 202])
    nx, ny, spacing, margin = 9, 8, 4.2, 3.0
    width = margin * 2 + spacing * (nx - 1)
    height = margin * 2 + spacing * (ny - 1)
    c = Carver(width, height)
    jitter = rng.uniform(-0.7, 0.7, size=(nx, ny, 2))
    jitter[0, 0] = 0.0

    def node(i: int, j: int) -> tuple[float, float]:
        return (margin + i * spacing + jitter[i, j, 0], margin + j * spacing + jitter[i, j, 1])

    # Randomised DFS spanning tree (a perfect maze), then extra edges to make loops.
    visited = np.zeros((nx, ny), dtype=bool)
    edges: list[tuple[tuple[int, int], tuple[int, int]]] = []
    stack = [(0, 0)]
    visited[0, 0] = True
    while stack:
        i, j = stack[-1]
        nbrs = [
            (i + di, j + dj)
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= i + di < nx and 0 <= j + dj < ny and not visited[i + di, j + dj]
        ]
        if not nbrs:
            stack.pop()
            continue
        k = nbrs[int(rng.integers(len(nbrs)))]
        visited[k] = True
        edges.append(((i, j), k))
        stack.append(k)
    tree = {frozenset(e) for e in edges}
    for i in range(nx):
        for j in range(ny):
            for k in ((i + 1, j), (i, j + 1)):
                if k[0] < nx and k[1] < ny and frozenset(((i, j), k)) not in tree:
                    if rng.random() < 0.2:
                        edges.append(((i, j), k))
    for a, b in edges:
        pa, pb = np.array(node(*a)), np.array(node(*b))
        mid = 0.5 * (pa + pb)
        d = pb - pa
        perp = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        first_from_start = a == (0, 0) and b == edges[0][1]
        off = 0.0 if first_from_start else float(rng.uniform(-0.8, 0.8))
        m = mid + off * perp
        w = float(rng.choice([1.3, 1.4, 1.5]))
        c.polyline([tuple(pa), tuple(m), tuple(pb)], w)
        if rng.random() < 0.25:  # a niche off the corridor
            side = 1.0 if rng.random() < 0.5 else -1.0
            base = pa + 0.3 * d + 0.0 * perp
            c.polyline([tuple(base), tuple(base + side * perp * (w / 2 + 0.7))], 0.9)
    for i in range(nx):
        for j in range(ny):
            c.disk(*node(i, j), 0.75)
    first = np.array(node(*edges[0][1])) - np.array(node(0, 0))
    start = Pose2(*node(0, 0), math.atan2(first[1], first[0]))
    return c.world("catacomb", seed, start)


# ---------------------------------------------------------------------------------------
# cave: small irregular rooms joined by long winding tunnels of varying width


def cave(seed: int) -> World:
    """Cave: long winding tunnels (1.4-2.4 m) between small irregular rooms.

    6-8 small rooms (unions of 3-4 disks, radius 1.3-2.4 m) at least 11 m apart, joined by
    a minimum spanning tree plus one or two extra tunnels; tunnels wind (two sinusoids
    tapered at the ends, amplitude up to 2 m) and vary in width along their length
    (1.4-2.4 m). Start: the centre of room 0, facing along its first tunnel.
    """
    rng = np.random.default_rng([seed, 303])
    width, height = 56.0, 42.0
    c = Carver(width, height)
    n_rooms = int(rng.integers(6, 9))
    centres: list[NDArray[np.float64]] = []
    tries = 0
    while len(centres) < n_rooms and tries < 5000:
        tries += 1
        p = rng.uniform([5.0, 5.0], [width - 5.0, height - 5.0])
        if all(np.linalg.norm(p - q) >= 11.0 for q in centres):
            centres.append(p)
    pts = np.array(centres)
    for p in pts:
        c.disk(p[0], p[1], float(rng.uniform(1.8, 2.4)))
        for _ in range(int(rng.integers(2, 4))):
            q = p + rng.uniform(-1.6, 1.6, size=2)
            c.disk(q[0], q[1], float(rng.uniform(1.3, 2.0)))
    # Prim's minimum spanning tree on the room centres, then extra short non-tree links.
    n = len(pts)
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    in_tree = [0]
    links: list[tuple[int, int]] = []
    while len(in_tree) < n:
        best = min(
            ((i, j) for i in in_tree for j in range(n) if j not in in_tree),
            key=lambda e: dist[e],
        )
        links.append(best)
        in_tree.append(best[1])
    others = sorted(
        (
            (i, j)
            for i in range(n)
            for j in range(i + 1, n)
            if (i, j) not in links and (j, i) not in links
        ),
        key=lambda e: dist[e],
    )
    links.extend(others[: int(rng.integers(1, 3))])
    first_dir = 0.0
    for k, (i, j) in enumerate(links):
        a, b = pts[i], pts[j]
        d = b - a
        length = float(np.linalg.norm(d))
        perp = np.array([-d[1], d[0]]) / length
        s = np.linspace(0.0, 1.0, max(8, int(length / 0.5)))
        amp1, amp2 = rng.uniform(-2.0, 2.0, size=2)
        ph = rng.uniform(0, 2 * np.pi)
        taper = np.sin(np.pi * s)
        off = taper * (amp1 * np.sin(np.pi * s) + amp2 * np.sin(3 * np.pi * s + ph) * 0.5)
        path = a + s[:, None] * d + off[:, None] * perp
        # Width changes every few metres: cut the tunnel into pieces of random width.
        cuts = np.sort(rng.choice(np.arange(1, len(s) - 1), size=min(3, len(s) - 2), replace=False))
        bounds = [0, *cuts.tolist(), len(s) - 1]
        for lo, hi in itertools.pairwise(bounds):
            w = float(rng.choice([1.4, 1.6, 1.8, 2.0, 2.4]))
            c.polyline([tuple(p) for p in path[lo : hi + 1]], w)
        if k == 0:
            # Face along the first tunnel: towards a point ~3 m down it.
            m = min(len(path) - 1, 6)
            first_dir = math.atan2(path[m, 1] - a[1], path[m, 0] - a[0])
    start = Pose2(float(pts[0][0]), float(pts[0][1]), first_dir)
    return c.world("cave", seed, start)


# ---------------------------------------------------------------------------------------
# tunnels: tight galleries (corridor width a parameter), pockets, doorways, pillars, loops

TUNNELS_MIN_WIDTH_M = 0.8
TUNNELS_MAX_WIDTH_M = 2.5


class _CellCarver:
    """Axis-aligned carving in whole cells, so that a corridor is exactly ``n`` cells wide
    and crossing corridors meet in square junctions (`Carver` rounds metres per call)."""

    def __init__(self, carver: Carver) -> None:
        self.free = carver.free
        self.h, self.w = carver.free.shape

    def box(self, r0: int, c0: int, r1: int, c1: int, value: bool = True) -> None:
        """Set rows [r0, r1) x cols [c0, c1) (clipped inside the one-cell border)."""
        self.free[max(r0, 1) : min(r1, self.h - 1), max(c0, 1) : min(c1, self.w - 1)] = value

    def rock(self, r0: int, c0: int, r1: int, c1: int) -> bool:
        """The box (clipped to the map) holds no free cell, and lies inside the border."""
        if r0 < 1 or c0 < 1 or r1 > self.h - 1 or c1 > self.w - 1:
            return False
        return not bool(self.free[r0:r1, c0:c1].any())


def tunnels(seed: int, width: float = 1.0) -> World:
    """Tunnels: tight galleries (default 1.0 m), dead-end pockets, 0.8 m doorways, pillars.

    A mine/catacomb plan on an irregular axis-aligned lattice (6 x 5 nodes, 4-6 m apart,
    one 10-13 m gap that makes long featureless straights): a randomised depth-first
    spanning tree plus ~25 % extra edges (loops), so junctions are T- and X-shaped (at
    least one of each) and spanning-tree leaves are dead-end galleries. Every gallery is
    exactly ``width`` wide (whole 0.1 m cells). One lattice cell is a room-and-pillar
    block (square pillars 1.0-1.6 m, passages of at least ``width``); 6-10 dead-end
    pockets, 0.8-1.0 m wide and 1-3 m deep, open off galleries (never within 0.3 m of
    other free space); 2-4 doorways narrow galleries to 0.8 m through a 0.2 m wall. The
    long straights carry no pocket or doorway. Start: node (0, 0), facing along its first
    gallery.

    :param width: gallery width, m, in [0.8, 2.5]; 0.9 m is the default robot's (0.6 m
        wide) width + 0.3 m. Chosen with ``--world tunnels:width=0.9``.
    :raises WorldError: width outside that range or not a number.
    """
    from mission.errors import WorldError

    if not (isinstance(width, int | float) and math.isfinite(width)):
        raise WorldError(f"tunnels: width must be a number of metres, got {width!r}")
    if not TUNNELS_MIN_WIDTH_M <= width <= TUNNELS_MAX_WIDTH_M:
        raise WorldError(
            f"tunnels: width must be in [{TUNNELS_MIN_WIDTH_M}, {TUNNELS_MAX_WIDTH_M}] m,"
            f" got {width:g}"
        )
    res = RESOLUTION_M
    rng = np.random.default_rng([seed, 404])
    nx, ny, margin = 6, 5, 2.5
    gaps_x = rng.choice([4.0, 4.5, 5.0, 5.5, 6.0], size=nx - 1)
    long_gap = int(rng.integers(1, nx - 1))  # never the start's own column gap
    gaps_x[long_gap] = float(rng.uniform(10.0, 13.0))
    gaps_y = rng.choice([4.0, 4.5, 5.0, 5.5], size=ny - 1)
    # node centre lines on whole cells
    xs = np.round((margin + np.concatenate([[0.0], np.cumsum(gaps_x)])) / res).astype(int)
    ys = np.round((margin + np.concatenate([[0.0], np.cumsum(gaps_y)])) / res).astype(int)
    c = Carver((xs[-1] + round(margin / res)) * res, (ys[-1] + round(margin / res)) * res)
    cc = _CellCarver(c)
    n = max(1, round(width / res))  # gallery width in cells
    lo = n // 2  # cells on the low side of a centre line

    Node = tuple[int, int]
    # Randomised DFS spanning tree from (0, 0), then extra edges for loops (as catacomb).
    visited = np.zeros((nx, ny), dtype=bool)
    edges: list[tuple[Node, Node]] = []
    stack: list[Node] = [(0, 0)]
    visited[0, 0] = True
    while stack:
        i, j = stack[-1]
        nbrs = [
            (i + di, j + dj)
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= i + di < nx and 0 <= j + dj < ny and not visited[i + di, j + dj]
        ]
        if not nbrs:
            stack.pop()
            continue
        k = nbrs[int(rng.integers(len(nbrs)))]
        visited[k] = True
        edges.append(((i, j), k))
        stack.append(k)
    present = {frozenset(e) for e in edges}
    candidates = [
        ((i, j), k)
        for i in range(nx)
        for j in range(ny)
        for k in ((i + 1, j), (i, j + 1))
        if k[0] < nx and k[1] < ny and frozenset(((i, j), k)) not in present
    ]
    for e in candidates:
        if rng.random() < 0.25:
            edges.append(e)
            present.add(frozenset(e))

    def degree(a: Node) -> int:
        return sum(a in e for e in present)

    def neighbours(a: Node) -> list[Node]:
        i, j = a
        return [
            (i + di, j + dj)
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= i + di < nx and 0 <= j + dj < ny
        ]

    # Guarantee an X-junction (degree 4) and a T-junction (degree 3) somewhere inside.
    interior = [(i, j) for i in range(1, nx - 1) for j in range(1, ny - 1)]
    if not any(degree(a) == 4 for a in interior):
        a = interior[int(rng.integers(len(interior)))]
        for b in neighbours(a):
            if frozenset((a, b)) not in present:
                edges.append((a, b))
                present.add(frozenset((a, b)))
    if not any(degree(a) == 3 for a in interior):
        a = next(a for a in interior if degree(a) <= 2)
        b = next(b for b in neighbours(a) if frozenset((a, b)) not in present)
        edges.append((a, b))
        present.add(frozenset((a, b)))

    def is_long(e: tuple[Node, Node]) -> bool:
        (i0, j0), (i1, j1) = e
        return j0 == j1 and min(i0, i1) == long_gap

    def gallery_box(a: Node, b: Node) -> tuple[int, int, int, int]:
        (i0, j0), (i1, j1) = sorted((a, b))
        if j0 == j1:  # along x
            return ys[j0] - lo, xs[i0] - lo, ys[j0] - lo + n, xs[i1] - lo + n
        return ys[j0] - lo, xs[i0] - lo, ys[j1] - lo + n, xs[i0] - lo + n

    # Room-and-pillar block: one lattice cell away from the start and the long gap; its four
    # sides become galleries (a ring: more loops), its inside a grid of square pillars.
    cells = [
        (i, j)
        for i in range(nx - 1)
        for j in range(ny - 1)
        if i != long_gap and (i, j) != (0, 0) and gaps_x[i] <= 5.5
    ]
    bi, bj = cells[int(rng.integers(len(cells)))]
    for e in (
        ((bi, bj), (bi + 1, bj)),
        ((bi, bj + 1), (bi + 1, bj + 1)),
        ((bi, bj), (bi, bj + 1)),
        ((bi + 1, bj), (bi + 1, bj + 1)),
    ):
        if frozenset(e) not in present:
            edges.append(e)
            present.add(frozenset(e))
    for a, b in edges:
        cc.box(*gallery_box(a, b))
    r0, c0 = ys[bj] - lo, xs[bi] - lo
    r1, c1 = ys[bj + 1] - lo + n, xs[bi + 1] - lo + n
    cc.box(r0, c0, r1, c1)
    pillar = round(float(rng.uniform(1.0, 1.6)) / res)

    def pillar_spans(a0: int, a1: int) -> list[tuple[int, int]]:
        # k pillars of `pillar` cells with k + 1 equal passages of >= n cells in [a0, a1)
        length = a1 - a0
        k = max(1, (length - n) // (pillar + n))
        gap = (length - k * pillar) // (k + 1)
        return [
            (a0 + gap + t * (pillar + gap), a0 + gap + t * (pillar + gap) + pillar)
            for t in range(k)
        ]

    boxes: dict[str, list[list[float]]] = {"pockets": [], "doorways": [], "pillars": []}

    def record(kind: str, br0: int, bc0: int, br1: int, bc1: int) -> None:
        boxes[kind].append([bc0 * res, br0 * res, bc1 * res, br1 * res])  # x0, y0, x1, y1

    for pr0, pr1 in pillar_spans(r0, r1):
        for pc0, pc1 in pillar_spans(c0, c1):
            cc.box(pr0, pc0, pr1, pc1, value=False)
            record("pillars", pr0, pc0, pr1, pc1)
    block = (r0, c0, r1, c1)

    def in_block(r: int, col: int, pad: int) -> bool:
        return block[0] - pad <= r < block[2] + pad and block[1] - pad <= col < block[3] + pad

    # Dead-end pockets 0.8-1.0 m wide, 1-3 m deep, off plain galleries, in solid rock only.
    wall = 3  # cells of rock kept around a pocket (0.3 m)
    plain = [e for e in edges if not is_long(e)]
    features: list[tuple[int, int]] = []  # (row, col) of pockets and doorways: keep apart
    n_pockets = int(rng.integers(6, 11))
    pockets = 0
    for _ in range(200):
        if pockets >= n_pockets:
            break
        a, b = plain[int(rng.integers(len(plain)))]
        (i0, j0), (i1, j1) = sorted((a, b))
        pw = int(rng.integers(8, 11))
        pd = int(rng.integers(10, 31))
        side = 1 if rng.random() < 0.5 else -1
        if j0 == j1:  # gallery along x: pocket along y
            span = xs[i1] - xs[i0]
            if span < 2 * (lo + 12) + pw:
                continue
            pc = int(rng.integers(xs[i0] + lo + 12, xs[i1] - lo - 12 - pw + 1))
            edge = ys[j0] - lo + n if side > 0 else ys[j0] - lo
            pr0, pr1 = (edge, edge + pd) if side > 0 else (edge - pd, edge)
            box = (pr0, pc, pr1, pc + pw)
            test = (
                (pr0, pc - wall, pr1 + wall, pc + pw + wall)
                if side > 0
                else (pr0 - wall, pc - wall, pr1, pc + pw + wall)
            )
            centre = (ys[j0], pc + pw // 2)
        else:  # gallery along y: pocket along x
            span = ys[j1] - ys[j0]
            if span < 2 * (lo + 12) + pw:
                continue
            pr = int(rng.integers(ys[j0] + lo + 12, ys[j1] - lo - 12 - pw + 1))
            edge = xs[i0] - lo + n if side > 0 else xs[i0] - lo
            pc0, pc1 = (edge, edge + pd) if side > 0 else (edge - pd, edge)
            box = (pr, pc0, pr + pw, pc1)
            test = (
                (pr - wall, pc0, pr + pw + wall, pc1 + wall)
                if side > 0
                else (pr - wall, pc0 - wall, pr + pw + wall, pc1)
            )
            centre = (pr + pw // 2, xs[i0])
        if in_block(centre[0], centre[1], n + 12) or not cc.rock(*test):
            continue
        if any(abs(centre[0] - f[0]) + abs(centre[1] - f[1]) < 20 for f in features):
            continue
        cc.box(*box)
        record("pockets", *box)
        features.append(centre)
        pockets += 1

    # 0.8 m doorways: a 0.2 m wall across a plain gallery, away from junctions and pockets.
    door = round(0.8 / res)
    n_doors = int(rng.integers(2, 5))
    doors = 0
    for _ in range(200):
        if doors >= n_doors or n <= door:
            break
        a, b = plain[int(rng.integers(len(plain)))]
        (i0, j0), (i1, j1) = sorted((a, b))
        along_x = j0 == j1
        a0, a1 = (xs[i0], xs[i1]) if along_x else (ys[j0], ys[j1])
        if a1 - a0 < 2 * (lo + 15) + 2:
            continue
        q = int(rng.integers(a0 + lo + 15, a1 - lo - 15 - 2 + 1))
        centre = (ys[j0], q) if along_x else (q, xs[i0])
        if in_block(centre[0], centre[1], n + 15):
            continue
        if any(abs(centre[0] - f[0]) + abs(centre[1] - f[1]) < 15 for f in features):
            continue
        g0 = (ys[j0] if along_x else xs[i0]) - lo  # gallery's low side
        o0 = g0 + (n - door) // 2  # opening [o0, o0 + door)
        if along_x:
            cc.box(g0, q, o0, q + 2, value=False)
            cc.box(o0 + door, q, g0 + n, q + 2, value=False)
            record("doorways", o0, q, o0 + door, q + 2)
        else:
            cc.box(q, g0, q + 2, o0, value=False)
            cc.box(q, o0 + door, q + 2, g0 + n, value=False)
            record("doorways", q, o0, q + 2, o0 + door)
        features.append(centre)
        doors += 1

    first = edges[0][1]
    sx, sy = xs[0] * res, ys[0] * res
    if n % 2:  # odd width: the centre line runs through cell centres
        sx, sy = sx + 0.5 * res, sy + 0.5 * res
    heading = 0.0 if first == (1, 0) else 0.5 * math.pi
    world = c.world("tunnels", seed, Pose2(sx, sy, heading))
    degrees = [degree((i, j)) for i in range(nx) for j in range(ny)]
    world.features = {
        **boxes,
        "width_m": n * res,
        "junctions": {"T": degrees.count(3), "X": degrees.count(4)},
        "dead_ends": degrees.count(1),
        "loops": len(present) - (nx * ny - 1),
        "long_straight_m": float(gaps_x[long_gap]),
    }
    return world


def _levels(seed: int, incline: float = 15.0, roughness: float = 0.03) -> World:
    """Levels: two levels joined by a ramp, an upper gallery over a low underpass."""
    from mission.hardware.sim.levels_world import levels

    return levels(seed, incline, roughness)


GENERATORS: dict[str, Callable[..., World]] = {
    "office": office,
    "catacomb": catacomb,
    "cave": cave,
    "tunnels": tunnels,
    "levels": _levels,
}

#: exploration budgets (s) of the generators whose worlds need more than the configuration's
#: default (`executive.explore_time_s`, 300 s, sized for one floor); used when neither the
#: configuration nor ``--explore-time`` sets one, shown by ``ariadne world list``. A
#: `levels` world is two floors, ~240 m^2 of corridors and rooms joined by one ramp, ~200 m
#: of driving at 0.4 m/s to see both; the default tree's turn-back rule
#: (`behaviors.conditions.TurnBackDue`) ends the exploration earlier when the way home by
#: the rewind (which retraces the exploration, ~1.0-1.5 x its time) would not fit
#: `executive.mission_time_limit_s` (1800 s). README, Worlds with height: what the
#: campaign took
EXPLORE_TIME_S: dict[str, float] = {"levels": 750.0}

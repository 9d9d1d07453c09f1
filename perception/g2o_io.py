"""g2o pose-graph files (2D): ``VERTEX_SE2 id x y theta`` and
``EDGE_SE2 i j dx dy dtheta I11 I12 I13 I22 I23 I33`` (upper triangle of the information).

Other tags (``FIX``, ``ROBOTLASER1``, ``VERTEX_XY``...) are ignored when reading; malformed
SE2 lines raise :class:`~perception.errors.DataError` naming ``file:line``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from perception.errors import DataError
from perception.geometry import FloatArray, Pose2


@dataclass(slots=True)
class GraphEdge:
    """A relative-pose constraint ``delta = x_i^-1 x_j`` with its (3, 3) information.

    :param kind: ``odometry``, ``scan_match``, ``loop_closure``, ``false_loop_closure``
        (written to g2o as plain ``EDGE_SE2``).
    """

    i: int
    j: int
    delta: Pose2
    information: FloatArray
    kind: str = "odometry"
    robust: bool = False


@dataclass(slots=True)
class PoseGraph2D:
    vertices: dict[int, Pose2] = field(default_factory=dict)
    edges: list[GraphEdge] = field(default_factory=list)
    fixed: set[int] = field(default_factory=set)


def write_g2o(path: str | Path, vertices: Mapping[int, Pose2], edges: Iterable[GraphEdge]) -> Path:
    """Write vertices and edges as a 2D g2o file (vertex 0, or the first, is ``FIX``ed)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    lines = []
    for vid in sorted(vertices):
        v = vertices[vid]
        lines.append(f"VERTEX_SE2 {vid} {v.x:.6f} {v.y:.6f} {v.theta:.6f}")
    for e in edges:
        info = np.asarray(e.information, dtype=np.float64)
        up = [info[0, 0], info[0, 1], info[0, 2], info[1, 1], info[1, 2], info[2, 2]]
        lines.append(
            f"EDGE_SE2 {e.i} {e.j} {e.delta.x:.6f} {e.delta.y:.6f} {e.delta.theta:.6f} "
            + " ".join(f"{u:.6g}" for u in up)
        )
    if vertices:
        lines.append(f"FIX {min(vertices)}")
    p.write_text("\n".join(lines) + "\n")
    return p


def read_g2o(path: str | Path) -> PoseGraph2D:
    """Read the SE2 part of a g2o file.

    :raises DataError: unreadable file, malformed SE2 line, an edge to an unknown vertex,
        or no vertices.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise DataError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise DataError(f"{p}: not a text file") from None
    g = PoseGraph2D()
    for lineno, line in enumerate(text.splitlines(), start=1):
        t = line.split()
        if not t:
            continue
        try:
            if t[0] == "VERTEX_SE2":
                vals = [float(v) for v in t[2:5]]
                if len(vals) < 3 or not all(math.isfinite(v) for v in vals):
                    raise ValueError
                g.vertices[int(t[1])] = Pose2(*vals)
            elif t[0] == "EDGE_SE2":
                i, j = int(t[1]), int(t[2])
                vals = [float(v) for v in t[3:12]]
                if len(vals) < 9 or not all(math.isfinite(v) for v in vals):
                    raise ValueError
                a, b, c, d, e, f = vals[3:9]
                info = np.array([[a, b, c], [b, d, e], [c, e, f]])
                g.edges.append(GraphEdge(i, j, Pose2(*vals[:3]), info))
            elif t[0] == "FIX":
                g.fixed.update(int(v) for v in t[1:])
        except (ValueError, IndexError):
            raise DataError(f"{p}:{lineno}: malformed {t[0]} line") from None
    if not g.vertices:
        raise DataError(f"{p}: no VERTEX_SE2 in file")
    for edge in g.edges:
        if edge.i not in g.vertices or edge.j not in g.vertices:
            raise DataError(f"{p}: edge {edge.i}->{edge.j} refers to an unknown vertex")
    return g

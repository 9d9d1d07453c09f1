"""Pictures of simulated worlds (matplotlib, imported on use)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from mission.hardware.sim.world import World


@dataclass(frozen=True, slots=True)
class WorldSummary:
    """What ``ariadne world show`` reports about a world."""

    name: str
    seed: int
    source: str
    width_m: float
    height_m: float
    resolution_m: float
    free_area_m2: float
    wall_height_m: float
    start: tuple[float, float, float]
    mesh_triangles: int
    image: str | None = None


def summarize_world(world: World, image: Path | None = None) -> WorldSummary:
    g = world.grid
    return WorldSummary(
        name=world.name,
        seed=world.seed,
        source=world.source,
        width_m=g.width_m,
        height_m=g.height_m,
        resolution_m=g.resolution_m,
        free_area_m2=float(world.free_mask().sum()) * g.resolution_m**2,
        wall_height_m=world.wall_height_m,
        start=(world.start.x, world.start.y, world.start.theta),
        mesh_triangles=int(world.mesh().triangle.indices.shape[0]),
        image=str(image) if image is not None else None,
    )


def render_world(world: World, out_path: Path, dpi: int = 100) -> Path:
    """Save a top view of ``world`` (walls black, start pose as a red arrow) to ``out_path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = world.grid
    ox, oy = g.origin_xy
    fig, ax = plt.subplots(figsize=(8, 8 * g.height_m / max(g.width_m, 1e-9) + 0.5))
    ax.imshow(
        g.data >= 50,
        origin="lower",
        cmap="gray_r",
        extent=(ox, ox + g.width_m, oy, oy + g.height_m),
        interpolation="nearest",
    )
    s = world.start
    ax.arrow(s.x, s.y, math.cos(s.theta), math.sin(s.theta), color="red", width=0.15)
    ax.set_title(f"{world.name} (seed {world.seed})")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return out_path

"""Pictures of simulated worlds (matplotlib, imported on use)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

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
    features: dict[str, Any] = field(default_factory=dict)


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
        features=dict(world.features),
    )


def render_world(world: World, out_path: Path, dpi: int = 100) -> Path:
    """Save a top view of ``world`` (walls black, start pose as a red arrow) to ``out_path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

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
    for kind, color in (("pockets", "tab:orange"), ("doorways", "tab:blue")):
        for k, (x0, y0, x1, y1) in enumerate(world.features.get(kind, [])):
            ax.add_patch(
                Rectangle(
                    (x0, y0),
                    x1 - x0,
                    y1 - y0,
                    color=color,
                    alpha=0.6,
                    label=f"{kind[:-1]} ({len(world.features[kind])})" if k == 0 else None,
                )
            )
    if any(world.features.get(k) for k in ("pockets", "doorways")):
        ax.legend(loc="upper right", fontsize=8)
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

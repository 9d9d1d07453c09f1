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
    #: worlds with height: per level its name, free area (m^2), floor height range (m),
    #: steepest floor (deg) and the area with headroom below 1.5 m (m^2)
    levels: list[dict[str, Any]] = field(default_factory=list)


def level_summaries(world: World) -> list[dict[str, Any]]:
    """Per level of a world with height (`WorldSummary.levels`); empty for a flat world."""
    import numpy as np

    t = world.terrain
    if t is None:
        return []
    out = []
    cell = t.resolution_m**2
    for k, lv in enumerate(t.levels):
        if not lv.free.any():
            continue
        f = lv.floor_m[lv.free]
        out.append(
            {
                "level": k,
                "name": lv.name,
                "free_area_m2": round(float(lv.free.sum()) * cell, 2),
                "floor_min_m": round(float(f.min()), 3),
                "floor_max_m": round(float(f.max()), 3),
                "max_slope_deg": round(float(np.nanmax(t.slope_deg(k))), 1),
                "low_headroom_area_m2": round(
                    float((lv.free & (lv.headroom_m < 1.5)).sum()) * cell, 2
                ),
            }
        )
    return out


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
        levels=level_summaries(world),
    )


def render_world(world: World, out_path: Path, dpi: int = 100) -> Path:
    """Save a top view of ``world`` (walls black, start pose as a red arrow) to ``out_path``;
    a world with height gets one view per level (`render_levels`)."""
    if world.terrain is not None:
        return render_levels(world, out_path, dpi)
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


def render_levels(world: World, out_path: Path, dpi: int = 100) -> Path:
    """One top view per level of a world with height: the level's free cells coloured by
    floor height (one colour scale for all levels), rock grey, cells whose headroom is
    below 1.5 m hatched (underpasses), ramps outlined, the start on its level."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Rectangle

    terrain = world.terrain
    g = world.grid
    ox, oy = g.origin_xy
    extent = (ox, ox + g.width_m, oy, oy + g.height_m)
    n = len(terrain.levels)
    lo = min(float(np.min(lv.floor_m[lv.free])) for lv in terrain.levels if lv.free.any())
    hi = max(float(np.max(lv.floor_m[lv.free])) for lv in terrain.levels if lv.free.any())
    aspect = g.height_m / max(g.width_m, 1e-9)
    fig, axes = plt.subplots(1, n, figsize=(6.5 * n, 6.5 * aspect + 1.0), squeeze=False)
    image = None
    for k, (ax, lv) in enumerate(zip(axes[0], terrain.levels, strict=True)):
        ax.imshow(~lv.free, origin="lower", cmap="Greys", vmin=0, vmax=3, extent=extent)
        z = np.where(lv.free, lv.floor_m, np.nan)
        image = ax.imshow(
            z, origin="lower", cmap="viridis", vmin=lo, vmax=max(hi, lo + 1e-3), extent=extent,
            interpolation="nearest",
        )  # fmt: skip
        low = lv.free & (lv.headroom_m < 1.5)
        if low.any():
            ax.contourf(
                low.astype(float), levels=[0.5, 1.5], colors="none", hatches=["////"],
                extent=extent, origin="lower",
            )  # fmt: skip
            ax.contour(low.astype(float), levels=[0.5], colors="white", linewidths=0.8,
                       extent=extent, origin="lower")  # fmt: skip
        for ramp in world.features.get("ramps", []):
            x0, y0, x1, y1 = ramp["box"]
            ax.add_patch(
                Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="orange", lw=1.5)
            )
        if k == world.start_level:
            s = world.start
            ax.arrow(s.x, s.y, math.cos(s.theta), math.sin(s.theta), color="red", width=0.15)
        area = float(lv.free.sum()) * g.resolution_m**2
        ax.set_title(f"level {k} ({lv.name}): {area:.0f} m^2")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    if image is not None:
        fig.colorbar(image, ax=list(axes[0]), shrink=0.8, label="floor height [m]")
    fig.suptitle(f"{world.name} (seed {world.seed}): ramps outlined, headroom < 1.5 m hatched")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return out_path

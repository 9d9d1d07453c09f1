"""``ariadne world``: list the world generators and draw a world."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer


def register(app: typer.Typer) -> None:
    group = typer.Typer(
        help="Simulated worlds: generators and map_server files.", no_args_is_help=True
    )

    @group.command("list")
    def list_worlds(
        json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    ) -> None:
        """List the world generators."""
        from mission.commands.common import print_json
        from mission.hardware.sim.world import (
            WORLD_GENERATORS,
            generator_options,
            world_explore_time_s,
        )

        rows = {
            name: (fn.__doc__ or "").strip().splitlines()[0]
            for name, fn in WORLD_GENERATORS.items()
        }
        options = {name: generator_options(name) for name in WORLD_GENERATORS}
        budgets = {name: world_explore_time_s(name) for name in WORLD_GENERATORS}
        if json_out:
            print_json({"generators": rows, "options": options, "explore_time_s": budgets})
            return
        for name, doc in rows.items():
            typer.echo(f"{name:10s} {doc}")
            if options[name]:
                opts = ":".join(f"{k}={v}" for k, v in options[name].items())
                typer.echo(f"{'':10s} options (defaults): {name}:{opts}")
            if budgets[name] is not None:
                typer.echo(
                    f"{'':10s} exploration budget: {budgets[name]:g} s"
                    " (when the configuration and --explore-time set none)"
                )
        typer.echo(
            "or a ROS map_server YAML file (image, resolution, origin, wall_height_m, start),"
            " or a multi-level YAML (levels: one image per level, floor and headroom)"
        )

    @group.command("show")
    def show(
        world: Annotated[
            str,
            typer.Argument(
                help="Generator name (with options: tunnels:width=0.9) or map_server YAML file."
            ),
        ],
        seed: Annotated[int, typer.Option("--seed", min=0, help="Generator seed.")] = 1,
        out: Annotated[Path | None, typer.Option("--out", help="Write a PNG picture here.")] = None,
        json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    ) -> None:
        """Describe a world and optionally draw it (--out world.png)."""
        from mission.commands.common import print_json
        from mission.hardware.sim.render import render_world, summarize_world
        from mission.hardware.sim.world import load_world

        w = load_world(world, seed)
        if out is not None:
            render_world(w, out)
        summary = summarize_world(w, out)
        if json_out:
            print_json(summary)
            return
        s = summary
        typer.echo(
            f"{s.name} (seed {s.seed}): {s.width_m:.1f} x {s.height_m:.1f} m at {s.resolution_m} m, "
            f"free {s.free_area_m2:.0f} m^2, walls {s.wall_height_m} m, "
            f"start ({s.start[0]:.2f}, {s.start[1]:.2f}, {s.start[2]:.2f}), "
            f"{s.mesh_triangles} triangles" + (f"; picture {s.image}" if s.image else "")
        )
        f = s.features
        if f:
            parts = [f"gallery width {f['width_m']:.2f} m"] if "width_m" in f else []
            for kind in ("pockets", "doorways", "pillars"):
                if kind in f:
                    parts.append(f"{len(f[kind])} {kind}")
            if "junctions" in f:
                parts.append(f"{f['junctions']['T']} T- and {f['junctions']['X']} X-junctions")
            for kind, unit in (("dead_ends", "dead ends"), ("loops", "loops")):
                if kind in f:
                    parts.append(f"{f[kind]} {unit}")
            if "long_straight_m" in f:
                parts.append(f"straights up to {f['long_straight_m']:.1f} m")
            if parts:
                typer.echo("features: " + ", ".join(parts))
        for lv in s.levels:
            typer.echo(
                f"level {lv['level']} ({lv['name']}): {lv['free_area_m2']:.0f} m^2, floor "
                f"{lv['floor_min_m']:.2f} to {lv['floor_max_m']:.2f} m, steepest "
                f"{lv['max_slope_deg']:.1f} deg, {lv['low_headroom_area_m2']:.1f} m^2 under "
                "1.5 m headroom"
            )

    @group.command("save")
    def save(
        world: Annotated[str, typer.Argument(help="Generator name (with options) or world file.")],
        out: Annotated[Path, typer.Option("--out", help="Directory to write the files into.")],
        seed: Annotated[int, typer.Option("--seed", min=0, help="Generator seed.")] = 1,
    ) -> None:
        """Write a world as map files: map_server YAML + PGM, or for a world with height
        the multi-level YAML with one image per level (README "Worlds with height")."""
        from mission.hardware.sim.world import load_world, world_explore_time_s

        w = load_world(world, seed)
        budget = world_explore_time_s(world)  # a saved world explores as the generated one
        if w.terrain is not None:
            from mission.hardware.sim.levels_file import write_levels_world

            path = write_levels_world(w, out, budget)
        else:
            from perception.grid import write_map_server

            stem = "".join(c if c.isalnum() or c in "-_." else "_" for c in w.name)
            extra: dict[str, Any] = {
                "wall_height_m": w.wall_height_m,
                "start": [w.start.x, w.start.y, w.start.theta],
            }
            if budget is not None:
                extra["explore_time_s"] = budget
            path, _ = write_map_server(w.grid, Path(out) / f"{stem}.yaml", extra)
        typer.echo(str(path))

    app.add_typer(group, name="world")

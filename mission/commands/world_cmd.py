"""``ariadne world``: list the world generators and draw a world."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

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
        from mission.hardware.sim.world import WORLD_GENERATORS

        rows = {
            name: (fn.__doc__ or "").strip().splitlines()[0]
            for name, fn in WORLD_GENERATORS.items()
        }
        if json_out:
            print_json({"generators": rows})
            return
        for name, doc in rows.items():
            typer.echo(f"{name:10s} {doc}")
        typer.echo(
            "or a ROS map_server YAML file (image, resolution, origin, wall_height_m, start)"
        )

    @group.command("show")
    def show(
        world: Annotated[str, typer.Argument(help="Generator name or map_server YAML file.")],
        seed: Annotated[int, typer.Option("--seed", help="Generator seed.")] = 1,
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

    app.add_typer(group, name="world")

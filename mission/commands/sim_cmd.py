"""``ariadne sim``: drive the kinematic simulator open-loop (``sim drive``).

``sim_group`` is defined at module level so other command modules (e.g. ``sim serve`` of the
ROS 2 backend) can add commands to it: ``from mission.commands.sim_cmd import sim_group``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

sim_group = typer.Typer(help="The kinematic simulator.", no_args_is_help=True)


@sim_group.command("drive")
def drive_cmd(
    commands: Annotated[
        str,
        typer.Option("--commands", help='Segments "v,w,seconds;..." (m/s, rad/s, s).'),
    ],
    world: Annotated[
        str | None, typer.Option("--world", help="Generator name or map_server YAML.")
    ] = None,
    seed: Annotated[int | None, typer.Option("--seed", min=0, help="World and noise seed.")] = None,
    record: Annotated[
        Path | None, typer.Option("--record", help="Write TUM trajectories and PCD clouds here.")
    ] = None,
    config: Annotated[Path | None, typer.Option("--config", help="YAML configuration.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Drive open-loop and report distance, final odometry error and collisions."""
    from mission.commands.common import load_config_option, print_json
    from mission.hardware.sim.drive import drive, parse_commands

    cfg = load_config_option(config)
    segments = parse_commands(commands)
    update: dict[str, object] = {}
    if world is not None:
        update["world"] = world
    if seed is not None:
        update["seed"] = seed
    if update:
        cfg = cfg.model_copy(update={"simulator": cfg.simulator.model_copy(update=update)})
    result = drive(cfg, segments, record_dir=record)
    if json_out:
        print_json(result)
        return
    r = result
    typer.echo(
        f"{r.world} seed {r.seed}: drove {r.distance_m:.2f} m in {r.duration_s:.1f} s; "
        f"odometry error {r.odometry_error_m:.3f} m, heading error "
        f"{r.heading_error_rad:.4f} rad; collisions {r.collisions}"
        + (f"; recorded {r.clouds} clouds to {r.record_dir}" if r.record_dir else "")
    )


def register(app: typer.Typer) -> None:
    app.add_typer(sim_group, name="sim")

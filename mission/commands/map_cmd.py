"""``ariadne map build`` and ``ariadne map evaluate`` (offline SLAM on recorded laser logs).

Thin adapters: each command calls one library function (`perception.world_model.
build_map_from_log`, `perception.evaluation.relative_pose_error`) and prints its result.
Only typer and the standard library are imported at module level.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mission.commands.common import load_config_option, positive, print_json

map_app = typer.Typer(
    name="map",
    help="Build maps from recorded laser logs and evaluate trajectories.",
    no_args_is_help=True,
)


@map_app.command("build")
def build(
    dataset: Annotated[Path, typer.Argument(help="CARMEN log (plain, .gz or .bz2).")],
    out: Annotated[Path, typer.Option("--out", help="Output directory.")],
    config: Annotated[
        Path | None, typer.Option("--config", help="Ariadne configuration YAML (mapping, slam).")
    ] = None,
    frontend: Annotated[
        str | None,
        typer.Option(
            "--frontend",
            help="graph-slam (scan matching, loop closures, GTSAM), map-matching (sonar paper"
            " 3.2) or odometry; default: slam.frontend of the configuration.",
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """SLAM over a log: raw odometry in; map, trajectories (TUM) and graph (g2o) out."""
    from perception.errors import InputError
    from perception.world_model import build_map_from_log

    if not dataset.is_file():
        raise InputError(f"{dataset}: no such file")
    cfg = load_config_option(config)
    slam = cfg.slam
    if frontend is not None:
        choices = {
            "graph-slam": "graph_slam",
            "map-matching": "map_matching",
            "odometry": "odometry",
        }
        key = frontend.replace("_", "-")
        if key not in choices:
            raise InputError(
                f"--frontend {frontend}: unknown front-end (choose {', '.join(choices)})"
            )
        slam = slam.model_copy(update={"frontend": choices[key]})
    from mission.commands.replay_cmd import exit_code, offline_run

    with offline_run("map build", "scans", as_json) as (stop, progress):
        result = build_map_from_log(
            dataset,
            out,
            mapping=cfg.mapping,
            slam=slam,
            map_matching=cfg.map_matching,
            stop=stop,
            progress=progress,
        )
    code = exit_code(result.completed, result.input_error)
    if as_json:
        print_json(result)
        if code:
            raise typer.Exit(code)
        return
    if not result.completed:
        typer.echo(
            f"ariadne: error: map build stopped after {result.scans_processed} of"
            f" {result.scans_total} scans: {result.reason} (partial results in {result.out_dir})",
            err=True,
        )
    if result.frontend == "map_matching":
        typer.echo(
            f"{result.dataset}: map matching over {result.scans_used}/{result.scans_total}"
            f" scans, {result.map_matching_corrections} corrections"
            f" ({result.map_matching_corridor_corrections} across a corridor only) of"
            f" {result.map_matching_attempts} attempts, total {result.total_time_s:.1f} s"
        )
        typer.echo(
            f"wrote {result.out_dir}: map.pgm map.yaml odometry.tum trajectory.tum graph.g2o"
        )
        return
    typer.echo(
        f"{result.dataset}: {result.scans_used}/{result.scans_total} scans, "
        f"{result.keyframes} keyframes, loop closures {result.loop_closures_accepted} accepted / "
        f"{result.loop_closures_rejected} rejected, skipped lines {result.skipped_lines}, "
        f"optimisation {result.optimisation_time_s:.2f} s, total {result.total_time_s:.1f} s"
    )
    typer.echo(f"wrote {result.out_dir}: map.pgm map.yaml odometry.tum trajectory.tum graph.g2o")
    if code:
        raise typer.Exit(code)


@map_app.command("evaluate")
def evaluate(
    trajectory: Annotated[Path, typer.Argument(help="TUM trajectory file.")],
    relations: Annotated[Path, typer.Argument(help="Kümmerle et al. .relations file.")],
    tolerance: Annotated[
        float,
        typer.Option(
            "--tolerance",
            callback=positive,
            help="Stamp matching tolerance, seconds.",
        ),
    ] = 0.01,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Relative pose error of a trajectory against ground-truth relations (Kümmerle 2009)."""
    from perception.evaluation import relative_pose_error
    from perception.trajectory_io import read_relations, read_tum

    result = relative_pose_error(read_tum(trajectory), read_relations(relations), tolerance)
    if as_json:
        print_json(result)
        return
    typer.echo(
        f"translational error {result.translational_error_mean_m:.4f} "
        f"+- {result.translational_error_std_m:.4f} m, rotational error "
        f"{result.rotational_error_mean_rad:.4f} +- {result.rotational_error_std_rad:.4f} rad "
        f"({result.relations_used}/{result.relations_total} relations)"
    )


def register(app: typer.Typer) -> None:
    app.add_typer(map_app, name="map")

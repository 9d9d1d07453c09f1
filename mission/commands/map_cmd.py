"""``ariadne map build`` and ``ariadne map evaluate`` (offline SLAM on recorded laser logs).

Thin adapters: each command calls one library function (`perception.offline_slam.
build_map_from_log`, `perception.evaluation.relative_pose_error`) and prints its result.
Only typer and the standard library are imported at module level.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mission.commands.common import load_config_option, positive, print_json

_FILES = "map.pgm map.yaml odometry.tum trajectory.tum slam.tum graph.g2o keyframes/ state.json"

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
    check: Annotated[
        bool,
        typer.Option(
            "--check/--no-check",
            help="Run the map consistency test on the built map (the settings of replay and"
            " of `ariadne check OUT`).",
        ),
    ] = True,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """SLAM over a log: raw odometry in; map, trajectories (TUM), graph (g2o) and the
    consistency verdict out (the offline pipeline of `ariadne replay`)."""
    from perception.errors import InputError
    from perception.offline_slam import build_map_from_log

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
    from mission.config import dump_config

    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(dump_config(cfg.model_copy(update={"slam": slam})))
    with offline_run("map build", "scans", as_json) as (stop, progress):
        result = build_map_from_log(
            dataset,
            out,
            mapping=cfg.mapping,
            slam=slam,
            map_matching=cfg.map_matching,
            stop=stop,
            progress=progress,
            registration=cfg.registration,
            consistency=cfg.consistency if check else None,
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
        typer.echo(f"wrote {result.out_dir}: {_FILES}")
        return
    typer.echo(
        f"{result.dataset}: {result.scans_used}/{result.scans_total} scans, "
        f"{result.keyframes} keyframes, loop closures {result.loop_closures_accepted} accepted / "
        f"{result.loop_closures_rejected} rejected, skipped lines {result.skipped_lines}, "
        f"optimisation {result.optimisation_time_s:.2f} s, total {result.total_time_s:.1f} s"
    )
    if result.consistent is not None:
        verdict = "CONSISTENT" if result.consistent else "INCONSISTENT"
        typer.echo(
            f"consistency: {verdict} ({result.scans_tested} scans, {result.pairs_tested} pairs,"
            f" {result.pairs_failed} failed, {len(result.inconsistent_scans)} inconsistent"
            f" scans; max range {result.consistency_max_range_m:g} m)"
        )
    if result.transient_points_removed:
        typer.echo(
            f"transient filter: {result.transient_points_removed} points removed from"
            f" {result.transient_scans_affected} keyframe scans (ids in --json)"
        )
    typer.echo(f"wrote {result.out_dir}: {_FILES}")
    if code:
        raise typer.Exit(code)


@map_app.command("to-bag")
def to_bag(
    dataset: Annotated[Path, typer.Argument(help="CARMEN log (plain, .gz or .bz2).")],
    bag: Annotated[
        Path, typer.Argument(help="Bag to write: NAME.bag (ROS 1) or a directory (ROS 2).")
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Write a log as a bag (/odom: the laser poses, /scan: the scans) for `ariadne replay`."""
    from mission.hardware.bag import write_bag_from_log
    from perception.errors import InputError

    if not dataset.is_file():
        raise InputError(f"{dataset}: no such file")
    summary = write_bag_from_log(dataset, bag)
    if as_json:
        print_json(summary)
        return
    kind = "ROS 1" if summary.ros1 else "ROS 2"
    typer.echo(
        f"wrote {summary.bag} ({kind}): {summary.scans} scans on /scan, {summary.odometry}"
        f" odometry messages on /odom, header stamps: {summary.stamps}"
    )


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
    reference: Annotated[
        Path | None,
        typer.Option(
            "--reference",
            help="TUM trajectory taken as ground truth over the relations' stamp pairs (e.g."
            " map build's trajectory.tum, to score a replay of the same data against it).",
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Relative pose error of a trajectory against ground-truth relations (Kümmerle 2009)."""
    from perception.evaluation import relations_from_reference, relative_pose_error
    from perception.trajectory_io import read_relations, read_tum

    rels = read_relations(relations)
    if reference is not None:
        rels = relations_from_reference(read_tum(reference), rels, tolerance)
    result = relative_pose_error(read_tum(trajectory), rels, tolerance)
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

"""``ariadne replay BAG``: map a recorded bag offline, test its consistency, write a recording."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated

import typer


@contextlib.contextmanager
def offline_progress(
    description: str, unit: str, quiet: bool
) -> Iterator[Callable[[int, int | None], None] | None]:
    """A rich progress bar with an ETA on stderr for ``callback(done, total)`` (a long map
    build or replay); ``None`` with ``--json`` or when stderr is not a terminal. Redrawn at
    most 10 times a second however often it is called."""
    if quiet:
        yield None
        return
    from rich.console import Console

    console = Console(stderr=True)
    if not console.is_terminal:
        yield None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(
        TextColumn(f"[bold]{description}"),
        BarColumn(),
        TextColumn(f"{{task.completed}}/{{task.total}} {unit}"),
        TimeRemainingColumn(),
        console=console,
        transient=True,
    ) as bar:
        task = bar.add_task(description, total=None)
        last = [0.0]

        def update(done: int, total: int | None) -> None:
            now = time.monotonic()
            if now - last[0] >= 0.1 or done == total:
                last[0] = now
                bar.update(task, completed=done, total=total)

        yield update


@contextlib.contextmanager
def offline_run(
    description: str, unit: str, quiet: bool
) -> Iterator[tuple[Callable[[], str | None], Callable[[int, int | None], None] | None]]:
    """What a long offline command (map build, replay) runs inside: Ctrl-C / SIGTERM stop
    at the next frame with partial results (issue 22; `perception.offline.stop_on_signals`)
    and the progress bar (`offline_progress`). Yields ``(stop, progress)``."""
    from perception.offline import stop_on_signals

    with stop_on_signals() as stop, offline_progress(description, unit, quiet) as progress:
        yield stop, progress


def exit_code(completed: bool, input_error: bool) -> int:
    """A run that ended early still wrote what it computed: exit 1 (2 for bad input)."""
    return 0 if completed else (2 if input_error else 1)


def register(app: typer.Typer) -> None:
    @app.command("replay")
    def replay(
        bag: Annotated[Path, typer.Argument(help="ROS 2 bag directory/.db3/.mcap or ROS 1 .bag.")],
        topics: Annotated[
            str | None,
            typer.Option(
                help="Role=topic list, e.g. odom=/odom,scan=/scan (roles: odom, scan, cloud)."
            ),
        ] = None,
        out: Annotated[
            Path | None, typer.Option(help="Recording directory (default: replay_<bag name>).")
        ] = None,
        reference: Annotated[
            Path | None,
            typer.Option(help="map_server YAML to compare the map with (overlap after alignment)."),
        ] = None,
        config: Annotated[
            Path | None, typer.Option("--config", help="YAML configuration file.")
        ] = None,
        json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    ) -> None:
        """Build the map of BAG, run the map consistency test and write a recording."""
        from mission.commands.common import load_config_option, print_json
        from mission.hardware.bag import parse_topics
        from mission.replay import replay_bag

        cfg = load_config_option(config)
        out_dir = out if out is not None else Path(f"replay_{bag.resolve().name.split('.')[0]}")
        with offline_run("replay", "observations", json_out) as (stop, progress):
            result = replay_bag(
                bag,
                out_dir,
                cfg,
                topics=parse_topics(topics),
                reference_yaml=reference,
                stop=stop,
                progress=progress,
            )
        code = exit_code(result.completed, result.input_error)
        if json_out:
            print_json(result)
            if code:
                raise typer.Exit(code)
            return
        if not result.completed:
            total = "?" if result.observations_total is None else result.observations_total
            typer.echo(
                f"ariadne: error: replay stopped after {result.observations} of {total}"
                f" observations: {result.reason} (partial results in {result.out_dir})",
                err=True,
            )
        verdict = {True: "CONSISTENT", False: "INCONSISTENT", None: "not tested"}[result.consistent]
        typer.echo(
            f"{result.bag}: {result.observations} observations over {result.duration_s:.1f} s, "
            f"{result.keyframes} keyframes, {result.odometry_length_m:.1f} m travelled"
        )
        typer.echo(
            f"map {result.map_shape[1]}x{result.map_shape[0]} cells at {result.map_resolution_m} m: "
            f"{result.occupied_cells} occupied, {result.free_cells} free"
        )
        typer.echo(
            f"consistency: {verdict} ({result.scans_tested} scans, {result.pairs_tested} pairs, "
            f"{result.pairs_failed} failed, {len(result.inconsistent_scans)} inconsistent scans)"
        )
        if result.comparison is not None:
            c = result.comparison
            typer.echo(
                f"reference overlap: {100 * c['overlap']:.1f}% of occupied cells within "
                f"{c['tolerance_m']} m (runner-up alignment {100 * c['runner_up_overlap']:.1f}%)"
            )
        typer.echo(f"recording: {result.out_dir}")
        if code:
            raise typer.Exit(code)

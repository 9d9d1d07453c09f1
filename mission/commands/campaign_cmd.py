"""``ariadne campaign``: compare homing trees over many randomized missions."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    @app.command("campaign")
    def campaign(
        trees: Annotated[
            str, typer.Option(help="Comma-separated tree names or files.")
        ] = "default",
        worlds: Annotated[
            str, typer.Option(help="Comma-separated world names or map YAML files.")
        ] = "office",
        seeds: Annotated[str, typer.Option(help="Seeds, e.g. 1-50 or 1,3,7.")] = "1-5",
        faults: Annotated[str, typer.Option(help="Comma-separated: none or fault specs.")] = "none",
        explore_time: Annotated[
            float | None, typer.Option("--explore-time", help="Exploration budget, s.")
        ] = None,
        jobs: Annotated[
            int, typer.Option(help="Missions in parallel (local pool).")
        ] = os.cpu_count() or 1,
        scheduler: Annotated[
            str | None, typer.Option(help="Dask scheduler, tcp://HOST:PORT.")
        ] = None,
        out: Annotated[Path, typer.Option(help="Campaign folder (resumable).")] = Path(
            "runs/campaign"
        ),
        timeout: Annotated[float, typer.Option(help="Wall-clock limit per mission, s.")] = 900.0,
        config: Annotated[
            Path | None, typer.Option("--config", help="Configuration for every mission.")
        ] = None,
        report: Annotated[bool, typer.Option(help="Write PNG plots into OUT.")] = True,
        json_out: Annotated[
            bool, typer.Option("--json", help="Print the summary as JSON.")
        ] = False,
    ) -> None:
        """Run trees x worlds x seeds x faults, one process per mission; print a table per tree."""
        import time

        from mission.campaign import (
            CampaignSettings,
            expand,
            parse_list,
            parse_seeds,
            run_campaign,
            summarize,
        )
        from mission.commands.common import print_json
        from perception.errors import InputError

        if jobs < 1:
            raise InputError(f"--jobs must be at least 1, got {jobs}")
        specs = expand(
            parse_list(trees, "--trees"),
            parse_list(worlds, "--worlds"),
            parse_seeds(seeds),
            parse_list(faults, "--faults"),
        )
        if config is not None and not config.is_file():
            raise InputError(f"{config}: configuration file not found")
        settings = CampaignSettings(explore_time_s=explore_time, timeout_s=timeout, config=config)
        t0 = time.perf_counter()
        if json_out:
            rows = run_campaign(specs, settings, out, jobs=jobs, scheduler=scheduler)
        else:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            with Progress(
                TextColumn("[bold]campaign"),
                BarColumn(),
                TextColumn("{task.completed}/{task.total}"),
                TextColumn("{task.fields[home]}"),
                TimeRemainingColumn(),
            ) as progress:
                task = progress.add_task("missions", total=len(specs), home="")
                home = [0]

                def on_result(row: dict, done: int, total: int) -> None:
                    home[0] += row.get("outcome") == "home"
                    progress.update(task, completed=done, home=f"home {home[0]}/{done}")

                rows = run_campaign(
                    specs, settings, out, jobs=jobs, scheduler=scheduler, on_result=on_result
                )
        summary = summarize(rows)
        summary["wall_time_s"] = time.perf_counter() - t0
        summary["results"] = str(out / "results.jsonl")
        if report:
            from mission.campaign_report import write_report

            summary["plots"] = [str(p) for p in write_report(rows, out)]
        if json_out:
            print_json(summary)
        else:
            _print_table(summary)

    def _print_table(summary: dict) -> None:
        from rich.console import Console
        from rich.table import Table

        def pct(v: float | None) -> str:
            return "-" if v is None else f"{100 * v:.0f} %"

        def num(v: float | None, fmt: str = ".2f") -> str:
            return "-" if v is None else format(v, fmt)

        table = Table(title=f"{summary['missions']} missions")
        for col in (
            "tree",
            "home (95 % CI)",
            "modes",
            "fault det.",
            "false alarm",
            "coll.",
            "final dist m",
            "rewind dev m (med/p95)",
            "mission s",
            "wall s",
        ):
            table.add_column(col)
        for tree, s in summary["trees"].items():
            lo, hi = s["home_rate_ci95"]
            table.add_row(
                tree,
                f"{s['home']}/{s['missions']} ({pct(lo)}-{pct(hi)})",
                " ".join(f"{k}:{v}" for k, v in sorted(s["homing_modes"].items())),
                pct(s["fault_detection_rate"]),
                pct(s["false_alarm_rate"]),
                str(s["collisions"]),
                num(s["final_distance_median_m"]),
                f"{num(s['rewind_deviation_median_m'], '.3f')}/{num(s['rewind_deviation_p95_m'], '.3f')}",
                num(s["mission_time_mean_s"], ".0f"),
                num(s["wall_time_mean_s"], ".1f"),
            )
        import shutil

        # Wide enough for every column even when printing into a pipe or a CI log.
        Console(width=max(shutil.get_terminal_size((150, 24)).columns, 150)).print(table)
        typer.echo(f"results: {summary['results']}")

"""``ariadne campaign``: compare homing trees over many randomized missions."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from mission.commands.common import finite, positive


def register(app: typer.Typer) -> None:
    group = typer.Typer(
        help="Compare homing trees over many randomized missions; `campaign report DIR` "
        "rewrites the report of an existing campaign."
    )
    app.add_typer(group, name="campaign")

    @group.callback(invoke_without_command=True)
    def campaign(
        ctx: typer.Context,
        trees: Annotated[
            str, typer.Option(help="Comma-separated tree names or files.")
        ] = "default",
        worlds: Annotated[
            str, typer.Option(help="Comma-separated world names or map YAML files.")
        ] = "office",
        seeds: Annotated[str, typer.Option(help="Seeds, e.g. 1-50 or 1,3,7.")] = "1-5",
        faults: Annotated[str, typer.Option(help="Comma-separated: none or fault specs.")] = "none",
        explore_time: Annotated[
            float | None,
            typer.Option("--explore-time", min=0, callback=finite, help="Exploration budget, s."),
        ] = None,
        jobs: Annotated[
            int, typer.Option(min=1, help="Missions in parallel (local pool).")
        ] = os.cpu_count() or 1,
        scheduler: Annotated[
            str | None, typer.Option(help="Dask scheduler, tcp://HOST:PORT.")
        ] = None,
        out: Annotated[Path, typer.Option(help="Campaign folder (resumable).")] = Path(
            "runs/campaign"
        ),
        timeout: Annotated[
            float,
            typer.Option(callback=positive, help="Wall-clock limit per mission, s."),
        ] = 900.0,
        config: Annotated[
            Path | None, typer.Option("--config", help="Configuration for every mission.")
        ] = None,
        report: Annotated[
            bool, typer.Option(help="Write OUT/report.html and the PNG plots.")
        ] = True,
        fork_server: Annotated[
            bool,
            typer.Option(
                help="Fork each mission process from a warmed-up server (no start-up per"
                " mission, the same isolation); --no-fork-server starts each afresh."
            ),
        ] = True,
        json_out: Annotated[
            bool, typer.Option("--json", help="Print the summary as JSON.")
        ] = False,
    ) -> None:
        """Run trees x worlds x seeds x faults, one process per mission; print a table per
        tree and write OUT/report.html."""
        if ctx.invoked_subcommand is not None:
            return
        import time

        from mission.campaign import (
            CampaignSettings,
            expand,
            load_results,
            parse_list,
            parse_seeds,
            run_campaign,
            summarize,
        )
        from mission.commands.common import print_json
        from perception.errors import InputError

        order = {
            "trees": parse_list(trees, "--trees"),
            "worlds": parse_list(worlds, "--worlds"),
            "faults": parse_list(faults, "--faults"),
        }
        specs = expand(order["trees"], order["worlds"], parse_seeds(seeds), order["faults"])
        if config is not None and not config.is_file():
            raise InputError(f"{config}: configuration file not found")
        settings = CampaignSettings(
            explore_time_s=explore_time, timeout_s=timeout, config=config, fork_server=fork_server
        )
        command = ["ariadne", "campaign", "--trees", trees, "--worlds", worlds, "--seeds", seeds]
        command += ["--faults", faults]
        if explore_time is not None:
            command += ["--explore-time", f"{explore_time:g}"]
        if timeout != 900.0:
            command += ["--timeout", f"{timeout:g}"]
        if config is not None:
            command += ["--config", str(config)]
        if not fork_server:
            command += ["--no-fork-server"]
        _write_campaign_record(
            out,
            [*command, "--out", str(out)],
            order,
            {"explore_time_s": explore_time, "config": None if config is None else str(config)},
        )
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
                # missions already in results.jsonl (a resumed campaign) count from the start
                wanted = {s.key for s in specs}
                done = [r for r in load_results(out / "results.jsonl") if r.get("key") in wanted]
                home = [sum(r.get("outcome") == "home" for r in done)]
                task = progress.add_task(
                    "missions",
                    total=len(specs),
                    completed=len(done),
                    home=f"home {home[0]}/{len(done)}" if done else "",
                )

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
            summary.update(_write_report(rows, out))
        if json_out:
            print_json(summary)
        else:
            _print_table(summary)

    @group.command("report")
    def report_cmd(
        directory: Annotated[Path, typer.Argument(help="Campaign folder (holds results.jsonl).")],
        json_out: Annotated[
            bool, typer.Option("--json", help="Print the summary as JSON.")
        ] = False,
    ) -> None:
        """(Re)write DIR/report.html and the PNG plots from DIR/results.jsonl."""
        from mission.campaign import numbered_results, summarize
        from mission.commands.common import print_json
        from perception.errors import InputError

        results = directory / "results.jsonl"
        if not results.is_file():
            raise InputError(f"{results}: not found (is {directory} a campaign folder?)")
        rows = []
        for n, r in numbered_results(results):
            if not isinstance(r, dict) or not {"key", "tree", "world", "seed"} <= r.keys():
                raise InputError(f"{results}:{n}: not a mission result (key, tree, world, seed)")
            rows.append(r)
        if not rows:
            raise InputError(f"{results}: no mission results in it")
        summary = summarize(rows)
        summary["results"] = str(results)
        summary.update(_write_report(rows, directory))
        if json_out:
            print_json(summary)
        else:
            _print_table(summary)

    def _write_report(rows: list, out: Path) -> dict:
        from mission.campaign_report import REPORT_NAME, write_report

        paths = write_report(rows, out)
        return {
            "report": str(out / REPORT_NAME),
            "plots": [str(p) for p in paths if p.suffix == ".png"],
        }

    def _write_campaign_record(out: Path, command: list[str], order: dict, mission: dict) -> None:
        """``OUT/campaign.json``: the command that started (or resumed) the campaign, the
        order of its trees, worlds and faults and the settings of every mission, for the
        report (its header, its order, the command that reproduces a mission)."""
        import json

        out.mkdir(parents=True, exist_ok=True)
        record = {"command": command, "order": order, "mission": mission}
        (out / "campaign.json").write_text(json.dumps(record, indent=2) + "\n")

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
                pct(s["fault_detection_rate"])
                + (f" ({s['faults_not_applied']} n/a)" if s.get("faults_not_applied") else ""),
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
        skipped = sum(int(s.get("faults_not_applied", 0)) for s in summary["trees"].values())
        if skipped:
            typer.echo(
                f"fault det.: of the missions whose fault was applied; {skipped} (n/a) ended"
                " before their fault's time"
            )
        typer.echo(f"results: {summary['results']}")
        if summary.get("report"):
            typer.echo(f"report: {summary['report']}")

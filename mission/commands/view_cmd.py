"""``ariadne view DIR``: open a mission recording in Rerun's viewer."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer


def register(app: typer.Typer) -> None:
    @app.command("view")
    def view(
        directory: Annotated[Path, typer.Argument(help="A mission recording directory.")],
        web: Annotated[
            bool,
            typer.Option("--web", help="Serve Rerun's web viewer on this machine; print its URL."),
        ] = False,
        no_open: Annotated[
            bool, typer.Option("--no-open", help="Only write DIR/mission.rrd; open nothing.")
        ] = False,
        rebuild: Annotated[
            bool, typer.Option("--rebuild", help="Rewrite mission.rrd from the recording's files.")
        ] = False,
        port: Annotated[
            int | None,
            typer.Option("--port", min=1, max=65535, help="Web viewer port (--web; default free)."),
        ] = None,
    ) -> None:
        """Open a recording in Rerun (writes DIR/mission.rrd first if it has none).

        Recordings made before mission.rrd existed get it rebuilt from their files: the
        trajectories, keyframe clouds, map, tree statuses and event log.
        """
        import subprocess

        from perception.errors import InputError

        if not directory.is_dir():
            raise InputError(f"{directory}: no such recording directory")
        rrd = directory / "mission.rrd"
        if rebuild or not rrd.is_file():
            from mission.viewer.replay import write_rrd

            console_progress = _progress()
            if console_progress is None:
                write_rrd(directory)
            else:
                with console_progress as progress:
                    task = progress.add_task("mission.rrd", total=None)

                    def update(done: int, total: int) -> None:
                        progress.update(task, completed=done, total=total)

                    write_rrd(directory, progress=update)
            typer.echo(f"wrote {rrd}")
        if no_open:
            return
        if web:
            import time

            from mission.viewer.web import serve_web_viewer

            with serve_web_viewer(rrd, web_port=port) as viewer:
                typer.echo(f"Rerun web viewer: {viewer.url}  (Ctrl-C stops it)")
                try:
                    while viewer.process.poll() is None:
                        time.sleep(0.5)
                except KeyboardInterrupt:
                    pass
            return
        from mission.viewer.web import rerun_cli

        # the native viewer, detached: it outlives this command
        subprocess.Popen(
            [*rerun_cli(), str(rrd)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        typer.echo(f"opened {rrd} in the Rerun viewer")


def _progress() -> Any:
    """A rich progress bar on a terminal's stderr; ``None`` when not on a terminal."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    console = Console(stderr=True)
    if not console.is_terminal:
        return None
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} ticks"),
        TimeRemainingColumn(),
        console=console,
        transient=True,
    )

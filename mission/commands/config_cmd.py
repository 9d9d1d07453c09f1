"""``ariadne config``: inspect the effective configuration."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    group = typer.Typer(help="Inspect the configuration.", no_args_is_help=True)

    @group.command("dump")
    def dump(
        config: Annotated[
            Path | None, typer.Option("--config", help="YAML configuration file.")
        ] = None,
    ) -> None:
        """Print the effective configuration (defaults, file, ARIADNE_* environment) as YAML."""
        from mission.config import dump_config, load_config

        typer.echo(dump_config(load_config(config)), nl=False)

    app.add_typer(group, name="config")

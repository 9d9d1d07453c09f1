"""``ariadne tree validate|show|schema|list``: work with YAML behaviour trees."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    group = typer.Typer(help="Validate, show and document behaviour trees.", no_args_is_help=True)

    @group.command("validate")
    def validate(
        file: Annotated[str, typer.Argument(help="Tree file or shipped tree name.")],
    ) -> None:
        """Check a tree file; print every problem as file:line:column (exit 2 if any)."""
        from behaviors.loader import validate_tree

        spec, problems = validate_tree(file)
        if problems:
            for p in problems:
                typer.echo(str(p), err=True)
            typer.echo(f"ariadne: error: {len(problems)} problem(s) in {file}", err=True)
            raise typer.Exit(2)
        n = len(spec.walk()) if spec is not None else 0
        typer.echo(f"{file}: ok ({n} nodes)")

    @group.command("show")
    def show(
        file: Annotated[str, typer.Argument(help="Tree file or shipped tree name.")],
        dot: Annotated[
            Path | None, typer.Option("--dot", help="Also write the tree as Graphviz DOT here.")
        ] = None,
    ) -> None:
        """Print the tree (unicode); optionally write a DOT graph."""
        from behaviors.loader import load_tree_spec
        from behaviors.render import to_dot, unicode_tree

        spec = load_tree_spec(file)
        typer.echo(unicode_tree(spec))
        if dot is not None:
            dot.write_text(to_dot(spec))
            typer.echo(f"wrote {dot}")

    @group.command("schema")
    def schema(
        output: Annotated[
            Path | None, typer.Option("--output", "-o", help="Write to this file.")
        ] = None,
    ) -> None:
        """Print the JSON Schema of the tree format (generated from the registry)."""
        import json

        from behaviors.schema import tree_schema

        text = json.dumps(tree_schema(), indent=2)
        if output is None:
            typer.echo(text)
        else:
            output.write_text(text + "\n")
            typer.echo(f"wrote {output}")

    @group.command("list")
    def list_(
        json_mode: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    ) -> None:
        """List the shipped trees and the behaviours with their parameters."""
        from behaviors.render import catalogue
        from mission.commands.common import print_json

        cat = catalogue()
        if json_mode:
            print_json(cat)
            return
        typer.echo("Shipped trees:")
        for t in cat["trees"]:
            typer.echo(f"  {t['name']:<14} {t['description']}")
        typer.echo("Behaviours:")
        for b in cat["behaviours"]:
            typer.echo(f"  {b['name']:<22} {b['summary']}")
            for p in b["parameters"]:
                default = "" if p["required"] else f" = {p['default']!r}"
                desc = f"  ({p['description']})" if p["description"] else ""
                typer.echo(f"      {p['name']}: {p['type']}{default}{desc}")

    app.add_typer(group, name="tree")

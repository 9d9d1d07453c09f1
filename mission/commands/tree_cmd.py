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
        from behaviors.loader import TreeProblem, validate_tree

        warnings: list[TreeProblem] = []
        spec, problems = validate_tree(file, warnings)
        for w in warnings:
            typer.echo(f"{w.file}:{w.line}:{w.column}: warning: {w.message}", err=True)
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

    @group.command("export")
    def export(
        file: Annotated[str, typer.Argument(help="Tree file or shipped tree name.")],
        out: Annotated[
            Path | None, typer.Option("--out", "-o", help="Write the XML here (default stdout).")
        ] = None,
    ) -> None:
        """Write a tree as BehaviorTree.CPP v4 XML (Groot2, Nav2), with its node model."""
        from behaviors.btcpp import export_xml
        from behaviors.loader import load_tree_spec

        text = export_xml(load_tree_spec(file))
        if out is None:
            typer.echo(text, nl=False)
        else:
            out.write_text(text)
            typer.echo(f"wrote {out}", err=True)

    @group.command("import")
    def import_(
        file: Annotated[Path, typer.Argument(help="BehaviorTree.CPP v4 XML file.")],
        out: Annotated[
            Path | None,
            typer.Option(
                "--out",
                "-o",
                help="Write the YAML here (default stdout); subtrees that are no shipped or"
                " existing tree are written next to it as <ID>.yaml.",
            ),
        ] = None,
        force: Annotated[
            bool, typer.Option("--force", help="Overwrite existing files that differ.")
        ] = False,
    ) -> None:
        """Read a BehaviorTree.CPP v4 XML tree as an Ariadne YAML tree (validated)."""
        from behaviors.btcpp import import_xml, yaml_files
        from perception.errors import InputError

        main, files = yaml_files(import_xml(file), out)
        if out is not None:
            files = {out: main, **files}
        for path, text in files.items():
            if path.exists() and path.read_text() != text and not force:
                raise InputError(f"{path}: exists with other content (--force to overwrite)")
        if out is None:
            typer.echo(main, nl=False)
        for path, text in files.items():
            path.write_text(text)
            typer.echo(f"wrote {path}", err=True)

    app.add_typer(group, name="tree")

"""The ``ariadne`` command line.

Start-up must stay instant (``ariadne --help`` under a second): this module and the command
modules import only typer and the standard library at module level; everything heavy is
imported inside the command functions.

Known errors (`AriadneError`) print as one line on stderr and exit with code 2 for bad input
(`InputError`) or 1 for a failed mission; anything else is a bug and shows a traceback.
"""

from __future__ import annotations

import gc
import importlib
import sys
from typing import Annotated

# Start-up builds ~180,000 long-lived objects (modules, pydantic and numba tables): at the
# default threshold (a young collection every 700 net allocations) the collector runs ~365
# times before a mission's first tick, twice over the whole heap, for 0.12-0.18 s of CPU
# and next to no garbage; at 50,000 far fewer. Set before the first import of weight
# (typer's is the first). A mission loop allocates little (the demo: 46 young collections
# at the default), so its garbage is still collected.
gc.set_threshold(50_000, 10, 10)

import typer  # noqa: E402

from mission import __version__  # noqa: E402

app = typer.Typer(
    name="ariadne",
    help="Ariadne: a behaviour-tree mission executive for robots that must always come home.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

# Each module defines `register(app: typer.Typer) -> None`. Keep the imports light.
COMMAND_MODULES = [
    "mission.commands.config_cmd",
    "mission.commands.world_cmd",
    "mission.commands.sim_cmd",
    "mission.commands.ros2_cmd",
    "mission.commands.campaign_cmd",
    "mission.commands.replay_cmd",
    "mission.commands.calibrate_cmd",
    "mission.commands.plan_cmd",
    "mission.commands.run_cmd",
    "mission.commands.tree_cmd",
    "mission.commands.map_cmd",
    "mission.commands.check_cmd",
    "mission.commands.view_cmd",
]


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ariadne {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
) -> None:
    """Explore, keep checking the map on the way home, and come home by map or by rewind."""


for _name in COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def _command_of(exc: Exception) -> str:
    """``"sim drive: "`` for an error raised while parsing ``ariadne sim drive ...``."""
    ctx = getattr(exc, "ctx", None)
    names = []
    while ctx is not None and ctx.parent is not None:
        names.append(ctx.info_name)
        ctx = ctx.parent
    return " ".join(reversed(names)) + ": " if names else ""


#: options whose value may be left out (``--groot`` alone is ``--groot 1667``); click's
#: optional-value options are not reachable through typer
OPTIONAL_VALUES = {"--groot": "1667"}


def _optional_values(argv: list[str]) -> list[str]:
    out: list[str] = []
    for i, arg in enumerate(argv):
        out.append(arg)
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if arg in OPTIONAL_VALUES and (nxt is None or not nxt.isdigit()):
            out.append(OPTIONAL_VALUES[arg])
    return out


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    from typer._click.exceptions import ClickException, NoArgsIsHelpError  # typer's click

    from perception import open3d_import
    from perception.errors import AriadneError, InputError

    open3d_import.install()  # before any command imports Open3D: not its web viewer stack
    argv = _optional_values(list(sys.argv[1:] if argv is None else argv))
    try:
        code = app(args=argv, standalone_mode=False)
        return code if isinstance(code, int) else 0
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except NoArgsIsHelpError as exc:  # a group without its command: its help
        exc.show()
        return exc.exit_code
    except ClickException as exc:  # bad arguments (usage, out of range): one line, exit 2
        typer.echo(f"ariadne: error: {_command_of(exc)}{exc.format_message()}", err=True)
        return exc.exit_code
    except AriadneError as exc:
        typer.echo(f"ariadne: error: {exc}", err=True)
        return 2 if isinstance(exc, InputError) else 1
    except KeyboardInterrupt:
        typer.echo("ariadne: interrupted", err=True)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

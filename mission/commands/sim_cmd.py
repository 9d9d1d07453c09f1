"""``ariadne sim``: drive the kinematic simulator open-loop (``sim drive``).

``sim_group`` is defined at module level so other command modules (e.g. ``sim serve`` of the
ROS 2 backend) can add commands to it: ``from mission.commands.sim_cmd import sim_group``.
"""

from __future__ import annotations

import typer

sim_group = typer.Typer(help="The kinematic simulator.", no_args_is_help=True)


def register(app: typer.Typer) -> None:
    app.add_typer(sim_group, name="sim")

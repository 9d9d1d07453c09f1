"""``ariadne sim serve --ros2``: the simulator as a ROS 2 node (see mission/hardware/sim_node.py).

Adds ``serve`` to the simulator engineer's ``sim`` group (``mission.commands.sim_cmd``), so
this module is registered after it in ``COMMAND_MODULES``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mission.commands.common import positive


def register(app: typer.Typer) -> None:
    from mission.commands.sim_cmd import sim_group

    @sim_group.command("serve")
    def serve(
        ros2: Annotated[
            bool, typer.Option("--ros2", help="Serve over ROS 2 (the only transport).")
        ] = False,
        world: Annotated[
            str | None, typer.Option(help="World generator name or map_server YAML.")
        ] = None,
        seed: Annotated[int | None, typer.Option(min=0, help="World/noise seed.")] = None,
        rate: Annotated[
            float,
            typer.Option(
                "--rate",
                callback=positive,
                help="Real-time factor (simulated s per wall s).",
            ),
        ] = 1.0,
        duration: Annotated[
            float | None,
            typer.Option(
                "--duration",
                callback=positive,
                help="Stop after this many simulated seconds.",
            ),
        ] = None,
        domain_id: Annotated[
            int | None,
            typer.Option("--domain-id", min=0, max=232, help="ROS_DOMAIN_ID (default: env or 0)."),
        ] = None,
        localhost: Annotated[
            bool, typer.Option("--localhost", help="Discover peers on loopback only.")
        ] = False,
        config: Annotated[
            Path | None, typer.Option("--config", help="YAML configuration file.")
        ] = None,
        json_out: Annotated[
            bool, typer.Option("--json", help="Print the summary as JSON.")
        ] = False,
    ) -> None:
        """Run the simulator in real time as a ROS 2 node: /odom, /points, /scan, ground
        truth out; /cmd_vel in; stops the robot when /cmd_vel goes silent."""
        import logging

        from mission.commands.common import print_json
        from mission.config import load_config, overrides
        from perception.errors import InputError

        if not ros2:
            raise InputError("sim serve: give --ros2 (ROS 2 is the only transport)")
        section = {"domain_id": domain_id, "localhost_only": True if localhost else None}
        cfg = load_config(config, overrides=overrides(world, seed, ros2=section))
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
        from mission.hardware.sim_node import serve_simulator

        result = serve_simulator(cfg, real_time_factor=rate, duration_s=duration)
        if json_out:
            print_json(result)
        else:
            typer.echo(
                f"served {result.sim_time_s:.1f} s simulated in {result.wall_time_s:.1f} s wall; "
                f"published {result.published}; {result.commands_received} commands; "
                f"{result.cmd_timeouts} cmd_vel timeout stop(s)"
            )

"""``ariadne plan``: A* on a saved map_server map (depth-camera paper III-D)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

from mission.commands.common import finite


def _parse_xy(text: str, flag: str) -> tuple[float, float]:
    from perception.errors import InputError

    parts = text.replace(" ", "").split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError(f"{flag}: expected X,Y in metres, got {text!r}") from None
    return x, y


def plan_map_file(
    map_yaml: Path,
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    robot_radius_m: float | None = None,
    config_path: Path | None = None,
    plot_path: Path | None = None,
    safety_margin_m: float | None = None,
) -> dict[str, Any]:
    """Load a map_server map, plan on it, optionally plot; returns the JSON-able report.

    The safety margin is ``safety_margin_m`` when given; else none for a point robot
    (``robot_radius_m == 0``: the caller asked for the bare geometry), else
    ``planning.safety_margin_m`` of the configuration. The report says which
    (``safety_margin_m``, ``safety_margin_source``: "option" | "point robot" | "config").
    ``time_s`` is the planning time only (costmap + search; map loading excluded).
    """
    from mission.commands.common import load_config_option
    from perception.errors import InputError
    from perception.grid import read_map_server
    from planning.astar import plan_on_grid

    config = load_config_option(config_path)
    radius = config.robot.radius_m if robot_radius_m is None else robot_radius_m
    if safety_margin_m is not None:
        if not (math.isfinite(safety_margin_m) and safety_margin_m >= 0):
            raise InputError(f"--safety-margin must be >= 0 m, got {safety_margin_m}")
        margin, source = float(safety_margin_m), "option"
    elif robot_radius_m == 0:
        margin, source = 0.0, "point robot"
    else:
        margin, source = config.planning.safety_margin_m, "config"
    planning = config.planning.model_copy(update={"safety_margin_m": margin})
    grid, _meta = read_map_server(map_yaml)
    result = plan_on_grid(grid, start_xy, goal_xy, radius, planning)
    if plot_path is not None:
        _plot(grid, result.path_xy, start_xy, goal_xy, plot_path)
    return {
        "map": str(map_yaml),
        "robot_radius_m": radius,
        "safety_margin_m": margin,
        "safety_margin_source": source,
        "from": list(start_xy),
        "to": list(goal_xy),
        "length_m": result.length_m,
        "cost_m": result.cost_m,
        "time_s": result.costmap_time_s + result.time_s,
        "search_time_s": result.time_s,
        "costmap_time_s": result.costmap_time_s,
        "expanded_cells": result.expanded_cells,
        "start_snapped": result.start_snapped,
        "goal_snapped": result.goal_snapped,
        "waypoints": len(result.path_xy),
        "path": result.path_xy.tolist(),
    }


def _plot(grid: Any, path_xy: Any, start: tuple, goal: tuple, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    img = np.full(grid.data.shape, 0.8)
    img[grid.data == 0] = 1.0
    img[grid.data >= 50] = 0.0
    x0, y0 = grid.origin_xy
    extent = (x0, x0 + grid.width_m, y0, y0 + grid.height_m)
    h, w = grid.shape
    fig, ax = plt.subplots(figsize=(8, 8 * h / max(w, 1)))
    ax.imshow(img, cmap="gray", origin="lower", extent=extent, vmin=0, vmax=1)
    ax.plot(path_xy[:, 0], path_xy[:, 1], "r-", lw=1.5, label="A* path")
    ax.plot(*start, "go", label="from")
    ax.plot(*goal, "bs", label="to")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def register(app: typer.Typer) -> None:
    @app.command("plan")
    def plan_cmd(
        map_yaml: Annotated[Path, typer.Argument(help="map_server YAML (image + resolution).")],
        start: Annotated[str, typer.Option("--from", help="start X,Y in the map frame, m.")],
        goal: Annotated[str, typer.Option("--to", help="goal X,Y in the map frame, m.")],
        robot_radius: Annotated[
            float | None,
            typer.Option(
                "--robot-radius",
                callback=finite,
                min=0.0,
                help="robot radius, m (default: robot.radius_m; 0 = a point).",
            ),
        ] = None,
        safety_margin: Annotated[
            float | None,
            typer.Option(
                "--safety-margin",
                callback=finite,
                min=0.0,
                help="clearance added to the radius, m (default: planning.safety_margin_m;"
                " 0 with --robot-radius 0, a point).",
            ),
        ] = None,
        plot: Annotated[
            Path | None, typer.Option("--plot", help="write a PNG of the map and the path.")
        ] = None,
        config: Annotated[
            Path | None, typer.Option("--config", help="YAML configuration file.")
        ] = None,
        as_json: Annotated[bool, typer.Option("--json", help="print one JSON object.")] = False,
    ) -> None:
        """Plan the shortest safe path on a saved map with A* (8-connected, clearance cost)."""
        from mission.commands.common import print_json

        report = plan_map_file(
            map_yaml,
            _parse_xy(start, "--from"),
            _parse_xy(goal, "--to"),
            robot_radius,
            config,
            plot,
            safety_margin,
        )
        if as_json:
            print_json(report)
            return
        snapped = [
            n for n, k in (("start", "start_snapped"), ("goal", "goal_snapped")) if report[k]
        ]
        typer.echo(
            f"path {report['length_m']:.2f} m (robot radius {report['robot_radius_m']:.2f} m,"
            f" safety margin {report['safety_margin_m']:.2f} m: {report['safety_margin_source']}),"
            f" {report['waypoints']} waypoints, "
            f"{report['expanded_cells']} cells expanded, planned in "
            f"{report['time_s'] * 1e3:.1f} ms (search {report['search_time_s'] * 1e3:.1f} ms)"
            + (f"; snapped: {', '.join(snapped)}" if snapped else "")
            + (f"; plot: {plot}" if plot else "")
        )

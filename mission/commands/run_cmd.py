"""``ariadne run`` and ``ariadne resume``: run a mission, or continue one after a crash."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from mission.commands.common import finite


def _live_progress(json_mode: bool) -> tuple[Any, Any]:
    """A rich live display on stderr (people); nothing with --json."""
    if json_mode:
        return None, None
    from rich.console import Console
    from rich.live import Live
    from rich.table import Table

    console = Console(stderr=True)
    if not console.is_terminal:
        return None, None
    live = Live(console=console, refresh_per_second=4, transient=True)

    def update(p: Any) -> None:
        table = Table.grid(padding=(0, 2))
        table.add_row("mission time", f"{p.t:7.1f} s", "phase", p.phase)
        table.add_row(
            "homing", p.homing_mode or "-", "to home", f"{p.distance_home_m:6.2f} m (estimate)"
        )
        table.add_row(
            "keyframes", str(p.keyframes), "checks", f"{p.checks} ({p.inconsistent} inconsistent)"
        )
        table.add_row("running", p.tip, "", p.feedback[:70])
        live.update(table)

    return live, update


def _summary(result: Any) -> str:
    lines = [
        f"outcome: {result.outcome}"
        + (f" ({result.reason})" if result.reason and result.outcome != "home" else ""),
        f"homing mode: {result.homing_mode or '-'}",
    ]
    if result.final_distance_to_start_m is not None:
        lines.append(
            f"final distance to start (ground truth): {result.final_distance_to_start_m:.2f} m"
        )
    lines.append(
        f"mission time: {result.mission_time_s:.1f} s, wall time: {result.wall_time_s:.1f} s"
    )
    if result.collisions is not None:
        lines.append(
            f"collisions: {result.collisions}, distance travelled: "
            f"{result.distance_travelled_m or 0.0:.1f} m, keyframes: {result.keyframes}"
        )
    for f in getattr(result, "faults", None) or []:
        at = f.get("applied_at_s")
        what = f"fault {f.get('kind')} at {f.get('time_s', 0.0):.1f} s: "
        if at is None:
            what += f"not applied (the mission ended at {result.mission_time_s:.1f} s)"
        else:
            det = result.fault_detected
            what += f"applied at {at:.1f} s, " + (
                "detected" if det else "not detected by a consistency check"
            )
        lines.append(what)
    n_bad = sum(not c["consistent"] for c in result.consistency_checks)
    lines.append(f"consistency checks: {len(result.consistency_checks)} ({n_bad} inconsistent)")
    if result.rewind is not None:
        r = result.rewind
        dev = r.get("mean_deviation_m")
        dev_s = f", mean deviation {dev:.2f} m" if dev is not None else ""
        lines.append(
            f"rewind: {r['steps']} steps, {r['accepted']} accepted, {r['rejected']} rejected{dev_s}"
        )
    for a in getattr(result, "arrival", None) or []:
        off = a.get("offset_m")
        measured = f", measured {off:.2f} m from the start" if off is not None else ""
        lines.append(
            f"arrival check: {a['verdict']}{measured} (the map said {a['map_offset_m']:.2f} m;"
            f" fitness {a['fitness']:.2f})"
        )
    levels = getattr(result, "levels", None)
    if levels:
        parts = [
            f"{lv['name']} {100 * lv['coverage']:.0f} % mapped, {lv['time_s']:.0f} s"
            for lv in levels
        ]
        lines.append(
            "levels: " + "; ".join(parts) + f"; underpass entered {result.underpass_entries} times"
        )
    lines.append(f"recording: {result.recording}")
    return "\n".join(lines)


def _stop_on_signals() -> None:
    """Ctrl-C and SIGTERM end the mission cleanly (robot stopped, recording flushed).

    Installed explicitly: a process started in the background inherits SIGINT ignored.
    """
    import signal

    from mission.executive import request_stop

    def interrupt(signum: int, frame: Any) -> None:
        # the first signal asks the executive to stop at the next tick boundary: an
        # exception raised in the middle of a numba / Open3D / GTSAM call can come out as a
        # different error (or be swallowed); a second signal interrupts at once
        name = signal.Signals(signum).name
        if not request_stop(name):
            raise KeyboardInterrupt(name)

    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)


def _finish(result: Any, json_mode: bool) -> None:
    from mission.commands.common import print_json

    if json_mode:
        print_json(result.to_dict())
    else:
        typer.echo(_summary(result))
    if result.outcome != "home":
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    @app.command("run")
    def run(
        world: Annotated[
            str | None, typer.Option("--world", help="World generator name or map_server YAML.")
        ] = None,
        seed: Annotated[
            int | None, typer.Option("--seed", min=0, help="World and noise seed.")
        ] = None,
        tree: Annotated[
            str | None, typer.Option("--tree", help="Shipped tree name or YAML tree file.")
        ] = None,
        fault: Annotated[
            list[str] | None,
            typer.Option(
                "--fault", help="KIND@TIME_S[:VALUE], repeatable (e.g. false-loop-closure@200)."
            ),
        ] = None,
        explore_time: Annotated[
            float | None,
            typer.Option("--explore-time", min=0, callback=finite, help="Exploration budget, s."),
        ] = None,
        config: Annotated[
            Path | None, typer.Option("--config", help="YAML configuration file.")
        ] = None,
        record: Annotated[
            Path | None,
            typer.Option(
                "--record", help="Recording directory (default runs/<time>-<world>-<seed>)."
            ),
        ] = None,
        robot: Annotated[str, typer.Option("--robot", help="Backend: sim or ros2.")] = "sim",
        view: Annotated[
            bool,
            typer.Option("--view", help="Watch live: spawn the Rerun viewer and stream to it."),
        ] = False,
        view_connect: Annotated[
            str | None,
            typer.Option(
                "--view-connect",
                help="Stream live to a Rerun viewer at this URL (rerun+http://HOST:9876/proxy).",
            ),
        ] = None,
        json_mode: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
        crash_at: Annotated[
            float | None,
            typer.Option(
                "--crash-at",
                min=0,
                callback=finite,
                hidden=True,
                help="Test hook: die at this mission time.",
            ),
        ] = None,
        groot: Annotated[
            int | None,
            typer.Option(
                "--groot",
                min=1,
                max=65534,
                metavar="[PORT]",
                help="Serve the mission live to Groot2 (BT.CPP's monitor protocol) on PORT"
                " (1667 when given without a port; PORT + 1 is bound too).",
            ),
        ] = None,
    ) -> None:
        """Run a mission: explore, check the map, come home (by map or by rewind)."""
        from perception import numba_blas

        numba_blas.install()  # before the first kernel: numba's BLAS check, not scipy.linalg
        from mission.runner import RunOptions, run_mission

        observers = []
        if groot is not None:
            from mission.groot2 import Groot2Observer

            observers.append(Groot2Observer(groot))

        _stop_on_signals()
        live, update = _live_progress(json_mode)
        options = RunOptions(
            world=world,
            seed=seed,
            tree=tree,
            faults=list(fault or []),
            explore_time_s=explore_time,
            config_path=config,
            record_dir=record,
            robot=robot,
            crash_at_s=crash_at,
            progress=update,
            observers=observers,
            view=view,
            view_connect=view_connect,
        )
        if live is not None:
            with live:
                result = run_mission(options)
        else:
            result = run_mission(options)
        _finish(result, json_mode)

    @app.command("resume")
    def resume(
        directory: Annotated[
            Path, typer.Argument(help="Recording directory of the interrupted mission.")
        ],
        robot: Annotated[
            str | None, typer.Option("--robot", help="Backend (default: as recorded).")
        ] = None,
        force: Annotated[
            bool, typer.Option("--force", help="Resume even if the mission had ended.")
        ] = False,
        json_mode: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    ) -> None:
        """Continue homing from a recording after the process died."""
        from mission.runner import resume_mission

        _stop_on_signals()
        live, update = _live_progress(json_mode)
        if live is not None:
            with live:
                result = resume_mission(directory, robot, update, force)
        else:
            result = resume_mission(directory, robot, None, force)
        _finish(result, json_mode)

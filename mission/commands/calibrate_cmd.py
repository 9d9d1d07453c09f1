"""``ariadne calibrate``: synchro-drive odometry calibration (sonar mapping paper 3.1)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    @app.command("calibrate")
    def calibrate(
        world: Annotated[
            str | None,
            typer.Option("--world", help="Simulated world (generator name or map YAML)."),
        ] = None,
        seed: Annotated[int, typer.Option("--seed", min=0, help="World / robot seed.")] = 1,
        method: Annotated[
            str,
            typer.Option(
                "--method", help="endpoint (dx, dy; paper eq. 7) or heading (d, alpha; eq. 8)."
            ),
        ] = "heading",
        csv: Annotated[
            Path | None,
            typer.Option(
                "--csv",
                exists=True,
                dir_okay=False,
                help="Measured drives: direction + dx, dy or d, alpha.",
            ),
        ] = None,
        out: Annotated[
            Path | None, typer.Option("--out", help="Write the calibration YAML here.")
        ] = None,
        config: Annotated[
            Path | None, typer.Option("--config", help="YAML configuration file.")
        ] = None,
        no_drift: Annotated[
            bool, typer.Option("--no-drift", help="Skip the 50 m heading-drift check.")
        ] = False,
        json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    ) -> None:
        """Drive the calibration pattern in the simulator (or read a CSV), fit 1/r = A sin(phi + B) + C."""
        from mission.calibration import calibrate_from_csv, calibrate_in_simulator
        from mission.commands.common import load_config_option, print_json
        from perception.config import OdometryCalibrationConfig
        from perception.errors import InputError

        if method not in ("endpoint", "heading"):
            raise InputError(f"--method must be endpoint or heading, got {method!r}")
        cfg = load_config_option(config)
        if csv is not None:
            cal_cfg = getattr(cfg, "odometry_calibration", OdometryCalibrationConfig())
            result = calibrate_from_csv(csv, cal_cfg, out)
        else:
            result = calibrate_in_simulator(
                world or cfg.simulator.world, seed, method, cfg, out, drift=not no_drift
            )
        if json_out:
            print_json(result)
            return
        c = result.calibration
        typer.echo(
            f"calibration ({result.source}, {result.samples} drives in {result.rounds} "
            f"round(s), {result.method}): "
            f"A = {c['amplitude_per_m']:.5f} +- {c['amplitude_stderr_per_m']:.5f} 1/m, "
            f"B = {c['phase_rad']:.4f} +- {c['phase_stderr_rad']:.4f} rad, "
            f"C = {c['offset_per_m']:.5f} +- {c['offset_stderr_per_m']:.5f} 1/m, "
            f"residual rms {c['residual_rms_per_m']:.2e} 1/m, "
            f"{len(c['outlier_indices'])} outlier(s)"
        )
        if result.relative_errors:
            e = result.relative_errors
            typer.echo(
                f"vs truth: amplitude error {100 * e['amplitude']:.1f} %, "
                f"phase error {100 * e['phase']:.1f} % of pi/2"
            )
        if result.drift:
            d = result.drift
            typer.echo(
                f"{d['length_m']:.0f} m drive: heading error raw {d['raw_heading_error_rad']:+.4f} "
                f"rad, calibrated {d['corrected_heading_error_rad']:+.4f} rad "
                f"({d['reduction']:.1f}x less)"
            )
        for note in result.notes:
            typer.echo(f"note: {note}")
        if result.out:
            typer.echo(f"wrote {result.out}")

"""Small helpers shared by the CLI command modules (light imports only)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import typer


def finite(value: float | None) -> float | None:
    """Option callback: NaN and infinities are bad input (click's ranges let them through)."""
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"{value} is not a finite number")
    return value


def positive(value: float | None) -> float | None:
    """Option callback: a finite number > 0."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise typer.BadParameter(f"{value} is not a finite number > 0")
    return value


def to_jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays, paths and dataclasses to JSON-friendly values.

    Non-finite floats become ``None`` so the output is strict JSON.
    """
    import dataclasses

    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {k: to_jsonable(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "tolist"):
        return to_jsonable(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


def print_json(obj: Any) -> None:
    """One JSON object on stdout."""
    typer.echo(json.dumps(to_jsonable(obj), indent=2))


def load_config_option(path: Path | None) -> Any:
    """Load the configuration for a command's ``--config`` option."""
    from mission.config import load_config

    return load_config(path)

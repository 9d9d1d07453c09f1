"""Mission-layer errors (see `perception.errors` for the hierarchy)."""

from __future__ import annotations

from perception.errors import AriadneError, InputError


class MissionError(AriadneError):
    """A mission could not be carried out (CLI exit code 1)."""


class ConfigError(InputError):
    """Invalid configuration: unknown key, bad value, unreadable file (exit code 2)."""


class WorldError(InputError):
    """A world file or generator name is invalid (exit code 2)."""


class RobotError(MissionError):
    """The robot backend failed or stopped answering."""

"""Planning errors."""

from __future__ import annotations

from perception.errors import AriadneError, InputError


class PlanningError(AriadneError):
    """No plan could be made (e.g. the goal is unreachable)."""


class PlanningInputError(InputError, PlanningError):
    """The planning request itself is invalid (start outside the map, NaN in the map)."""

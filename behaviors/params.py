"""Base of the behaviours' parameter models (one pydantic model per behaviour)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class BehaviourParams(BaseModel):
    """Parameters of a behaviour as written in a YAML tree. Unknown keys are errors.

    ``None`` for an optional parameter means "take it from the mission configuration".
    """

    model_config = ConfigDict(extra="forbid", frozen=True)


class NoParams(BehaviourParams):
    """The behaviour takes no parameters."""

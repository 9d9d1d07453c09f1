"""The mission context on the ``/mission`` blackboard key.

Defined in `behaviors.context` (behaviours read and write it; dependencies point
``behaviors <- mission``) and re-exported here for the executive's readers.
"""

from __future__ import annotations

from behaviors.context import ConsistencyRecord, MissionContext, PlanHome

__all__ = ["ConsistencyRecord", "MissionContext", "PlanHome"]

"""Base class of Ariadne's leaves: parameters, blackboard access, lifecycle conventions.

py_trees lifecycle (STYLE.md): nothing heavy in ``__init__`` (it only stores parameters and
registers blackboard keys); one-off resources in ``setup()``; goals in ``initialise()``;
``update()`` is almost instantaneous and never blocks; ``terminate()`` cancels motion.
Every leaf sets ``feedback_message``.

Blackboard keys (namespace ``/``, interfaces.md): ``robot`` (Robot), ``world``
(WorldModel), ``config`` (AriadneConfig), ``mission`` (`MissionContext`). A subclass
declares the keys it reads in ``READS`` and those it writes in ``WRITES``; a tree may remap
a key to another blackboard location (``remap: {mission: /other/mission}``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import py_trees
from py_trees.common import Access, Status

from behaviors.config import BehaviourConfig
from behaviors.context import MissionContext
from behaviors.params import BehaviourParams, NoParams

BLACKBOARD_KEYS = ("robot", "world", "config", "mission")


def absolute_key(key: str) -> str:
    return key if key.startswith("/") else "/" + key


class AriadneBehaviour(py_trees.behaviour.Behaviour):
    """A registered, parameterised leaf.

    :param name: node name in the tree (default: the registry name ``kind``).
    :param params: validated parameters (an instance of ``Params``); keyword arguments
        are validated into one when ``params`` is omitted.
    :param remap: blackboard key -> location it is stored at (``{"world": "/sim_world"}``).
    """

    kind: ClassVar[str] = "AriadneBehaviour"
    Params: ClassVar[type[BehaviourParams]] = NoParams
    READS: ClassVar[tuple[str, ...]] = ()
    WRITES: ClassVar[tuple[str, ...]] = ()
    #: Conditions (``Check*``, ``Is*``...) never return RUNNING; the tree tests rely on it.
    IS_CONDITION: ClassVar[bool] = False

    def __init__(
        self,
        name: str | None = None,
        params: BehaviourParams | None = None,
        remap: Mapping[str, str] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(name=name or self.kind)
        if params is None:
            params = self.Params(**kwargs)
        elif kwargs:
            raise TypeError("give either params or keyword parameters, not both")
        if not isinstance(params, self.Params):
            raise TypeError(f"{self.kind}: params must be {self.Params.__name__}")
        self.params = params
        self.remap = {k: absolute_key(v) for k, v in (remap or {}).items()}
        unknown = set(self.remap) - set(self.READS) - set(self.WRITES)
        if unknown:
            raise ValueError(f"{self.kind}: cannot remap keys it does not use: {sorted(unknown)}")
        self.bb = self.attach_blackboard_client(name=self.name)
        for key in self.READS:
            if key not in self.WRITES:
                self.bb.register_key(key, access=Access.READ, remap_to=self.remap.get(key))
        for key in self.WRITES:
            self.bb.register_key(key, access=Access.WRITE, remap_to=self.remap.get(key))

    # --- blackboard accessors ---------------------------------------------------------
    def _get(self, key: str) -> Any:
        return self.bb.get(key)

    @property
    def robot(self) -> Any:
        return self._get("robot")

    @property
    def world(self) -> Any:
        return self._get("world")

    @property
    def config(self) -> BehaviourConfig:
        c: BehaviourConfig = self._get("config")
        return c

    @property
    def mission(self) -> MissionContext:
        m: MissionContext = self._get("mission")
        return m

    # --- helpers ----------------------------------------------------------------------
    def succeed(self, message: str) -> Status:
        self.feedback_message = message
        return Status.SUCCESS

    def fail(self, message: str) -> Status:
        self.feedback_message = message
        return Status.FAILURE

    def running(self, message: str) -> Status:
        self.feedback_message = message
        return Status.RUNNING

    def stop_robot(self) -> None:
        """Zero velocity; safe when no robot is on the blackboard yet."""
        try:
            robot = self.robot
        except (KeyError, AttributeError):
            return
        robot.stop()

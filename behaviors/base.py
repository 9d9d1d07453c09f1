"""Base class of Ariadne's leaves: parameters, blackboard access, lifecycle conventions.

py_trees lifecycle (STYLE.md): nothing heavy in ``__init__`` (it only stores parameters and
registers blackboard keys); one-off resources in ``setup()``; goals in ``initialise()``;
``update()`` is almost instantaneous and never blocks; ``terminate()`` cancels motion.
Every leaf sets ``feedback_message``.

Blackboard keys (namespace ``/``): ``robot`` (`behaviors.interfaces.Robot`), ``world``
(`behaviors.interfaces.WorldModel`), ``config`` (`behaviors.config.BehaviourConfig`),
``mission`` (`MissionContext`). A subclass
declares the keys it reads in ``READS`` and those it writes in ``WRITES``; a tree may remap
a key to another blackboard location (``remap: {mission: /other/mission}``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Generic, TypeVar

import py_trees
from py_trees.common import Access, Status

from behaviors.config import BehaviourConfig
from behaviors.context import MissionContext
from behaviors.interfaces import Robot, WorldModel
from behaviors.jobs import CancelToken, Job
from behaviors.params import BehaviourParams, NoParams

BLACKBOARD_KEYS = ("robot", "world", "config", "mission")
T = TypeVar("T")
P = TypeVar("P", bound=BehaviourParams)


def absolute_key(key: str) -> str:
    return key if key.startswith("/") else "/" + key


def commands_robot(cls: type[AriadneBehaviour[Any]]) -> bool:
    """Does the leaf class give motion commands? Every leaf that uses the ``robot`` key does
    (it is the motion interface, `behaviors.interfaces.Robot`; observations come through
    ``mission``)."""
    return "robot" in cls.READS or "robot" in cls.WRITES


class AriadneBehaviour(py_trees.behaviour.Behaviour, Generic[P]):
    """A registered, parameterised leaf; ``AriadneBehaviour[XParams]`` types ``self.params``.

    :param name: node name in the tree (default: the registry name ``kind``).
    :param params: validated parameters (an instance of ``Params``); keyword arguments
        are validated into one when ``params`` is omitted.
    :param remap: blackboard key -> location it is stored at (``{"world": "/sim_world"}``).
    """

    kind: ClassVar[str] = "AriadneBehaviour"
    Params: ClassVar[type[BehaviourParams]] = NoParams
    READS: ClassVar[tuple[str, ...]] = ()
    WRITES: ClassVar[tuple[str, ...]] = ()
    #: Conditions (``Is*``, ``BatteryBelow``...) never return RUNNING (BT.CPP ``<Condition>``);
    #: leaves with long work return RUNNING while their job runs (`behaviors.jobs`).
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
        self.params: P = params  # type: ignore[assignment]  # Params is P (checked above)
        self.remap = {k: absolute_key(v) for k, v in (remap or {}).items()}
        unknown = set(self.remap) - set(self.READS) - set(self.WRITES)
        if unknown:
            raise ValueError(f"{self.kind}: cannot remap keys it does not use: {sorted(unknown)}")
        self.job: Job[Any] | None = None  # see submit_job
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
    def robot(self) -> Robot:
        r: Robot = self._get("robot")
        return r

    @property
    def world(self) -> WorldModel:
        w: WorldModel = self._get("world")
        return w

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

    # --- jobs (behaviors.jobs): long work off the tick thread --------------------------
    def submit_job(self, what: str, fn: Callable[[CancelToken], T]) -> Job[T]:
        """Submit ``fn(token)`` to the mission's job runner (cancelling this leaf's previous
        job, if any); poll :attr:`job` in later ticks and return RUNNING meanwhile."""
        self.cancel_job()
        job = self.mission.jobs.submit(f"{self.name}: {what}", fn)
        self.job = job
        return job

    def cancel_job(self) -> None:
        """Cancel this leaf's job (its late result is dropped); safe without one."""
        job, self.job = self.job, None
        if job is not None:
            self.mission.jobs.cancel(job)

    def take_job(self) -> Job[Any] | None:
        """This leaf's job once it is done (and forget it), else None."""
        job = self.job
        if job is None or not job.done():
            return None
        self.job = None
        return job

    def job_step(self, submit: Callable[[], Status | None], waiting: str) -> Job[Any] | Status:
        """One tick of a leaf whose work is a job: ``submit()`` starts it when there is none
        (returning a status instead when it cannot start); then the finished job, or
        RUNNING with ``waiting`` as the feedback while it runs."""
        if self.job is None:
            early = submit()
            if early is not None:
                return early
        job = self.take_job()
        return job if job is not None else self.running(waiting)

    def terminate(self, new_status: Status) -> None:
        """Pre-empted (INVALID): a running job is cancelled. Subclasses that override
        ``terminate`` call this too."""
        if new_status == Status.INVALID:
            self.cancel_job()

    def stop_robot(self) -> None:
        """Zero velocity; safe when no robot is on the blackboard yet."""
        try:
            robot = self.robot
        except (KeyError, AttributeError):
            return
        robot.stop()

"""The configuration behaviours may read, typed at this layer.

`BehaviourConfig` is the contract: the sections a behaviour reads through its ``config``
blackboard key. The mission's `mission.config.AriadneConfig` has them all (and more, for the
layers above); a behaviour run alone (tests, `behaviors.testing`) gets `BehaviourSettings`,
the same sections with their defaults. Everything is defined here or below (``perception``,
``planning``), so nothing in ``behaviors`` needs ``mission``.
"""

from __future__ import annotations

from typing import Protocol

from pydantic import Field

from perception.config import (
    ConsistencyConfig,
    LocalizationConfig,
    RegistrationConfig,
    SlamConfig,
    StrictModel,
)
from planning.config import ControllerConfig, PlanningConfig, RewindConfig, RobotLimits


class ExecutiveSettings(StrictModel):
    """The executive's settings that behaviours read (the ``executive`` section; the
    executive's own are in `mission.config.ExecutiveConfig`)."""

    tick_hz: float = Field(10.0, gt=0)
    explore_time_s: float = Field(300.0, gt=0, description="exploration budget")
    mission_time_limit_s: float = Field(1800.0, gt=0)
    home_tolerance_m: float = Field(0.3, gt=0)


class BehaviourConfig(Protocol):
    """What a behaviour may read from the mission configuration (read-only sections)."""

    @property
    def robot(self) -> RobotLimits: ...
    @property
    def planning(self) -> PlanningConfig: ...
    @property
    def controller(self) -> ControllerConfig: ...
    @property
    def localization(self) -> LocalizationConfig: ...
    @property
    def consistency(self) -> ConsistencyConfig: ...
    @property
    def registration(self) -> RegistrationConfig: ...
    @property
    def rewind(self) -> RewindConfig: ...
    @property
    def slam(self) -> SlamConfig: ...
    @property
    def executive(self) -> ExecutiveSettings: ...


class BehaviourSettings(StrictModel):
    """A `BehaviourConfig` of defaults: what a behaviour run alone sees."""

    robot: RobotLimits = Field(default_factory=RobotLimits)
    planning: PlanningConfig = Field(default_factory=PlanningConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    localization: LocalizationConfig = Field(default_factory=LocalizationConfig)
    consistency: ConsistencyConfig = Field(default_factory=ConsistencyConfig)
    registration: RegistrationConfig = Field(default_factory=RegistrationConfig)
    rewind: RewindConfig = Field(default_factory=RewindConfig)
    slam: SlamConfig = Field(default_factory=SlamConfig)
    executive: ExecutiveSettings = Field(default_factory=ExecutiveSettings)

"""The robot protocol every backend implements (DESIGN.md, "Hardware abstraction")."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from perception.observation import Observation


@runtime_checkable
class Clock(Protocol):
    """Mission time in seconds. The simulator's clock advances only when stepped."""

    def now(self) -> float: ...


@runtime_checkable
class Robot(Protocol):
    """A robot the executive can drive.

    ``read()`` returns the newest observation; ``command()`` sets the body velocity
    (forward m/s, counter-clockwise rad/s) until the next command; ``stop()`` commands zero
    velocity and must be safe to call at any time, repeatedly. ``step(dt_s)`` advances a
    lock-step simulator by ``dt_s`` seconds; real robots sleep until the next tick instead.
    """

    clock: Clock

    def read(self) -> Observation: ...

    def command(self, linear_mps: float, angular_radps: float) -> None: ...

    def stop(self) -> None: ...

    def step(self, dt_s: float) -> None: ...

    def close(self) -> None: ...

"""Fault injection specs (DESIGN.md, "fault injection"): ``KIND@TIME_S[:VALUE]``.

- ``false-loop-closure@150:1.0`` — at t = 150 s the executive injects a wrong loop closure
  into SLAM, offset 1.0 m (``WorldModel.inject_false_loop_closure``); default 1.0 m.
- ``sensor-dropout@60:5`` — the simulator delivers no clouds, scans or sonar for 5 s
  (default 5 s).
- ``slip-burst@90:3`` — the tracks slip much more (``NoiseConfig.slip_burst_factor``) for
  3 s (default 3 s).
- ``solver-failure@120`` — at t = 120 s the executive makes SLAM's next update numerically
  ill-posed (``WorldModel.inject_solver_failure``: a degenerate scan match and loop closure;
  GTSAM raises "Indeterminate linear system"), which SLAM must contain (issue 22); no value.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal, cast

from perception.errors import InputError

FaultKind = Literal["false-loop-closure", "sensor-dropout", "slip-burst", "solver-failure"]
#: faults that happen at one instant (applied by the executive), not over a duration
INSTANT_KINDS = ("false-loop-closure", "solver-failure")

DEFAULT_VALUES: dict[str, float] = {
    "false-loop-closure": 1.0,  # offset, m
    "sensor-dropout": 5.0,  # duration, s
    "slip-burst": 3.0,  # duration, s
    "solver-failure": 0.0,  # no value
}


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """A fault at mission time ``time_s``; ``value`` is an offset (m) or a duration (s)."""

    kind: FaultKind
    time_s: float
    value: float

    @property
    def end_s(self) -> float:
        """End of a duration fault (== time_s for an instant one)."""
        return self.time_s if self.kind in INSTANT_KINDS else self.time_s + self.value

    def active(self, t_s: float) -> bool:
        """True while a duration fault is in effect at mission time ``t_s``."""
        return self.kind not in INSTANT_KINDS and self.time_s <= t_s < self.end_s


def parse_fault(spec: str) -> FaultSpec:
    """Parse ``KIND@TIME_S[:VALUE]``.

    :raises InputError: one line naming the spec and what is wrong.
    """
    text = spec.strip()
    kind, sep, rest = text.partition("@")
    kind = kind.strip()
    if not sep:
        raise InputError(f"fault '{spec}': expected KIND@TIME_S[:VALUE]")
    if kind not in DEFAULT_VALUES:
        kinds = ", ".join(DEFAULT_VALUES)
        raise InputError(f"fault '{spec}': unknown kind '{kind}' (expected one of {kinds})")
    time_txt, colon, value_txt = rest.partition(":")
    try:
        time_s = float(time_txt)
    except ValueError:
        raise InputError(f"fault '{spec}': time '{time_txt}' is not a number") from None
    if not (math.isfinite(time_s) and time_s >= 0):
        raise InputError(f"fault '{spec}': time must be finite and >= 0, got {time_s}")
    value = DEFAULT_VALUES[kind]
    if colon:
        try:
            value = float(value_txt)
        except ValueError:
            raise InputError(f"fault '{spec}': value '{value_txt}' is not a number") from None
        if kind == "solver-failure":
            raise InputError(f"fault '{spec}': solver-failure takes no value")
        if not math.isfinite(value) or (kind not in INSTANT_KINDS and value <= 0):
            raise InputError(f"fault '{spec}': value must be finite (and > 0 for a duration)")
    return FaultSpec(cast(FaultKind, kind), time_s, value)


def parse_faults(specs: Iterable[str]) -> list[FaultSpec]:
    return [parse_fault(s) for s in specs]

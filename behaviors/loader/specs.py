"""The validated form of a YAML tree: node kinds, their fields, problems and ``NodeSpec``.

Nothing here reads YAML or builds py_trees nodes (:mod:`behaviors.loader.parser` and
:mod:`behaviors.loader.builder` do); the JSON Schema (:mod:`behaviors.schema`) and the
renderers work from these definitions alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from behaviors import registry
from behaviors.decorators import RateLimitParams, TimeoutParams
from perception.errors import InputError

# --- problems ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TreeProblem:
    """One problem of a tree file, 1-based line and column."""

    file: str
    line: int
    column: int
    message: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.column}: {self.message}"


class TreeError(InputError):
    """A tree file is invalid; ``problems`` lists every problem found (CLI exit code 2)."""

    def __init__(self, problems: Sequence[TreeProblem]) -> None:
        self.problems = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


# --- node kinds -------------------------------------------------------------------------


class _Fields(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str | None = None


class SequenceFields(_Fields):
    memory: bool = Field(True, description="resume at the running child (true) or restart")


class SelectorFields(_Fields):
    memory: bool = Field(False, description="false: re-check higher priorities every tick")


class ParallelFields(_Fields):
    policy: Literal["success_on_all", "success_on_one", "success_on_selected"] = "success_on_all"
    synchronise: bool = Field(True, description="skip children that already succeeded")
    selected: list[str] | None = Field(None, description="child names for success_on_selected")


class DecoratorFields(_Fields):
    pass


class RetryFields(_Fields):
    num_failures: int = Field(..., ge=1)


class RepeatFields(_Fields):
    num_success: int = Field(..., ge=-1, description="-1: forever")


class OneShotFields(_Fields):
    policy: Literal["on_completion", "on_successful_completion"] = "on_successful_completion"


class TimeoutFields(_Fields, TimeoutParams):
    pass


class RateLimitFields(_Fields, RateLimitParams):
    pass


class IncludeFields(_Fields):
    file: str
    remap: dict[str, str] | None = None


COMPOSITES: dict[str, type[_Fields]] = {
    "sequence": SequenceFields,
    "selector": SelectorFields,
    "parallel": ParallelFields,
}

#: py_trees' decorators without parameters (the builder maps each to its class).
SIMPLE_DECORATORS = (
    "inverter",
    "success_is_failure",
    "failure_is_success",
    "failure_is_running",
    "success_is_running",
    "running_is_failure",
    "running_is_success",
    "pass_through",
)

DECORATORS: dict[str, type[_Fields]] = {
    **{k: DecoratorFields for k in SIMPLE_DECORATORS},
    "retry": RetryFields,
    "repeat": RepeatFields,
    "oneshot": OneShotFields,
    "timeout": TimeoutFields,
    "rate_limit": RateLimitFields,
}

INCLUDE = "include"
RESERVED_BEHAVIOUR_KEYS = ("name", "remap")


def node_kinds() -> list[str]:
    """Every name a node's key may take: structural kinds, then registered behaviours."""
    return [*COMPOSITES, *DECORATORS, INCLUDE, *registry.behaviours()]


# --- the validated tree -----------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class IncludeRef:
    """Where a subtree came from: an ``include`` of another tree file.

    ``file`` is the include target as written (a shipped tree name or a path relative to
    the including file), ``path`` the file it resolved to, ``name`` and ``remap`` the
    include's own fields (``remap`` also reaches the leaves' ``NodeSpec.remap``).
    """

    file: str
    path: str
    name: str | None = None
    remap: tuple[tuple[str, str], ...] = ()


@dataclass(slots=True)
class NodeSpec:
    """A validated node. ``category`` is composite / decorator / behaviour."""

    kind: str
    category: Literal["composite", "decorator", "behaviour"]
    name: str
    fields: BaseModel
    children: list[NodeSpec] = field(default_factory=list)
    remap: dict[str, str] = field(default_factory=dict)
    source: str = ""
    #: the includes this node is the root of, outermost first (empty: not an included
    #: file's root). Exporters use it to keep included files apart (BT.CPP subtrees).
    included: tuple[IncludeRef, ...] = ()

    def to_data(self) -> dict[str, Any]:
        """Plain data of this subtree in the YAML format, includes expanded."""
        body: dict[str, Any] = {"name": self.name}
        values = self.fields.model_dump(mode="json", exclude_unset=True, exclude={"name"})
        body.update(values)
        if self.category == "behaviour" and self.remap:
            body["remap"] = dict(self.remap)
        if self.category == "composite":
            body["children"] = [c.to_data() for c in self.children]
        elif self.category == "decorator":
            body["child"] = self.children[0].to_data()
        return {self.kind: body}

    def walk(self) -> list[NodeSpec]:
        out = [self]
        for c in self.children:
            out.extend(c.walk())
        return out

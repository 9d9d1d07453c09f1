"""Building py_trees nodes from a validated tree (:class:`behaviors.loader.specs.NodeSpec`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import py_trees

from behaviors import registry
from behaviors.decorators import MissionTimeout, RateLimit, RateLimitParams, TimeoutParams
from behaviors.loader.parser import load_tree_spec
from behaviors.loader.specs import (
    NodeSpec,
    OneShotFields,
    ParallelFields,
    RateLimitFields,
    RepeatFields,
    RetryFields,
    SelectorFields,
    SequenceFields,
    TimeoutFields,
)
from behaviors.params import BehaviourParams

BehaviourFactory = Callable[[NodeSpec], py_trees.behaviour.Behaviour]

_SIMPLE_DECORATORS: dict[str, type[py_trees.decorators.Decorator]] = {
    "inverter": py_trees.decorators.Inverter,
    "success_is_failure": py_trees.decorators.SuccessIsFailure,
    "failure_is_success": py_trees.decorators.FailureIsSuccess,
    "failure_is_running": py_trees.decorators.FailureIsRunning,
    "success_is_running": py_trees.decorators.SuccessIsRunning,
    "running_is_failure": py_trees.decorators.RunningIsFailure,
    "running_is_success": py_trees.decorators.RunningIsSuccess,
    "pass_through": py_trees.decorators.PassThrough,
}


def build(
    spec: NodeSpec, leaf_factory: BehaviourFactory | None = None
) -> py_trees.behaviour.Behaviour:
    """py_trees nodes from a validated spec.

    :param leaf_factory: builds the behaviour leaves instead of the registered classes
        (structural tests substitute stub leaves this way).
    """
    if spec.category == "behaviour":
        if leaf_factory is not None:
            return leaf_factory(spec)
        cls = registry.get(spec.kind)
        assert isinstance(spec.fields, BehaviourParams)  # validated as cls.Params
        return cls(name=spec.name, params=spec.fields, remap=spec.remap)
    children = [build(c, leaf_factory) for c in spec.children]
    f = spec.fields
    if spec.category == "composite":
        if isinstance(f, SequenceFields):
            return py_trees.composites.Sequence(spec.name, memory=f.memory, children=children)
        if isinstance(f, SelectorFields):
            return py_trees.composites.Selector(spec.name, memory=f.memory, children=children)
        assert isinstance(f, ParallelFields)
        return py_trees.composites.Parallel(
            spec.name, policy=_parallel_policy(f, children), children=children
        )
    (child,) = children
    if spec.kind in _SIMPLE_DECORATORS:
        return _SIMPLE_DECORATORS[spec.kind](name=spec.name, child=child)
    if isinstance(f, RetryFields):
        return py_trees.decorators.Retry(spec.name, child, f.num_failures)
    if isinstance(f, RepeatFields):
        return py_trees.decorators.Repeat(spec.name, child, f.num_success)
    if isinstance(f, OneShotFields):
        pol = (
            py_trees.common.OneShotPolicy.ON_COMPLETION
            if f.policy == "on_completion"
            else py_trees.common.OneShotPolicy.ON_SUCCESSFUL_COMPLETION
        )
        return py_trees.decorators.OneShot(spec.name, child, pol)
    if isinstance(f, TimeoutFields):
        return MissionTimeout(spec.name, child, TimeoutParams(duration_s=f.duration_s))
    if isinstance(f, RateLimitFields):
        params = RateLimitParams(period_s=f.period_s, hz=f.hz, when_skipped=f.when_skipped)
        return RateLimit(spec.name, child, params)
    raise AssertionError(f"unhandled decorator {spec.kind}")  # validated before


def _parallel_policy(
    f: ParallelFields, children: list[py_trees.behaviour.Behaviour]
) -> py_trees.common.ParallelPolicy.Base:
    if f.policy == "success_on_all":
        return py_trees.common.ParallelPolicy.SuccessOnAll(synchronise=f.synchronise)
    if f.policy == "success_on_one":
        return py_trees.common.ParallelPolicy.SuccessOnOne()
    chosen = [c for c in children if c.name in (f.selected or [])]
    return py_trees.common.ParallelPolicy.SuccessOnSelected(
        children=chosen, synchronise=f.synchronise
    )


def load_tree(
    name_or_path: str | Path, leaf_factory: BehaviourFactory | None = None
) -> py_trees.behaviour.Behaviour:
    """Validate then build a tree file (or shipped tree name). :raises TreeError:"""
    return build(load_tree_spec(name_or_path), leaf_factory)

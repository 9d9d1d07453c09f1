"""YAML behaviour trees: validate the whole file, then build py_trees nodes.

Format (DESIGN.md, "Behaviours and trees"): every node is a mapping with ONE key naming
its kind.

- composites: ``sequence`` / ``selector`` ``{name, memory, children: [...]}`` (memory
  defaults: sequence true, selector false — a reactive priority selector), ``parallel``
  ``{name, policy: success_on_all|success_on_one|success_on_selected, synchronise,
  selected: [child names], children}``;
- decorators ``{name, child: NODE, ...}``: py_trees' ``inverter``, ``success_is_failure``,
  ``failure_is_success``, ``failure_is_running``, ``success_is_running``,
  ``running_is_failure``, ``running_is_success``, ``pass_through``, ``retry``
  ``{num_failures}``, ``repeat`` ``{num_success}``, ``oneshot`` ``{policy}``; on the mission
  clock: ``timeout`` ``{duration_s}`` and ``rate_limit`` ``{period_s | hz, when_skipped}``;
- ``include: FILE`` or ``include: {file, name, remap}``: another tree file (relative to
  the including file, or a shipped tree name); include cycles are errors;
- a registered behaviour: ``Explore: {name, remap: {key: /location}, <parameters>}`` or
  just ``Stop`` / ``Stop: {}``.

Every problem is reported, as ``file:line:column: message``, before anything is built.
YAML is composed with the safe loader; only registered behaviours are instantiated.

Modules: :mod:`~behaviors.loader.specs` (node kinds, their fields, the validated
``NodeSpec``), :mod:`~behaviors.loader.parser` (YAML -> ``NodeSpec``, every problem) and
:mod:`~behaviors.loader.builder` (``NodeSpec`` -> py_trees nodes).
"""

from behaviors.loader.builder import BehaviourFactory, build, load_tree
from behaviors.loader.parser import (
    expanded_yaml,
    load_tree_spec,
    resolve_tree,
    shipped_trees,
    tree_from_text,
    validate_tree,
)
from behaviors.loader.specs import (
    COMPOSITES,
    DECORATORS,
    INCLUDE,
    RESERVED_BEHAVIOUR_KEYS,
    SIMPLE_DECORATORS,
    DecoratorFields,
    IncludeFields,
    IncludeRef,
    NodeSpec,
    OneShotFields,
    ParallelFields,
    RateLimitFields,
    RepeatFields,
    RetryFields,
    SelectorFields,
    SequenceFields,
    TimeoutFields,
    TreeError,
    TreeProblem,
    node_kinds,
)

__all__ = [
    "COMPOSITES",
    "DECORATORS",
    "INCLUDE",
    "RESERVED_BEHAVIOUR_KEYS",
    "SIMPLE_DECORATORS",
    "BehaviourFactory",
    "DecoratorFields",
    "IncludeFields",
    "IncludeRef",
    "NodeSpec",
    "OneShotFields",
    "ParallelFields",
    "RateLimitFields",
    "RepeatFields",
    "RetryFields",
    "SelectorFields",
    "SequenceFields",
    "TimeoutFields",
    "TreeError",
    "TreeProblem",
    "build",
    "expanded_yaml",
    "load_tree",
    "load_tree_spec",
    "node_kinds",
    "resolve_tree",
    "shipped_trees",
    "tree_from_text",
    "validate_tree",
]

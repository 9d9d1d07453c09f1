"""The real BehaviorTree.CPP (v4, through its Python bindings ``behaviortreepy``) reads
what ``ariadne tree export`` writes, and rejects planted errors where Ariadne's import does.

behaviortreepy 0.1.4 registers simple actions, conditions and decorators without ports,
and BT.CPP refuses, when it instantiates a tree, an attribute that is not a declared port.
So the full document (with the ``TreeNodesModel``) is registered and verified by BT.CPP as
written, and the tree is instantiated and ticked with the ports of Ariadne's own nodes
removed (BT.CPP's built-in nodes keep theirs: ``Parallel success_count``, ``Timeout
msec``, ...). The ports themselves are checked against the parameter models by Ariadne's
import (tests/behaviors/test_btcpp.py).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Any

import behaviortreepy as btcpp
import pytest

from behaviors import registry
from behaviors.btcpp import ARIADNE_DECORATORS, export_xml, import_xml
from behaviors.loader import TreeError, load_tree_spec, shipped_trees


def factory(results: dict[str, Any] | None = None) -> Any:
    """A BT.CPP factory with Ariadne's behaviours and decorators registered (leaves
    return ``results[kind]``, SUCCESS by default; decorators pass the child's status)."""
    f = btcpp.BehaviorTreeFactory()
    results = results or {}
    for kind, cls in registry.behaviours().items():
        status = results.get(kind, btcpp.NodeStatus.SUCCESS)
        register = f.register_simple_condition if cls.IS_CONDITION else f.register_simple_action
        register(kind, lambda node, s=status: s)
    for name in ARIADNE_DECORATORS:
        f.register_simple_decorator(name, lambda status, node: status)
    return f


def without_ariadne_ports(xml: str) -> str:
    """The document without the ports of Ariadne's nodes (behaviortreepy cannot declare them)."""
    root = ET.fromstring(xml)
    ours = set(registry.behaviours()) | set(ARIADNE_DECORATORS)
    for e in root.iter():
        if (e.get("ID") in ours and e.tag in ("Action", "Condition", "Decorator")) or e.tag in ours:
            for k in [k for k in e.attrib if k not in ("ID", "name")]:
                del e.attrib[k]
    model = root.find("TreeNodesModel")
    if model is not None:
        root.remove(model)
    return ET.tostring(root, encoding="unicode")


@pytest.mark.parametrize("name", list(shipped_trees()))
def test_btcpp_loads_every_exported_shipped_tree(name: str) -> None:
    xml = export_xml(load_tree_spec(name))
    f = factory()
    f.register_behavior_tree_from_text(xml)  # BT.CPP verifies the whole document
    ids = [t.get("ID") for t in ET.fromstring(xml).findall("BehaviorTree")]
    assert sorted(f.registered_behavior_trees()) == sorted(ids)
    tree = factory().create_tree_from_text(without_ariadne_ports(xml))
    # every leaf SUCCESS: IsHome succeeds, so the mission goes explore -> home -> Stop
    assert tree.tick_once() == btcpp.NodeStatus.SUCCESS


def test_btcpp_refuses_undeclared_ports_so_the_exported_ports_are_real_attributes() -> None:
    # the reason for without_ariadne_ports: BT.CPP checks every port of a registered node
    xml = export_xml(load_tree_spec("explore_only"))
    with pytest.raises(RuntimeError, match=r"port with name \[budget\]"):
        factory().create_tree_from_text(xml)


PLANTS = {
    "unknown node": ('<Action ID="Stop" />', '<Action ID="Stpo" />'),
    "decorator with two children": (
        '<Condition ID="PathHomeConsistent" />',
        '<Condition ID="PathHomeConsistent" /><Action ID="Stop" />',
    ),
    "leaf with a child": (
        '<Action ID="RewindTrajectory" />',
        '<Action ID="RewindTrajectory"><Action ID="Stop" /></Action>',
    ),
    "tree with two roots": (
        "</Sequence>\n  </BehaviorTree>",
        '</Sequence><Action ID="Stop" />\n  </BehaviorTree>',
    ),
    "missing subtree": ('<SubTree ID="explore_only"', '<SubTree ID="explore_onyl"'),
}


@pytest.mark.parametrize("plant", list(PLANTS))
def test_planted_error_is_rejected_by_btcpp_and_by_ariadne_at_the_same_line(plant: str) -> None:
    good, bad = PLANTS[plant]
    xml = export_xml(load_tree_spec("paper"))
    assert good in xml
    planted = xml.replace(good, bad, 1)
    with pytest.raises(RuntimeError) as btcpp_error:
        f = factory()
        f.register_behavior_tree_from_text(planted)
        f.create_tree("paper")
    with pytest.raises(TreeError) as ours:
        import_xml("planted.xml", planted)
    first = ours.value.problems[0]
    message = str(btcpp_error.value)
    if message.startswith("Error at line"):
        assert message.startswith(f"Error at line {first.line}:"), (message, first)
    else:  # BT.CPP names no line for a missing subtree: it names the tree
        assert "explore_onyl" in message and "explore_onyl" in first.message

"""BehaviorTree.CPP v4 XML: export Ariadne's YAML trees, import BT.CPP trees back.

Ariadne executes YAML trees with py_trees; BT.CPP XML is an exchange format (DESIGN.md,
"Interop") so that trees open in Groot2 and read like Nav2's:

- ``<root BTCPP_format="4" main_tree_to_execute=ID>``, one ``<BehaviorTree ID=...>`` per
  tree file (the exported file and every file it includes, referenced with
  ``<SubTree ID=... _autoremap="true"/>``: an include shares the blackboard);
- Ariadne's behaviours as ``<Action ID=...>`` / ``<Condition ID=...>`` (``IS_CONDITION``)
  with their parameters as ports, and their blackboard entries (``robot``, ``world``, ...)
  as ports whose remapping is the YAML ``remap`` (``/loc`` <-> ``{@loc}``, root blackboard);
- composites and decorators as their BT.CPP counterparts (the README's table says which
  match exactly); those without one as Ariadne nodes declared in the model (``RateLimit``);
- a ``<TreeNodesModel>`` declaring every registered behaviour and Ariadne node with ports,
  types, defaults and descriptions generated from the pydantic parameter models.

Import reads BT.CPP XML (explicit ``<Action ID="X">`` or compact ``<X>`` form, Groot2's
files, BT.CPP's own ``WriteTreeToXML`` output with ``_uid``/``_fullpath``) into the same
validated :class:`~behaviors.loader.NodeSpec`: the XML is turned into YAML nodes that carry
the XML positions, and the YAML loader validates them, so every problem is reported as
``file:line:column: message`` exactly as for a YAML tree.
"""

from __future__ import annotations

import difflib
import math
import re
import types
import typing
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin
from xml.parsers import expat

import yaml
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from behaviors import registry
from behaviors.base import BLACKBOARD_KEYS
from behaviors.loader.parser import _Parser, load_tree_spec, shipped_trees
from behaviors.loader.specs import (
    COMPOSITES,
    DECORATORS,
    INCLUDE,
    IncludeRef,
    NodeSpec,
    OneShotFields,
    ParallelFields,
    SelectorFields,
    SequenceFields,
    TimeoutFields,
    TreeError,
    TreeProblem,
)
from perception.errors import InputError

BTCPP_FORMAT = "4"

_EXACT_DECORATORS = {
    "inverter": "Inverter",
    "failure_is_success": "ForceSuccess",
    "success_is_failure": "ForceFailure",
    "success_is_running": "KeepRunningUntilFailure",
}
#: Ariadne decorators without a BT.CPP counterpart: XML name -> YAML kind.
ARIADNE_DECORATORS = {
    "FailureIsRunning": "failure_is_running",
    "RunningIsFailure": "running_is_failure",
    "RunningIsSuccess": "running_is_success",
    "PassThrough": "pass_through",
    "RateLimit": "rate_limit",
    "OneShot": "oneshot",
    "MissionTimeout": "timeout",
}
ARIADNE_PARALLEL = "AriadneParallel"
#: BT.CPP built-ins that have no Ariadne counterpart (import names them as such).
_BTCPP_ONLY = (
    "SequenceWithMemory",
    "IfThenElse",
    "WhileDoElse",
    "Switch2",
    "Switch3",
    "Switch4",
    "Switch5",
    "Switch6",
    "ParallelAll",
    "TryCatch",
    "Delay",
    "Precondition",
    "LoopInt",
    "LoopDouble",
    "LoopBool",
    "LoopString",
    "RunOnceThenSkip",
    "SkipUnlessUpdated",
    "WaitValueUpdate",
    "EntryUpdated",
    "Script",
    "ScriptCondition",
    "SetBlackboard",
    "UnsetBlackboard",
    "Sleep",
    "AlwaysSuccess",
    "AlwaysFailure",
    "WasEntryUpdated",
    "ManualSelector",
)
_SCRIPT_ATTRIBUTES = (
    "_skipIf",
    "_successIf",
    "_failureIf",
    "_while",
    "_onSuccess",
    "_onFailure",
    "_post",
    "_onHalted",
)
_EXPLICIT_TAGS = ("Action", "Condition", "Control", "Decorator")
_BLACKBOARD_TYPES = {
    "robot": "ariadne::Robot",
    "world": "ariadne::WorldModel",
    "config": "ariadne::AriadneConfig",
    "mission": "ariadne::MissionContext",
}
_BLACKBOARD_DOC = {
    "robot": "blackboard: the robot (hardware abstraction)",
    "world": "blackboard: the world model (keyframes, SLAM, maps)",
    "config": "blackboard: the mission configuration",
    "mission": "blackboard: the mission context (clock, phase, records)",
}

# --- values and types -------------------------------------------------------------------


def _unwrap(annotation: Any) -> tuple[Any, bool]:
    """(type without ``None``, whether ``None`` is allowed)."""
    origin = get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(annotation) if a is not type(None)]
        inner = args[0] if len(args) == 1 else str
        return inner, len(args) < len(get_args(annotation))
    return annotation, False


def _btcpp_type(annotation: Any) -> tuple[str, list[str]]:
    """BT.CPP type name of a field and, for a ``Literal``, its choices."""
    inner, _ = _unwrap(annotation)
    if get_origin(inner) is Literal:
        return "std::string", [str(a) for a in get_args(inner)]
    if get_origin(inner) is list:
        return "std::vector<std::string>", []
    return {bool: "bool", int: "int", float: "double", str: "std::string"}.get(
        inner, "std::string"
    ), []


def _is_stringy(annotation: Any) -> bool:
    inner, _ = _unwrap(annotation)
    return inner is str or get_origin(inner) is Literal


def _is_list(annotation: Any) -> bool:
    return get_origin(_unwrap(annotation)[0]) is list


def port_value(value: Any) -> str:
    """A value as a BT.CPP port string (``true``, ``2.0``, ``a;b``; ``None`` as "")."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | tuple):
        return ";".join(port_value(v) for v in value)
    return str(value)


def _location_port(location: str) -> str:
    # Ariadne's remap targets are blackboard paths, absolute with a leading "/":
    # BT.CPP's "@" prefix names the root blackboard, its counterpart
    return "{@" + location[1:] + "}" if location.startswith("/") else "{" + location + "}"


def _port_location(value: str) -> str | None:
    if len(value) < 3 or not (value.startswith("{") and value.endswith("}")):
        return None
    inner = value[1:-1]
    return "/" + inner[1:] if inner.startswith("@") else inner


# --- the node model ---------------------------------------------------------------------


def _add_ports(
    elem: ET.Element, model: type[BaseModel], skip: Sequence[str] = ("name",), unset: str = ""
) -> None:
    for pname, f in model.model_fields.items():
        if pname in skip:
            continue
        elem.append(_port_element(pname, f, unset))


def _port_element(pname: str, f: FieldInfo, unset: str) -> ET.Element:
    tname, choices = _btcpp_type(f.annotation)
    port = ET.Element("input_port", {"name": pname, "type": tname})
    text = f.description or ""
    _, optional = _unwrap(f.annotation)
    if not f.is_required():
        if f.default is None and optional:
            text += f" ({unset or 'optional'})"
        else:
            port.set("default", port_value(f.default))
    else:
        text = (text + " " if text else "") + "(required)"
    if choices:
        text += f" [one of: {' | '.join(choices)}]"
    port.text = text.strip()
    return port


def tree_nodes_model() -> ET.Element:
    """``<TreeNodesModel>``: every registered behaviour, the Ariadne decorators and control.

    Ports, types, defaults and descriptions come from the pydantic parameter models; the
    blackboard entries a behaviour reads (input) or writes (inout) are ports too, with
    their default remapping (``{robot}``, ...).
    """
    root = ET.Element("TreeNodesModel")
    for kind, cls in registry.behaviours().items():
        elem = ET.SubElement(root, "Condition" if cls.IS_CONDITION else "Action", {"ID": kind})
        _add_ports(elem, cls.Params, skip=(), unset="default: from the mission configuration")
        clash = set(cls.Params.model_fields) & set(BLACKBOARD_KEYS)
        if clash:
            raise ValueError(f"{kind}: parameters {sorted(clash)} clash with blackboard ports")
        for key in BLACKBOARD_KEYS:
            if key in cls.WRITES or key in cls.READS:
                tag = "inout_port" if key in cls.WRITES else "input_port"
                port = ET.SubElement(
                    elem,
                    tag,
                    {"name": key, "type": _BLACKBOARD_TYPES[key], "default": "{" + key + "}"},
                )
                port.text = _BLACKBOARD_DOC[key]
        _add_metadata(elem, (cls.__doc__ or kind).strip().splitlines()[0])
    for xml_name, kind in ARIADNE_DECORATORS.items():
        elem = ET.SubElement(root, "Decorator", {"ID": xml_name})
        if kind != "oneshot":  # its policy is on_successful_completion (else RunOnce)
            _add_ports(elem, DECORATORS[kind])
        _add_metadata(elem, f"Ariadne decorator '{kind}' (py_trees; no BT.CPP counterpart)")
    elem = ET.SubElement(root, "Control", {"ID": ARIADNE_PARALLEL})
    _add_ports(elem, ParallelFields)
    _add_metadata(elem, "py_trees Parallel with a policy BT.CPP's Parallel cannot express")
    return root


def _add_metadata(elem: ET.Element, description: str) -> None:
    meta = ET.SubElement(elem, "MetadataFields")
    ET.SubElement(meta, "Metadata", {"description": description})


# --- export -----------------------------------------------------------------------------

_ID_RE = re.compile(r"[^A-Za-z0-9_]")


def _tree_id(stem: str, taken: set[str]) -> str:
    base = _ID_RE.sub("_", stem) or "tree"
    if base[0].isdigit():
        base = "t_" + base
    reserved = set(registry.behaviours()) | set(ARIADNE_DECORATORS) | {ARIADNE_PARALLEL}
    if base in reserved or base in _BTCPP_ONLY:
        base += "_tree"
    out, k = base, 2
    while out in taken:
        out, k = f"{base}_{k}", k + 1
    taken.add(out)
    return out


def _set_fields(spec: NodeSpec) -> dict[str, Any]:
    return spec.fields.model_dump(mode="json", exclude_unset=True, exclude={"name"})


def _named(spec: NodeSpec) -> bool:
    if spec.category == "behaviour":
        return spec.name != spec.kind
    return "name" in spec.fields.model_fields_set


def _element(spec: NodeSpec, compact: bool) -> ET.Element:
    """The XML element of one node, without children."""
    values = _set_fields(spec)
    attrs: dict[str, str] = {}
    if spec.category == "behaviour":
        cls = registry.get(spec.kind)
        tag = "Condition" if cls.IS_CONDITION else "Action"
        if compact:
            tag = spec.kind
        else:
            attrs["ID"] = spec.kind
        if _named(spec) or compact:
            attrs["name"] = spec.name
        attrs.update({k: port_value(v) for k, v in values.items()})
        attrs.update({k: _location_port(v) for k, v in sorted(spec.remap.items())})
        return ET.Element(tag, attrs)
    tag, ports = _counterpart(spec, values)
    if _named(spec) or compact:
        attrs["name"] = spec.name
    attrs.update(ports)
    return ET.Element(tag, attrs)


def _counterpart(spec: NodeSpec, values: dict[str, Any]) -> tuple[str, dict[str, str]]:
    f = spec.fields
    kind = spec.kind
    if isinstance(f, SequenceFields):
        return ("Sequence" if f.memory else "ReactiveSequence"), {}
    if isinstance(f, SelectorFields):
        return ("Fallback" if f.memory else "ReactiveFallback"), {}
    if kind == "parallel":
        assert isinstance(f, ParallelFields)
        if f.policy == "success_on_one":
            return "Parallel", {"success_count": "1", "failure_count": "1"}
        if f.policy == "success_on_all" and f.synchronise:
            return "Parallel", {"success_count": "-1", "failure_count": "1"}
        return ARIADNE_PARALLEL, {k: port_value(v) for k, v in values.items()}
    if kind in _EXACT_DECORATORS:
        return _EXACT_DECORATORS[kind], {}
    if kind == "retry":
        return "RetryUntilSuccessful", {"num_attempts": str(values["num_failures"])}
    if kind == "repeat":
        return "Repeat", {"num_cycles": str(values["num_success"])}
    if kind == "oneshot":
        assert isinstance(f, OneShotFields)
        if f.policy == "on_completion":
            return "RunOnce", {"then_skip": "false"}
        return "OneShot", {}
    if kind == "timeout":
        assert isinstance(f, TimeoutFields)
        msec = f.duration_s * 1000.0
        if msec == round(msec) and msec >= 1:
            return "Timeout", {"msec": str(round(msec))}
        return "MissionTimeout", {"duration_s": port_value(f.duration_s)}
    xml_name = {v: k for k, v in ARIADNE_DECORATORS.items()}[kind]
    return xml_name, {k: port_value(v) for k, v in values.items()}


@dataclass
class _Doc:
    """Tree IDs of the files of one export (main file first)."""

    ids: dict[str, str] = field(default_factory=dict)  # resolved path -> ID
    specs: dict[str, NodeSpec] = field(default_factory=dict)  # ID -> spec of that file
    taken: set[str] = field(default_factory=set)

    def add(self, path: str, stem: str, spec: NodeSpec) -> str:
        key = str(Path(path).resolve())
        if key not in self.ids:
            tid = _tree_id(stem, self.taken)
            self.ids[key] = tid
            self.specs[tid] = spec
        return self.ids[key]


def _subtree_element(ref: IncludeRef, tid: str, attrs: dict[str, str] | None = None) -> ET.Element:
    a: dict[str, str] = {"ID": tid}
    if ref.name:
        a["name"] = ref.name
    if attrs:
        a.update(attrs)
    a["_autoremap"] = "true"
    if ref.file != tid:
        a["_file"] = ref.file
    a.update({k: _location_port(v) for k, v in sorted(ref.remap)})
    return ET.Element("SubTree", a)


def _file_body(spec: NodeSpec, doc: _Doc, top: bool) -> ET.Element:
    """One tree file's content: SubTree elements where it includes another file."""
    if spec.included and not top:
        ref = spec.included[0]
        inner = load_tree_spec(ref.path)
        tid = doc.add(ref.path, Path(ref.file).stem, inner)
        return _subtree_element(ref, tid)
    elem = _element(spec, compact=False)
    for c in spec.children:
        elem.append(_file_body(c, doc, top=False))
    return elem


def _indent_text(root: ET.Element) -> str:
    ET.indent(root, space="  ")
    body = ET.tostring(root, encoding="unicode", short_empty_elements=True)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + body + "\n"


def export_xml(spec: NodeSpec, main_id: str | None = None, model: bool = True) -> str:
    """BT.CPP v4 XML of a tree: one ``<BehaviorTree>`` per tree file, then the node model.

    :param spec: a validated tree (its ``included`` refs mark the included files).
    :param main_id: ID of the main tree (default: the stem of ``spec.source``).
    :param model: append the ``<TreeNodesModel>``.
    """
    doc = _Doc()
    main_stem = main_id or Path(spec.source or "tree").stem
    doc.taken.add(main_tid := _tree_id(main_stem, set()))
    root = ET.Element("root", {"BTCPP_format": BTCPP_FORMAT, "main_tree_to_execute": main_tid})
    bodies: dict[str, ET.Element] = {}
    # the main file: if its root is itself an include, its body is that SubTree
    main_body = (
        _file_body(spec, doc, top=False) if spec.included else _file_body(spec, doc, top=True)
    )
    bodies[main_tid] = main_body
    done = {main_tid}
    while len(done) < len(doc.specs) + 1:
        for tid, sub in list(doc.specs.items()):
            if tid not in done:
                done.add(tid)
                bodies[tid] = _file_body(sub, doc, top=True)
    for tid, body in bodies.items():
        bt = ET.SubElement(root, "BehaviorTree", {"ID": tid})
        bt.append(body)
    if model:
        root.append(tree_nodes_model())
    return _indent_text(root)


# --- the monitor's view: one BehaviorTree per include instance, with node uids -----------


@dataclass(frozen=True, slots=True)
class MonitorNode:
    """One node of the monitored tree as BT.CPP numbers it.

    ``index`` is the position of the node's py_trees counterpart in a pre-order walk of
    the built tree (a ``SubTree`` has none of its own: it shows its subtree's root).
    """

    uid: int
    index: int
    subtree: bool


@dataclass(frozen=True, slots=True)
class MonitorTree:
    """BT.CPP's ``WriteTreeToXML(tree, add_metadata=true)`` view of an Ariadne tree.

    ``xml``: one ``<BehaviorTree ID _fullpath>`` per subtree instance, every node with
    ``name`` and ``_uid`` (uids 1.. in creation order, depth first, as BT.CPP assigns
    them); ``nodes``: in BT.CPP's status-buffer order (subtree by subtree).
    """

    xml: str
    nodes: tuple[MonitorNode, ...]


def monitor_tree(spec: NodeSpec, main_id: str | None = None) -> MonitorTree:
    """The tree XML with uids and the uid -> node table of the Groot2 monitor."""
    uid = 0
    index = -1
    taken: set[str] = set()
    ids: dict[str, str] = {}
    root = ET.Element("root", {"BTCPP_format": BTCPP_FORMAT})
    # (BehaviorTree element, its nodes) per instance, in BT.CPP's creation order
    instances: list[tuple[ET.Element, list[MonitorNode]]] = []

    def tid_of(ref: IncludeRef) -> str:
        key = str(Path(ref.path).resolve())
        if key not in ids:
            ids[key] = _tree_id(Path(ref.file).stem, taken)
        return ids[key]

    def new_instance(tid: str, fullpath: str) -> list[MonitorNode]:
        bt = ET.SubElement(root, "BehaviorTree", {"ID": tid, "_fullpath": fullpath})
        nodes: list[MonitorNode] = []
        instances.append((bt, nodes))
        return nodes

    def walk(
        spec: NodeSpec,
        parent: ET.Element,
        nodes: list[MonitorNode],
        path: str,
        inherited: Mapping[str, str],
        refs: tuple[IncludeRef, ...],
    ) -> None:
        nonlocal uid, index
        if refs:  # a SubTree node, then the subtree instance it creates
            ref = refs[0]
            uid += 1
            tid = tid_of(ref)
            instance = (path + "/" if path else "") + (ref.name or f"{tid}::{uid}")
            elem = _subtree_element(ref, tid, {"_fullpath": instance, "_uid": str(uid)})
            parent.append(elem)
            nodes.append(MonitorNode(uid, index + 1, True))
            sub_nodes = new_instance(tid, instance)
            merged = {**inherited, **dict(ref.remap)}
            walk(spec, instances[-1][0], sub_nodes, instance, merged, refs[1:])
            return
        uid += 1
        index += 1
        own = spec
        if spec.category == "behaviour" and inherited:
            remap = {k: v for k, v in spec.remap.items() if inherited.get(k) != v}
            own = NodeSpec(spec.kind, spec.category, spec.name, spec.fields, [], remap)
        elem = _element(own, compact=True)
        elem.set("_uid", str(uid))
        parent.append(elem)
        nodes.append(MonitorNode(uid, index, False))
        for c in spec.children:
            walk(c, elem, nodes, path, inherited, c.included)

    main_tid = _tree_id(main_id or Path(spec.source or "tree").stem, taken)
    main_nodes = new_instance(main_tid, "")
    walk(spec, instances[0][0], main_nodes, "", {}, spec.included)
    root.append(tree_nodes_model())
    order = tuple(n for _, nodes in instances for n in nodes)
    return MonitorTree(_indent_text(root), order)


def preorder(node: Any) -> Iterator[Any]:
    """py_trees nodes depth first, parents before children (``iterate()`` is post-order)."""
    yield node
    for c in node.children:
        yield from preorder(c)


# --- import: XML with positions ---------------------------------------------------------


@dataclass(slots=True)
class XmlElement:
    """An XML element with the 1-based line and column of its ``<`` and of its attributes."""

    tag: str
    attrs: dict[str, str]
    line: int
    column: int
    attr_pos: dict[str, tuple[int, int]]
    children: list[XmlElement] = field(default_factory=list)


_ATTR_RE = re.compile(rb"([A-Za-z_:][-A-Za-z0-9_:.]*)\s*=\s*(\"[^\"]*\"|'[^']*')")


def parse_xml(data: bytes, source: str) -> XmlElement:
    """Parse XML keeping positions. :raises TreeError: malformed XML, with its position."""
    stack: list[XmlElement] = []
    root: list[XmlElement] = []
    line_starts = [0] + [m.end() for m in re.finditer(rb"\n", data)]

    def pos(offset: int) -> tuple[int, int]:
        import bisect

        i = bisect.bisect_right(line_starts, offset) - 1
        col = len(data[line_starts[i] : offset].decode("utf-8", "replace")) + 1
        return i + 1, col

    parser = expat.ParserCreate()
    parser.ordered_attributes = False

    def start(tag: str, attrs: dict[str, str]) -> None:
        offset = parser.CurrentByteIndex
        line, col = pos(offset)
        end = data.find(b">", offset)
        head = data[offset : end if end >= 0 else len(data)]
        attr_pos = {m.group(1).decode(): pos(offset + m.start()) for m in _ATTR_RE.finditer(head)}
        elem = XmlElement(tag, dict(attrs), line, col, attr_pos)
        if stack:
            stack[-1].children.append(elem)
        else:
            root.append(elem)
        stack.append(elem)

    def end(tag: str) -> None:
        stack.pop()

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        msg = expat.ErrorString(exc.code)
        raise TreeError(
            [TreeProblem(source, exc.lineno, exc.offset + 1, f"invalid XML: {msg}")]
        ) from None
    return root[0]


# --- import: XML -> YAML nodes -> the YAML loader ---------------------------------------


def _mark(source: str, line: int, column: int) -> yaml.Mark:
    return yaml.Mark(source, 0, line - 1, column - 1, None, None)  # type: ignore[arg-type]


_RESOLVER = yaml.resolver.Resolver()


class _Converter:
    """BT.CPP elements -> YAML nodes (with XML marks) in the tree format's shape."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.problems: list[TreeProblem] = []
        self.file_ids: dict[str, str] = {}  # include target as written -> tree ID

    def error(self, line: int, column: int, message: str) -> None:
        self.problems.append(TreeProblem(self.source, line, column, message))

    def at(self, e: XmlElement, attr: str | None = None) -> tuple[int, int]:
        if attr is not None and attr in e.attr_pos:
            return e.attr_pos[attr]
        return e.line, e.column

    def scalar(
        self, value: str, e: XmlElement, attr: str | None, tag: str | None = None
    ) -> yaml.ScalarNode:
        m = _mark(self.source, *self.at(e, attr))
        if tag is None:
            resolve: Callable[..., str] = _RESOLVER.resolve  # untyped in the yaml stubs
            tag = resolve(yaml.ScalarNode, value, (True, False))
        return yaml.ScalarNode(tag, value, start_mark=m, end_mark=m)

    def str_node(self, value: str, e: XmlElement, attr: str | None = None) -> yaml.ScalarNode:
        return self.scalar(value, e, attr, "tag:yaml.org,2002:str")

    def mapping(
        self, items: Sequence[tuple[yaml.Node, yaml.Node]], e: XmlElement
    ) -> yaml.MappingNode:
        m = _mark(self.source, e.line, e.column)
        return yaml.MappingNode("tag:yaml.org,2002:map", list(items), start_mark=m, end_mark=m)

    def value(self, model: type[BaseModel] | None, name: str, raw: str, e: XmlElement) -> yaml.Node:
        """A port string as the YAML value the field expects (positions of the attribute)."""
        f = model.model_fields.get(name) if model is not None else None
        if f is None:
            return self.str_node(raw, e, name)
        _, optional = _unwrap(f.annotation)
        if raw == "" and optional:
            return self.scalar("", e, name, "tag:yaml.org,2002:null")
        if _is_list(f.annotation):
            items = [self.str_node(v, e, name) for v in raw.split(";") if v != ""]
            m = _mark(self.source, *self.at(e, name))
            return yaml.SequenceNode("tag:yaml.org,2002:seq", items, start_mark=m, end_mark=m)
        if _is_stringy(f.annotation):
            return self.str_node(raw, e, name)
        return self.scalar(raw, e, name)

    def fields(
        self, model: type[BaseModel] | None, e: XmlElement, skip: Sequence[str] = ()
    ) -> list[tuple[yaml.Node, yaml.Node]]:
        out: list[tuple[yaml.Node, yaml.Node]] = []
        for name, raw in e.attrs.items():
            if name in skip or name in ("ID", "_uid", "_fullpath"):
                continue
            if name in _SCRIPT_ATTRIBUTES:
                line, col = self.at(e, name)
                self.error(
                    line,
                    col,
                    f"{e.attrs.get('ID', e.tag)}: BT.CPP scripting ({name}) has no Ariadne counterpart",
                )
                continue
            if name.startswith("_"):
                continue  # BT.CPP ignores non-port attributes too
            out.append((self.str_node(name, e, name), self.value(model, name, raw, e)))
        return out

    # nodes
    def node(self, e: XmlElement) -> yaml.Node | None:
        """The YAML node of an element; a problem leaves a valid placeholder leaf so that
        the loader still validates the rest (every problem is reported, not the first)."""
        before = len(self.problems)
        out = self._node(e)
        if out is None and len(self.problems) > before and "Stop" in registry.behaviours():
            return self.mapping([(self.str_node("Stop", e), self.mapping([], e))], e)
        return out

    def _node(self, e: XmlElement) -> yaml.Node | None:
        tag = e.tag
        if tag in _EXPLICIT_TAGS:
            if "ID" not in e.attrs:
                self.error(e.line, e.column, f"<{tag}> needs the attribute ID")
                return None
            name = e.attrs["ID"]
        elif tag == "SubTree":
            return self.subtree(e)
        else:
            name = tag
        if name in registry.behaviours():
            return self.behaviour(name, e)
        return self.structural(name, e)

    def _key(self, kind: str, e: XmlElement) -> yaml.ScalarNode:
        return self.str_node(kind, e, "ID" if "ID" in e.attrs else None)

    def behaviour(self, kind: str, e: XmlElement) -> yaml.Node | None:
        cls = registry.get(kind)
        if e.children:
            c = e.children[0]
            self.error(c.line, c.column, f"{kind}: a behaviour (leaf) must not have any child")
            return None
        if e.tag in ("Action", "Condition") and (e.tag == "Condition") != cls.IS_CONDITION:
            what = "condition" if cls.IS_CONDITION else "action"
            self.error(*self.at(e, "ID"), f"<{e.tag} ID={kind!r}>: {kind} is an {what}")
            return None
        uses = set(cls.READS) | set(cls.WRITES)
        items = self.fields(cls.Params, e, skip=tuple(uses))
        remap: list[tuple[yaml.Node, yaml.Node]] = []
        for key in sorted(uses & set(e.attrs)):
            raw = e.attrs[key]
            loc = _port_location(raw)
            if loc is None:
                self.error(
                    *self.at(e, key),
                    f"{kind}: port {key!r} names a blackboard entry: {{key}} or {{@key}}, got {raw!r}",
                )
                return None
            if loc != key:  # "{world}": the default, no remapping
                remap.append((self.str_node(key, e, key), self.str_node(loc, e, key)))
        if remap:
            items.append((self.str_node("remap", e), self.mapping(remap, e)))
        return self.mapping([(self._key(kind, e), self.mapping(items, e))], e)

    def children(self, e: XmlElement, kind: str, one: bool) -> tuple[str, yaml.Node] | None:
        nodes = [self.node(c) for c in e.children]
        if any(n is None for n in nodes):
            return None
        m = _mark(self.source, e.line, e.column)
        if one:
            if len(nodes) != 1:
                self.error(
                    e.line,
                    e.column,
                    f"{e.tag}: a decorator takes exactly one child, got {len(nodes)}",
                )
                return None
            return "child", nodes[0]  # type: ignore[return-value]
        if not nodes:
            self.error(e.line, e.column, f"{e.tag}: a control node needs at least one child, got 0")
            return None
        return "children", yaml.SequenceNode(
            "tag:yaml.org,2002:seq", nodes, start_mark=m, end_mark=m
        )

    def structural(self, name: str, e: XmlElement) -> yaml.Node | None:
        kind, extra, skip = self.translate(name, e)
        if kind is None:
            return None
        model = COMPOSITES.get(kind) or DECORATORS.get(kind)
        items: list[tuple[yaml.Node, yaml.Node]] = [
            (self.str_node(k, e), self.scalar(v, e, None)) for k, v in extra
        ]
        items += self.fields(model, e, skip=skip)
        kids = self.children(e, name, one=kind in DECORATORS)
        if kids is None:
            return None
        items.append((self.str_node(kids[0], e), kids[1]))
        return self.mapping([(self.str_node(kind, e), self.mapping(items, e))], e)

    def translate(
        self, name: str, e: XmlElement
    ) -> tuple[str | None, list[tuple[str, str]], tuple[str, ...]]:
        """(YAML kind, fields fixed by the BT.CPP node, attributes consumed)."""
        a = e.attrs
        if name in ("Sequence", "ReactiveSequence"):
            return "sequence", [("memory", "true" if name == "Sequence" else "false")], ()
        if name in ("Fallback", "ReactiveFallback"):
            return "selector", [("memory", "true" if name == "Fallback" else "false")], ()
        if name == "Parallel":
            return self.parallel(e)
        if name == ARIADNE_PARALLEL:
            return "parallel", [], ()
        for kind, xml in _EXACT_DECORATORS.items():
            if name == xml:
                return kind, [], ()
        if name == "RetryUntilSuccessful":
            return self.counted(e, "retry", "num_attempts", "num_failures")
        if name == "Repeat":
            return self.counted(e, "repeat", "num_cycles", "num_success")
        if name == "RunOnce":
            if a.get("then_skip", "true").lower() != "false":
                self.error(
                    *self.at(e, "then_skip"),
                    'RunOnce then_skip="true" (SKIPPED once done) has no Ariadne counterpart; then_skip="false" is oneshot',
                )
                return None, [], ()
            return "oneshot", [("policy", "on_completion")], ("then_skip",)
        if name == "OneShot":
            return "oneshot", [], ()
        if name == "Timeout":
            raw = a.get("msec")
            if raw is None or not raw.strip().isdigit():
                self.error(
                    *self.at(e, "msec"),
                    f"Timeout: msec must be a whole number of milliseconds, got {raw!r}",
                )
                return None, [], ()
            return "timeout", [("duration_s", repr(int(raw) / 1000.0))], ("msec",)
        if name in ARIADNE_DECORATORS:
            return ARIADNE_DECORATORS[name], [], ()
        if name in _BTCPP_ONLY:
            self.error(e.line, e.column, f"BT.CPP node {name!r} has no Ariadne counterpart")
            return None, [], ()
        kinds = [
            *registry.behaviours(),
            "Sequence",
            "ReactiveSequence",
            "Fallback",
            "ReactiveFallback",
            "Parallel",
            *_EXACT_DECORATORS.values(),
            "RetryUntilSuccessful",
            "Repeat",
            "RunOnce",
            "Timeout",
            *ARIADNE_DECORATORS,
            ARIADNE_PARALLEL,
            "SubTree",
        ]
        hint = difflib.get_close_matches(name, kinds, n=1, cutoff=0.6)
        did = f" (did you mean {hint[0]!r}?)" if hint else ""
        self.error(*self.at(e, "ID"), f"unknown node kind or behaviour {name!r}{did}")
        return None, [], ()

    def counted(
        self, e: XmlElement, kind: str, port: str, fieldname: str
    ) -> tuple[str | None, list[tuple[str, str]], tuple[str, ...]]:
        raw = e.attrs.get(port)
        if raw is None:
            self.error(e.line, e.column, f"{e.tag}: missing required port {port!r}")
            return None, [], ()
        return kind, [(fieldname, raw)], (port,)

    def parallel(self, e: XmlElement) -> tuple[str | None, list[tuple[str, str]], tuple[str, ...]]:
        n = len(e.children)
        try:
            s = int(e.attrs.get("success_count", "-1"))
            f = int(e.attrs.get("failure_count", "1"))
        except ValueError:
            self.error(
                e.line, e.column, "Parallel: success_count and failure_count must be integers"
            )
            return None, [], ()
        consumed = ("success_count", "failure_count")
        if f == 1 and (s == -1 or s == n):
            return "parallel", [("policy", "success_on_all")], consumed
        if f == 1 and s == 1:
            return "parallel", [("policy", "success_on_one")], consumed
        self.error(
            e.line,
            e.column,
            f"Parallel success_count={s} failure_count={f}: py_trees' parallel policies are success on all or on one child, failure on the first failure",
        )
        return None, [], ()

    def subtree(self, e: XmlElement) -> yaml.Node | None:
        tid = e.attrs.get("ID")
        if not tid:
            self.error(e.line, e.column, "<SubTree> needs the attribute ID")
            return None
        if e.children:
            self.error(e.line, e.column, f"<SubTree ID={tid!r}> must not have any child")
            return None
        file = e.attrs.get("_file", tid)
        if self.file_ids.setdefault(file, tid) != tid:
            self.error(*self.at(e, "_file"), f"SubTree: _file {file!r} names two trees")
            return None
        items: list[tuple[yaml.Node, yaml.Node]] = [
            (self.str_node("file", e, "ID"), self.str_node(file, e, "ID"))
        ]
        if "name" in e.attrs:
            items.append(
                (self.str_node("name", e, "name"), self.str_node(e.attrs["name"], e, "name"))
            )
        remap: list[tuple[yaml.Node, yaml.Node]] = []
        for k, raw in e.attrs.items():
            if k in ("ID", "name") or k.startswith("_"):
                continue
            loc = _port_location(raw)
            if loc is None:
                self.error(
                    *self.at(e, k),
                    f"SubTree: remapping {k!r} must name a blackboard entry ({{key}} or {{@key}}), got {raw!r}",
                )
                return None
            remap.append((self.str_node(k, e, k), self.str_node(loc, e, k)))
        if remap:
            items.append((self.str_node("remap", e), self.mapping(remap, e)))
        return self.mapping([(self.str_node(INCLUDE, e), self.mapping(items, e))], e)


class _XmlTreeParser(_Parser):
    """The YAML loader's validation over the trees of one XML document."""

    def __init__(self, source: str, trees: dict[str, yaml.Node], file_ids: dict[str, str]) -> None:
        super().__init__()
        self.source = source
        self.trees = trees
        self.file_ids = file_ids
        self.virtual: dict[str, str] = {}  # virtual path -> tree ID

    def path_of(self, tid: str) -> Path:
        p = Path(f"{self.source}#{tid}")
        self.virtual[str(p)] = tid
        return p

    def resolve_include(self, file: str, base_dir: Path) -> Path:
        tid = self.file_ids.get(file, file)
        if tid not in self.trees:
            known = ", ".join(self.trees) or "none"
            raise InputError(f"no <BehaviorTree ID={tid!r}> in this document (trees: {known})")
        return self.path_of(tid)

    def parse_file(
        self, path: Path, stack: tuple[Path, ...], remap: Mapping[str, str] | None = None
    ) -> NodeSpec | None:
        tid = self.virtual.get(str(path))
        if tid is None:
            return super().parse_file(path, stack, remap)
        return self.parse_node(
            self.trees[tid],
            self.source,
            Path(self.source).parent,
            (*stack, path.resolve()),
            remap or {},
        )


@dataclass(slots=True)
class ImportedTree:
    """A BT.CPP document read back: the main tree and every tree of the document by ID."""

    spec: NodeSpec
    main_id: str
    trees: dict[str, NodeSpec]
    #: include target as written -> tree ID
    file_ids: dict[str, str]


def import_xml(
    source: str | Path,
    text: bytes | str | None = None,
    warnings: list[TreeProblem] | None = None,
) -> ImportedTree:
    """Read and validate a BT.CPP v4 XML tree.

    :param source: the file (read unless ``text`` is given); named in every problem.
    :param warnings: when given, the loader's warnings are appended to it (as
        `behaviors.loader.parser.validate_tree`'s).
    :raises TreeError: every problem as ``file:line:column: message``.
    """
    src = str(source)
    if text is None:
        try:
            data = Path(src).read_bytes()
        except OSError as exc:
            raise TreeError(
                [TreeProblem(src, 1, 1, f"cannot read tree file: {exc.strerror or exc}")]
            ) from None
    else:
        data = text.encode() if isinstance(text, str) else text
    root = parse_xml(data, src)
    conv = _Converter(src)
    if root.tag != "root":
        conv.error(
            root.line, root.column, f"the XML must have a root element <root>, got <{root.tag}>"
        )
        raise TreeError(conv.problems)
    fmt = root.attrs.get("BTCPP_format")
    if fmt is not None and fmt != BTCPP_FORMAT:
        conv.error(
            *conv.at(root, "BTCPP_format"),
            f"BTCPP_format {fmt!r} is not supported (only {BTCPP_FORMAT})",
        )
        raise TreeError(conv.problems)
    elements: dict[str, XmlElement] = {}
    trees_xml = [c for c in root.children if c.tag == "BehaviorTree"]
    for c in root.children:
        if c.tag not in ("BehaviorTree", "TreeNodesModel"):
            conv.error(
                c.line, c.column, f"unexpected <{c.tag}> in <root> (BehaviorTree or TreeNodesModel)"
            )
    for i, bt in enumerate(trees_xml):
        tid = bt.attrs.get("ID")
        if tid is None:
            if len(trees_xml) > 1:
                conv.error(
                    bt.line, bt.column, "The tag <BehaviorTree> must have the attribute [ID]"
                )
                continue
            tid = f"BehaviorTree_{i}"
        if tid in elements:
            if "_fullpath" not in bt.attrs:  # BT.CPP's own output: one per instance
                conv.error(*conv.at(bt, "ID"), f"duplicate <BehaviorTree ID={tid!r}>")
            continue
        if len(bt.children) != 1:
            conv.error(
                bt.line,
                bt.column,
                f"The tag <BehaviorTree> with ID '{tid}' must have exactly 1 child",
            )
            continue
        elements[tid] = bt
    main = root.attrs.get("main_tree_to_execute")
    if not trees_xml:
        conv.error(root.line, root.column, "no <BehaviorTree> in the document")
    elif main is None:
        # BT.CPP's WriteTreeToXML (Groot2's monitor view) marks the main tree by its path
        main = next((t for t, bt in elements.items() if bt.attrs.get("_fullpath") == ""), None)
        if main is None and len(elements) > 1:
            conv.error(
                root.line,
                root.column,
                "main_tree_to_execute is required with more than one <BehaviorTree>",
            )
        if main is None:
            main = next(iter(elements), None)
    elif main not in elements and not conv.problems:
        conv.error(
            *conv.at(root, "main_tree_to_execute"),
            f"main_tree_to_execute {main!r}: no <BehaviorTree> with that ID",
        )
    if conv.problems or main is None:
        raise TreeError(conv.problems)
    nodes: dict[str, yaml.Node] = {}
    for tid, bt in elements.items():
        n = conv.node(bt.children[0])
        if n is not None:
            nodes[tid] = n
    parser = _XmlTreeParser(src, nodes, conv.file_ids)
    specs: dict[str, NodeSpec] = {}
    for tid in nodes:
        p = parser.path_of(tid)
        spec = parser.parse_node(nodes[tid], src, Path(src).parent, (p.resolve(),), {})
        if spec is not None:
            specs[tid] = spec
    if warnings is not None:
        warnings.extend(dict.fromkeys(parser.warnings))
    if parser.problems or conv.problems:
        # an included tree's problems surface once per include: report each once
        unique = dict.fromkeys([*conv.problems, *parser.problems])
        raise TreeError(sorted(unique, key=lambda p: (p.line, p.column)))
    return ImportedTree(specs[main], main, specs, dict(conv.file_ids))


# --- YAML text --------------------------------------------------------------------------


def _flow(value: Any) -> str:
    text = yaml.safe_dump(value, default_flow_style=True, sort_keys=False, width=math.inf)
    return text.removesuffix("\n...\n").strip()


def _include_data(ref: IncludeRef) -> Any:
    if not ref.name and not ref.remap:
        return ref.file
    out: dict[str, Any] = {"file": ref.file}
    if ref.name:
        out["name"] = ref.name
    if ref.remap:
        out["remap"] = dict(ref.remap)
    return out


def _leaf_body(spec: NodeSpec) -> dict[str, Any]:
    body: dict[str, Any] = {}
    if _named(spec):
        body["name"] = spec.name
    body.update(_set_fields(spec))
    if spec.remap:
        body["remap"] = dict(spec.remap)
    return body


def to_yaml(spec: NodeSpec) -> str:
    """A tree as YAML text in the shipped trees' style (block composites and decorators,
    one-line leaves and includes); ``included`` roots are written as ``include``."""
    lines: list[str] = []

    def inline(node: NodeSpec, top: bool) -> str | None:
        """The one-line ``{kind: body}`` of a leaf or include, None for block nodes."""
        if node.included and not top:
            return _flow({INCLUDE: _include_data(node.included[0])})
        if node.category == "behaviour":
            return _flow({node.kind: _leaf_body(node)})
        return None

    def block(node: NodeSpec, indent: int, first_prefix: str) -> None:
        """``first_prefix`` + ``kind:`` then the body two columns right of ``kind``."""
        one = inline(node, top=False)
        pad = " " * indent
        if one is not None:
            lines.append(first_prefix + one.removeprefix("{").removesuffix("}"))
            return
        lines.append(first_prefix + f"{node.kind}:")
        body = pad + "  "
        values = node.fields.model_dump(mode="json", exclude_unset=True)
        if "name" in values:
            lines.append(body + f"name: {_flow(values.pop('name'))}")
        for k, v in values.items():
            lines.append(body + f"{k}: {_flow(v)}")
        if node.category == "composite":
            lines.append(body + "children:")
            for c in node.children:
                block(c, indent + 6, body + "  - ")
        else:
            (c,) = node.children
            one = inline(c, top=False)
            if one is not None:
                lines.append(body + f"child: {one}")
            else:
                lines.append(body + "child:")
                block(c, indent + 4, body + "  ")

    block(spec, 0, "")
    return "\n".join(lines) + "\n"


def shipped_equal(tree_id: str, spec: NodeSpec) -> bool:
    """Whether ``tree_id`` names a shipped tree with exactly this content."""
    path = shipped_trees().get(tree_id)
    return path is not None and spec_data(load_tree_spec(path)) == spec_data(spec)


def spec_data(spec: NodeSpec) -> Any:
    """Everything that makes a tree: kinds, names, all field values (defaults included),
    remaps and include boundaries (targets, names, remaps); not the source files."""
    return {
        "kind": spec.kind,
        "name": spec.name,
        "fields": spec.fields.model_dump(mode="json"),
        "remap": dict(spec.remap),
        "included": [(r.file, r.name, dict(r.remap)) for r in spec.included],
        "children": [spec_data(c) for c in spec.children],
    }


def yaml_files(imported: ImportedTree, out: Path | None) -> tuple[str, dict[Path, str]]:
    """The YAML of an imported document: the main tree's text and the other files to write.

    An included tree stays an ``include`` of its target when that target (a shipped tree
    or a file relative to ``out``) has exactly the document's content; otherwise it is
    written as ``<ID>.yaml`` next to ``out``, or inlined when there is no ``out``.
    """
    from dataclasses import replace

    from behaviors.loader.parser import resolve_tree

    base = out.parent if out is not None else Path.cwd()
    files: dict[Path, str] = {}
    target: dict[str, str | None] = {}  # tree ID -> include file to write (None: inline)

    def resolve(tid: str, file: str) -> str | None:
        if tid in target:
            return target[tid]
        try:
            existing = load_tree_spec(resolve_tree(file, relative_to=base))
            same = spec_data(existing) == spec_data(imported.trees[tid])
        except (InputError, TreeError):
            same = False
        if same:
            target[tid] = file
        elif out is None:
            target[tid] = None
        else:
            target[tid] = f"{tid}.yaml"
            files[base / f"{tid}.yaml"] = to_yaml(relink(imported.trees[tid]))
        return target[tid]

    def relink(spec: NodeSpec) -> NodeSpec:
        refs = spec.included
        if refs:
            tid = imported.file_ids.get(refs[0].file, refs[0].file)
            file = resolve(tid, refs[0].file)
            refs = () if file is None else (replace(refs[0], file=file), *refs[1:])
        children = [relink(c) for c in spec.children]
        return replace(spec, children=children, included=refs)

    return to_yaml(relink(imported.spec)), files

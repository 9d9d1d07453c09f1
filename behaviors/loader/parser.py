"""Reading a YAML tree: compose with the safe loader, validate every node, report every problem.

Every problem is reported, as ``file:line:column: message``, before anything is built
(the format: :mod:`behaviors.loader`). A file, an included file and a tree given as text
all go through one read-compose step (:meth:`_Parser.compose`).
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from behaviors import registry
from behaviors.base import BLACKBOARD_KEYS, AriadneBehaviour, absolute_key, commands_robot
from behaviors.loader.specs import (
    COMPOSITES,
    DECORATORS,
    INCLUDE,
    IncludeFields,
    IncludeRef,
    NodeSpec,
    ParallelFields,
    TreeError,
    TreeProblem,
    node_kinds,
)
from perception.errors import InputError


def _shipped_root() -> Any:
    """The shipped ``trees`` package's folder: beside ``behaviors`` (a source checkout, an
    editable or a wheel install alike), else wherever ``import trees`` finds it.

    Not ``resources.files("trees")`` first: a user's own ``trees/`` folder in the
    directory Python starts in (a script's folder, the working directory of ``python -m``)
    is a namespace package that shadows an editable install's, and the shipped trees
    (``include: explore_only``) were then not found."""
    here = Path(__file__).resolve().parents[2] / "trees"
    if (here / "__init__.py").is_file() and (here / "default.yaml").is_file():
        return here
    return resources.files("trees")


def shipped_trees() -> dict[str, Path]:
    """Trees shipped in the ``trees`` package: name -> file."""
    root = _shipped_root()
    out = {}
    for entry in root.iterdir():
        if entry.name.endswith(".yaml"):
            out[entry.name[: -len(".yaml")]] = Path(str(entry))
    return dict(sorted(out.items()))


def resolve_tree(name_or_path: str | Path, relative_to: Path | None = None) -> Path:
    """A tree file from a shipped tree name (``default``) or a path.

    :raises InputError: neither a readable file nor a shipped tree name.
    """
    text = str(name_or_path)
    candidate = Path(text)
    if relative_to is not None and not candidate.is_absolute():
        candidate = relative_to / candidate
    if candidate.is_file():
        return candidate
    shipped = shipped_trees()
    if text in shipped:
        return shipped[text]
    if text.endswith(".yaml") and Path(text).stem in shipped and "/" not in text:
        return shipped[Path(text).stem]
    hint = difflib.get_close_matches(text, list(shipped), n=1)
    more = f" (did you mean {hint[0]!r}?)" if hint else f" (shipped: {', '.join(shipped)})"
    raise InputError(f"{text}: no such tree file or shipped tree{more}")


# --- parsing ----------------------------------------------------------------------------


class _Constructor(yaml.constructor.SafeConstructor):
    pass


def _python(node: yaml.Node) -> Any:
    c = _Constructor()
    return c.construct_document(node)


class _Parser:
    def __init__(self) -> None:
        self.problems: list[TreeProblem] = []
        #: legal trees that probably do not do what their author meant (`validate_tree`)
        self.warnings: list[TreeProblem] = []

    # marks
    def error(self, source: str, node: yaml.Node | yaml.Mark | None, message: str) -> None:
        mark = node.start_mark if isinstance(node, yaml.Node) else node
        line = mark.line + 1 if mark is not None else 1
        col = mark.column + 1 if mark is not None else 1
        self.problems.append(TreeProblem(source, line, col, message))

    def warn(self, source: str, node: yaml.Node, message: str) -> None:
        mark = node.start_mark
        self.warnings.append(TreeProblem(source, mark.line + 1, mark.column + 1, message))

    # files
    def compose(self, source: str, text: str | None = None) -> yaml.Node | None:
        """The root node of a tree file (``text`` None: read the file ``source``) or of the
        YAML ``text``; None (problem recorded) if unreadable, invalid YAML or empty."""
        if text is None:
            try:
                text = Path(source).read_text()
            except OSError as exc:
                self.error(source, None, f"cannot read tree file: {exc.strerror or exc}")
                return None
        try:
            root = yaml.compose(text, Loader=yaml.SafeLoader)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            problem = getattr(exc, "problem", None) or str(exc)
            self.error(source, mark, f"invalid YAML: {problem}")
            return None
        if root is None:
            self.error(source, None, "empty tree (expected one root node)")
            return None
        return root

    def parse_file(
        self, path: Path, stack: tuple[Path, ...], remap: Mapping[str, str] | None = None
    ) -> NodeSpec | None:
        """The validated tree of the file ``path``; ``stack``: the including files."""
        root = self.compose(str(path))
        if root is None:
            return None
        return self.parse_node(root, str(path), path.parent, (*stack, path.resolve()), remap or {})

    # nodes
    def _single_key(self, node: yaml.Node, source: str) -> tuple[str, yaml.Node, yaml.Node] | None:
        if isinstance(node, yaml.ScalarNode) and isinstance(node.value, str) and node.value:
            if node.tag != "tag:yaml.org,2002:str":
                self.error(source, node, f"expected a node, got the value {node.value!r}")
                return None
            # bare behaviour name without parameters: `- Stop`
            null = yaml.ScalarNode("tag:yaml.org,2002:null", "", node.start_mark, node.end_mark)
            return node.value, node, null
        if not isinstance(node, yaml.MappingNode):
            self.error(source, node, "expected a node: a mapping with one key naming its kind")
            return None
        if len(node.value) != 1:
            keys = ", ".join(str(getattr(k, "value", "?")) for k, _ in node.value) or "none"
            self.error(
                source,
                node,
                f"a node is a mapping with exactly one key naming its kind; got keys: {keys}"
                " (check the indentation)",
            )
            return None
        key, value = node.value[0]
        if not isinstance(key, yaml.ScalarNode) or not isinstance(key.value, str):
            self.error(source, key, "the key of a node must be its kind (a name)")
            return None
        return key.value, key, value

    def _mapping(
        self, body: yaml.Node, source: str, kind: str, key: yaml.Node
    ) -> dict[str, tuple[yaml.Node, yaml.Node]] | None:
        """Body mapping as name -> (key node, value node); reports duplicates."""
        if isinstance(body, yaml.ScalarNode) and body.tag == "tag:yaml.org,2002:null":
            return {}
        if not isinstance(body, yaml.MappingNode):
            self.error(source, body, f"{kind}: expected a mapping of fields")
            return None
        out: dict[str, tuple[yaml.Node, yaml.Node]] = {}
        for k, v in body.value:
            if not isinstance(k, yaml.ScalarNode):
                self.error(source, k, f"{kind}: field names must be plain names")
                continue
            if k.value in out:
                self.error(source, k, f"{kind}: duplicate field {k.value!r}")
                continue
            out[k.value] = (k, v)
        return out

    def _validate_fields(
        self,
        model: type[BaseModel],
        items: Mapping[str, tuple[yaml.Node, yaml.Node]],
        source: str,
        kind: str,
        key: yaml.Node,
        what: str = "field",
    ) -> BaseModel | None:
        data = {}
        for name, (_k, v) in items.items():
            try:
                data[name] = _python(v)
            except yaml.YAMLError as exc:
                self.error(source, v, f"{kind}: {name}: {exc}")
                return None
        try:
            return model.model_validate(data)
        except ValidationError as exc:
            for err in exc.errors():
                loc = err["loc"]
                first = str(loc[0]) if loc else ""
                sub = ".".join(str(p) for p in loc)
                if err["type"] == "extra_forbidden":
                    allowed = [n for n in model.model_fields if n != "name"]
                    hint = difflib.get_close_matches(first, allowed, n=1)
                    did = f" (did you mean {hint[0]!r}?)" if hint else ""
                    where = items[first][0] if first in items else key
                    valid = ", ".join(allowed) if allowed else "none"
                    self.error(
                        source, where, f"{kind}: unknown {what} {first!r}{did}; valid: {valid}"
                    )
                elif err["type"] == "missing":
                    self.error(source, key, f"{kind}: missing required {what} {first!r}")
                else:
                    where = items[first][1] if first in items else key
                    label = f"{what} {sub!r}: " if sub else ""
                    self.error(source, where, f"{kind}: {label}{err['msg']}")
            return None

    def _remap(
        self, v: yaml.Node, source: str, kind: str, allowed: Sequence[str] | None
    ) -> dict[str, str] | None:
        if not isinstance(v, yaml.MappingNode):
            self.error(source, v, f"{kind}: remap must be a mapping key -> blackboard location")
            return None
        out = {}
        ok = True
        for k, t in v.value:
            if not (isinstance(k, yaml.ScalarNode) and isinstance(t, yaml.ScalarNode)):
                self.error(source, k, f"{kind}: remap entries must be key: /location")
                ok = False
                continue
            if allowed is not None and k.value not in allowed:
                self.error(
                    source,
                    k,
                    f"{kind}: cannot remap {k.value!r}; it uses: {', '.join(allowed) or 'none'}",
                )
                ok = False
                continue
            out[str(k.value)] = str(t.value)
        return out if ok else None

    def parse_node(
        self,
        node: yaml.Node,
        source: str,
        base_dir: Path,
        stack: tuple[Path, ...],
        inherited_remap: Mapping[str, str],
    ) -> NodeSpec | None:
        single = self._single_key(node, source)
        if single is None:
            return None
        kind, key, body = single
        if kind in COMPOSITES:
            return self._composite(kind, key, body, source, base_dir, stack, inherited_remap)
        if kind in DECORATORS:
            return self._decorator(kind, key, body, source, base_dir, stack, inherited_remap)
        if kind == INCLUDE:
            return self._include(key, body, source, base_dir, stack, inherited_remap)
        known = registry.behaviours()
        if kind not in known:
            hint = difflib.get_close_matches(kind, node_kinds(), n=1, cutoff=0.6)
            if not hint:
                lower = {k.lower(): k for k in node_kinds()}
                hint = [lower[kind.lower()]] if kind.lower() in lower else []
            did = f" (did you mean {hint[0]!r}?)" if hint else ""
            self.error(source, key, f"unknown node kind or behaviour {kind!r}{did}")
            # still look into the body for nested problems of an obvious typo'd composite
            return None
        return self._behaviour(kind, known[kind], key, body, source, inherited_remap)

    def _children(
        self,
        kind: str,
        key: yaml.Node,
        v: yaml.Node | None,
        source: str,
        base_dir: Path,
        stack: tuple[Path, ...],
        remap: Mapping[str, str],
    ) -> list[NodeSpec] | None:
        if v is None:
            self.error(source, key, f"{kind}: missing 'children' (a list of at least one node)")
            return None
        if not isinstance(v, yaml.SequenceNode):
            self.error(source, v, f"{kind}: 'children' must be a list of nodes")
            return None
        if not v.value:
            self.error(source, v, f"{kind}: needs at least one child, got 0")
            return None
        out = []
        ok = True
        for c in v.value:
            spec = self.parse_node(c, source, base_dir, stack, remap)
            if spec is None:
                ok = False
            else:
                out.append(spec)
        return out if ok else None

    def _composite(
        self,
        kind: str,
        key: yaml.Node,
        body: yaml.Node,
        source: str,
        base_dir: Path,
        stack: tuple[Path, ...],
        remap: Mapping[str, str],
    ) -> NodeSpec | None:
        items = self._mapping(body, source, kind, key)
        if items is None:
            return None
        if "child" in items and "children" not in items:
            self.error(source, items["child"][0], f"{kind}: a composite takes 'children' (a list)")
            items.pop("child")
        children_node = items.pop("children", (None, None))[1]
        fields = self._validate_fields(COMPOSITES[kind], items, source, kind, key)
        children = self._children(kind, key, children_node, source, base_dir, stack, remap)
        if fields is None or children is None:
            return None
        if isinstance(fields, ParallelFields):
            names = [c.name for c in children]
            if fields.policy == "success_on_selected":
                if not fields.selected:
                    self.error(source, key, f"{kind}: success_on_selected needs 'selected' names")
                    return None
                missing = [n for n in fields.selected if n not in names]
                if missing:
                    where = items.get("selected", (key, key))[1]
                    self.error(
                        source, where, f"{kind}: selected {missing} are not children ({names})"
                    )
                    return None
            elif fields.selected:
                self.error(
                    source,
                    items["selected"][0],
                    f"{kind}: 'selected' needs policy success_on_selected",
                )
                return None
        name = getattr(fields, "name", None) or kind
        if isinstance(fields, ParallelFields):
            assert isinstance(children_node, yaml.SequenceNode)  # `_children` checked it
            self._check_parallel_drivers(source, key, name, children, children_node.value)
        return NodeSpec(kind, "composite", name, fields, children, source=source)

    def _check_parallel_drivers(
        self,
        source: str,
        key: yaml.Node,
        name: str,
        children: Sequence[NodeSpec],
        child_nodes: Sequence[yaml.Node],
    ) -> None:
        """Warn when two children of a parallel hold leaves that command the same robot.

        A parallel ticks every child every tick, so both branches' leaves send velocities
        and the one ticked last wins each tick: the robot follows neither plan (an Explore
        beside a BackUp jerks between the two). Legal (a Wait beside an Explore only stops
        the robot once), hence a warning, not a problem.
        """
        first: dict[str, tuple[int, list[str]]] = {}
        for i, child in enumerate(children):
            for robot_key, leaves in _robot_commanders(child).items():
                if robot_key not in first:
                    first[robot_key] = (i, leaves)
                    continue
                j, other = first[robot_key]
                line_j = child_nodes[j].start_mark.line + 1
                line_i = child_nodes[i].start_mark.line + 1
                self.warn(
                    source,
                    key,
                    f"parallel {name!r}: children {children[j].name!r} (line {line_j}) and "
                    f"{child.name!r} (line {line_i}) both command the robot ({other[0]}; "
                    f"{leaves[0]}): every child is ticked each tick, so the one ticked last "
                    "overrides the other; drive from one branch (the others under a selector "
                    "or sequence)",
                )

    def _decorator(
        self,
        kind: str,
        key: yaml.Node,
        body: yaml.Node,
        source: str,
        base_dir: Path,
        stack: tuple[Path, ...],
        remap: Mapping[str, str],
    ) -> NodeSpec | None:
        items = self._mapping(body, source, kind, key)
        if items is None:
            return None
        child_node = items.pop("child", (None, None))[1]
        if "children" in items:
            k, v = items.pop("children")
            n = len(v.value) if isinstance(v, yaml.SequenceNode) else 1
            self.error(
                source, k, f"{kind}: a decorator takes exactly one child ('child:'), got {n}"
            )
            return None
        fields = self._validate_fields(DECORATORS[kind], items, source, kind, key)
        if child_node is None:
            self.error(
                source, key, f"{kind}: a decorator takes exactly one child ('child:'), got 0"
            )
            return None
        if isinstance(child_node, yaml.SequenceNode):
            self.error(
                source,
                child_node,
                f"{kind}: a decorator takes exactly one child, got a list of {len(child_node.value)}",
            )
            return None
        child = self.parse_node(child_node, source, base_dir, stack, remap)
        if fields is None or child is None:
            return None
        name = getattr(fields, "name", None) or kind
        return NodeSpec(kind, "decorator", name, fields, [child], source=source)

    def _include(
        self,
        key: yaml.Node,
        body: yaml.Node,
        source: str,
        base_dir: Path,
        stack: tuple[Path, ...],
        remap: Mapping[str, str],
    ) -> NodeSpec | None:
        if isinstance(body, yaml.ScalarNode) and body.tag == "tag:yaml.org,2002:str":
            fields = IncludeFields(file=body.value)
            file_node: yaml.Node = body
        else:
            items = self._mapping(body, source, INCLUDE, key)
            if items is None:
                return None
            remap_node = items.pop("remap", (None, None))[1]
            validated = self._validate_fields(IncludeFields, items, source, INCLUDE, key)
            if not isinstance(validated, IncludeFields):
                return None
            fields = validated
            file_node = items["file"][1]
            if remap_node is not None:
                extra = self._remap(remap_node, source, INCLUDE, list(BLACKBOARD_KEYS))
                if extra is None:
                    return None
                fields = IncludeFields(name=fields.name, file=fields.file, remap=extra)
        try:
            path = self.resolve_include(fields.file, base_dir)
        except InputError as exc:
            self.error(source, file_node, f"include: {exc}")
            return None
        if path.resolve() in stack:
            chain = " -> ".join(p.name for p in (*stack, path.resolve()))
            self.error(source, file_node, f"include cycle: {chain}")
            return None
        merged = {**remap, **(fields.remap or {})}
        before = len(self.problems)
        spec = self.parse_file(path, stack, merged)
        if spec is None:
            if len(self.problems) == before:
                self.error(source, file_node, f"include: {path} is invalid")
            return None
        if fields.name:
            spec.name = fields.name
            if hasattr(spec.fields, "name"):
                spec.fields = spec.fields.model_copy(update={"name": fields.name})
        ref = IncludeRef(fields.file, str(path), fields.name, tuple((fields.remap or {}).items()))
        spec.included = (ref, *spec.included)
        return spec

    def resolve_include(self, file: str, base_dir: Path) -> Path:
        """The file an ``include`` names (a subclass may serve trees from elsewhere).

        :raises InputError: no such file or shipped tree.
        """
        return resolve_tree(file, relative_to=base_dir)

    def _behaviour(
        self,
        kind: str,
        cls: type[AriadneBehaviour[Any]],
        key: yaml.Node,
        body: yaml.Node,
        source: str,
        inherited_remap: Mapping[str, str],
    ) -> NodeSpec | None:
        items = self._mapping(body, source, kind, key)
        if items is None:
            return None
        name = kind
        ok = True
        if "name" in items:
            _k, v = items.pop("name")
            if not (
                isinstance(v, yaml.ScalarNode) and v.tag == "tag:yaml.org,2002:str" and v.value
            ):
                self.error(source, v, f"{kind}: name must be a non-empty string")
                ok = False
            else:
                name = v.value
        uses = sorted(set(cls.READS) | set(cls.WRITES))
        remap = {k: v for k, v in inherited_remap.items() if k in uses}
        if "remap" in items:
            own = self._remap(items.pop("remap")[1], source, kind, uses)
            if own is None:
                ok = False
            else:
                remap.update(own)
        params = self._validate_fields(cls.Params, items, source, kind, key, what="parameter")
        if params is None or not ok:
            return None
        return NodeSpec(kind, "behaviour", name, params, [], remap, source=source)


def _robot_commanders(spec: NodeSpec) -> dict[str, list[str]]:
    """The leaves of ``spec`` that command a robot, by the robot's blackboard location."""
    known = registry.behaviours()
    out: dict[str, list[str]] = {}
    for node in spec.walk():
        cls = known.get(node.kind) if node.category == "behaviour" else None
        if cls is None or not commands_robot(cls):
            continue
        where = absolute_key(node.remap.get("robot", "robot"))
        label = node.kind if node.name == node.kind else f"{node.kind} {node.name!r}"
        out.setdefault(where, []).append(label)
    return out


def _is_xml(path: Path) -> bool:
    """Is the tree file XML: a ``.xml`` name, or a first character ``<``?"""
    if path.suffix.lower() == ".xml":
        return True
    try:
        with path.open("rb") as fh:
            head = fh.read(256)
    except OSError:
        return False  # reported by the YAML reader, with the reason
    return head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"<")


def validate_tree(
    name_or_path: str | Path, warnings: list[TreeProblem] | None = None
) -> tuple[NodeSpec | None, list[TreeProblem]]:
    """Parse and validate a tree file; returns the spec (None if invalid) and all problems.

    :param warnings: when given, legal constructs that probably misbehave are appended to it
        (two branches of a parallel commanding one robot).
    """
    parser = _Parser()
    try:
        path = resolve_tree(name_or_path)
    except InputError as exc:
        return None, [TreeProblem(str(name_or_path), 1, 1, str(exc))]
    if _is_xml(path):
        # a BehaviorTree.CPP v4 document (Groot2, Nav2) runs as it is: the importer is
        # this loader run on the XML's positions (was: "invalid YAML" at its first tag)
        from behaviors.btcpp import import_xml

        try:
            return import_xml(path, warnings=warnings).spec, []
        except TreeError as exc:
            return None, exc.problems
    spec = parser.parse_file(path, ())
    if warnings is not None:
        warnings.extend(parser.warnings)
    if parser.problems:
        return None, parser.problems
    return spec, []


def load_tree_spec(name_or_path: str | Path, warnings: list[TreeProblem] | None = None) -> NodeSpec:
    """The validated tree (``warnings``: as :func:`validate_tree`).

    :raises TreeError: listing every problem of the file(s)."""
    spec, problems = validate_tree(name_or_path, warnings)
    if spec is None:
        raise TreeError(problems)
    return spec


def tree_from_text(text: str, source: str = "<tree>") -> NodeSpec:
    """Validate a tree given as YAML text (includes resolve against shipped trees and cwd)."""
    parser = _Parser()
    root = parser.compose(source, text)
    spec = None if root is None else parser.parse_node(root, source, Path.cwd(), (), {})
    if parser.problems or spec is None:
        raise TreeError(parser.problems)
    return spec


def expanded_yaml(spec: NodeSpec) -> str:
    """The tree as one self-contained YAML document (includes inlined); reloads equal."""
    return yaml.safe_dump(spec.to_data(), sort_keys=False)

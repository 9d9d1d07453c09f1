"""Human views of trees: unicode rendering, Graphviz DOT, a catalogue for ``tree list``."""

from __future__ import annotations

from typing import Any, Literal, get_args, get_origin

from behaviors import registry
from behaviors.loader import NodeSpec, shipped_trees

_MARK = {
    "sequence": "[-]",
    "selector": "[?]",
    "parallel": "[=]",
}


def _label(spec: NodeSpec) -> str:
    values = spec.fields.model_dump(mode="json", exclude_unset=True, exclude={"name"})
    args = ", ".join(f"{k}={v}" for k, v in values.items())
    kind = spec.kind if spec.name == spec.kind else f"{spec.name} <{spec.kind}>"
    remap = f" remap={spec.remap}" if spec.remap else ""
    return f"{kind}" + (f" ({args})" if args else "") + remap


def unicode_tree(spec: NodeSpec) -> str:
    """The tree drawn with box characters, one node per line."""
    lines: list[str] = []

    def walk(node: NodeSpec, prefix: str, last: bool, root: bool) -> None:
        if node.category == "composite":
            mark = _MARK[node.kind]
        elif node.category == "decorator":
            mark = "-^-"
        else:
            mark = "-->"
        branch = "" if root else ("└── " if last else "├── ")
        lines.append(f"{prefix}{branch}{mark} {_label(node)}")
        child_prefix = prefix if root else prefix + ("    " if last else "│   ")
        for i, c in enumerate(node.children):
            walk(c, child_prefix, i == len(node.children) - 1, False)

    walk(spec, "", True, True)
    return "\n".join(lines)


def _dot_escape(text: str) -> str:
    return text.replace("\\", "\\\\").replace('"', '\\"')


def to_dot(spec: NodeSpec) -> str:
    """Graphviz DOT of the tree (``dot -Tsvg tree.dot > tree.svg``)."""
    shapes = {"composite": "box", "decorator": "ellipse", "behaviour": "note"}
    out = ["digraph tree {", "  rankdir=TB;", '  node [fontname="Helvetica", fontsize=10];']
    counter = 0

    def walk(node: NodeSpec) -> str:
        nonlocal counter
        counter += 1
        nid = f"n{counter}"
        out.append(f'  {nid} [label="{_dot_escape(_label(node))}", shape={shapes[node.category]}];')
        for c in node.children:
            cid = walk(c)
            out.append(f"  {nid} -> {cid};")
        return nid

    walk(spec)
    out.append("}")
    return "\n".join(out) + "\n"


def _first_comment(text: str) -> str:
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("#"):
            return s.lstrip("# ").strip()
        if s:
            break
    return ""


def catalogue() -> dict[str, Any]:
    """Shipped trees (name, file, first comment line) and behaviours with parameters."""
    trees = [
        {"name": name, "file": str(path), "description": _first_comment(path.read_text())}
        for name, path in shipped_trees().items()
    ]
    behaviours = []
    for name, cls in registry.behaviours().items():
        params = []
        for pname, f in cls.Params.model_fields.items():
            ann = f.annotation
            if get_origin(ann) is Literal:
                tname = "|".join(str(a) for a in get_args(ann))
            else:
                tname = getattr(ann, "__name__", None) or str(ann).replace("typing.", "")
            params.append(
                {
                    "name": pname,
                    "type": tname,
                    "required": f.is_required(),
                    "default": None if f.is_required() else f.default,
                    "description": f.description or "",
                }
            )
        doc = (cls.__doc__ or "").strip().splitlines()
        behaviours.append(
            {
                "name": name,
                "summary": doc[0] if doc else "",
                "reads": list(cls.READS),
                "writes": list(cls.WRITES),
                "parameters": params,
            }
        )
    return {"trees": trees, "behaviours": behaviours}

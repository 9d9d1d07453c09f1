"""JSON Schema of the YAML tree format, generated from the registry (for editors).

Use it from an editor (e.g. the YAML language server: ``# yaml-language-server:
$schema=ariadne-tree.schema.json``) or validate with ``jsonschema``. The schema checks the
structure and parameter types; the loader additionally checks cross-references (include
cycles, parallel ``selected`` names) and reports file:line:column.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel

from behaviors import registry
from behaviors.base import BLACKBOARD_KEYS
from behaviors.loader import COMPOSITES, DECORATORS, INCLUDE

SCHEMA_ID = "https://ariadne.example/schemas/tree.schema.json"
NODE_REF = {"$ref": "#/$defs/node"}


def _model_properties(
    model: type[BaseModel], defs: dict[str, Any]
) -> tuple[dict[str, Any], list[str]]:
    schema = model.model_json_schema(ref_template="#/$defs/{model}")
    defs.update(schema.pop("$defs", {}))
    props = dict(schema.get("properties", {}))
    for p in props.values():
        p.pop("title", None)
    return props, list(schema.get("required", []))


def _single(kind: str, body: dict[str, Any], nullable: bool = False) -> dict[str, Any]:
    value: dict[str, Any] = {"anyOf": [body, {"type": "null"}]} if nullable else body
    return {
        "type": "object",
        "properties": {kind: value},
        "required": [kind],
        "additionalProperties": False,
    }


def tree_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a tree file: one root node."""
    defs: dict[str, Any] = {}
    variants: list[dict[str, Any]] = []
    for kind, model in COMPOSITES.items():
        props, required = _model_properties(model, defs)
        props["children"] = {"type": "array", "items": NODE_REF, "minItems": 1}
        body = {
            "type": "object",
            "description": f"composite {kind}",
            "properties": props,
            "required": [*required, "children"],
            "additionalProperties": False,
        }
        variants.append(_single(kind, body))
    for kind, model in DECORATORS.items():
        props, required = _model_properties(model, defs)
        props["child"] = NODE_REF
        body = {
            "type": "object",
            "description": f"decorator {kind}",
            "properties": props,
            "required": [*required, "child"],
            "additionalProperties": False,
        }
        variants.append(_single(kind, body))
    remap_any = {
        "type": "object",
        "propertyNames": {"enum": list(BLACKBOARD_KEYS)},
        "additionalProperties": {"type": "string"},
    }
    include_body = {
        "anyOf": [
            {"type": "string", "description": "tree file or shipped tree name"},
            {
                "type": "object",
                "properties": {
                    "file": {"type": "string"},
                    "name": {"type": "string"},
                    "remap": remap_any,
                },
                "required": ["file"],
                "additionalProperties": False,
            },
        ]
    }
    variants.append(_single(INCLUDE, include_body))
    for kind, cls in registry.behaviours().items():
        props, required = _model_properties(cls.Params, defs)
        uses = sorted(set(cls.READS) | set(cls.WRITES))
        props["name"] = {"type": "string", "minLength": 1}
        props["remap"] = {
            "type": "object",
            "propertyNames": {"enum": uses},
            "additionalProperties": {"type": "string"},
        }
        body = {
            "type": "object",
            "description": (cls.__doc__ or kind).strip().splitlines()[0],
            "properties": props,
            "required": required,
            "additionalProperties": False,
        }
        variants.append(_single(kind, body, nullable=not required))
        if not required:
            variants.append({"const": kind, "description": f"{kind} without parameters"})
    defs["node"] = {"oneOf": variants}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "Ariadne behaviour tree",
        "description": "One node: a mapping whose single key names its kind.",
        "$ref": "#/$defs/node",
        "$defs": defs,
    }

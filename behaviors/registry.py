"""Name -> class registry of the behaviours a YAML tree may instantiate.

Built-in behaviours register with the `register` decorator when their module is imported;
third-party packages add theirs through the ``ariadne.behaviors`` entry point group
(``pyproject.toml``: ``[project.entry-points."ariadne.behaviors"] MyLeaf = "pkg.mod:MyLeaf"``;
an entry point may also name a module, whose registered classes then count). Only
registered classes can be built from YAML (DESIGN.md, "Behaviours and trees").
"""

from __future__ import annotations

import importlib
import logging
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from behaviors.base import AriadneBehaviour

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "ariadne.behaviors"

# Modules of the built-in behaviours (imported on first use of the registry).
BUILTIN_MODULES = (
    "behaviors.conditions",
    "behaviors.exploration",
    "behaviors.homing",
    "behaviors.rewind",
    "behaviors.arrival",
    "behaviors.recovery",
)

_REGISTRY: dict[str, type[AriadneBehaviour[Any]]] = {}
_loaded = False

B = TypeVar("B", bound="type[AriadneBehaviour[Any]]")


def register(cls: B) -> B:
    """Class decorator: make ``cls`` available to YAML trees under ``cls.kind``.

    :raises ValueError: if another class already uses the name.
    """
    name = cls.kind
    other = _REGISTRY.get(name)
    if other is not None and other is not cls:
        raise ValueError(
            f"behaviour name {name!r} already registered by {other.__module__}.{other.__name__}"
        )
    _REGISTRY[name] = cls
    return cls


def _load() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for module in BUILTIN_MODULES:
        importlib.import_module(module)
    from behaviors.base import AriadneBehaviour

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
        except Exception as exc:  # a broken plugin must not break the product
            log.warning("entry point %s = %s cannot be loaded: %s", ep.name, ep.value, exc)
            continue
        if isinstance(obj, type) and issubclass(obj, AriadneBehaviour):
            if obj.kind != ep.name:
                log.warning("entry point %s names class with kind %r", ep.name, obj.kind)
            register(obj)
        # a module: its classes registered themselves on import


def behaviours() -> dict[str, type[AriadneBehaviour[Any]]]:
    """All registered behaviours, name -> class (built-ins plus entry points), sorted."""
    _load()
    return dict(sorted(_REGISTRY.items()))


def get(name: str) -> type[AriadneBehaviour[Any]]:
    """The class registered as ``name``. :raises KeyError: unknown name."""
    _load()
    return _REGISTRY[name]

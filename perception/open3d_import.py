"""Import Open3D without its Plotly/Dash viewer: half of ``import open3d`` nobody here uses.

``open3d/__init__`` imports ``open3d.visualization``, whose ``draw_plotly`` submodule imports
``plotly`` and ``dash`` (a web application stack: Flask, Werkzeug, ...) at module level, for
``draw_plotly``, ``draw_plotly_server`` and ``get_plotly_fig``. That is 0.13 s of CPU on an
idle machine and up to 0.65 s on the loaded 2-core one (``import open3d`` 1.2 s there, 0.55 s
without it), paid by every mission process before its first tick (issue 19's start-up).

`install` puts a stand-in for that submodule in ``sys.modules`` before Open3D is imported:
the three functions keep their names and, when first called, load the real module (from
Open3D's own file, through the normal path finder) and call it. Nothing else of Open3D
changes. Call it before the first ``import open3d`` (`mission.cli`, `mission.runner` do);
after Open3D is imported it does nothing.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
import types
from collections.abc import Callable
from typing import Any

_NAME = "open3d.visualization.draw_plotly"
_FUNCTIONS = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


def _real_module() -> types.ModuleType:
    """The real ``draw_plotly`` module, loaded once (replacing the stand-in)."""
    mod = sys.modules.get(_NAME)
    if mod is not None and not getattr(mod, "_ariadne_stand_in", False):
        return mod
    import open3d.visualization as vis

    spec = importlib.machinery.PathFinder.find_spec(_NAME, list(vis.__path__))
    if spec is None or spec.loader is None:  # pragma: no cover - another Open3D layout
        raise ImportError(f"cannot find {_NAME}")
    real = importlib.util.module_from_spec(spec)
    sys.modules[_NAME] = real
    spec.loader.exec_module(real)
    return real


def _forward(name: str) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        return getattr(_real_module(), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"open3d.visualization.{name} (the real module is loaded on first call)"
    return call


def install() -> None:
    """Put the stand-in in place, unless Open3D (or the real submodule) is loaded already."""
    if "open3d" in sys.modules or _NAME in sys.modules:
        return
    stand_in = types.ModuleType(_NAME, "stand-in: the real module loads on first use")
    stand_in._ariadne_stand_in = True  # type: ignore[attr-defined]
    for name in _FUNCTIONS:
        setattr(stand_in, name, _forward(name))
    sys.modules[_NAME] = stand_in

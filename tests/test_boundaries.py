"""Package boundaries of DESIGN.md: perception <- planning <- behaviors <- mission.

`perception` and `planning` are plain libraries: they never import py_trees, typer, a
robot backend or a package above them. Checked on the source (every import statement,
also those inside functions), so a lazy import cannot slip through.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "perception": {"py_trees", "typer", "rclpy", "rosbags", "planning", "behaviors", "mission"},
    "planning": {"py_trees", "typer", "rclpy", "rosbags", "behaviors", "mission"},
    "behaviors": {"typer", "rclpy", "mission"},
}


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name.split(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module.split(".")[0]))
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_does_not_import_upwards(package: str) -> None:
    bad = [
        f"{path.relative_to(ROOT)}:{line}: imports {name}"
        for path in sorted((ROOT / package).rglob("*.py"))
        for line, name in _imports(path)
        if name in FORBIDDEN[package]
    ]
    assert not bad, "\n".join(bad)

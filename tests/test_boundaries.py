"""Package boundaries of DESIGN.md: perception <- planning <- behaviors <- mission, and
scripts / tests kept apart.

`perception` and `planning` are plain libraries: they never import py_trees, typer, a
robot backend or a package above them. Checked on the source (every import statement, also
those inside functions, and imports by name: ``importlib.import_module("...")``,
``__import__("...")``), so a lazy import cannot slip through. Scripts never import tests
(what both need lives in the package, e.g. `mission.trials`); tests never load scripts
(by import, ``importlib.util.spec_from_file_location``, ``runpy``, ``SourceFileLoader``).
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
    "scripts": {"tests"},
    "tests": {"scripts"},
}
#: Calls that import the module named by their first (string) argument.
_IMPORT_CALLS = {"import_module", "__import__"}
#: Calls that load a file as a module: a string argument naming a path in scripts/ loads one.
_LOAD_CALLS = {"spec_from_file_location", "run_path", "SourceFileLoader", "load_source"}


def _call_name(node: ast.Call) -> str:
    f = node.func
    return f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""


def _strings(node: ast.AST) -> list[str]:
    return [
        n.value for n in ast.walk(node) if isinstance(n, ast.Constant) and isinstance(n.value, str)
    ]


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, top-level name) of every module ``path`` imports or loads, however it does."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name.split(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module.split(".")[0]))
        elif isinstance(node, ast.Call):
            name = _call_name(node)
            if name in _IMPORT_CALLS and node.args:
                arg = node.args[0]
                if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                    found.append((node.lineno, arg.value.split(".")[0]))
            elif name in _LOAD_CALLS:
                if any("scripts" in Path(s).parts for s in _strings(node)):
                    found.append((node.lineno, "scripts"))
                elif any(
                    isinstance(n, ast.Constant) and n.value == "scripts" for n in ast.walk(node)
                ):
                    found.append((node.lineno, "scripts"))
    return found


def violations(root: Path, package: str) -> list[str]:
    """Every import of ``root/package`` that its row of ``FORBIDDEN`` rules out."""
    return [
        f"{path.relative_to(root)}:{line}: imports {name}"
        for path in sorted((root / package).rglob("*.py"))
        if path.resolve() != Path(__file__).resolve()  # this file names what it forbids
        for line, name in imports(path)
        if name in FORBIDDEN[package]
    ]


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_does_not_import_upwards(package: str) -> None:
    bad = violations(ROOT, package)
    assert not bad, "\n".join(bad)


PLANTED = {
    "direct": "import mission.config\n",
    "lazy": "def f():\n    from mission.config import AriadneConfig\n    return AriadneConfig\n",
    "by name": 'import importlib\n\n\ndef f():\n    return importlib.import_module("mission.config")\n',
    "from importlib": 'from importlib import import_module\n\nX = import_module("mission")\n',
    "dunder": 'X = __import__("mission.config")\n',
}


@pytest.mark.parametrize("how", sorted(PLANTED))
def test_a_planted_upward_import_in_perception_is_caught(tmp_path: Path, how: str) -> None:
    (tmp_path / "perception").mkdir()
    (tmp_path / "perception" / "planted.py").write_text(PLANTED[how])
    assert violations(tmp_path, "perception") == [
        f"perception/planted.py:{PLANTED[how].count(chr(10), 0, PLANTED[how].index('mission')) + 1}"
        ": imports mission"
    ]


def test_scripts_and_tests_stay_apart(tmp_path: Path) -> None:
    (tmp_path / "scripts").mkdir()
    (tmp_path / "tests").mkdir()
    (tmp_path / "scripts" / "s.py").write_text("from tests.planning import grids\n")
    (tmp_path / "tests" / "t.py").write_text(
        "import importlib.util\nfrom pathlib import Path\n\n"
        'SPEC = importlib.util.spec_from_file_location("s", Path("..") / "scripts" / "s.py")\n'
        'OTHER = importlib.util.spec_from_file_location("s", "scripts/sweep.py")\n'
    )
    assert violations(tmp_path, "scripts") == ["scripts/s.py:1: imports tests"]
    assert violations(tmp_path, "tests") == [
        "tests/t.py:4: imports scripts",
        "tests/t.py:5: imports scripts",
    ]

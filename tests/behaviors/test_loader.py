"""YAML tree loader: every problem reported with file:line:column, includes, remapping."""

from __future__ import annotations

import re
from pathlib import Path

import py_trees
import pytest
import yaml

from behaviors.loader import (
    TreeError,
    TreeProblem,
    build,
    expanded_yaml,
    load_tree,
    load_tree_spec,
    shipped_trees,
    tree_from_text,
    validate_tree,
)
from behaviors.rewind import RewindTrajectory

MALFORMED = """\
sequence:
  name: mission
  children:
    - Explor: {}
    - MissionTimeExceeded: {budget: explore, speed: 3}
    - MissionTimeExceeded: {limit_s: fast}
    - inverter:
        children: [Stop, Stop]
    - retry: {child: Stop}
    - parallel:
        policy: success_on_most
        children: []
    - Wait: {}
      name: misplaced
    - Spin: {angle_rad: 1.0, angle_rad: 2.0}
"""

EXPECTED = [
    (4, 7, "unknown node kind or behaviour 'Explor' (did you mean 'Explore'?)"),
    (5, 46, "MissionTimeExceeded: unknown parameter 'speed'"),
    (6, 38, "MissionTimeExceeded: parameter 'limit_s': Input should be a valid number"),
    (8, 9, "inverter: a decorator takes exactly one child ('child:'), got 2"),
    (9, 7, "retry: missing required field 'num_failures'"),
    (11, 17, "parallel: field 'policy': Input should be"),
    (12, 19, "parallel: needs at least one child, got 0"),
    (13, 7, "a node is a mapping with exactly one key naming its kind; got keys: Wait, name"),
    (15, 30, "Spin: duplicate field 'angle_rad'"),
]


def test_malformed_tree_reports_every_problem_with_line_and_column(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(MALFORMED)
    spec, problems = validate_tree(f)
    assert spec is None
    got = [(p.line, p.column, p.message) for p in problems]
    assert len(got) == len(EXPECTED), "\n".join(str(p) for p in problems)
    for (line, col, msg), (eline, ecol, emsg) in zip(got, EXPECTED, strict=True):
        assert (line, col) == (eline, ecol), (msg, emsg)
        assert msg.startswith(emsg), (msg, emsg)
    assert all(str(p).startswith(f"{f}:") for p in problems)
    with pytest.raises(TreeError) as exc:
        load_tree(f)
    assert len(exc.value.problems) == len(EXPECTED)
    assert all(
        re.match(rf"{re.escape(str(f))}:\d+:\d+: ", line) for line in str(exc.value).splitlines()
    )


def test_yaml_syntax_error_has_position(tmp_path: Path) -> None:
    f = tmp_path / "syntax.yaml"
    f.write_text("sequence:\n  children: [Stop\n")
    _, problems = validate_tree(f)
    assert len(problems) == 1 and problems[0].message.startswith("invalid YAML")
    assert problems[0].line >= 2


def test_a_file_an_included_file_and_text_report_bad_yaml_alike(tmp_path: Path) -> None:
    """One read-compose step: the same problem, with the position in the file that has it."""
    (tmp_path / "broken.yaml").write_text("sequence:\n  children: [Stop\n")
    (tmp_path / "empty.yaml").write_text("# nothing\n")
    (tmp_path / "main.yaml").write_text(
        "sequence:\n  children:\n    - include: broken.yaml\n    - include: empty.yaml\n"
    )
    _, direct = validate_tree(tmp_path / "broken.yaml")
    _, included = validate_tree(tmp_path / "main.yaml")
    with pytest.raises(TreeError) as text:
        tree_from_text("sequence:\n  children: [Stop\n", source="text")
    assert len(direct) == 1 and len(text.value.problems) == 1
    (t,) = text.value.problems
    assert [(p.line, p.column, p.message) for p in direct] == [(t.line, t.column, t.message)]
    assert [str(p) for p in included] == [
        str(direct[0]),
        f"{tmp_path / 'empty.yaml'}:1:1: empty tree (expected one root node)",
    ]
    assert direct[0].message.startswith("invalid YAML: ") and direct[0].line == 3


def test_unsafe_yaml_tags_are_rejected(tmp_path: Path) -> None:
    f = tmp_path / "unsafe.yaml"
    f.write_text("Wait: {duration_s: !!python/object/apply:os.system ['true']}\n")
    _, problems = validate_tree(f)
    assert problems, "a python tag must not be constructed"


def test_every_shipped_tree_validates_and_builds() -> None:
    names = set(shipped_trees())
    assert {"default", "paper", "map_only", "rewind_only"} <= names
    for name in names:
        root = load_tree(name)
        assert isinstance(root, py_trees.behaviour.Behaviour)


def test_expanded_yaml_reloads_to_the_same_tree() -> None:
    spec = load_tree_spec("paper")  # uses include
    text = expanded_yaml(spec)
    assert "include" not in text
    again = tree_from_text(text)
    assert again.to_data() == spec.to_data()
    assert [n.kind for n in again.walk()] == [n.kind for n in spec.walk()]


def test_include_relative_and_cycle(tmp_path: Path) -> None:
    (tmp_path / "leaf.yaml").write_text("Wait: {duration_s: 2.0}\n")
    (tmp_path / "main.yaml").write_text(
        "sequence:\n  children:\n    - include: {file: leaf.yaml, name: pause}\n    - Stop\n"
    )
    spec = load_tree_spec(tmp_path / "main.yaml")
    assert [c.name for c in spec.children] == ["pause", "Stop"]
    (tmp_path / "a.yaml").write_text("sequence:\n  children:\n    - include: b.yaml\n")
    (tmp_path / "b.yaml").write_text("selector:\n  children:\n    - include: a.yaml\n")
    _, problems = validate_tree(tmp_path / "a.yaml")
    assert len(problems) == 1
    assert "include cycle: a.yaml -> b.yaml -> a.yaml" in problems[0].message
    assert problems[0].file.endswith("b.yaml") and problems[0].line == 3


def test_missing_include_and_bad_remap(tmp_path: Path) -> None:
    f = tmp_path / "t.yaml"
    f.write_text(
        "sequence:\n  children:\n    - include: nowhere.yaml\n    - Stop: {remap: {world: /w}}\n"
    )
    _, problems = validate_tree(f)
    msgs = [p.message for p in problems]
    assert any("include:" in m and "nowhere.yaml" in m for m in msgs)
    assert any("cannot remap 'world'" in m for m in msgs)


def test_remap_reaches_the_blackboard_client() -> None:
    spec = tree_from_text(
        "RewindTrajectory: {name: rw, remap: {world: /other_world}, use_icp: false}"
    )
    node = build(spec)
    assert isinstance(node, RewindTrajectory)
    assert node.params.use_icp is False
    assert node.bb.remappings["/world"] == "/other_world"
    assert node.bb.remappings["/mission"] == "/mission"


def test_schema_agrees_on_shipped_trees() -> None:
    import jsonschema

    from behaviors.schema import tree_schema

    schema = tree_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    for name, path in shipped_trees().items():
        errors = list(validator.iter_errors(yaml.safe_load(path.read_text())))
        assert not errors, (name, [e.message for e in errors[:3]])
    bad = yaml.safe_load(MALFORMED.replace("      name: misplaced\n", ""))
    assert list(validator.iter_errors(bad))


TWO_DRIVERS = """\
sequence:
  children:
    - parallel:
        name: both_drive
        policy: success_on_one
        children:
          - Explore: {}
          - selector:
              name: backing
              children:
                - IsHome: {}
                - BackUp: {name: back_off}
          - CheckPathConsistency: {}
    - parallel:
        name: two_robots
        children:
          - Explore: {}
          - RewindTrajectory: {remap: {robot: /second_robot}}
"""


def test_two_branches_of_a_parallel_commanding_one_robot_are_warned(tmp_path: Path) -> None:
    """Legal (so a problem would refuse trees that work), but the robot would follow neither
    branch: a warning at the parallel's line naming both children and a leaf of each; a
    second robot (remapped ``robot``) and a monitoring branch are no conflict."""
    f = tmp_path / "drivers.yaml"
    f.write_text(TWO_DRIVERS)
    warnings: list[TreeProblem] = []
    spec, problems = validate_tree(f, warnings)
    assert spec is not None and problems == []
    assert len(warnings) == 1, "\n".join(map(str, warnings))
    w = warnings[0]
    assert (w.line, w.column) == (3, 7)
    assert "'both_drive'" in w.message
    assert "'Explore' (line 7)" in w.message and "'backing' (line 8)" in w.message
    assert "BackUp 'back_off'" in w.message
    for name in shipped_trees():
        shipped: list[TreeProblem] = []
        validate_tree(name, shipped)
        assert shipped == [], name


def test_a_users_trees_folder_does_not_hide_the_shipped_trees(tmp_path: Path) -> None:
    """Python started in a folder with the user's own ``trees/`` (a script's folder, the
    working directory of ``python -m``): the shipped trees are still found, so a user's
    tree including ``explore_only`` loads."""
    import subprocess
    import sys

    (tmp_path / "trees").mkdir()
    (tmp_path / "trees" / "mine.yaml").write_text(
        "sequence:\n  name: mine\n  children:\n    - include: explore_only\n    - Stop: {}\n"
    )
    code = (
        "from behaviors.loader.parser import shipped_trees, load_tree_spec\n"
        "print(sorted(shipped_trees()))\n"
        "load_tree_spec('trees/mine.yaml')\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "'default'" in out.stdout and "'explore_only'" in out.stdout

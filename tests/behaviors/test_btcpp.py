"""BT.CPP v4 XML export/import: round trips, the node model, errors with line and column."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from behaviors import registry
from behaviors.base import BLACKBOARD_KEYS
from behaviors.btcpp import (
    ARIADNE_DECORATORS,
    export_xml,
    import_xml,
    monitor_tree,
    spec_data,
    to_yaml,
    yaml_files,
)
from behaviors.loader import TreeError, build, load_tree_spec, shipped_trees, tree_from_text


def _without_comments(text: str) -> list[str]:
    out = []
    for line in text.splitlines():
        line = re.sub(r"\s+#.*$", "", line).rstrip()
        if line and not line.lstrip().startswith("#"):
            out.append(line)
    return out


@pytest.mark.parametrize("name", list(shipped_trees()))
def test_shipped_tree_yaml_xml_yaml_is_the_identity(name: str, tmp_path: Path) -> None:
    path = shipped_trees()[name]
    spec = load_tree_spec(path)
    xml = export_xml(spec)
    back = import_xml(f"{name}.xml", xml)
    assert back.main_id == name
    assert spec_data(back.spec) == spec_data(spec)
    main, files = yaml_files(back, tmp_path / f"{name}.yaml")
    assert files == {}  # includes resolve to the shipped explore_only
    assert _without_comments(main) == _without_comments(path.read_text())
    # and the text loads to the same tree again
    assert spec_data(tree_from_text(main, "again.yaml")) == spec_data(spec)


def test_shipped_include_is_one_behavior_tree_referenced_by_subtree() -> None:
    root = ET.fromstring(export_xml(load_tree_spec("paper")))
    assert root.get("BTCPP_format") == "4"
    assert root.get("main_tree_to_execute") == "paper"
    assert [t.get("ID") for t in root.findall("BehaviorTree")] == ["paper", "explore_only"]
    (sub,) = root.iter("SubTree")
    assert sub.attrib == {"ID": "explore_only", "_autoremap": "true"}


EVERY_CONSTRUCT = """\
sequence:
  name: all
  memory: false
  children:
    - selector:
        memory: true
        children:
          - include: {file: sub.yaml, name: shared_part, remap: {world: /other_world}}
          - Wait: {name: pause, duration_s: 0.5, remap: {mission: /m2}}
    - parallel:
        name: sel
        policy: success_on_selected
        selected: [a, b]
        children:
          - Stop: {name: a}
          - Stop: {name: b}
          - Stop: {name: c}
    - parallel:
        policy: success_on_all
        synchronise: false
        children: [Stop]
    - parallel:
        policy: success_on_all
        children: [Stop]
    - inverter: {child: IsHome}
    - failure_is_success: {child: Stop}
    - success_is_failure: {child: Stop}
    - success_is_running: {child: Stop}
    - failure_is_running: {child: Stop}
    - running_is_failure: {child: Stop}
    - running_is_success: {child: Stop}
    - pass_through: {child: Stop}
    - retry: {num_failures: 3, child: Stop}
    - repeat: {num_success: -1, child: Stop}
    - oneshot: {policy: on_completion, child: Stop}
    - oneshot: {child: Stop}
    - timeout: {duration_s: 2.5, child: Stop}
    - timeout: {duration_s: 0.0005, child: Stop}
    - rate_limit: {hz: 2.0, when_skipped: failure, child: Stop}
    - FollowPath: {localization: mcl, max_plan_failures: 3, tolerance_m: null}
    - MissionTimeExceeded: {budget: mission, limit_s: 12.5}
    - include: sub.yaml
"""

SUB = """\
selector:
  name: sub_root
  memory: false
  children:
    - ExplorationComplete: {}
    - Explore: {replan_period_s: 1.5}
"""


def test_every_construct_round_trips(tmp_path: Path) -> None:
    (tmp_path / "sub.yaml").write_text(SUB)
    main = tmp_path / "every.yaml"
    main.write_text(EVERY_CONSTRUCT)
    spec = load_tree_spec(main)
    xml = export_xml(spec)
    root = ET.fromstring(xml)
    tags = [e.tag for e in root.find("BehaviorTree").iter()]  # type: ignore[union-attr]
    for tag in (
        "ReactiveSequence",
        "Fallback",
        "AriadneParallel",
        "Parallel",
        "Inverter",
        "ForceSuccess",
        "ForceFailure",
        "KeepRunningUntilFailure",
        "FailureIsRunning",
        "RunningIsFailure",
        "RunningIsSuccess",
        "PassThrough",
        "RetryUntilSuccessful",
        "Repeat",
        "RunOnce",
        "OneShot",
        "Timeout",
        "MissionTimeout",
        "RateLimit",
        "SubTree",
    ):
        assert tag in tags, tag
    shared = root.find(".//SubTree[@name='shared_part']")
    assert shared is not None and shared.get("world") == "{@other_world}"
    assert shared.get("_file") == "sub.yaml" and shared.get("ID") == "sub"
    assert root.find(".//Action[@name='pause']").get("mission") == "{@m2}"  # type: ignore[union-attr]
    assert root.find(".//Timeout").get("msec") == "2500"  # type: ignore[union-attr]
    assert root.find(".//MissionTimeout").get("duration_s") == "0.0005"  # type: ignore[union-attr]
    back = import_xml(tmp_path / "every.xml", xml)
    assert spec_data(back.spec) == spec_data(spec)
    # written next to the output: sub.yaml exists with the same content, so it is reused
    text, files = yaml_files(back, tmp_path / "again.yaml")
    assert files == {}
    (tmp_path / "again.yaml").write_text(text)
    assert spec_data(load_tree_spec(tmp_path / "again.yaml")) == spec_data(spec)
    # the built py_trees tree is the same shape
    a = [type(n).__name__ for n in build(spec).iterate()]
    b = [type(n).__name__ for n in build(back.spec).iterate()]
    assert a == b


def test_changed_subtree_is_written_next_to_the_output(tmp_path: Path) -> None:
    xml = export_xml(load_tree_spec("paper")).replace('fraction="0.4"', 'fraction="0.25"')
    back = import_xml(tmp_path / "edited.xml", xml)
    text, files = yaml_files(back, tmp_path / "edited.yaml")
    assert "include: explore_only.yaml" in text
    ((path, sub),) = files.items()
    assert path == tmp_path / "explore_only.yaml"
    assert "fraction: 0.25" in sub
    path.write_text(sub)
    (tmp_path / "edited.yaml").write_text(text)
    got = load_tree_spec(tmp_path / "edited.yaml")
    fractions = [n.fields.fraction for n in got.walk() if n.kind == "BatteryBelow"]  # type: ignore[attr-defined]
    assert fractions == [0.25]
    # without an output file, the edited subtree is inlined
    inline, none = yaml_files(back, None)
    assert none == {} and "include" not in inline and "fraction: 0.25" in inline


def test_node_model_declares_every_behaviour_from_its_parameter_model() -> None:
    root = ET.fromstring(export_xml(load_tree_spec("default")))
    model = root.find("TreeNodesModel")
    assert model is not None
    declared = {e.get("ID"): e for e in model}
    for kind, cls in registry.behaviours().items():
        elem = declared[kind]
        assert elem.tag == ("Condition" if cls.IS_CONDITION else "Action")
        ports = {p.get("name"): p for p in elem if p.tag.endswith("_port")}
        uses = [k for k in BLACKBOARD_KEYS if k in cls.READS or k in cls.WRITES]
        assert list(ports) == [*cls.Params.model_fields, *uses]
        for key in uses:
            assert ports[key].get("default") == "{" + key + "}"
            assert ports[key].tag == ("inout_port" if key in cls.WRITES else "input_port")
    bb = {p.get("name"): p for p in declared["BatteryBelow"]}
    assert bb["fraction"].attrib == {"name": "fraction", "type": "double", "default": "0.3"}
    assert bb["fraction"].text == "threshold, fraction of full charge"
    fp = {p.get("name"): p for p in declared["FollowPath"]}
    assert fp["localization"].get("type") == "std::string"
    assert "[one of: slam | mcl]" in (fp["localization"].text or "")
    assert fp["max_plan_failures"].get("type") == "int"
    assert "default" not in fp["tolerance_m"].attrib  # None: from the configuration
    for xml_name in ARIADNE_DECORATORS:
        assert declared[xml_name].tag == "Decorator"
    rl = {p.get("name"): p.get("type") for p in declared["RateLimit"] if p.tag == "input_port"}
    assert rl == {"period_s": "double", "hz": "double", "when_skipped": "std::string"}


PLANTED = """\
<root BTCPP_format="4" main_tree_to_execute="main">
  <BehaviorTree ID="main">
    <Sequence name="s">
      <Action ID="Explor"/>
      <Condition ID="BatteryBelow" fraction="2"/>
      <Inverter>
        <Action ID="Stop"/>
        <Action ID="Stop"/>
      </Inverter>
      <Action ID="Wait" duraton_s="1"/>
      <Condition ID="Stop"/>
      <Parallel success_count="2" failure_count="2"><Action ID="Stop"/></Parallel>
      <Delay delay_msec="10"><Action ID="Stop"/></Delay>
      <Action ID="Stop" _skipIf="x"/>
      <SubTree ID="nowhere"/>
      <Action ID="Spin" robot="robot_2"/>
    </Sequence>
  </BehaviorTree>
</root>
"""

PLANTED_EXPECTED = [
    (4, 15, "unknown node kind or behaviour 'Explor' (did you mean 'Explore'?)"),
    (5, 36, "BatteryBelow: parameter 'fraction': Input should be less than or equal to 1"),
    (6, 7, "Inverter: a decorator takes exactly one child, got 2"),
    (10, 25, "Wait: unknown parameter 'duraton_s' (did you mean 'duration_s'?)"),
    (11, 18, "<Condition ID='Stop'>: Stop is an action"),
    (12, 7, "Parallel success_count=2 failure_count=2"),
    (13, 7, "BT.CPP node 'Delay' has no Ariadne counterpart"),
    (14, 25, "Stop: BT.CPP scripting (_skipIf) has no Ariadne counterpart"),
    (15, 16, "include: no <BehaviorTree ID='nowhere'> in this document"),
    (16, 25, "Spin: port 'robot' names a blackboard entry"),
]


def test_import_reports_every_problem_with_line_and_column(tmp_path: Path) -> None:
    f = tmp_path / "planted.xml"
    f.write_text(PLANTED)
    with pytest.raises(TreeError) as info:
        import_xml(f)
    got = [(p.file, p.line, p.column, p.message) for p in info.value.problems]
    assert len(got) == len(PLANTED_EXPECTED), got
    for (file, line, col, msg), (eline, ecol, emsg) in zip(got, PLANTED_EXPECTED, strict=True):
        assert file == str(f)
        assert (line, col) == (eline, ecol), msg
        assert msg.startswith(emsg), msg


@pytest.mark.parametrize(
    ("text", "line", "col", "message"),
    [
        ("<root><BehaviorTree ID='a'><Sequence></root>", 1, 40, "invalid XML: mismatched tag"),
        ("<tree/>", 1, 1, "the XML must have a root element <root>"),
        ("<root BTCPP_format='3'/>", 1, 7, "BTCPP_format '3' is not supported"),
        (
            "<root><BehaviorTree ID='a'><Stop/></BehaviorTree>\n"
            "<BehaviorTree ID='b'><Stop/></BehaviorTree></root>",
            1,
            1,
            "main_tree_to_execute is required",
        ),
        (
            "<root main_tree_to_execute='a'>\n<BehaviorTree ID='a'><SubTree ID='b'/></BehaviorTree>"
            "<BehaviorTree ID='b'><SubTree ID='a'/></BehaviorTree></root>",
            2,
            31,
            "include cycle",
        ),
        (
            "<root><BehaviorTree ID='a'><Stop/><Stop/></BehaviorTree></root>",
            1,
            7,
            "must have exactly 1 child",
        ),
    ],
)
def test_document_level_problems(text: str, line: int, col: int, message: str) -> None:
    with pytest.raises(TreeError) as info:
        import_xml("doc.xml", text)
    p = info.value.problems[0]
    assert (p.line, p.column) == (line, col), p
    assert message in p.message


def test_imports_the_compact_form_and_btcpp_own_output() -> None:
    # Groot2 writes the compact form; BT.CPP's WriteTreeToXML adds _uid and _fullpath
    spec = load_tree_spec("map_only")
    mon = monitor_tree(spec)
    back = import_xml("monitor.xml", mon.xml.replace('main_tree_to_execute="map_only"', ""))
    assert [n.kind for n in back.spec.walk()] == [n.kind for n in spec.walk()]
    assert spec_data(back.spec)["children"][1] == spec_data(spec)["children"][1]


def test_to_yaml_writes_the_shipped_style() -> None:
    text = to_yaml(load_tree_spec("rewind_only"))
    assert "child: {include: explore_only}" in text
    assert "- IsHome: {name: already_home}" in text
    assert "- RewindTrajectory: {}" in text


def test_an_xml_tree_runs_as_it_is(tmp_path: Path) -> None:
    """``ariadne run --tree mine.xml`` / ``tree validate mine.xml``: a BT.CPP document is
    loaded through the importer wherever a tree file is named (it was read as YAML: "invalid
    YAML: mapping values are not allowed here" at its first tag)."""
    from behaviors.loader.parser import validate_tree

    xml = export_xml(load_tree_spec("paper"))
    f = tmp_path / "paper.xml"
    f.write_text(xml)
    assert spec_data(load_tree_spec(f)) == spec_data(load_tree_spec("paper"))
    g = tmp_path / "tree_without_suffix"  # by its content too
    g.write_text(xml)
    assert spec_data(load_tree_spec(g)) == spec_data(load_tree_spec("paper"))
    bad = tmp_path / "bad.xml"
    bad.write_text(xml.replace('ID="IsHome"', 'ID="IsHomeX"', 1))  # the tree's, not the model's
    spec, problems = validate_tree(bad)
    assert spec is None and len(problems) == 1
    line = next(i for i, t in enumerate(xml.splitlines(), 1) if 'ID="IsHome"' in t)
    assert (problems[0].line, problems[0].file) == (line, str(bad))
    assert "unknown node kind or behaviour 'IsHomeX'" in problems[0].message

"""``ariadne tree validate|show|schema|list`` through `mission.cli.main`."""

from __future__ import annotations

import json
import re
from pathlib import Path

from mission.cli import main

BAD = """\
selector:
  children:
    - IsHom: {}
    - Wait: {duration_s: -1}
    - rate_limit: {period_s: 5, child: {Stop: {}}, hz: 2}
"""


def test_validate_reports_all_problems_and_exits_2(capsys, tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(BAD)
    assert main(["tree", "validate", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    problems = [line for line in err if re.match(rf"{re.escape(str(f))}:\d+:\d+: ", line)]
    assert len(problems) == 3, err
    assert "3:7: unknown node kind or behaviour 'IsHom' (did you mean 'IsHome'?)" in problems[0]
    assert "4:26: Wait: parameter 'duration_s'" in problems[1]
    assert "5:7: rate_limit:" in problems[2] and "exactly one of period_s or hz" in problems[2]
    assert err[-1].startswith("ariadne: error: 3 problem(s)")
    assert "Traceback" not in "\n".join(err)


def test_validate_shipped_tree(capsys) -> None:
    assert main(["tree", "validate", "default"]) == 0
    assert "default: ok" in capsys.readouterr().out


def test_validate_warns_of_two_drivers_in_a_parallel_and_still_exits_0(capsys, tmp_path) -> None:
    f = tmp_path / "drivers.yaml"
    f.write_text("parallel:\n  children:\n    - Explore: {}\n    - Spin: {angle_rad: 1.0}\n")
    assert main(["tree", "validate", str(f)]) == 0
    out = capsys.readouterr()
    assert f"{f}: ok (3 nodes)" in out.out
    (line,) = out.err.strip().splitlines()
    assert line.startswith(f"{f}:1:1: warning: parallel 'parallel': children 'Explore' (line 3)")


def test_run_with_malformed_tree_exits_2_before_anything_moves(capsys, tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(BAD)
    rec = tmp_path / "rec"
    assert main(["run", "--tree", str(f), "--record", str(rec), "--json"]) == 2
    err = capsys.readouterr().err
    assert err.count(f"{f}:") == 3 and not rec.exists()


def test_show_unicode_and_dot(capsys, tmp_path: Path) -> None:
    dot = tmp_path / "t.dot"
    assert main(["tree", "show", "paper", "--dot", str(dot)]) == 0
    out = capsys.readouterr().out
    assert "└── " in out and "RewindTrajectory" in out and "include" not in out
    text = dot.read_text()
    assert text.startswith("digraph tree {") and text.count("->") == 17  # 18 nodes


def test_schema_is_json(capsys) -> None:
    assert main(["tree", "schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["$defs"]["node"]["oneOf"]


def test_list_trees_and_behaviours(capsys) -> None:
    assert main(["tree", "list", "--json"]) == 0
    cat = json.loads(capsys.readouterr().out)
    names = {t["name"] for t in cat["trees"]}
    assert {"default", "paper", "map_only", "rewind_only"} <= names
    spin = next(b for b in cat["behaviours"] if b["name"] == "Spin")
    assert {p["name"] for p in spin["parameters"]} == {"angle_rad", "speed_radps", "timeout_s"}
    assert main(["tree", "list"]) == 0
    assert "FollowPath" in capsys.readouterr().out


def test_export_then_import_reproduces_the_shipped_tree(capsys, tmp_path: Path) -> None:
    xml, back = tmp_path / "paper.xml", tmp_path / "paper.yaml"
    assert main(["tree", "export", "paper", "--out", str(xml)]) == 0
    assert xml.read_text().startswith(
        '<?xml version="1.0" encoding="UTF-8"?>\n<root BTCPP_format="4"'
    )
    assert main(["tree", "import", str(xml), "--out", str(back)]) == 0
    assert main(["tree", "validate", str(back)]) == 0
    assert "include: explore_only" in back.read_text()
    assert main(["tree", "import", str(xml), "--out", str(back)]) == 0  # same content: fine
    back.write_text("changed\n")
    assert main(["tree", "import", str(xml), "--out", str(back)]) == 2
    assert "exists with other content" in capsys.readouterr().err
    assert main(["tree", "import", str(xml), "--out", str(back), "--force"]) == 0


def test_import_of_bad_xml_names_file_line_and_column_and_exits_2(capsys, tmp_path: Path) -> None:
    f = tmp_path / "bad.xml"
    f.write_text(
        '<root BTCPP_format="4">\n  <BehaviorTree ID="t">\n    <IsHom/>\n  </BehaviorTree>\n</root>\n'
    )
    assert main(["tree", "import", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"{f}:3:5: unknown node kind or behaviour 'IsHom' (did you mean 'IsHome'?)" in err
    assert "Traceback" not in err

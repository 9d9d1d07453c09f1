"""Campaign report without a browser: the figures (labels, interval bars, titles, legends
outside the map), the reason in words, and report.html's content and self-containment.

The rows here are made by hand over a real world (a map_server file written in the test)
with a recording written in the test, so every number on the page is known; the headless
browser test of a real campaign is tests/mission/test_campaign_report_browser.py.
"""

from __future__ import annotations

import json
import re
from html.parser import HTMLParser
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import numpy as np
import pytest

from mission.campaign import MissionSpec, display_names, summarize, wilson_interval
from mission.campaign_report import (
    failure_category,
    failure_reason,
    load_trace,
    mission_figure,
    outcome_headline,
    reproduce_command,
    success_figure,
    write_report,
)
from mission.recording import Recorder
from perception.geometry import Pose2
from perception.grid import FREE, OCCUPIED, GridMap, write_map_server

# Anything that would make the page reach outside itself: a URL with a scheme or a
# protocol-relative one, a CSS import or url() that is not a fragment.
EXTERNAL = re.compile(
    r"[a-z][a-z0-9+.-]*://|(?:src|href)\s*=\s*[\"']?//|@import|url\(\s*[\"']?(?!#)", re.I
)


def assert_self_contained(page: str) -> None:
    hits = [page[max(0, m.start() - 40) : m.end() + 40] for m in EXTERNAL.finditer(page)]
    assert not hits, f"external references in the page: {hits[:3]}"


def make_world(tmp_path: Path) -> Path:
    """A 12 m x 8 m walled room with a pillar, as a map_server file; start at (2, 2)."""
    data = np.full((80, 120), OCCUPIED, dtype=np.int8)
    data[2:78, 2:118] = FREE
    data[30:50, 60:70] = OCCUPIED
    yaml_path, _ = write_map_server(
        GridMap(data, 0.1, (0.0, 0.0)), tmp_path / "maps" / "mine.yaml", {"start": [2.0, 2.0, 0.0]}
    )
    return yaml_path


def make_recording(directory: Path, collide_at: tuple[float, float] | None) -> None:
    """4 m out along +x and partly back (start frame), a fault at t = 5 s."""
    rec = Recorder(directory)
    for i in range(101):
        t = 0.1 * i
        x = 0.08 * i if i <= 50 else 4.0 - 0.04 * (i - 50)
        gt = Pose2(x, 0.0, 0.0)
        rec.trajectory(t, Pose2(x * 1.05, 0.1 * t, 0.0), Pose2(x, 0.02 * t, 0.0), gt)
        if i == 50:
            rec.event(t, "fault_injected", {"kind": "false-loop-closure", "value": 1.0})
            rec.event(t, "homing_decision", {"mode": "map", "reason": "path home consistent"})
        if collide_at is not None and i == 80:
            rec.event(t, "collision", {"count": 1, "x": collide_at[0], "y": collide_at[1]})
    rec.event(10.0, "mission_ended", {"outcome": "failed", "reason": "FollowPath: blocked"})
    rec.close()


def row(tree: str, world: str, seed: int, fault: str, home: bool, **extra: Any) -> dict[str, Any]:
    key = MissionSpec(tree, world, seed, fault).key
    r = {
        "key": key,
        "tree": tree,
        "world": world,
        "seed": seed,
        "fault": fault,
        "status": "ok",
        "outcome": "home" if home else "failed",
        "reason": "tree succeeded" if home else "FollowPath: blocked",
        "homing_mode": "map",
        "final_distance_to_start_m": 0.1 if home else 2.0,
        "mission_time_s": 100.0,
        "campaign_wall_time_s": 12.0,
        "collisions": 0,
        "consistency_checks": [],
        "rewind": None,
        "recording": f"runs/elsewhere/{key}",
    }
    r.update(extra)
    return r


@pytest.fixture
def campaign(tmp_path: Path) -> tuple[Path, list[dict[str, Any]]]:
    world = str(make_world(tmp_path))
    out = tmp_path / "campaign"
    rows = [
        row("default", world, s, f, True, homing_mode="rewind" if f != "none" else "map")
        for s in (1, 2, 3)
        for f in ("none", "false-loop-closure@5:1.0")
    ]
    for r in rows:
        if r["homing_mode"] == "rewind":
            r["rewind"] = {"steps": 10, "accepted": 10, "rejected": 0, "mean_deviation_m": 0.02}
    rows += [row("map_only", world, s, "none", True) for s in (1, 2, 3)]
    failed = row("map_only", world, 1, "false-loop-closure@5:1.0", False, collisions=1)
    rows.append(failed)
    make_recording(out / "missions" / failed["key"], collide_at=(2.5, 0.3))
    fault = "false-loop-closure@5:1.0"
    crashed = {"status": "crashed", "error": "Segmentation fault", "exit_code": -11}
    timeout = {"status": "timeout", "error": "exceeded 900 s"}
    rows += [row("map_only", world, 2, fault, False, **crashed)]
    rows += [row("map_only", world, 3, fault, False, **timeout)]
    return out, rows


class Dom(HTMLParser):
    """The few things the tests read from the page: elements with their attributes and
    the text inside each card."""

    def __init__(self) -> None:
        super().__init__()
        self.elements: list[tuple[str, dict[str, str]]] = []
        self.card_text: list[str] = []
        self._depth = 0

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        self.elements.append((tag, a))
        if tag == "article":
            self.card_text.append("")
            self._depth = 1
        elif self._depth:
            self._depth += 1

    def handle_endtag(self, tag: str) -> None:
        if self._depth:
            self._depth -= 1

    def handle_data(self, data: str) -> None:
        if self._depth:
            self.card_text[-1] += data

    def find(self, tag: str, **attrs: str) -> list[dict[str, str]]:
        return [
            a
            for t, a in self.elements
            if t == tag and all(a.get(k.replace("_", "-")) == v for k, v in attrs.items())
        ]


def test_reason_in_words() -> None:
    ok = row(
        "t", "office", 1, "none", False, reason="believed home but truly 1.23 m from the start"
    )
    assert outcome_headline(ok) == "did not come home"
    assert failure_reason(ok) == "believed home but truly 1.23 m from the start"
    blocked = row("t", "office", 1, "none", False)
    assert failure_reason(blocked) == (
        "FollowPath: blocked; ended 2.00 m from the start (ground truth)"
    )
    crashed = row("t", "office", 1, "none", False, status="crashed", error="boom", exit_code=2)
    assert outcome_headline(crashed) == "crashed"
    assert (
        failure_reason(crashed) == "the mission process ended without a result (exit code 2): boom"
    )
    timeout = row("t", "office", 1, "none", False, status="timeout", error="exceeded 900 s")
    assert outcome_headline(timeout) == "timed out"
    assert "exceeded 900 s" in failure_reason(timeout)


def test_failure_categories_count_alike_failures_together() -> None:
    a = row(
        "t",
        "office",
        1,
        "none",
        False,
        reason="believed home but truly 4.82 m from the start (> 1.00 m)",
    )
    b = row(
        "t",
        "office",
        2,
        "none",
        False,
        reason="believed home but truly 7.9 m from the start (> 1.00 m)",
    )
    assert (
        failure_category(a)
        == failure_category(b)
        == ("believed home but truly … m from the start (> … m)")
    )
    c = row(
        "t",
        "office",
        1,
        "none",
        False,
        reason="PlanPathHome: no path home: goal (0.000, 0.000) is unreachable",
    )
    assert failure_category(c) == "PlanPathHome: no path home"
    crashed = row("t", "office", 1, "none", False, status="crashed", error="x", exit_code=2)
    assert failure_category(crashed) == "crashed (exit code 2)"


def test_reproduce_command_runs_the_same_mission(tmp_path: Path) -> None:
    from mission.cli import main

    world = str(make_world(tmp_path))
    r = row("map_only", world, 3, "false-loop-closure@5:1.0", False)
    cmd = reproduce_command(r, {"explore_time_s": 60.0, "config": None})
    assert cmd == (
        f"ariadne run --world {world} --seed 3 --tree map_only "
        "--fault false-loop-closure@5:1.0 --explore-time 60"
    )
    # every option is one `ariadne run` knows (an unknown one fails parsing before --help)
    assert main([*cmd.split()[1:], "--help"]) == 0
    assert main(["run", "--no-such-option", "--help"]) != 0


def test_display_names_name_map_files_by_stem() -> None:
    labels = display_names(["office", "tunnels:width=0.9", "/data/a/mine.yaml", "/x/b/cave.yml"])
    assert labels == {
        "office": "office",
        "tunnels:width=0.9": "tunnels:width=0.9",
        "/data/a/mine.yaml": "mine",
        "/x/b/cave.yml": "cave",
    }
    # two files with one stem stay apart
    assert display_names(["/d/a/mine.yaml", "/d/b/mine.yaml"]) == {
        "/d/a/mine.yaml": "a/mine",
        "/d/b/mine.yaml": "b/mine",
    }


def test_success_figure_labels_and_interval_bars(campaign) -> None:
    _, rows = campaign
    fig = success_figure(rows)
    ax = fig.axes[0]
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert ticks == ["mine\nnone", "mine\nfalse-loop-closure@5:1.0"]
    # one error bar per (tree, cell), spanning the Wilson interval: map_only with a fault
    # came home 0 of 3 -> [0, 0.562]
    segments = [seg for c in ax.collections for seg in c.get_segments()]
    assert len(segments) == 4
    lo, hi = wilson_interval(0, 3)
    assert any(np.allclose(sorted(s[:, 1]), [lo, hi], atol=1e-9) for s in map(np.asarray, segments))
    (legend,) = fig.legends
    fig.canvas.draw()
    assert not _overlap(legend.get_window_extent(), ax.get_window_extent())


def _overlap(a: Any, b: Any) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def test_failure_trace_and_map_figure(campaign) -> None:
    out, rows = campaign
    failed = next(r for r in rows if r["outcome"] != "home" and r["status"] == "ok")
    trace = load_trace(failed, out / "missions" / failed["key"])
    assert trace.problems == []
    # start frame -> world frame: start (2, 2); the ground truth goes 4 m along +x
    gt = trace.trajectories["ground truth"]
    assert gt[0] == pytest.approx([2.0, 2.0]) and gt[50] == pytest.approx([6.0, 2.0])
    assert gt[-1] == pytest.approx([4.0, 2.0])
    assert trace.collisions == pytest.approx(np.array([[4.5, 2.3]]))
    assert trace.marks["fault: false-loop-closure"] == pytest.approx((6.0, 2.0))
    assert trace.marks["homing started (map)"] == pytest.approx((6.0, 2.0))

    fig = mission_figure(trace, "map_only · mine · seed 1\ndid not come home: FollowPath")
    ax = fig.axes[0]
    (legend,) = fig.legends
    labels = [t.get_text() for t in legend.get_texts()]
    for needed in (
        "ground truth",
        "SLAM estimate",
        "odometry",
        "start (home)",
        "end (ground truth)",
        "collision (1)",
        "fault: false-loop-closure",
    ):
        assert needed in labels
    fig.canvas.draw()
    assert not _overlap(legend.get_window_extent(), ax.get_window_extent())
    assert "did not come home" in ax.get_title()


def test_real_robot_mission_is_drawn_over_its_slam_map(tmp_path: Path) -> None:
    # No ground-truth world for a real robot: the recording's own SLAM map (start frame)
    rec = tmp_path / "rec"
    make_recording(rec, collide_at=None)
    data = np.full((40, 60), -1, dtype=np.int8)
    data[10:30, 5:55] = FREE
    write_map_server(GridMap(data, 0.1, (-0.5, -2.0)), rec / "map.yaml")
    trace = load_trace(row("default", "lab", 1, "none", False), rec)
    assert trace.frame == "start frame" and trace.grid is not None
    assert trace.grid.data.shape == (40, 60) and trace.grid.unknown().any()
    assert trace.trajectories["ground truth"][50] == pytest.approx([4.0, 0.0])  # not moved
    assert "drawn over its SLAM map" in trace.problems[0]
    fig = mission_figure(trace, "t")
    assert fig.axes[0].get_xlabel() == "x [m] (start frame)" and fig.axes[0].images


def test_report_page(campaign, tmp_path: Path) -> None:
    out, rows = campaign
    (out / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    written = write_report(rows, out)
    page_path = out / "report.html"
    assert page_path in written
    for name in ("success_by_world_fault.png", "rewind_deviation.png"):
        assert (out / name) in written
    page = page_path.read_text()
    assert_self_contained(page)
    # worlds by name, never by path (but for the command that runs a mission again)
    no_commands = re.sub(r'<code class="reproduce">.*?</code>', "", page)
    assert "/maps/mine.yaml" not in no_commands and "mine.yaml" in page

    dom = Dom()
    dom.feed(page)
    s = summarize(rows)["trees"]
    trs = dom.find("tr")
    by_tree = {a["data-tree"]: a for a in trs if "data-tree" in a}
    assert set(by_tree) == {"default", "map_only"}
    assert by_tree["default"]["data-missions"] == "6" and by_tree["default"]["data-home"] == "6"
    assert by_tree["map_only"]["data-missions"] == "6" and by_tree["map_only"]["data-home"] == "3"
    assert s["map_only"]["home"] == 3

    cards = dom.find("article")
    assert [c["data-key"] for c in cards] == [r["key"] for r in rows if r["outcome"] != "home"]
    assert [c["data-outcome"] for c in cards] == ["did not come home", "crashed", "timed out"]
    assert "FollowPath: blocked" in dom.card_text[0]
    assert "ariadne run --world" in dom.card_text[0]  # how to run it again
    # why, per tree: one of each kind for map_only
    assert "crashed (exit code -11)" in page and "timed out" in page
    assert "Segmentation fault" in dom.card_text[1]
    # the card of the recorded failure links its recording relatively, and it exists
    links = [unquote(a["href"]) for a in dom.find("a") if a["href"].startswith("missions/")]
    assert links and all((out / a).exists() for a in links)
    assert f"missions/{rows[-3]['key']}/" in links
    assert not dom.find("a", **{"class": "rerun"})  # no mission.rrd yet
    # inline SVG figures: the two campaign plots and one map per failure that has one
    assert sum(1 for t, _ in dom.elements if t == "svg") == 2 + 3

    # with a Rerun recording in the folder the card links it
    (out / "missions" / rows[-3]["key"] / "mission.rrd").write_bytes(b"RRF2")
    write_report(rows, out)
    dom = Dom()
    dom.feed(page_path.read_text())
    rerun = dom.find("a", **{"class": "rerun"})
    assert [unquote(a["href"]) for a in rerun] == [f"missions/{rows[-3]['key']}/mission.rrd"]


def test_report_of_empty_or_all_home_campaign(tmp_path: Path) -> None:
    rows = [row("default", "office", 1, "none", True)]
    write_report(rows, tmp_path)
    page = (tmp_path / "report.html").read_text()
    assert "Every mission came home." in page
    assert "No mission rewound" in page
    assert_self_contained(page)


def test_external_reference_check_catches_urls() -> None:
    for bad in (
        '<img src="https://example.org/a.png">',
        '<script src="//cdn.example.org/x.js"></script>',
        "<style>@import 'x.css';</style>",
        "<div style=\"background:url('a.png')\"></div>",
        '<svg xmlns="http://www.w3.org/2000/svg"></svg>',
    ):
        with pytest.raises(AssertionError):
            assert_self_contained(bad)
    assert_self_contained('<svg><g clip-path="url(#p1)"></g></svg><a href="missions/x/">x</a>')


def test_report_command_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mission.cli import main

    results = tmp_path / "results.jsonl"
    results.write_text(json.dumps(row("default", "office", 1, "none", True)) + "\n\n[1, 2]\n")
    assert main(["campaign", "report", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"ariadne: error: {results}:3: not a mission result (key, tree, world, seed)"
    )
    results.write_text("")
    assert main(["campaign", "report", str(tmp_path)]) == 2
    assert "no mission results" in capsys.readouterr().err

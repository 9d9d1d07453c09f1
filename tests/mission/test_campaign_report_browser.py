"""report.html of a real (small) campaign, opened in headless Chromium.

Three real missions through `ariadne campaign`: ``map_only`` (comes home), ``explore_only``
(explores and stops away from the start: did not come home) and a tree file with an unknown
behaviour (its process exits without a result: crashed). The page must show one table row
per tree with the counts of results.jsonl, one card per mission that did not come home,
figures that are drawn (pixels, not just elements), links that lead to the recordings, and
load nothing from outside the campaign folder.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

from mission.campaign import load_results
from mission.campaign_report import failure_reason, outcome_headline
from tests.browser import Browser, distinct_pixel_fraction, require_chromium
from tests.mission.test_campaign_report import assert_self_contained

EXPLORE_S = 8.0


@pytest.fixture(scope="module")
def small_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("campaign")
    broken = tmp / "broken.yaml"
    broken.write_text("sequence:\n  children:\n    - NoSuchBehaviour: {}\n")
    out = tmp / "c"
    cmd = [
        sys.executable,
        "-m",
        "mission.cli",
        "campaign",
        "--trees",
        f"map_only,explore_only,{broken}",
        "--worlds",
        "office",
        "--seeds",
        "1",
        "--explore-time",
        f"{EXPLORE_S:g}",
        "--jobs",
        "2",
        "--timeout",
        "400",
        "--out",
        str(out),
        "--json",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["report"] == str(out / "report.html")
    return out


def _page_facts(report: Path, width: int = 1400) -> tuple[dict, bytes, bytes, list, list]:
    with Browser(require_chromium()) as browser:
        page = browser.new_page(width=width, height=1000)
        page.goto(report.as_uri())
        facts = page.evaluate(
            """({
            trees: [...document.querySelectorAll('table#trees tbody tr')].map(tr => ({
                tree: tr.dataset.tree, missions: +tr.dataset.missions, home: +tr.dataset.home,
                cell: tr.querySelector('td.home') ? tr.querySelector('td.home').innerText : ''})),
            cards: [...document.querySelectorAll('section#failures article.failure')].map(a => ({
                key: a.dataset.key, outcome: a.dataset.outcome, text: a.innerText,
                map: a.querySelector('figure.map svg') ? (() => {
                    const r = a.querySelector('figure.map svg').getBoundingClientRect();
                    return {w: r.width, h: r.height}; })() : null,
                recording: [...a.querySelectorAll('a.recording')].map(l => l.href)})),
            figures: [...document.querySelectorAll('#plots figure svg')].length,
        })"""
        )
        plot = page.screenshot(clip=page.bounding_box("#fig-success"))
        mapped = [c["key"] for c in facts["cards"] if c["map"]]
        card_map = page.screenshot(
            clip=page.bounding_box(f'article[data-key="{mapped[0]}"] figure.map')
        )
        return facts, plot, card_map, page.requests, page.errors


@pytest.mark.slow
def test_report_in_a_browser(small_campaign: Path) -> None:
    out = small_campaign
    report = out / "report.html"
    assert_self_contained(report.read_text())
    rows = load_results(out / "results.jsonl")
    assert len(rows) == 3
    by_tree = {r["tree"]: r for r in rows}
    assert by_tree["explore_only"]["outcome"] == "failed", by_tree["explore_only"]
    assert by_tree["explore_only"]["status"] == "ok"
    assert next(r for t, r in by_tree.items() if t.endswith("broken.yaml"))["status"] == "crashed"

    facts, plot, card_map, requests, errors = _page_facts(report)

    # one row per tree, with the counts of results.jsonl
    expected = {
        t: (
            sum(r["tree"] == t for r in rows),
            sum(r["tree"] == t and r["outcome"] == "home" for r in rows),
        )
        for t in by_tree
    }
    assert {r["tree"]: (r["missions"], r["home"]) for r in facts["trees"]} == expected
    for r in facts["trees"]:
        assert r["cell"].startswith(f"{r['home']}/{r['missions']} (")

    # one card per mission that did not come home, with the outcome and the reason
    failed = [r for r in rows if r["outcome"] != "home"]
    assert sorted(c["key"] for c in facts["cards"]) == sorted(r["key"] for r in failed)
    for card in facts["cards"]:
        r = next(r for r in failed if r["key"] == card["key"])
        assert card["outcome"] == outcome_headline(r)
        assert failure_reason(r) in card["text"]
    explore = next(c for c in facts["cards"] if c["key"] == by_tree["explore_only"]["key"])
    assert explore["map"] and explore["map"]["w"] > 300 and explore["map"]["h"] > 300
    # its link leads to the recording on disk
    (link,) = explore["recording"]
    target = Path(unquote(urlparse(link).path))
    assert (target / "ground_truth.tum").is_file() and target == out / "missions" / explore["key"]

    assert facts["figures"] == 1  # home rate by world and fault (no mission rewound)
    # drawn, not blank: bars, axes and labels cover a good part of the figure, the map
    # (walls, free space, trajectories) most of its card's figure
    assert distinct_pixel_fraction(plot) > 0.08
    assert distinct_pixel_fraction(card_map) > 0.15

    assert all(u.startswith(("file:", "data:")) for u in requests), requests
    assert errors == []


@pytest.mark.slow
def test_campaign_report_command_rewrites_the_page(
    small_campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mission.cli import main

    out = small_campaign
    before = (out / "report.html").read_text()
    (out / "report.html").unlink()
    monkeypatch.chdir(tmp_path)  # recordings are found from the campaign folder, not the cwd
    assert main(["campaign", "report", str(out), "--json"]) == 0
    after = (out / "report.html").read_text()
    # the same page but for the time it was written
    strip = lambda s: [ln for ln in s.splitlines() if "written " not in ln]  # noqa: E731
    assert strip(after) == strip(before)

    assert main(["campaign", "report", str(tmp_path)]) == 2  # no results.jsonl there

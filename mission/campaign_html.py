"""``report.html``: one self-contained page for a campaign, to open offline and to share.

Everything is inline: the style sheet, the figures (SVG, text as text), no script, no font,
image or link that leaves the page except relative links into the campaign folder (the
recordings and their files). The page holds no URL with a scheme or a host at all; a test
checks it (`tests/mission/test_campaign_report.py`).

Structure (the ids and classes are what the browser test reads):
``table#trees`` one ``tr[data-tree]`` per tree with ``data-missions`` / ``data-home``;
``#plots`` the figures; ``section#failures`` one ``article.failure[data-key]`` per mission
that did not come home.
"""

from __future__ import annotations

import html
import math
import os
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import quote

from mission.campaign import fault_applied
from mission.campaign_report import (
    FailureCard,
    Figure,
    failure_category,
    names_of,
    reproduce_command,
    timeline,
)

# Files of a recording that a failure card links to, in this order, when they exist.
# ``mission.rrd`` is the mission's Rerun recording (issue 17: written into every recording
# once the telemetry stream lands); the card links it as soon as the file is there, with
# how to open it.
RECORDING_LINKS: tuple[tuple[str, str], ...] = (
    ("mission.rrd", "Rerun recording"),
    ("events.jsonl", "events"),
    ("ground_truth.tum", "ground truth"),
    ("slam.tum", "SLAM trajectory"),
    ("odometry.tum", "odometry"),
    ("map.pgm", "SLAM map"),
    ("graph.g2o", "pose graph"),
    ("config.yaml", "configuration"),
    ("tree.yaml", "tree"),
)

CSS = """
:root { --fg: #1d2126; --muted: #5b6470; --line: #d9dde3; --bg: #f6f7f9; --card: #fff;
        --bad: #b42318; --good: #067647; --accent: #1f77b4; }
* { box-sizing: border-box; }
body { margin: 0; padding: 24px 32px 48px; color: var(--fg); background: var(--bg);
       font: 14px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; }
h1 { font-size: 22px; margin: 0 0 4px; }
h1 code { font-size: 20px; }
h2 { font-size: 18px; margin: 32px 0 8px; padding-bottom: 4px; border-bottom: 1px solid var(--line); }
h3 { font-size: 14px; margin: 0 0 6px; }
code { font: 12px/1.4 ui-monospace, "DejaVu Sans Mono", monospace; }
.meta { color: var(--muted); margin: 2px 0; }
nav a { margin-right: 14px; }
a { color: var(--accent); }
table { border-collapse: collapse; background: var(--card); font-size: 13px; }
th, td { border: 1px solid var(--line); padding: 5px 8px; text-align: left; vertical-align: top; }
th { background: #eef0f3; font-weight: 600; }
td.home { min-width: 170px; white-space: nowrap; }
td.n { text-align: right; white-space: nowrap; font-variant-numeric: tabular-nums; }
.ci { color: var(--muted); font-size: 12px; }
.ci-bar { position: relative; height: 6px; margin-top: 3px; background: #e6e9ee; border-radius: 3px;
          min-width: 90px; }
.ci-bar .int { position: absolute; top: 0; height: 6px; background: #9cc3e5; border-radius: 3px; }
.ci-bar .pt { position: absolute; top: -2px; width: 2px; height: 10px; background: var(--accent); }
figure { margin: 8px 0; background: var(--card); border: 1px solid var(--line); padding: 8px;
         display: inline-block; max-width: 100%; }
figure svg { max-width: 100%; height: auto; display: block; }
.note { color: var(--muted); font-size: 12px; max-width: 1100px; }
.cards { display: grid; grid-template-columns: repeat(auto-fill, minmax(460px, 1fr)); gap: 16px; }
.card { background: var(--card); border: 1px solid var(--line); border-left: 4px solid var(--bad);
        padding: 12px 14px; break-inside: avoid; }
.card figure { border: 0; padding: 0; display: block; }
.badge { display: inline-block; padding: 1px 8px; border-radius: 10px; background: #fde8e6;
         color: var(--bad); font-weight: 600; font-size: 12px; margin-right: 6px; }
.reason { margin: 4px 0 8px; }
dl.facts { display: grid; grid-template-columns: max-content 1fr; gap: 2px 12px; margin: 6px 0;
           font-size: 13px; }
dl.facts dt { color: var(--muted); }
dl.facts dd { margin: 0; }
.links { font-size: 13px; }
.links a { margin-right: 10px; white-space: nowrap; }
.hint { color: var(--muted); font-size: 12px; }
ol.timeline { font-size: 12px; padding-left: 0; list-style: none; margin: 6px 0; }
ol.timeline time { display: inline-block; min-width: 64px; color: var(--muted);
                   font-variant-numeric: tabular-nums; }
.all-home { color: var(--good); font-weight: 600; }
@media print { body { background: #fff; padding: 0; } .card { page-break-inside: avoid; } }
"""


def esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def href(target: Path, base: Path) -> str:
    """A relative link from the page in ``base`` to ``target`` (a file or a folder)."""
    rel = os.path.relpath(target, base)
    rel = rel.replace(os.sep, "/") + ("/" if target.is_dir() else "")
    return quote(rel, safe="/._-~")


def _pct(v: float | None) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{100 * v:.0f} %"


def _num(v: Any, fmt: str = ".2f", unit: str = "") -> str:
    if not isinstance(v, int | float) or not math.isfinite(v):
        return "–"
    return format(v, fmt) + (f" {unit}" if unit else "")


def _ratio(k: int, n: int) -> str:
    return "–" if n == 0 else f"{k}/{n} ({_pct(k / n)})"


def _detected_cell(s: dict[str, Any]) -> str:
    """Faults detected of those applied, and how many fault missions ended before theirs."""
    skipped = int(s.get("faults_not_applied", 0))
    applied = int(s["fault_missions"]) - skipped
    note = (
        f' <span class="ci" title="these missions ended before the fault\'s time">'
        f"{skipped} not applied</span>"
        if skipped
        else ""
    )
    return f'<td class="n">{_ratio(int(s.get("fault_detected", 0)), applied)}{note}</td>'


def seed_ranges(seeds: Iterable[int]) -> str:
    """``[1, 2, 3, 5, 7, 8]`` -> ``"1-3, 5, 7-8"``."""
    vals = sorted(set(seeds))
    parts: list[str] = []
    i = 0
    while i < len(vals):
        j = i
        while j + 1 < len(vals) and vals[j + 1] == vals[j] + 1:
            j += 1
        parts.append(str(vals[i]) if i == j else f"{vals[i]}-{vals[j]}")
        i = j + 1
    return ", ".join(parts)


def render_report(
    rows: Sequence[dict[str, Any]],
    summary: dict[str, Any],
    figures: dict[str, Figure],
    cards: Sequence[FailureCard],
    out_dir: Path,
    settings: dict[str, Any] | None = None,
) -> str:
    """The whole page as a string (see the module docstring for its structure)."""
    from mission import __version__

    labels = names_of(rows)
    trees = [labels[t] for t in summary["trees"]]
    worlds = [labels[w] for w in dict.fromkeys(r["world"] for r in rows)]
    faults = list(dict.fromkeys(r.get("fault", "none") for r in rows))
    seeds = seed_ranges(int(r["seed"]) for r in rows if isinstance(r.get("seed"), int))
    home = sum(r.get("outcome") == "home" for r in rows)
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    name = out_dir.resolve().name
    out = [
        "<!doctype html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>Campaign report: {esc(name)}</title>",
        f"<style>{CSS}</style></head><body>",
        "<header>",
        f"<h1>Campaign report: <code>{esc(name)}</code></h1>",
        f'<p class="meta">{len(rows)} missions, {home} came home · trees: {esc(", ".join(trees))}'
        f" · worlds: {esc(', '.join(worlds))} · seeds: {esc(seeds)} · faults: "
        f"{esc(', '.join(faults))}</p>",
    ]
    command = (settings or {}).get("command")
    if isinstance(command, list) and command:
        out.append(f'<p class="meta">command: <code>{esc(" ".join(map(str, command)))}</code></p>')
    results = out_dir / "results.jsonl"
    link = f' · <a href="{href(results, out_dir)}">results.jsonl</a>' if results.is_file() else ""
    out.append(f'<p class="meta">written {stamp} by ariadne {esc(__version__)}{link}</p>')
    out.append(
        '<nav><a href="#trees-section">trees</a><a href="#plots">by world and fault</a>'
        f'<a href="#deviation">rewind deviation</a><a href="#failures">failed missions'
        f" ({len(cards)})</a></nav></header>"
    )
    out += _tree_table(summary, labels)
    out += _world_fault_section(rows, labels, figures.get("success"))
    out += _deviation_section(figures.get("deviation"))
    out += _failures_section(cards, out_dir, labels, (settings or {}).get("mission"))
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def _ci_cell(k: int, n: int, lo: float | None, hi: float | None) -> str:
    if n == 0 or lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return "<td>–</td>"
    p = k / n
    bar = (
        f'<div class="ci-bar" title="95 % Wilson interval {_pct(lo)} to {_pct(hi)}">'
        f'<div class="int" style="left:{100 * lo:.1f}%;width:{100 * (hi - lo):.1f}%"></div>'
        f'<div class="pt" style="left:calc({100 * p:.1f}% - 1px)"></div></div>'
    )
    return (
        f'<td class="home"><span class="k">{k}/{n}</span> ({_pct(p)}) '
        f'<span class="ci">95 % CI {_pct(lo)}–{_pct(hi)}</span>{bar}</td>'
    )


def _tree_table(summary: dict[str, Any], labels: dict[str, str]) -> list[str]:
    head = (
        "tree",
        "missions",
        "home (95 % interval)",
        "homing modes",
        "fault detected",
        "false alarms",
        "collisions",
        "final distance (median)",
        "rewind deviation (median / p95)",
        "mission time (mean)",
        "wall time (mean)",
        "crashed / timed out",
    )
    out = [
        '<section id="trees-section"><h2>Trees</h2>',
        '<table id="trees"><thead><tr>' + "".join(f"<th>{esc(h)}</th>" for h in head),
        "</tr></thead><tbody>",
    ]
    for tree, s in summary["trees"].items():
        n, k = int(s["missions"]), int(s["home"])
        lo, hi = s["home_rate_ci95"]
        modes = ", ".join(f"{m} {c}" for m, c in sorted(s["homing_modes"].items()))
        dev_med, dev_p95 = s["rewind_deviation_median_m"], s["rewind_deviation_p95_m"]
        dev = "–" if dev_med is None else f"{100 * dev_med:.1f} / {100 * dev_p95:.1f} cm"
        coll = int(s["collisions"])
        cells = [
            f'<th title="{esc(tree)}">{esc(labels.get(tree, tree))}</th>',
            f'<td class="n">{n}</td>',
            _ci_cell(k, n, lo, hi),
            f"<td>{esc(modes)}</td>",
            _detected_cell(s),
            f'<td class="n">{_ratio(int(s.get("false_alarms", 0)), int(s.get("clean_missions", 0)))}</td>',
            f'<td class="n">{coll}'
            + (
                f' <span class="ci">in {s.get("missions_with_collisions", "?")} missions</span>'
                if coll
                else ""
            )
            + "</td>",
            f'<td class="n">{_num(s["final_distance_median_m"], ".2f", "m")}</td>',
            f'<td class="n">{dev}</td>',
            f'<td class="n">{_num(s["mission_time_mean_s"], ".0f", "s")}</td>',
            f'<td class="n">{_num(s["wall_time_mean_s"], ".1f", "s")}</td>',
            f'<td class="n">{int(s["crashed"])} / {int(s["timeouts"])}</td>',
        ]
        out.append(
            f'<tr data-tree="{esc(tree)}" data-missions="{n}" data-home="{k}" '
            f'data-failed="{n - k}">' + "".join(cells) + "</tr>"
        )
    out += [
        "</tbody></table>",
        '<p class="note">home: ended within the executive\'s home tolerance of the start, '
        "checked against ground truth in the simulator; interval: 95 % Wilson score interval "
        "of the home rate (the bar under each rate). Fault detected: of the missions with a "
        "fault, those where a consistency check after the fault found the map inconsistent. "
        "False alarms: of the missions without a fault, those where a check called the map "
        "inconsistent. Rewind deviation: mean distance of the rewound path from the forward "
        "path (ground truth). Mission time is simulated time; wall time is what the mission "
        "process took on this machine.</p></section>",
    ]
    return out


def _world_fault_section(
    rows: Sequence[dict[str, Any]], labels: dict[str, str], figure: Figure | None
) -> list[str]:
    out = ['<section id="plots"><h2>Home rate by world and fault</h2>']
    if figure is not None:
        out.append(f'<figure id="fig-success">{figure.svg}</figure>')
    trees = list(dict.fromkeys(r["tree"] for r in rows))
    cells = list(dict.fromkeys((r["world"], r.get("fault", "none")) for r in rows))
    if trees and cells:
        out.append('<table id="world-fault"><thead><tr><th>tree</th>')
        out += [f"<th>{esc(labels[w])}<br>{esc(f)}</th>" for w, f in cells]
        out.append("</tr></thead><tbody>")
        for tree in trees:
            out.append(f"<tr><th>{esc(labels.get(tree, tree))}</th>")
            for w, f in cells:
                sel = [
                    r
                    for r in rows
                    if r["tree"] == tree and r["world"] == w and r.get("fault", "none") == f
                ]
                k = sum(r.get("outcome") == "home" for r in sel)
                out.append(f'<td class="n">{k}/{len(sel)}</td>' if sel else "<td>–</td>")
            out.append("</tr>")
        out.append("</tbody></table>")
    out.append("</section>")
    return out


def _deviation_section(figure: Figure | None) -> list[str]:
    out = ['<section id="deviation"><h2>Rewind deviation</h2>']
    if figure is None:
        out.append('<p class="note">No mission rewound (or none measured its deviation).</p>')
    else:
        out.append(f'<figure id="fig-deviation">{figure.svg}</figure>')
    out.append("</section>")
    return out


def _failures_section(
    cards: Sequence[FailureCard],
    out_dir: Path,
    labels: dict[str, str],
    mission: dict[str, Any] | None,
) -> list[str]:
    out = [f'<section id="failures"><h2>Missions that did not come home ({len(cards)})</h2>']
    if not cards:
        out.append('<p class="all-home">Every mission came home.</p></section>')
        return out
    out += _reasons_table(cards, labels)
    out.append('<div class="cards">')
    for card in cards:
        out += _card(card, out_dir, mission)
    out.append("</div></section>")
    return out


def _reasons_table(cards: Sequence[FailureCard], labels: dict[str, str]) -> list[str]:
    """How many missions of each tree failed for each kind of reason."""
    trees = list(dict.fromkeys(str(c.row.get("tree", "")) for c in cards))
    counts: dict[str, dict[str, int]] = {}
    for c in cards:
        per_tree = counts.setdefault(failure_category(c.row), {})
        tree = str(c.row.get("tree", ""))
        per_tree[tree] = per_tree.get(tree, 0) + 1
    out = [
        '<table id="failure-reasons"><thead><tr><th>why</th>',
        *(f"<th>{esc(labels.get(t, t))}</th>" for t in trees),
        "</tr></thead><tbody>",
    ]
    for reason, per_tree in sorted(counts.items(), key=lambda kv: -sum(kv[1].values())):
        out.append(f"<tr><td>{esc(reason)}</td>")
        out += [f'<td class="n">{per_tree.get(t, 0) or ""}</td>' for t in trees]
        out.append("</tr>")
    out.append("</tbody></table><p></p>")
    return out


def _card(card: FailureCard, out_dir: Path, mission: dict[str, Any] | None) -> list[str]:
    r = card.row
    key = str(r.get("key", ""))
    out = [
        f'<article class="card failure" id="mission-{esc(key)}" data-key="{esc(key)}" '
        f'data-tree="{esc(r.get("tree", ""))}" data-outcome="{esc(card.headline)}">',
        f"<h3>{esc(card.title)}</h3>",
        f'<p class="reason"><span class="badge">{esc(card.headline)}</span>{esc(card.reason)}</p>',
    ]
    if card.figure is not None:
        out.append(f'<figure class="map">{card.figure.svg}</figure>')
    out.append('<dl class="facts">')
    for term, value in _facts(card):
        out.append(f"<dt>{esc(term)}</dt><dd>{esc(value)}</dd>")
    out.append("</dl>")
    try:
        again = reproduce_command(r, mission)
        out.append(f'<p class="hint">run it again: <code class="reproduce">{esc(again)}</code></p>')
    except (KeyError, TypeError, ValueError):  # a row without tree, world or seed
        pass
    out += _links(card, out_dir)
    events = timeline(card.trace.events)
    if events:
        out.append(f"<details><summary>timeline ({len(events)} events)</summary>")
        out.append('<ol class="timeline">')
        out += [f"<li><time>{_num(t, '.1f', 's')}</time> {esc(text)}</li>" for t, text in events]
        out.append("</ol></details>")
    out.append("</article>")
    return out


def _facts(card: FailureCard) -> list[tuple[str, str]]:
    r = card.row
    facts = [("key", str(r.get("key", "")))]
    d, est = r.get("final_distance_to_start_m"), r.get("final_estimate_distance_m")
    if d is not None or est is not None:
        facts.append(
            (
                "end",
                f"{_num(d, '.2f', 'm')} from the start (ground truth), "
                f"{_num(est, '.2f', 'm')} by its own estimate",
            )
        )
    mode = r.get("homing_mode")
    if mode:
        facts.append(("homing", f"{mode}, from {_num(r.get('homing_started_s'), '.1f', 's')}"))
    facts.append(
        ("collisions", str(r.get("collisions") if r.get("collisions") is not None else "–"))
    )
    checks = r.get("consistency_checks") or []
    if checks:
        bad = sum(c.get("consistent") is False for c in checks)
        facts.append(("consistency checks", f"{len(checks)}, {bad} inconsistent"))
    if r.get("fault", "none") != "none":
        det = r.get("fault_detected")
        if not fault_applied(r):
            end = _num(r.get("mission_time_s"), ".1f", "s")
            facts.append(("fault detected", f"– (not applied: the mission ended at {end})"))
        else:
            facts.append(("fault detected", "–" if det is None else ("yes" if det else "no")))
    rw = r.get("rewind")
    if isinstance(rw, dict):
        dev = rw.get("mean_deviation_m")
        facts.append(
            (
                "rewind",
                f"{rw.get('steps', 0)} steps, {rw.get('accepted', 0)} accepted, "
                f"{rw.get('rejected', 0)} rejected, mean deviation "
                + ("–" if dev is None else f"{100 * dev:.1f} cm"),
            )
        )
    facts.append(
        (
            "time",
            f"{_num(r.get('mission_time_s'), '.0f', 's')} simulated, "
            f"{_num(r.get('campaign_wall_time_s') or r.get('wall_time_s'), '.1f', 's')} wall",
        )
    )
    if r.get("distance_travelled_m") is not None:
        facts.append(("travelled", _num(r.get("distance_travelled_m"), ".1f", "m")))
    if card.trace.problems:
        facts.append(("not shown", "; ".join(card.trace.problems)))
    return facts


def _links(card: FailureCard, out_dir: Path) -> list[str]:
    rec = card.recording
    if rec is None:
        return ['<p class="links">recording: none kept</p>']
    links = [f'<a class="recording" href="{href(rec, out_dir)}">recording folder</a>']
    rerun = False
    for fname, label in RECORDING_LINKS:
        f = rec / fname
        if f.is_file():
            cls = ' class="rerun"' if fname == "mission.rrd" else ""
            rerun |= fname == "mission.rrd"
            links.append(f'<a{cls} href="{href(f, out_dir)}">{esc(label)}</a>')
    if card.figure is not None:
        links.append(f'<a href="{href(card.figure.png, out_dir)}">plot (PNG)</a>')
    out = ['<p class="links">' + " ".join(links) + "</p>"]
    if rerun:
        out.append(
            f'<p class="hint">open the Rerun recording with <code>rerun '
            f"{esc(href(rec / 'mission.rrd', out_dir))}</code></p>"
        )
    return out

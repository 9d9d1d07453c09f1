"""Campaign report: the figures, saved as PNGs and inlined (SVG) into ``report.html``.

Each figure is drawn once by one builder and saved in both forms:

- ``success_by_world_fault``: home rate per tree for every (world, fault), with 95 % Wilson
  intervals (with 4-20 missions per bar the interval is most of the story);
- ``rewind_deviation``: the rewind's mean deviation from the forward path (ground truth),
  one dot per rewinding mission over a box per tree;
- ``failed/<key>``: one mission that did not come home, over its ground-truth world:
  ground truth, SLAM and odometry trajectories (world frame), start, end, collisions, the
  fault and the start of homing, titled with the outcome and the reason in words.

The page itself is assembled by `mission.campaign_html`.
"""

from __future__ import annotations

import io
import json
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mission.campaign import display_names, rewind_deviations, summarize, wilson_interval
from perception.grid import GridMap

log = logging.getLogger(__name__)

REPORT_NAME = "report.html"

# Trajectories of a recording (TUM files, start frame) as drawn: file stem, label, colour.
TRAJECTORIES = (
    ("ground_truth", "ground truth", "black"),
    ("slam", "SLAM estimate", "tab:blue"),
    ("odometry", "odometry", "tab:grey"),
)

# Events too frequent or too internal for a failure card's timeline.
_QUIET_EVENTS = frozenset({"status", "explore_goal", "keyframe", "map"})


@dataclass(slots=True)
class Figure:
    """One rendered figure: where its PNG went and its inline SVG for the page."""

    name: str
    png: Path
    svg: str


@dataclass(slots=True)
class MissionTrace:
    """What a mission's recording shows, in the world frame of its world (m).

    :param trajectories: label -> ``(N, 2)`` positions, in `TRAJECTORIES` order.
    :param collisions: ``(K, 2)`` positions where the robot stopped against a wall.
    :param marks: label -> ``(x, y)`` of single events (fault, start of homing).
    :param events: the recording's noteworthy events (``t`` in mission seconds).
    :param grid: the map drawn under it: the simulator's ground-truth world (world frame),
        else the mission's own SLAM map from the recording (its start frame); ``frame``
        names which.
    :param problems: what could not be read, in words.
    """

    recording: Path | None
    start_xy: tuple[float, float] = (0.0, 0.0)
    trajectories: dict[str, np.ndarray] = field(default_factory=dict)
    collisions: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    marks: dict[str, tuple[float, float]] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    grid: GridMap | None = None
    frame: str = "world frame"
    problems: list[str] = field(default_factory=list)


# --- words ------------------------------------------------------------------------------


def outcome_headline(row: dict[str, Any]) -> str:
    """``home``, ``did not come home``, ``aborted``, ``timed out`` or ``crashed``."""
    status = row.get("status")
    if status == "timeout":
        return "timed out"
    if status == "crashed":
        return "crashed"
    outcome = row.get("outcome")
    if outcome == "home":
        return "home"
    if outcome == "aborted":
        return "aborted"
    return "did not come home"


def failure_reason(row: dict[str, Any]) -> str:
    """Why a mission did not come home, as a sentence for a reader."""
    status = row.get("status")
    error = str(row.get("error") or "").strip()
    if status == "timeout":
        return f"the mission did not finish within its wall-clock limit ({error or 'timeout'})"
    if status == "crashed":
        code = row.get("exit_code")
        head = "the mission process ended without a result"
        return f"{head} (exit code {code}): {error}" if code is not None else f"{head}: {error}"
    reason = str(row.get("reason") or "").strip() or "no reason recorded"
    d = row.get("final_distance_to_start_m")
    if isinstance(d, int | float) and math.isfinite(d) and "m from the start" not in reason:
        reason += f"; ended {d:.2f} m from the start (ground truth)"
    return reason


def mission_title(row: dict[str, Any], names: dict[str, str] | None = None) -> str:
    """``tree · world · seed N[ · fault]``, trees and worlds by `display_names`."""
    name = lambda v: (names or {}).get(str(v), str(v))  # noqa: E731
    fault = row.get("fault", "none")
    parts = [name(row.get("tree", "")), name(row.get("world", "")), f"seed {row.get('seed')}"]
    if fault != "none":
        parts.append(str(fault))
    return " · ".join(parts)


def describe_event(event: dict[str, Any]) -> str:
    """One event of a recording in words (without its time)."""
    kind = str(event.get("event", "?"))
    e = event
    if kind == "homing_decision":
        return f"homing by {e.get('mode')}: {e.get('reason', '')}".rstrip(": ")
    if kind == "fault_injected":
        return f"fault injected: {e.get('kind')} (value {e.get('value')})"
    if kind == "collision":
        where = f" at ({e['x']:.2f}, {e['y']:.2f}) m" if "x" in e and "y" in e else ""
        return f"collision {e.get('count')}{where}"
    if kind == "consistency_check":
        verdict = "consistent" if e.get("consistent") else "INCONSISTENT"
        failed = f", {e.get('pairs_failed')}/{e.get('pairs_tested')} pairs failed"
        return f"consistency check: {verdict} ({e.get('scans')} scans{failed})"
    if kind == "mission_ended":
        return f"mission ended: {e.get('outcome')} ({e.get('reason', '')})"
    if kind == "status":
        return f"{e.get('node')}: {e.get('status')} {e.get('feedback') or ''}".rstrip()
    skip = {"t", "wall", "event", "inconsistent_scans"}
    details = ", ".join(
        f"{k}={_short(v)}" for k, v in e.items() if k not in skip and not isinstance(v, list)
    )
    return f"{kind.replace('_', ' ')}: {details}" if details else kind.replace("_", " ")


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def reproduce_command(row: dict[str, Any], mission: dict[str, Any] | None = None) -> str:
    """The ``ariadne run`` command line that runs this mission again on its own
    (``mission``: the campaign's ``explore_time_s`` and ``config`` from campaign.json)."""
    import shlex

    from mission.campaign import CampaignSettings, MissionSpec, mission_command

    m = mission or {}
    settings = CampaignSettings(
        explore_time_s=m.get("explore_time_s"),
        config=Path(m["config"]) if m.get("config") else None,
    )
    spec = MissionSpec(str(row["tree"]), str(row["world"]), int(row["seed"]), row["fault"])
    args = [a for a in mission_command(spec, settings, None)[3:] if a != "--json"]
    return shlex.join(["ariadne", *args])


def reason_category(reason: str) -> str:
    """A reason without its numbers and details, to count alike failures together:
    ``PlanPathHome: no path home: goal (0.000, 0.000) is unreachable ...`` ->
    ``PlanPathHome: no path home``; ``believed home but truly 4.82 m from the start
    (> 1.00 m)`` -> ``believed home but truly … m from the start (> … m)``."""
    head = ": ".join(reason.split(": ")[:2]).split("; ")[0]
    return re.sub(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?", "…", head).strip()


def failure_category(row: dict[str, Any]) -> str:
    """What kind of failure a mission had, for counting: ``timed out``, ``crashed (exit
    code N)`` or its reason's `reason_category`."""
    status = row.get("status")
    if status == "timeout":
        return "timed out"
    if status == "crashed":
        return f"crashed (exit code {row.get('exit_code', '?')})"
    return reason_category(str(row.get("reason") or "no reason recorded"))


def timeline(events: Sequence[dict[str, Any]], limit: int = 40) -> list[tuple[float, str]]:
    """The noteworthy events of a mission as ``(t, words)``: decisions, faults, checks,
    collisions, failures of leaves, the end; at most ``limit`` (the last ones kept)."""
    out: list[tuple[float, str]] = []
    for e in events:
        kind = e.get("event")
        if kind in _QUIET_EVENTS and not (kind == "status" and e.get("status") == "FAILURE"):
            continue
        try:
            t = float(e.get("t", math.nan))
        except (TypeError, ValueError):
            t = math.nan
        out.append((t, describe_event(e)))
    return out[-limit:]


# --- recordings -------------------------------------------------------------------------


def find_recording(row: dict[str, Any], campaign_dir: Path) -> Path | None:
    """The recording folder of a result row: ``DIR/missions/<key>`` (wherever the campaign
    folder has moved since), else the path the row names (absolute, or relative to the
    working directory or to the campaign folder's parent)."""
    candidates = [campaign_dir / "missions" / str(row.get("key", ""))]
    named = str(row.get("recording") or "")
    if named:
        p = Path(named)
        candidates += [p] if p.is_absolute() else [p, campaign_dir.parent / p]
    for c in candidates:
        if c.is_dir():
            return c
    return None


def load_trace(row: dict[str, Any], recording: Path | None) -> MissionTrace:
    """Trajectories, collisions and events of one mission, moved into its world's frame
    (the recording is in the start frame); what is missing is listed in ``problems``."""
    from mission.recording import read_events
    from perception.errors import DataError
    from perception.grid import read_map_server
    from perception.trajectory_io import read_tum

    trace = MissionTrace(recording)
    start = None
    try:
        from mission.hardware.sim.world import load_world

        world = load_world(row["world"], int(row.get("seed") or 0))
        trace.grid, start = world.grid, world.start
        trace.start_xy = (float(start.x), float(start.y))
    except Exception as exc:  # a real robot's world, a moved map file
        trace.problems.append(f"no ground-truth world: {exc}")
        trace.frame = "start frame"
        if recording is not None and (recording / "map.yaml").is_file():
            try:
                trace.grid = read_map_server(recording / "map.yaml")[0]
                trace.problems[-1] += " (drawn over its SLAM map)"
            except DataError as map_exc:
                trace.problems.append(f"SLAM map unreadable: {map_exc}")
    to_world = (lambda xy: start.transform_points(xy)) if start is not None else (lambda xy: xy)
    if recording is None:
        trace.problems.append("no recording")
        return trace
    gt_t = gt_xy = None
    for stem, label, _ in TRAJECTORIES:
        f = recording / f"{stem}.tum"
        if not f.is_file():
            continue
        try:
            traj = read_tum(f)
        except DataError as exc:  # a mission killed before its first pose
            trace.problems.append(str(exc))
            continue
        xy = to_world(traj.poses[:, :2])
        trace.trajectories[label] = xy
        if stem == "ground_truth":
            gt_t, gt_xy = traj.stamps_s - traj.stamps_s[0], xy
    if not trace.trajectories:
        trace.problems.append("no trajectory recorded")
    trace.events = list(read_events(recording))
    hits = [e for e in trace.events if e.get("event") == "collision" and "x" in e and "y" in e]
    if hits:
        trace.collisions = to_world(np.array([[e["x"], e["y"]] for e in hits], dtype=float))

    def where(t: float) -> tuple[float, float] | None:
        if gt_t is None or gt_xy is None or not len(gt_t) or not math.isfinite(t):
            return None
        i = int(np.clip(np.searchsorted(gt_t, t), 0, len(gt_t) - 1))
        return (float(gt_xy[i, 0]), float(gt_xy[i, 1]))

    for e in trace.events:
        kind = e.get("event")
        mark: str | None = None
        if kind == "fault_injected":
            mark = f"fault: {e.get('kind')}"
        elif kind == "homing_decision" and "homing started" not in " ".join(trace.marks):
            mark = f"homing started ({e.get('mode')})"
        if mark is not None and mark not in trace.marks:
            p = where(float(e.get("t", math.nan)))
            if p is not None:
                trace.marks[mark] = p
    return trace


# --- figures ----------------------------------------------------------------------------


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, png: Path, salt: str, dpi: int = 110, svg_title: bool = True) -> Figure:
    """Save ``fig`` as ``png`` and return it with its inline SVG; closes the figure.

    :param svg_title: keep the axes titles in the SVG (a page that has the title in its
        own heading drops it).
    """
    import matplotlib

    png.parent.mkdir(parents=True, exist_ok=True)
    # Every builder lays its figure out (constrained layout, legends outside the axes):
    # no bbox_inches="tight", which would draw each figure once more.
    fig.savefig(png, dpi=dpi)
    if not svg_title:
        for ax in fig.axes:
            ax.set_title("")
    buf = io.StringIO()
    # Text as text (small, selectable), ids salted per figure (unique within the page).
    with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": salt}):
        fig.savefig(buf, format="svg", metadata={"Date": None})
    _plt().close(fig)
    return Figure(png.stem, png, inline_svg(buf.getvalue()))


def inline_svg(svg: str) -> str:
    """matplotlib's SVG document as an element to inline into HTML5: without the XML
    prolog, doctype, RDF metadata and namespace declarations (HTML's parser knows the SVG
    and xlink namespaces), so that the page holds no URL at all."""
    svg = re.sub(r"<\?xml[^>]*\?>\s*", "", svg)
    svg = re.sub(r"<!DOCTYPE[^>]*>\s*", "", svg)
    svg = re.sub(r"<metadata>.*?</metadata>\s*", "", svg, flags=re.S)
    svg = re.sub(r'\s+xmlns(:\w+)?="[^"]*"', "", svg)
    svg = re.sub(r'\s+version="1\.1"', "", svg)
    return svg.strip()


def success_figure(rows: Sequence[dict[str, Any]]) -> Any | None:
    """Home rate per tree for every (world, fault), bars with 95 % Wilson intervals."""
    plt = _plt()
    trees = list(dict.fromkeys(r["tree"] for r in rows))
    labels = names_of(rows)
    cells = list(dict.fromkeys((r["world"], r.get("fault", "none")) for r in rows))
    if not trees or not cells:
        return None
    fig, ax = plt.subplots(
        figsize=(max(6.5, 1.0 + 0.6 * len(cells) * len(trees)), 4.2), layout="constrained"
    )
    width = 0.8 / len(trees)
    x = np.arange(len(cells), dtype=float)
    for i, tree in enumerate(trees):
        rates, lo_err, hi_err, texts = [], [], [], []
        for world, fault in cells:
            sel = [
                r
                for r in rows
                if r["tree"] == tree and r["world"] == world and r.get("fault", "none") == fault
            ]
            k, n = sum(r.get("outcome") == "home" for r in sel), len(sel)
            p = k / n if n else math.nan
            lo, hi = wilson_interval(k, n)
            rates.append(p)
            # clipped: at k = 0 or k = n the bound equals p up to rounding
            lo_err.append(max(0.0, p - lo) if n else 0.0)
            hi_err.append(max(0.0, hi - p) if n else 0.0)
            texts.append(f"{k}/{n}" if n else "")
        pos = x + (i - (len(trees) - 1) / 2) * width
        ax.bar(pos, rates, width * 0.92, label=labels[tree], color=f"C{i}")
        ax.errorbar(
            pos, rates, yerr=[lo_err, hi_err], fmt="none", ecolor="black", elinewidth=1, capsize=3
        )
        for px, p, text in zip(pos, rates, texts, strict=True):
            inside = math.isfinite(p) and p >= 0.12  # else on the axis, dark on white
            colour = "white" if inside else "black"
            ax.text(px, 0.02, text, ha="center", va="bottom", fontsize=7, color=colour)
    ax.set_xticks(x, [f"{labels[w]}\n{f}" for w, f in cells], fontsize=8)
    ax.set_ylim(0, 1.08)
    ax.set_ylabel("home rate (bars: 95 % Wilson interval)")
    fig.legend(title="tree", fontsize=8, loc="outside right upper")
    ax.set_title("Missions that came home, by world and fault")
    ax.grid(axis="y", alpha=0.3)
    return fig


def deviation_figure(rows: Sequence[dict[str, Any]]) -> Any | None:
    """Rewind mean deviation (cm) per rewinding mission: a box per tree and every mission
    as a dot (a box alone hides how few missions rewound)."""
    plt = _plt()
    trees = list(dict.fromkeys(r["tree"] for r in rows))
    devs = {t: rewind_deviations(r for r in rows if r["tree"] == t) for t in trees}
    devs = {t: v for t, v in devs.items() if v}
    if not devs:
        return None
    fig, ax = plt.subplots(figsize=(max(5.0, 1.4 * len(devs) + 2.0), 4.0), layout="constrained")
    values = [100.0 * np.asarray(v) for v in devs.values()]
    ax.boxplot(values, showfliers=False, widths=0.5)
    rng = np.random.default_rng(0)  # jitter only, fixed: the same report every time
    for i, (tree, v) in enumerate(zip(devs, values, strict=True), start=1):
        colour = f"C{trees.index(tree)}"  # the tree's colour in the home-rate figure
        ax.plot(i + rng.uniform(-0.12, 0.12, len(v)), v, "o", ms=4, alpha=0.8, color=colour)
    names = names_of(rows)
    ax.set_xticks(range(1, len(devs) + 1), [f"{names[t]}\n(n={len(v)})" for t, v in devs.items()])
    ax.set_ylabel("mean deviation from the forward path [cm]")
    ax.set_ylim(bottom=0)
    ax.set_title("Rewind deviation (ground truth)")
    ax.grid(axis="y", alpha=0.3)
    return fig


def mission_figure(trace: MissionTrace, title: str) -> Any:
    """One mission over its world: trajectories, start, end, collisions, fault, homing; the
    legend below the map, never over it."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.0, 6.4), layout="constrained")
    pts = [xy for xy in trace.trajectories.values() if len(xy)]
    pts.append(np.array([trace.start_xy]))
    allxy = np.vstack(pts)
    # The mission's surroundings: its bounding box, 2 m around, at least 8 m across.
    centre = 0.5 * (allxy.min(axis=0) + allxy.max(axis=0))
    half = np.maximum(0.5 * (allxy.max(axis=0) - allxy.min(axis=0)) + 2.0, 4.0)
    lo, hi = centre - half, centre + half
    if trace.grid is not None:
        g = trace.grid
        # never past the world's edge (white there would read as free space)
        world_lo = np.asarray(g.origin_xy, dtype=float)
        world_hi = world_lo + np.array([g.width_m, g.height_m])
        lo, hi = np.maximum(lo, world_lo), np.minimum(hi, world_hi)
        # walls dark, unknown (a SLAM map's) light grey, free white
        occ = np.where(g.occupied(), 1.0, np.where(g.unknown(), 0.25, 0.0))
        # Only the part of the world around the mission (smaller page, readable paths).
        c0, r0 = np.floor((lo - np.asarray(g.origin_xy)) / g.resolution_m).astype(int)
        c1, r1 = np.ceil((hi - np.asarray(g.origin_xy)) / g.resolution_m).astype(int)
        c0, c1 = np.clip([c0, c1], 0, occ.shape[1])
        r0, r1 = np.clip([r0, r1], 0, occ.shape[0])
        if c1 > c0 and r1 > r0:
            x0 = g.origin_xy[0] + c0 * g.resolution_m
            y0 = g.origin_xy[1] + r0 * g.resolution_m
            extent = (x0, x0 + (c1 - c0) * g.resolution_m, y0, y0 + (r1 - r0) * g.resolution_m)
            ax.imshow(
                occ[r0:r1, c0:c1],
                origin="lower",
                extent=extent,
                cmap="Greys",
                vmin=0,
                vmax=1.6,
                interpolation="nearest",
            )
    for _, label, colour in TRAJECTORIES:
        xy = trace.trajectories.get(label)
        if xy is not None and len(xy):
            ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.1, label=label)
    ax.plot(*trace.start_xy, "o", ms=9, mfc="none", mec="tab:green", mew=2, label="start (home)")
    gt = trace.trajectories.get("ground truth")
    if gt is not None and len(gt):
        ax.plot(gt[-1, 0], gt[-1, 1], "X", ms=10, color="tab:red", label="end (ground truth)")
    est = trace.trajectories.get("SLAM estimate")
    if est is not None and len(est):
        ax.plot(est[-1, 0], est[-1, 1], "x", ms=8, mew=2, color="tab:blue", label="end (SLAM)")
    if len(trace.collisions):
        ax.plot(
            trace.collisions[:, 0],
            trace.collisions[:, 1],
            "*",
            ms=13,
            color="tab:orange",
            mec="black",
            mew=0.5,
            label=f"collision ({len(trace.collisions)})",
        )
    for (label, (mx, my)), marker in zip(trace.marks.items(), "Dv^s", strict=False):
        ax.plot(mx, my, marker, ms=8, color="tab:purple", mec="black", mew=0.5, label=label)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel(f"x [m] ({trace.frame})")
    ax.set_ylabel("y [m]")
    if trace.problems and not pts[:-1]:
        ax.text(0.5, 0.5, "; ".join(trace.problems), transform=ax.transAxes, ha="center")
    fig.legend(fontsize=8, loc="outside lower center", ncol=3, frameon=False)
    ax.set_title(title, fontsize=9)
    return fig


# --- the report -------------------------------------------------------------------------


@dataclass(slots=True)
class FailureCard:
    """Everything the page shows about one mission that did not come home."""

    row: dict[str, Any]
    title: str
    headline: str
    reason: str
    recording: Path | None
    figure: Figure | None
    trace: MissionTrace


def names_of(rows: Sequence[dict[str, Any]]) -> dict[str, str]:
    """`display_names` of the trees and worlds of a campaign."""
    return {
        **display_names(str(r.get("tree", "")) for r in rows),
        **display_names(str(r.get("world", "")) for r in rows),
    }


def ordered(
    rows: Sequence[dict[str, Any]], order: dict[str, Sequence[str]] | None = None
) -> list[dict[str, Any]]:
    """Rows in reading order, whatever order they finished in: by tree, world and fault in
    the order the campaign was given them (``order``: lists under ``trees``, ``worlds``,
    ``faults``, as `campaign.json` records them), else by name with no fault first; then
    by seed."""
    order = order or {}

    def rank(field_name: str, plural: str) -> dict[Any, tuple[int, str]]:
        given = [str(v) for v in order.get(plural) or []]
        values = {str(r.get(field_name, "")) for r in rows}
        first = "none" if field_name == "fault" else None
        return {v: (given.index(v) if v in given else len(given) + (v != first), v) for v in values}

    trees, worlds, faults = rank("tree", "trees"), rank("world", "worlds"), rank("fault", "faults")
    return sorted(
        rows,
        key=lambda r: (
            trees[str(r.get("tree", ""))],
            worlds[str(r.get("world", ""))],
            faults[str(r.get("fault", ""))],
            r.get("seed") if isinstance(r.get("seed"), int) else 0,
        ),
    )


def _safe_name(key: str) -> str:
    return "".join(c if c.isalnum() or c in "-_.@" else "_" for c in key)


def write_report(rows: Sequence[dict[str, Any]], out_dir: Path, html: bool = True) -> list[Path]:
    """Write the PNGs and (``html``) ``report.html`` into ``out_dir``; return their paths.

    A mission whose recording or world is missing still gets its card (with what could be
    read); no single mission can lose the rest of the report.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    settings = _settings(out_dir)
    rows = ordered(rows, settings.get("order"))
    figures: dict[str, Figure] = {}
    fig = success_figure(rows)
    if fig is not None:
        figures["success"] = save_figure(fig, out_dir / "success_by_world_fault.png", "success")
    fig = deviation_figure(rows)
    if fig is not None:
        figures["deviation"] = save_figure(fig, out_dir / "rewind_deviation.png", "deviation")
    labels = names_of(rows)
    cards: list[FailureCard] = []
    for r in rows:
        if r.get("outcome") == "home":
            continue
        rec = find_recording(r, out_dir)
        headline, reason = outcome_headline(r), failure_reason(r)
        title = f"{mission_title(r, labels)}\n{headline}: {reason}"
        try:
            trace = load_trace(r, rec)
        except Exception as exc:  # an unreadable recording: the card says so
            log.warning("%s: cannot read the recording: %s", r.get("key"), exc)
            trace = MissionTrace(rec, problems=[f"recording unreadable: {exc}"])
        figure = None
        try:
            name = _safe_name(str(r["key"]))
            figure = save_figure(
                mission_figure(trace, _wrap(title, 80)),
                out_dir / "failed" / f"{name}.png",
                name,
                dpi=100,
                svg_title=False,
            )
        except Exception as exc:
            log.warning("no trajectory plot for %s: %s", r.get("key"), exc)
            trace.problems.append(f"no plot: {exc}")
        cards.append(FailureCard(r, mission_title(r, labels), headline, reason, rec, figure, trace))
    written = [f.png for f in figures.values()] + [c.figure.png for c in cards if c.figure]
    if html:
        from mission.campaign_html import render_report

        page = render_report(rows, summarize(rows), figures, cards, out_dir, settings)
        path = out_dir / REPORT_NAME
        path.write_text(page, encoding="utf-8")
        written.append(path)
    return written


def _settings(out_dir: Path) -> dict[str, Any]:
    """The campaign's own record of how it was started (``campaign.json``: ``command``,
    ``order``), if any."""
    try:
        data = json.loads((out_dir / "campaign.json").read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def _wrap(text: str, width: int) -> str:
    import textwrap

    return "\n".join(
        textwrap.fill(line, width, subsequent_indent="  ") for line in text.splitlines()
    )

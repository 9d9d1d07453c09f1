#!/usr/bin/env python
"""Issue 15's sweeps: tight passages, summarised from `ariadne campaign` results.

The missions run through ``ariadne campaign`` (one process each, resumable; start it with
nohup, it takes hours). This script prints the commands, and turns results into the
tables and the width plot of the README:

    # acceptance: 20 seeds x 4 worlds x 3 trees, no fault; default tree with a fault
    .venv/bin/ariadne campaign --trees default,map_only,rewind_only \\
        --worlds tunnels,catacomb,cave,office --seeds 1-20 --explore-time 240 --out runs/t15
    .venv/bin/ariadne campaign --trees default --worlds tunnels,catacomb,cave,office \\
        --seeds 1-20 --faults false-loop-closure@150:1.0 --explore-time 240 --out runs/t15
    # widths (1.0 m is `tunnels`: its default tree missions are reused)
    .venv/bin/ariadne campaign --trees default --seeds 1-10 --explore-time 240 --out runs/t15 \\
        --worlds tunnels:width=1.2,tunnels:width=1.1,tunnels,tunnels:width=0.9

    .venv/bin/python scripts/tight_sweep.py runs/t15/results.jsonl --plot docs/tight_widths.png

Home means ``outcome == home``: within ``executive.home_tolerance_m`` of the start by
ground truth. Arrival: the missions whose arrival check (after a map return) confirmed
the start, measured an offset (and finished by rewind or failed), or could not verify. Each table row also gives collisions, how exploration ended (Explore's own
``complete`` / ``stuck``, else the budget) and the distance driven, so that "home" after
exploring nothing cannot pass for success.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.campaign import fault_detected, load_results


def _width(world: str) -> float | None:
    if not world.startswith("tunnels"):
        return None
    for opt in world.split(":")[1:]:
        key, _, value = opt.partition("=")
        if key == "width":
            return float(value)
    return 1.0


def _cell(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    home = sum(r.get("outcome") == "home" for r in rows)
    dev = [
        float(r["rewind"]["mean_deviation_m"])
        for r in rows
        if isinstance(r.get("rewind"), dict) and r["rewind"].get("mean_deviation_m") is not None
    ]
    faulty = [r for r in rows if r.get("fault", "none") != "none"]
    clean = [r for r in rows if r.get("fault", "none") == "none"]
    return {
        "n": n,
        "home": home,
        "collisions": sum(int(r.get("collisions") or 0) for r in rows),
        "with_collision": sum(int(r.get("collisions") or 0) > 0 for r in rows),
        "map": sum(r.get("homing_mode") == "map" for r in rows),
        "rewind": sum(r.get("homing_mode") == "rewind" for r in rows),
        "stuck": sum(r.get("exploration_outcome") == "stuck" for r in rows),
        "complete": sum(r.get("exploration_outcome") == "complete" for r in rows),
        "driven_m": statistics.median([float(r.get("distance_travelled_m") or 0) for r in rows])
        if rows
        else 0.0,
        "detected": sum(fault_detected(r) for r in faulty),
        "faulty": len(faulty),
        "false_alarms": sum(bool(r.get("false_alarm")) for r in clean),
        "clean": len(clean),
        "dev_median_m": statistics.median(dev) if dev else None,
        "arrival": {
            v: sum(any(c.get("verdict") == v for c in (r.get("arrival") or [])) for r in rows)
            for v in ("confirmed", "offset", "unverified")
        },
        "failures": [r["key"] for r in rows if r.get("outcome") != "home"],
    }


def table(rows: list[dict[str, Any]], by: str) -> str:
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        if by == "width":
            w = _width(str(r["world"]))
            if w is None or r.get("fault", "none") != "none":
                continue
            groups[(r["tree"], w)].append(r)
        else:
            groups[(r["tree"], r.get("fault", "none"))].append(r)
    head = (
        "| tree | "
        + ("width m" if by == "width" else "fault")
        + (
            " | home | collisions (missions) | homing map/rewind | exploration complete/stuck"
            " | driven m (median) | fault detected | false alarms | rewind deviation median"
            " | arrival confirmed/offset/unverified |"
        )
    )
    lines = [
        head,
        "|" + "---|" * (head.count("|") - 1),
    ]
    for key in sorted(groups, key=lambda k: (k[0], -k[1] if by == "width" else str(k[1]))):
        c = _cell(groups[key])
        dev = f"{100 * c['dev_median_m']:.1f} cm" if c["dev_median_m"] is not None else "-"
        det = f"{c['detected']}/{c['faulty']}" if c["faulty"] else "-"
        fa = f"{c['false_alarms']}/{c['clean']}" if c["clean"] else "-"
        label = f"{key[1]:.1f}" if by == "width" else str(key[1])
        lines.append(
            f"| {key[0]} | {label} | {c['home']}/{c['n']} | {c['collisions']} ({c['with_collision']})"
            f" | {c['map']}/{c['rewind']} | {c['complete']}/{c['stuck']} | {c['driven_m']:.0f}"
            f" | {det} | {fa} | {dev}"
            f" | {c['arrival']['confirmed']}/{c['arrival']['offset']}/{c['arrival']['unverified']} |"
        )
    return "\n".join(lines)


def by_world(rows: list[dict[str, Any]]) -> str:
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        w = _width(str(r["world"]))
        if w is not None and w != 1.0:
            continue  # the width sweep's other widths
        groups[(r["tree"], str(r["world"]), r.get("fault", "none"))].append(r)
    lines = ["| tree | world | fault | home | collisions | failures |", "|---|---|---|---|---|---|"]
    for key in sorted(groups):
        c = _cell(groups[key])
        lines.append(
            f"| {key[0]} | {key[1]} | {key[2]} | {c['home']}/{c['n']} | {c['collisions']}"
            f" | {', '.join(c['failures']) or '-'} |"
        )
    return "\n".join(lines)


def plot(rows: list[dict[str, Any]], out: Path, tree: str = "default") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[float, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        w = _width(str(r["world"]))
        if w is not None and r["tree"] == tree and r.get("fault", "none") == "none":
            groups[w].append(r)
    widths = sorted(groups)
    if not widths:
        raise SystemExit(f"no tunnels missions of tree {tree!r} in the results")
    cells = [_cell(groups[w]) for w in widths]
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    rate = [100.0 * c["home"] / c["n"] for c in cells]
    ax.plot(widths, rate, "o-", color="tab:blue", label="home (%)")
    for w, c, y in zip(widths, cells, rate, strict=True):
        ax.annotate(
            f"{c['home']}/{c['n']}",
            (w, y),
            textcoords="offset points",
            xytext=(0, 6),
            ha="center",
            fontsize=8,
        )
    ax.set_xlabel("gallery width [m] (robot 0.6 m wide)")
    ax.set_ylabel("home [%]")
    ax.set_ylim(0, 110)
    ax.invert_xaxis()
    ax2 = ax.twinx()
    ax2.bar(
        widths,
        [c["collisions"] for c in cells],
        width=0.03,
        color="tab:red",
        alpha=0.6,
        label="collisions",
    )
    ax2.set_ylabel("collisions (all missions)")
    ax2.set_ylim(0, max(5, max(c["collisions"] for c in cells) + 1))
    ax.set_title(f"tunnels, {tree} tree, {cells[0]['n']} seeds per width")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="lower left", fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)


def footprint_survey(results: list[Path], clearance_m: float = 0.15) -> str:
    """How close the final map's obstacles come to the robot's own keyframes, per mission:
    the evidence behind ``consistency.footprint_fraction`` (`perception.consistency.footprint`).

    Reads each mission's ``map.yaml`` and ``graph.g2o`` (final SLAM poses) next to the
    results file (``missions/<key>/``); a mission without them is left out.
    """
    import numpy as np

    from perception.consistency import footprint_test
    from perception.g2o_io import read_g2o
    from perception.grid import read_map_server

    reach = 0.45  # distances are reported up to here (the test's search window)
    clean: list[tuple[float, str]] = []
    faulty: list[tuple[float, int, str]] = []
    seen: set[str] = set()
    for path in results:
        for r in load_results(path):
            d = path.parent / "missions" / r["key"]
            if r["key"] in seen or not (d / "graph.g2o").is_file():
                continue
            seen.add(r["key"])
            grid, _ = read_map_server(d / "map.yaml")
            poses = read_g2o(d / "graph.g2o").vertices
            xy = np.array([[p.x, p.y] for p in poses.values()])
            res = footprint_test(grid, xy, list(poses), reach)
            nearest = min(res.distances_m, default=reach)
            if r.get("fault", "none") == "none":
                clean.append((nearest, r["key"]))
            else:
                close = sum(x < clearance_m for x in res.distances_m)
                faulty.append((nearest, close, r["key"]))
    lines = []
    if clean:
        m, key = min(clean)
        lines.append(
            f"without a fault: {len(clean)} missions, the nearest obstacle cell to a keyframe"
            f" pose {m:.3f} m ({key})"
        )
    if faulty:
        hit = sum(c > 0 for _, c, _ in faulty)
        lines.append(
            f"with a fault: {len(faulty)} missions, {hit} with an obstacle cell within"
            f" {clearance_m:g} m of a keyframe pose"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("results", type=Path, nargs="+", help="campaign results.jsonl files")
    ap.add_argument("--plot", type=Path, help="write the width plot here (PNG)")
    ap.add_argument(
        "--footprint",
        action="store_true",
        help="also survey the final maps against the keyframe poses (the footprint test's"
        " evidence; reads every mission's map.yaml and graph.g2o)",
    )
    args = ap.parse_args()
    rows: list[dict[str, Any]] = []
    seen: set[str] = set()
    for path in args.results:
        for r in load_results(path):
            if r["key"] not in seen:
                seen.add(r["key"])
                rows.append(r)
    acceptance = [r for r in rows if _width(str(r["world"])) in (None, 1.0)]
    print("## by tree and fault (tunnels 1.0 m, catacomb, cave, office)\n")
    print(table(acceptance, "fault"))
    print("\n## by tree, world and fault\n")
    print(by_world(rows))
    print("\n## tunnels by width (no fault)\n")
    print(table(rows, "width"))
    if args.plot is not None:
        plot(rows, args.plot)
        print(f"\nplot: {args.plot}")
    if args.footprint:
        print("\n## final maps against the keyframe poses\n")
        print(footprint_survey(args.results))


if __name__ == "__main__":
    main()

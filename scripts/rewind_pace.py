"""Fit the rewind's pace (``rewind.pace_s_per_m``, ``rewind.pace_s_per_rad``) to recordings.

The turn-back rule (`behaviors.conditions.TurnBackDue`) ends the exploration while a rewind
home still fits the mission's time limit; it estimates the rewind as
``distance x pace_s_per_m + rotation x pace_s_per_rad`` summed between the rewind's waypoints
(`planning.rewind.estimate_rewind`). A robot other than the simulated one rewinds at its own
pace: run a few rewinds (the ``rewind_only`` tree, or missions that rewound), then

    .venv/bin/python scripts/rewind_pace.py runs/*/ [--json]

Each recording's first rewind is read from its ``events.jsonl`` (``rewind_started``: the
waypoints; ``rewind_step``: the time each was reached) up to its last reached waypoint; the
two paces are fitted to the per-rewind totals by non-negative least squares of the relative
error (what the rule's multiplicative margin has to cover). Put the fitted
values in the configuration's ``rewind`` section. Prints each rewind's estimate / actual.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import nnls


def rewind_totals(events_path: Path) -> tuple[float, float, float, int] | None:
    """``(duration_s, distance_m, rotation_rad, waypoints_reached)`` of the recording's first
    rewind, summed between the waypoints it reached; None without one."""
    waypoints = None
    t0 = t_last = 0.0
    reached: list[int] = []
    with events_path.open() as f:
        for line in f:
            try:
                e = json.loads(line)
            except json.JSONDecodeError:
                continue  # a recording cut short mid-line: its last line
            kind = e.get("event")
            if kind == "rewind_started":
                if waypoints is not None:
                    break  # a second rewind (re-entered): its own pace, not added
                waypoints = np.asarray(e["waypoints"], dtype=float).reshape(-1, 3)
                t0 = float(e["t"])
            elif kind == "rewind_step" and waypoints is not None:
                w = int(e["waypoint"])
                if 0 <= w < len(waypoints) and (not reached or w > reached[-1]):
                    reached.append(w)
                    t_last = float(e["t"])
    if waypoints is None or len(reached) < 2:
        return None
    wp = waypoints[: reached[-1] + 1]
    d = np.diff(wp, axis=0)
    distance = float(np.hypot(d[:, 0], d[:, 1]).sum())
    rotation = float(np.abs(np.angle(np.exp(1j * d[:, 2]))).sum())
    return t_last - t0, distance, rotation, len(reached)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recordings", nargs="+", type=Path, help="recording folders (or campaigns)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    rows = []
    for root in args.recordings:
        paths = [root / "events.jsonl"] if (root / "events.jsonl").exists() else []
        paths += sorted(root.glob("missions/*/events.jsonl"))  # a campaign folder
        if not paths:
            print(f"{root}: no events.jsonl (not a recording or campaign)", file=sys.stderr)
            return 2
        for p in paths:
            totals = rewind_totals(p)
            if totals is not None:
                rows.append((str(p.parent), *totals))
    if len(rows) < 2:
        print(f"need at least 2 recorded rewinds, found {len(rows)}", file=sys.stderr)
        return 2
    T = np.array([r[1] for r in rows])
    A = np.array([[r[2], r[3]] for r in rows])
    w = 1.0 / np.maximum(T, 1e-9)  # relative error: a 10 s miss on a 50 s rewind counts
    (s_per_m, s_per_rad), _ = nnls(A * w[:, None], T * w)
    ratio = (A @ np.array([s_per_m, s_per_rad])) / np.maximum(T, 1e-9)
    out = {
        "pace_s_per_m": round(float(s_per_m), 3),
        "pace_s_per_rad": round(float(s_per_rad), 3),
        "rewinds": [
            {
                "recording": r[0],
                "duration_s": round(r[1], 1),
                "distance_m": round(r[2], 2),
                "rotation_rad": round(r[3], 2),
                "waypoints": r[4],
                "estimate_over_actual": round(float(q), 3),
            }
            for r, q in zip(rows, ratio, strict=True)
        ],
        "estimate_over_actual_min": round(float(ratio.min()), 3),
        "estimate_over_actual_max": round(float(ratio.max()), 3),
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    for r in out["rewinds"]:
        print(
            f"{r['recording']}: {r['waypoints']} waypoints, {r['distance_m']:.1f} m,"
            f" {r['rotation_rad']:.1f} rad in {r['duration_s']:.1f} s"
            f" (estimate / actual {r['estimate_over_actual']:.3f})"
        )
    print(
        f"rewind:\n  pace_s_per_m: {out['pace_s_per_m']}\n  pace_s_per_rad: {out['pace_s_per_rad']}"
        f"\n# estimate / actual over {len(rows)} rewinds:"
        f" {out['estimate_over_actual_min']:.3f} .. {out['estimate_over_actual_max']:.3f}"
        f" (TurnBackDue's margin must cover the low end: 1 / {ratio.min():.3f} ="
        f" {1 / max(ratio.min(), 1e-9):.2f})"
    )
    return 0 if math.isfinite(s_per_m) else 1


if __name__ == "__main__":
    sys.exit(main())

"""Fit the rewind's pace (``rewind.pace_drive_factor``, ``rewind.pace_s_per_rad_in_place``).

The turn-back rule (`behaviors.conditions.TurnBackDue`) ends the exploration while a rewind
home still fits the mission's time limit; it estimates the rewind as the straight distance
between its waypoints at the top speed (times ``pace_drive_factor``) plus its turns on the
spot (times ``pace_s_per_rad_in_place``; `planning.rewind.estimate_rewind`). A robot other
than the simulated one rewinds at its own pace: run a few rewinds (the ``rewind_only``
tree, or missions that rewound), then

    .venv/bin/python scripts/rewind_pace.py runs/*/ [--json]

Each recording's first rewind is read from its ``events.jsonl`` (``rewind_started``: the
waypoints; ``rewind_step``: the time each was reached, a shortcut's skipping the waypoints of
the loop it cut) up to its last reached waypoint, its
top speed and ``rotation_only_m`` from its ``config.yaml``; the two paces are fitted to the
per-rewind totals by non-negative least squares of the relative error (what the rule's
multiplicative margin has to cover). Put them in the configuration's ``rewind`` section.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import nnls

from planning.config import ControllerConfig, RewindConfig, RobotLimits
from planning.rewind import rewind_pace_terms


def _settings(rec: Path) -> tuple[float, float]:
    """``(v_max_mps, rotation_only_m)`` of a recording (its config.yaml, else defaults)."""
    try:
        cfg = yaml.safe_load((rec / "config.yaml").read_text()) or {}
    except (OSError, yaml.YAMLError):
        cfg = {}
    ctrl = cfg.get("controller") or {}
    robot = cfg.get("robot") or {}
    rewind = cfg.get("rewind") or {}
    v = min(
        float(ctrl.get("max_linear_mps", ControllerConfig().max_linear_mps)),
        float(robot.get("max_linear_mps", RobotLimits().max_linear_mps)),
    )
    return v, float(rewind.get("rotation_only_m", RewindConfig().rotation_only_m))


def rewind_totals(rec: Path) -> dict[str, float] | None:
    """The recording's first rewind, up to its last reached waypoint: duration (s), the
    distance at top speed (s), turns on the spot (rad), waypoints; None without one."""
    waypoints = None
    t0 = t_last = 0.0
    reached: list[int] = []
    with (rec / "events.jsonl").open() as f:
        for line in f:
            try:
                e = json.loads(line)
            except json.JSONDecodeError:
                continue  # a recording cut short mid-line: its last line
            kind = e.get("event")
            if kind == "rewind_started":
                if waypoints is not None:
                    break  # a second rewind (re-entered) is not added to the first
                waypoints = np.asarray(e["waypoints"], dtype=float).reshape(-1, 3)
                t0 = float(e["t"])
            elif kind == "rewind_step" and waypoints is not None:
                w = int(e["waypoint"])
                if 0 <= w < len(waypoints) and (not reached or w > reached[-1]):
                    reached.append(w)
                    t_last = float(e["t"])
    if waypoints is None or len(reached) < 2:
        return None
    v, rotation_only_m = _settings(rec)
    # the waypoints driven to: a shortcut (RewindConfig.shortcuts) skips a loop's
    distance, turn = rewind_pace_terms(waypoints[[0, *reached]], rotation_only_m)
    return {
        "duration_s": t_last - t0,
        "distance_m": distance,
        "drive_s": distance / v,
        "turn_in_place_rad": turn,
        "waypoints": float(len(reached)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recordings", nargs="+", type=Path, help="recording folders (or campaigns)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    rows: list[tuple[str, dict[str, float]]] = []
    for root in args.recordings:
        recs = [root] if (root / "events.jsonl").exists() else []
        recs += sorted(p.parent for p in root.glob("missions/*/events.jsonl"))  # a campaign
        if not recs:
            print(f"{root}: no events.jsonl (not a recording or campaign)", file=sys.stderr)
            return 2
        for rec in recs:
            totals = rewind_totals(rec)
            if totals is not None:
                rows.append((str(rec), totals))
    if len(rows) < 2:
        print(f"need at least 2 recorded rewinds, found {len(rows)}", file=sys.stderr)
        return 2
    T = np.array([r["duration_s"] for _, r in rows])
    A = np.array([[r["drive_s"], r["turn_in_place_rad"]] for _, r in rows])
    w = 1.0 / np.maximum(T, 1e-9)  # relative error: a 10 s miss on a 50 s rewind counts
    (factor, s_per_rad), _ = nnls(A * w[:, None], T * w)
    ratio = (A @ np.array([factor, s_per_rad])) / np.maximum(T, 1e-9)
    out = {
        "pace_drive_factor": round(float(factor), 3),
        "pace_s_per_rad_in_place": round(float(s_per_rad), 3),
        "estimate_over_actual_min": round(float(ratio.min()), 3),
        "estimate_over_actual_max": round(float(ratio.max()), 3),
        "rewinds": [
            {
                "recording": rec,
                **{k: round(v, 2) for k, v in r.items()},
                "estimate_over_actual": round(float(q), 3),
            }
            for (rec, r), q in zip(rows, ratio, strict=True)
        ],
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    for r in out["rewinds"]:
        print(
            f"{r['recording']}: {r['waypoints']:.0f} waypoints, {r['distance_m']:.1f} m,"
            f" {r['turn_in_place_rad']:.1f} rad on the spot in {r['duration_s']:.1f} s"
            f" (estimate / actual {r['estimate_over_actual']:.3f})"
        )
    print(
        f"rewind:\n  pace_drive_factor: {out['pace_drive_factor']}\n"
        f"  pace_s_per_rad_in_place: {out['pace_s_per_rad_in_place']}\n"
        f"# estimate / actual over {len(rows)} rewinds: {ratio.min():.3f} .. {ratio.max():.3f}"
        f" (TurnBackDue's margin must exceed 1 / {ratio.min():.3f} = {1 / ratio.min():.2f})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

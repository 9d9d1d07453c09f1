"""Issue 7 acceptance sweep: `ariadne calibrate` out of the box over many seeds.

Usage: .venv/bin/python scripts/calibration_sweep.py [--seeds 1-10] [--worlds office]
       [--methods endpoint,heading] [--config synchro.yaml] [--set KEY=VALUE ...]

Runs exactly what `ariadne calibrate --world W --seed N --method M --json` runs (the default
configuration with the synchro drive selected, no noise overrides unless --config), and
prints per run and in summary: the amplitude error |A_fit - A| / A (%), the phase error
|B_fit - B| as % of pi/2, the fitted standard errors, and the heading-drift reduction of the
independent 50 m drive. Acceptance (issue 7): A and B within 10 %, reduction >= 5x.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.calibration import calibrate_in_simulator
from mission.config import load_config


def _seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1-10")
    ap.add_argument("--worlds", default="office")
    ap.add_argument("--methods", default="endpoint,heading")
    ap.add_argument("--config", default=None, help="YAML configuration (default: defaults)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override, e.g. robot.synchro_curvature_amplitude_per_m=0.002",
    )
    args = ap.parse_args()
    overrides: dict = {}
    for item in args.set:
        key, _, value = item.partition("=")
        *path, leaf = key.split(".")
        node = overrides
        for k in path:
            node = node.setdefault(k, {})
        node[leaf] = yaml.safe_load(value)
    cfg = load_config(args.config, environ={}, overrides=overrides)
    print(f"synchro A = {cfg.robot.synchro_curvature_amplitude_per_m} 1/m, "
          f"B = {cfg.robot.synchro_curvature_phase_rad} rad, synchro noise (lin, ang, head, "
          f"scale) = {cfg.simulator.noise.drive_profile('synchro')}")  # fmt: skip
    rows = []
    print(f"{'world':9s} {'seed':>4s} {'method':8s} {'A err %':>8s} {'B err %':>8s} "
          f"{'sA/A %':>7s} {'sB %':>6s} {'drives':>6s} {'out':>4s} {'raw rad':>8s} "
          f"{'cal rad':>8s} {'reduct':>7s} {'cpu s':>6s}")  # fmt: skip
    for world in args.worlds.split(","):
        for method in args.methods.split(","):
            for seed in _seeds(args.seeds):
                t0 = time.process_time()
                r = calibrate_in_simulator(world, seed, method, cfg)
                cpu = time.process_time() - t0
                assert r.relative_errors is not None and r.drift is not None
                c = r.calibration
                e, d = r.relative_errors, r.drift
                sa = c.get("amplitude_stderr_per_m", float("nan")) / c["amplitude_per_m"]
                sb = c.get("phase_stderr_rad", float("nan")) / (np.pi / 2)
                rows.append((world, method, e["amplitude"], e["phase"], d["reduction"]))
                print(f"{world:9s} {seed:4d} {method:8s} {100 * e['amplitude']:8.2f} "
                      f"{100 * e['phase']:8.2f} {100 * sa:7.2f} {100 * sb:6.2f} "
                      f"{r.samples:6d} {len(c['outlier_indices']):4d} "
                      f"{d['raw_heading_error_rad']:+8.4f} {d['corrected_heading_error_rad']:+8.4f} "
                      f"{d['reduction']:7.1f} {cpu:6.1f}", flush=True)  # fmt: skip
    print()
    print("summary (max A err %, max B err %, min / median reduction, pass)")
    for world in args.worlds.split(","):
        for method in args.methods.split(","):
            sel = [r for r in rows if r[0] == world and r[1] == method]
            a = max(r[2] for r in sel)
            b = max(r[3] for r in sel)
            red = [r[4] for r in sel]
            ok = sum(r[2] < 0.1 and r[3] < 0.1 and r[4] >= 5.0 for r in sel)
            print(f"{world:9s} {method:8s} A {100 * a:5.2f} %  B {100 * b:5.2f} %  "
                  f"reduction min {min(red):6.1f}x median {float(np.median(red)):6.1f}x  "
                  f"{ok}/{len(sel)} pass")  # fmt: skip


if __name__ == "__main__":
    main()

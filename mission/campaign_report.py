"""Campaign plots: success by world and fault, rewind deviations, failed trajectories."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


def write_report(rows: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """Write PNGs into ``out_dir`` and return their paths.

    ``success_by_world_fault.png``: home rate per tree for every (world, fault);
    ``rewind_deviation.png``: distribution of the rewind's mean deviation per tree;
    ``failed/<key>.png``: ground truth and estimates of every failed mission over its world.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    trees = sorted({r["tree"] for r in rows})
    cells = sorted({(r["world"], r["fault"]) for r in rows})
    if trees and cells:
        fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(cells)), 4.0))
        width = 0.8 / len(trees)
        for i, tree in enumerate(trees):
            rates = []
            for world, fault in cells:
                sel = [
                    r
                    for r in rows
                    if r["tree"] == tree and r["world"] == world and r["fault"] == fault
                ]
                rates.append(
                    sum(r.get("outcome") == "home" for r in sel) / len(sel) if sel else np.nan
                )
            ax.bar(np.arange(len(cells)) + i * width, rates, width, label=tree)
        ax.set_xticks(np.arange(len(cells)) + 0.4 - width / 2)
        ax.set_xticklabels([f"{w}\n{f}" for w, f in cells], fontsize=8)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("home rate")
        ax.legend(fontsize=8)
        ax.set_title("Missions that came home, by world and fault")
        fig.tight_layout()
        p = out_dir / "success_by_world_fault.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)

    devs = {
        t: [
            r["rewind"]["mean_deviation_m"]
            for r in rows
            if r["tree"] == t
            and isinstance(r.get("rewind"), dict)
            and r["rewind"].get("mean_deviation_m") is not None
        ]
        for t in trees
    }
    devs = {t: v for t, v in devs.items() if v}
    if devs:
        fig, ax = plt.subplots(figsize=(6.0, 4.0))
        ax.boxplot(list(devs.values()), showmeans=True)
        ax.set_xticks(range(1, len(devs) + 1), list(devs))
        ax.set_ylabel("mean deviation from the forward path [m]")
        ax.set_title("Rewind deviation (ground truth)")
        fig.tight_layout()
        p = out_dir / "rewind_deviation.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)

    for r in rows:
        if r.get("outcome") == "home":
            continue
        try:
            written.append(plot_mission(r, out_dir / "failed" / f"{r['key']}.png"))
        except Exception as exc:  # a missing recording must not lose the rest of the report
            log.warning("no trajectory plot for %s: %s", r.get("key"), exc)
    return written


def plot_mission(row: dict[str, Any], out: Path) -> Path:
    """Trajectories of one mission (ground truth, SLAM, odometry) over its ground-truth world."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from perception.errors import DataError
    from perception.trajectory_io import read_tum

    rec = Path(row["recording"])
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    try:
        from mission.hardware.sim.world import load_world

        world = load_world(row["world"], int(row["seed"]))
        g = world.grid
        # Ground truth lives in the world frame; the recordings in the start frame.
        start = world.start
        extent = (
            g.origin_xy[0],
            g.origin_xy[0] + g.width_m,
            g.origin_xy[1],
            g.origin_xy[1] + g.height_m,
        )
        ax.imshow(g.occupied(), origin="lower", extent=extent, cmap="Greys", alpha=0.6)
    except Exception as exc:
        log.info("world map unavailable for %s: %s", row.get("key"), exc)
        start = None
    for name, colour in (("ground_truth", "k"), ("slam", "tab:blue"), ("odometry", "tab:grey")):
        f = rec / f"{name}.tum"
        if not f.is_file():
            continue
        try:
            xy = read_tum(f).poses[:, :2]
        except DataError as exc:  # a mission killed before its first pose
            log.info("skipping %s: %s", f, exc)
            continue
        if start is not None and len(xy):
            xy = start.transform_points(xy)
        ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.0, label=name.replace("_", " "))
    ax.set_aspect("equal")
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{row['key']}: {row.get('outcome')} ({row.get('status')})", fontsize=9)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out

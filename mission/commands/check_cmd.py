"""``ariadne check``: the statistical map consistency test on a dataset (homing paper III-A/B).

DATASET is a CARMEN log (raw ``.clf`` or corrected ``.log``, plain/.gz/.bz2), a g2o file
with ROBOTLASER1 scans, or an Ariadne recording directory. With ``--from``/``--to`` the test
is path-local: A* on the occupancy map built from the scans, then only the scans near that
path are tested (homing paper III-B).

Besides the pairwise test, the footprint test (`perception.consistency.footprint`, the
mission's second test) holds the map against the poses the robot stood at: on a mission
recording with the robot radius of its ``config.yaml`` and its ``map.yaml``, on any dataset
(a log, a ``map build`` or ``replay`` output) with ``--robot-radius``. The verdict is consistent only
when both pass, as in the mission.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import typer

from mission.commands.common import positive

#: Legend of the footprint test's violations in ``--plot``.
WALL_LABEL = "wall where the robot stood"
#: Occupancy resolution of the map the path is planned on.
PLAN_RESOLUTION_M = 0.1


@dataclass
class CheckReport:
    """What ``ariadne check`` computed: the dataset, the path (if any) and the result."""

    dataset: str
    kind: str
    odometry_source: str
    scans_in_dataset: int
    max_range_m: float
    result: Any  # perception.consistency.ConsistencyResult
    path_length_m: float | None = None
    skipped_lines: int = 0
    skip_reasons: dict[str, int] = field(default_factory=dict)
    nonfinite_ranges: int = 0
    #: what was tested and how: the dataset (`perception.logs.ScanDataset`) and the
    #: consistency settings (for ``--explain``)
    data: Any = None
    config: Any = None
    footprint: FootprintCheck | None = None

    @property
    def consistent(self) -> bool:
        """Both tests passed (the footprint test counts when it ran)."""
        body = self.footprint
        return bool(self.result.consistent) and (body is None or body.consistent)

    def to_dict(self) -> dict[str, Any]:
        out = self.result.summary()
        out["pairs_consistent"] = out["consistent"]
        out["consistent"] = self.consistent
        out["footprint"] = None if self.footprint is None else self.footprint.to_dict()
        out.update(
            dataset=self.dataset,
            kind=self.kind,
            odometry_source=self.odometry_source,
            scans_in_dataset=self.scans_in_dataset,
            max_range_m=self.max_range_m,
            path_length_m=self.path_length_m,
            skipped_lines=self.skipped_lines,
            skip_reasons=self.skip_reasons,
            nonfinite_ranges=self.nonfinite_ranges,
        )
        return out


@dataclass
class FootprintCheck:
    """The footprint test on a dataset (`perception.consistency.footprint`), or why it did
    not run.

    :param result: the test's result, ``None`` when it did not run (``reason`` says why).
    :param robot_radius_m: the robot's physical radius the clearance is a fraction of, m.
    :param clearance_m: ``consistency.footprint_fraction`` x the radius, m.
    :param grid_source: ``map.yaml`` (the recording's own map) or ``scans`` (built here).
    :param reason: why the test did not run ("" when it ran).
    """

    result: Any = None  # perception.consistency.FootprintResult
    robot_radius_m: float | None = None
    clearance_m: float = 0.0
    grid_source: str = ""
    reason: str = ""

    @property
    def consistent(self) -> bool:
        return self.result is None or bool(self.result.consistent)

    def to_dict(self) -> dict[str, Any]:
        r = self.result
        return {
            "ran": r is not None,
            "consistent": self.consistent,
            "reason": self.reason,
            "robot_radius_m": self.robot_radius_m,
            "clearance_m": self.clearance_m,
            "grid": self.grid_source,
            "keyframes_tested": None if r is None else r.tested,
            "violations": [] if r is None else list(r.violations),
            "distances_m": [] if r is None else [round(float(d), 4) for d in r.distances_m],
        }


def recording_robot_radius(directory: Path) -> float | None:
    """The robot radius, m, of a mission recording's ``config.yaml`` (``robot.radius_m``,
    read with `mission.config.load_config` as ``resume`` reads it); ``None`` when the
    directory has none, or is the output of ``map build`` or ``replay`` (``state.json``
    names its ``kind``): their configuration is the one the log was processed with, not a
    description of the robot that recorded it.

    :raises ConfigError: the file is not a valid configuration (one line, file and key).
    """
    import json

    from mission.config import load_config

    path = directory / "config.yaml"
    if not path.is_file():
        return None
    try:
        state = json.loads((directory / "state.json").read_text())
    except (OSError, ValueError):
        state = None  # a mission killed before its first state write is still a mission's
    if isinstance(state, dict) and "kind" in state:
        return None
    return float(load_config(path).robot.radius_m)


def run_footprint(
    data: Any, cfg: Any, robot_radius_m: float | None, mapping: Any, path_xy: Any = None
) -> FootprintCheck:
    """The footprint test on ``data`` (a `perception.logs.ScanDataset`).

    The map is the recording's ``map.yaml`` (what the robot planned on; map_server's
    trinary thresholds, so cells of 50-65 % occupancy that the mission counts do not) or,
    without one, the occupancy of the scans at their map poses (``mapping.grid_resolution_m``,
    ``mapping.grid_max_range_m``).
    On levels the map file is the projection at the robot's last level: only the keyframes
    within ``cfg.level_band_m`` of the last keyframe's height are held against it (a floor
    above is not a wall below). The poses are the scans' poses (a log's laser poses, a few
    centimetres from the base on most robots, well inside the clearance).
    """
    import numpy as np

    from perception.consistency import footprint_test
    from perception.geometry import Pose2
    from perception.grid import read_map_server
    from perception.occupancy import OccupancyGrid2D

    root = Path(data.path)
    if robot_radius_m is None and data.kind == "recording":
        robot_radius_m = recording_robot_radius(root)
    if robot_radius_m is None:
        return FootprintCheck(
            reason="no robot radius (a recording's config.yaml or --robot-radius)"
        )
    clearance = cfg.footprint_fraction * robot_radius_m
    if clearance <= 0.0:
        return FootprintCheck(
            robot_radius_m=robot_radius_m, reason="consistency.footprint_fraction is 0"
        )
    if data.kind == "recording" and (root / "map.yaml").is_file():
        grid, source = read_map_server(root / "map.yaml")[0], "map.yaml"
    else:
        occ = OccupancyGrid2D(
            resolution_m=mapping.grid_resolution_m, max_range_m=mapping.grid_max_range_m
        )
        occ.insert_scans([Pose2.from_array(p) for p in data.poses_map], data.scans)
        grid, source = occ.to_gridmap(), "scans"
    xy = np.asarray(data.poses_map, dtype=np.float64)[:, :2]
    ids = list(data.ids)
    if data.heights_m is not None and len(xy):
        on = np.abs(data.heights_m - data.heights_m[-1]) <= cfg.level_band_m
        xy, ids = xy[on], [i for i, keep in zip(ids, on, strict=True) if keep]
    result = footprint_test(
        grid, xy, ids, clearance, path_xy=path_xy,
        margin_m=cfg.path_margin_factor * cfg.max_range_m,
    )  # fmt: skip
    return FootprintCheck(result, robot_radius_m, clearance, source)


def _parse_xy(text: str | None, option: str) -> tuple[float, float] | None:
    from perception.errors import InputError

    if text is None:
        return None
    parts = text.replace(" ", "").split(",")
    try:
        x, y = (float(v) for v in parts)
    except ValueError:
        raise InputError(f"{option} expects X,Y in metres, got {text!r}") from None
    return x, y


def plan_path(
    poses_map: Any, scans: Any, start_xy: tuple[float, float], goal_xy: tuple[float, float],
    max_range_m: float, robot_radius_m: float, planning: Any,
) -> Any:  # fmt: skip
    """A* path (M, 2) on the occupancy map of ``scans`` at ``poses_map`` (homing paper III-B).

    Unknown cells are traversable here: the map of a log is what the robot knew, and the
    path only selects which scans to test.
    """
    from perception.geometry import Pose2
    from perception.occupancy import OccupancyGrid2D
    from planning.astar import plan
    from planning.costmap import Costmap

    grid = OccupancyGrid2D(resolution_m=PLAN_RESOLUTION_M, max_range_m=max_range_m)
    grid.insert_scans([Pose2.from_array(p) for p in poses_map], scans)
    cfg = planning.model_copy(update={"unknown_traversable": True})
    costmap = Costmap.from_grid(grid.to_gridmap(), robot_radius_m, cfg)
    return plan(costmap, start_xy, goal_xy)


def run_check(
    dataset: Path,
    config: Any,
    from_xy: tuple[float, float] | None = None,
    to_xy: tuple[float, float] | None = None,
    max_range_m: float | None = None,
    odometry_log: Path | None = None,
    source: str = "auto",
    robot_radius_m: float | None = None,
) -> CheckReport:
    """Load ``dataset``, optionally plan the path, run the consistency test and the
    footprint test (:func:`run_footprint`; ``robot_radius_m`` defaults to a recording's).

    Path-local when ``from_xy`` or ``to_xy`` is given; the missing end defaults to the last
    pose (the robot now) or the first pose (home) of the dataset.
    """
    from perception.consistency import check_consistency
    from perception.logs import load_scan_dataset
    from perception.offline_slam import offline_consistency_config

    data = load_scan_dataset(dataset, odometry_log=odometry_log, source=source)
    # laser scans (logs, map build / replay outputs) at Consist's 8 m, depth virtual scans
    # at consistency.max_range_m: the settings map build and replay test their maps with
    cfg = offline_consistency_config(config.consistency, data.virtual_scans)
    if max_range_m is not None:
        cfg = cfg.model_copy(update={"max_range_m": float(max_range_m)})
    path_xy = None
    length = None
    if from_xy is not None or to_xy is not None:
        start = from_xy or (float(data.poses_map[-1, 0]), float(data.poses_map[-1, 1]))
        goal = to_xy or (float(data.poses_map[0, 0]), float(data.poses_map[0, 1]))
        planned = plan_path(
            data.poses_map, data.scans, start, goal, cfg.max_range_m,
            config.robot.radius_m, config.planning,
        )  # fmt: skip
        path_xy, length = planned.path_xy, float(planned.length_m)
    # on levels the test stays 2D per level (scans pair only within a height band)
    result = check_consistency(
        data.poses_map, data.scans, data.poses_odom, cfg, path_xy=path_xy, ids=data.ids,
        heights_m=data.heights_m,
    )  # fmt: skip
    body = run_footprint(data, cfg, robot_radius_m, config.mapping, path_xy)
    return CheckReport(
        str(dataset), data.kind, data.odometry_source, len(data.scans), cfg.max_range_m, result,
        length, data.skipped_lines, data.skip_reasons, data.nonfinite_ranges, data, cfg, body,
    )  # fmt: skip


def explain_report(
    report: CheckReport, out: Path, scan: int | None = None, max_plots: int = 100
) -> dict[str, Any]:
    """``--explain``: every failing pair of the test (or, with ``scan``, every pair of that
    scan the test tested) explained (`perception.consistency.explain`): which points of one
    scan lie in the other's free space, how far, the pair's z-score; ``out/explain.json``
    lists them (largest z first) and ``out/pair_A_B.png`` plots the first ``max_plots``.

    :returns: the JSON object written.
    :raises InputError: ``scan`` was not tested.
    """
    import json

    from perception.consistency.explain import PairExplainer, plot_pair

    res, data = report.result, report.data
    out.mkdir(parents=True, exist_ok=True)
    explainer = PairExplainer(data.poses_map, data.scans, data.ids, res, report.config)
    failing = sorted(
        (explainer.explain(int(a), int(b)) for a, b in res.failed_pairs), key=lambda e: -e.z
    )
    shown = failing if scan is None else explainer.pairs_of(int(scan))
    name = Path(report.dataset).name
    plots = []
    for e in shown[:max_plots]:
        path = out / f"pair_{e.scan_a}_{e.scan_b}.png"
        plot_pair(e, path, name)
        plots.append(path.name)
    doc: dict[str, Any] = {
        "dataset": report.dataset,
        "consistent": res.consistent,
        "pairs_tested": res.pairs_tested,
        "pairs_failed": res.pairs_failed,
        "inconsistent_scans": list(res.inconsistent_scans),
        "max_range_m": report.max_range_m,
        "failing_pairs": [e.summary() for e in failing],
        "scan": scan,
        "scan_pairs": None if scan is None else [e.summary(points=True) for e in shown],
        "plots": plots,
        "plots_left_out": max(len(shown) - max_plots, 0),
    }
    (out / "explain.json").write_text(json.dumps(doc, indent=1))
    return doc


def plot_report(report: CheckReport, out: Path) -> None:
    """Map points grey, inconsistent scans red, tested path blue (homing paper Fig. 2)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    res, data = report.result, report.data
    poses_map, scans, ids = data.poses_map, data.scans, data.ids
    bad = set(res.inconsistent_scans)
    tested = set(res.tested_ids)
    grey: list[Any] = []
    red: list[Any] = []
    for pose, scan, sid in zip(poses_map, scans, ids, strict=True):
        pts = scan.points()
        if len(pts) == 0:
            continue
        c, s = np.cos(pose[2]), np.sin(pose[2])
        world = pts @ np.array([[c, s], [-s, c]]) + pose[:2]
        (red if sid in bad else grey).append(world if sid in bad else world[::2])
    fig, ax = plt.subplots(figsize=(9, 9))
    if grey:
        g = np.concatenate(grey)
        ax.scatter(g[:, 0], g[:, 1], s=0.2, c="0.6", linewidths=0, label="map")
    if red:
        r = np.concatenate(red)
        ax.scatter(r[:, 0], r[:, 1], s=0.6, c="red", linewidths=0, label="inconsistent scans")
    vp = np.array([p[:2] for p, sid in zip(poses_map, ids, strict=True) if sid in tested])
    if len(vp):
        ax.plot(vp[:, 0], vp[:, 1], ".", ms=1.5, c="0.3", label="tested viewpoints")
    if res.path_xy is not None:
        ax.plot(res.path_xy[:, 0], res.path_xy[:, 1], "-", c="tab:blue", lw=2, label="path")
    body = report.footprint
    if body is not None and body.result is not None and body.result.violations:
        fp = body.result.positions_xy
        ax.plot(fp[:, 0], fp[:, 1], "x", ms=6, c="tab:orange", label=WALL_LABEL)
    verdict = "consistent" if report.consistent else "INCONSISTENT"
    ax.set_title(
        f"{Path(report.dataset).name}: {verdict} ({len(bad)}/{res.scans} scans, "
        f"{res.pairs_failed}/{res.pairs_tested} pairs failed)"
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    legend = ax.legend(loc="upper right", markerscale=8, fontsize=8)
    for handle in legend.legend_handles:  # markerscale is for the point clouds' tiny dots
        if handle is not None and handle.get_label() == WALL_LABEL:
            handle.set_markersize(6)  # type: ignore[attr-defined]
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def register(app: typer.Typer) -> None:
    @app.command("check")
    def check(
        dataset: Annotated[
            Path, typer.Argument(help="CARMEN log, g2o file with scans, or recording directory.")
        ],
        from_: Annotated[
            str | None, typer.Option("--from", help="Path start X,Y (m); default: last pose.")
        ] = None,
        to: Annotated[
            str | None, typer.Option("--to", help="Path goal X,Y (m); default: first pose.")
        ] = None,
        plot: Annotated[
            Path | None, typer.Option("--plot", help="Write a PNG like homing paper Fig. 2.")
        ] = None,
        json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
        config: Annotated[
            Path | None, typer.Option("--config", help="YAML configuration file.")
        ] = None,
        max_range: Annotated[
            float | None,
            typer.Option(
                "--max-range",
                callback=positive,
                help="Max range, m (default: 8 for laser scans -- logs, map build and replay"
                " outputs --, consistency.max_range_m for depth virtual scans).",
            ),
        ] = None,
        odometry_log: Annotated[
            Path | None,
            typer.Option(
                "--odometry-log",
                help="Raw CARMEN log giving the odometry of a corrected log (default: rebuilt "
                "from its ODOM lines).",
            ),
        ] = None,
        source: Annotated[
            str, typer.Option("--source", help="Recordings: auto, virtual or scan.")
        ] = "auto",
        explain: Annotated[
            Path | None,
            typer.Option(
                "--explain",
                help="Directory for explain.json and a plot per failing pair (with --scan:"
                " per pair of that scan): the points of one scan in the other's free space,"
                " their distances, the pair's z-score.",
            ),
        ] = None,
        scan: Annotated[
            int | None,
            typer.Option("--scan", min=0, help="With --explain: explain this scan's pairs."),
        ] = None,
        max_plots: Annotated[
            int, typer.Option("--max-plots", min=0, help="With --explain: at most this many plots.")
        ] = 100,
        robot_radius: Annotated[
            float | None,
            typer.Option(
                "--robot-radius",
                callback=positive,
                help="Robot radius, m, for the footprint test (default: a recording's"
                " config.yaml; without one the test does not run).",
            ),
        ] = None,
    ) -> None:
        """Test a map for consistency (Mazuran et al. 2014); path-local with --from/--to."""
        from mission.commands.common import load_config_option, print_json

        cfg = load_config_option(config)
        report = run_check(
            dataset, cfg, _parse_xy(from_, "--from"), _parse_xy(to, "--to"), max_range,
            odometry_log, source, robot_radius,
        )  # fmt: skip
        if plot is not None:
            plot_report(report, plot)
        explained = None
        if scan is not None and explain is None:
            from perception.errors import InputError

            raise InputError("--scan N needs --explain DIR")
        if explain is not None:
            explained = explain_report(report, explain, scan, max_plots)
        if json_out:
            doc = report.to_dict()
            if explained is not None:
                doc["explain"] = {
                    "dir": str(explain),
                    "failing_pairs": explained["failing_pairs"],
                    "plots": len(explained["plots"]),
                }
            print_json(doc)
            return
        res = report.result
        verdict = "CONSISTENT" if report.consistent else "INCONSISTENT"
        typer.echo(
            f"{verdict}: {len(res.inconsistent_scans)} of {res.scans} scans inconsistent, "
            f"{res.pairs_failed} of {res.pairs_tested} pairs failed, {res.time_s:.3f} s"
        )
        body = report.footprint
        if body is not None and body.result is not None:
            fp = body.result
            line = (
                f"footprint: {len(fp.violations)} of {fp.tested} keyframes with an obstacle"
                f" within {body.clearance_m:.2f} m (robot radius {body.robot_radius_m:g} m,"
                f" map from {body.grid_source})"
            )
            if fp.violations:
                k = min(range(len(fp.violations)), key=fp.distances_m.__getitem__)
                x, y = fp.positions_xy[k]
                line += f"; nearest: keyframe {fp.violations[k]} at ({x:.2f}, {y:.2f}),"
                line += f" {fp.distances_m[k]:.2f} m"
            typer.echo(line)
        elif body is not None:
            typer.echo(f"footprint test not run: {body.reason}")
        typer.echo(
            f"dataset: {report.dataset} ({report.kind}, {report.scans_in_dataset} scans, "
            f"odometry: {report.odometry_source}, max range {report.max_range_m:g} m)"
        )
        if report.path_length_m is not None:
            typer.echo(f"path: {report.path_length_m:.1f} m")
        if res.unusable_scans:
            typer.echo(
                f"unusable scans skipped: {len(res.unusable_scans)} (fewer than 2 returns in"
                " range, or a non-finite pose)"
            )
        if report.skipped_lines:
            typer.echo(f"malformed lines skipped: {report.skip_reasons}")
        if plot is not None:
            typer.echo(f"plot: {plot}")
        if explained is not None:
            worst = explained["failing_pairs"][:3]
            typer.echo(
                f"explain: {explain}/explain.json, {len(explained['plots'])} pair plots"
                + (
                    f" (+{explained['plots_left_out']} not plotted)"
                    if explained["plots_left_out"]
                    else ""
                )
            )
            for p in worst:
                typer.echo(
                    f"  scans {p['scans'][0]}/{p['scans'][1]}: z {p['z']:.1f}, mean"
                    f" {p['mean_distance_m']:.3f} m over {p['points_used']} points, max"
                    f" {p['max_distance_m']:.2f} m"
                )

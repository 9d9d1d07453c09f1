"""The mission in Rerun: every recording's ``mission.rrd``, read back with Rerun's own reader.

Issue 17's acceptance mission (office, seed 1, 60 s of exploration, the default tree, home
by map), then: ``rerun rrd verify`` passes; the entities are there; one robot pose per tick,
equal to the SLAM trajectory the recording writes; the odometry, SLAM and ground-truth
trajectories' line strips hold every tick's pose, equal to the TUM files; the final map is
the one written to ``map.pgm`` (earlier maps at most every ``FILE_MAP_PERIOD_S``); each
keyframe's cloud is the one its PCD holds; the plan home and the tree are logged.
``ariadne view DIR`` rebuilds the file for a recording without one (as made before it
existed), with the same poses, map and clouds.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import time
import urllib.parse
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mission.cli import main
from mission.config import AriadneConfig
from mission.runner import RunOptions, run_mission
from mission.telemetry import downsample_cloud
from mission.viewer.rerun_observer import FILE_MAP_PERIOD_S
from mission.viewer.web import rerun_cli
from perception.grid import read_map_server
from perception.keyframes import KeyframeStore, read_pcd
from perception.trajectory_io import read_tum
from tests.system.cli import run_command

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    out = tmp_path_factory.mktemp("viewer") / "D"
    result = run_mission(RunOptions(world="office", seed=1, explore_time_s=60.0, record_dir=out))
    assert result.outcome == "home", result.reason
    return out, result


def _chunks(rrd: Path) -> dict[str, list[Any]]:
    from rerun.chunk import RrdReader

    by_path: dict[str, list[Any]] = {}
    for c in RrdReader(rrd).stream().to_chunks():
        by_path.setdefault(c.entity_path, []).append(c)
    return by_path


def _times(chunks: list[Any]) -> list[float]:
    """The ``mission_time`` of every row, s."""
    out: list[float] = []
    for c in chunks:
        rb = c.to_record_batch()
        out.extend(
            v.total_seconds() if hasattr(v, "total_seconds") else float(v) * 1e-9
            for v in rb.column("mission_time").to_pylist()
        )
    return out


def _column(chunks: list[Any], name: str) -> list[Any]:
    """Values of a column over chunks, ordered by the ``tick`` timeline when they have it."""
    rows: list[tuple[int, Any]] = []
    for c in chunks:
        rb = c.to_record_batch()
        if name not in rb.schema.names:
            continue
        ticks = rb.column("tick").to_pylist() if "tick" in rb.schema.names else [0] * rb.num_rows
        rows.extend(zip(ticks, rb.column(name).to_pylist(), strict=True))
    rows.sort(key=lambda r: r[0])
    return [v for _, v in rows]


_MAP_FIELDS = ("format", "cell_size", "translation", "data")


def _verify(rrd: Path) -> None:
    """Rerun's own check of a file (``rerun rrd verify``)."""
    verify = subprocess.run(
        [*rerun_cli(), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=300
    )
    assert verify.returncode == 0, verify.stderr[-2000:]


def _check_rrd(rrd: Path, directory: Path, ticks: int, live: bool) -> None:
    _verify(rrd)
    chunks = _chunks(rrd)
    paths = set(chunks)
    for entity in (
        "/world/map",
        "/world/robot",
        "/world/robot/footprint",
        "/tree",
        "/log/events",
        "/plots/distance_home_m",
        "/plots/consistency/inconsistent_scans",
    ):
        assert entity in paths, f"{entity} missing from {rrd}"
    assert any(p.startswith("/world/keyframes/") for p in paths)
    for name in ("odometry", "slam", "ground_truth"):
        # each segment's last row is all of it; segment k + 1 starts at segment k's end: the
        # segments joined are the trajectory the recording writes, one point per tick
        segments = sorted(p for p in paths if p.startswith(f"/world/trajectory/{name}/"))
        assert segments and segments[0] == f"/world/trajectory/{name}/000"
        strips = [
            np.asarray(_column(chunks[p], "LineStrips3D:strips")[-1][0], dtype=float)
            for p in segments
        ]
        for before, after in itertools.pairwise(strips):
            np.testing.assert_array_equal(after[0], before[-1])
        joined = np.vstack([strips[0], *(s[1:] for s in strips[1:])])
        tum = read_tum(directory / f"{name}.tum")
        assert len(joined) == ticks == len(tum.poses), name
        np.testing.assert_allclose(joined[:, :2], tum.poses[:, :2], atol=1e-4)
    # one pose per tick, on the tick timeline, 1..ticks; the last is the SLAM pose (home by map)
    robot = chunks["/world/robot"]
    assert sum(c.num_rows for c in robot) == ticks
    assert _column(robot, "tick") == list(range(1, ticks + 1))
    xyz = np.array(_column(robot, "Transform3D:translation"), dtype=float).reshape(-1, 3)
    slam = read_tum(directory / "slam.tum")
    np.testing.assert_allclose(xyz[:, :2], slam.poses[:, :2], atol=1e-4)
    # the last map is the one map.pgm holds: same size, cell, origin and cells (each row of
    # a component column is a list of instances; a map is one)
    grid, _ = read_map_server(directory / "map.yaml")
    last = {n: _column(chunks["/world/map"], f"GridMap:{n}")[-1][0] for n in _MAP_FIELDS}
    assert (last["format"]["width"], last["format"]["height"]) == grid.data.shape[::-1]
    assert last["cell_size"] == pytest.approx(grid.resolution_m)
    np.testing.assert_allclose(last["translation"][:2], grid.origin_xy, atol=1e-5)
    cells = np.asarray(last["data"], dtype=np.uint8).view(np.int8).reshape(grid.data.shape)
    # Rerun draws image row 0 at the top: the rows are sent flipped
    np.testing.assert_array_equal(cells[::-1], grid.data)
    # a map to a file at most every FILE_MAP_PERIOD_S of mission time, and the last
    map_t = sorted(_times(chunks["/world/map"]))
    assert len(map_t) >= 3 and np.all(np.diff(map_t[:-1]) >= FILE_MAP_PERIOD_S - 1e-6)
    # each keyframe's cloud is the one its PCD holds (stored compact at the registration
    # voxel) at the display's voxel (`telemetry.cloud_voxel_m`, coarser): live from memory
    # and rebuilt from disk alike
    display_m = AriadneConfig().telemetry.cloud_voxel_m
    stored = {
        int(k.id): float(k.cloud_voxel_m) for k in KeyframeStore.open(directory / "keyframes")
    }
    kf_paths = sorted(p for p in paths if p.startswith("/world/keyframes/"))
    with_cloud = 0
    for p in kf_paths:
        shown = _column(chunks[p], "Points3D:positions")
        kf_id = int(p.rsplit("/", 1)[1])
        pcd = directory / "keyframes" / f"{kf_id:06d}.pcd"
        assert bool(shown) == pcd.is_file(), p
        if shown:
            with_cloud += 1
            got = np.asarray(shown[-1], dtype=float).reshape(-1, 3)
            full = read_pcd(pcd)
            want = downsample_cloud(full, display_m, at_voxel_m=stored[kf_id])
            assert len(got) == len(want) > 0, p
            assert len(got) < len(full), p  # the display's voxel is coarser than the store's
            order = np.lexsort(got.T), np.lexsort(want.T)
            np.testing.assert_allclose(got[order[0]], want[order[1]], atol=1e-4)
    assert with_cloud >= 0.9 * len(kf_paths) > 0
    tree = [t[0] for t in _column(chunks["/tree"], "TextDocument:text")]
    assert tree[-1].startswith("✔ mission <sequence> SUCCESS")
    assert "FollowPath SUCCESS" in tree[-1]
    if live:  # plans are in the live stream only (a recording keeps none)
        assert "/world/consistency/path" in paths
        plan = _column(chunks["/world/plan"], "LineStrips3D:strips")
        assert plan and len(plan[-1][0]) >= 2


def test_mission_rrd_loads_with_rerun(mission: tuple[Path, Any]) -> None:
    directory, result = mission
    rrd = directory / "mission.rrd"
    assert rrd.is_file()
    _check_rrd(rrd, directory, result.ticks, live=True)


def _ariadne_run(record: Path, *extra: str) -> list[str]:
    return run_command("office", 1, "--record", str(record), "--json", *extra)


def _writer_running(rrd: Path) -> bool:
    """A ``mission.telemetry_process`` for ``rrd`` is still running (its name in argv)."""
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            argv = cmdline.read_bytes()
        except OSError:
            continue
        if b"mission.telemetry_process" in argv and str(rrd).encode() in argv:
            return True
    return False


def _robot_rows(rrd: Path, missing_ok: bool = False) -> tuple[list[int], list[str]]:
    """The ticks of the robot's poses and the event-log texts of a (possibly unfinished)
    file, read with Rerun's own reader; ``missing_ok``: no robot poses at all is no ticks."""
    chunks = _chunks(rrd)
    texts = [t[0] for t in _column(chunks.get("/log/events", []), "TextLog:text")]
    robot = chunks.get("/world/robot") if missing_ok else chunks["/world/robot"]
    return (_column(robot, "tick") if robot else []), texts


def test_a_killed_mission_leaves_a_loadable_rrd(tmp_path: Path) -> None:
    """The mission process dies (``--crash-at``: ``os._exit``, no cleanup, like SIGKILL): the
    rrd writer, a process of its own, sees the pipe close and finishes the file with what it
    was handed: what reached the pipe before the crash.

    How much that is depends on the machine, not on the code: the writer imports Rerun
    (~0.3 s of CPU, seconds on a loaded machine) before it reads its pipe, and a mission
    that dies meanwhile takes with it what its sender thread had not yet written into the
    pipe's buffer (on a loaded machine, every tick of a 6 s mission). So the file is checked
    for what holds on any machine: it loads, it has the mission's start, its robot poses are
    the first ticks in order and no more than the mission made, and it does not claim an
    end."""
    d = tmp_path / "D"
    proc = subprocess.run(
        _ariadne_run(d, "--explore-time", "30", "--crash-at", "6"),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 137, proc.stderr[-2000:]
    rrd = d / "mission.rrd"
    deadline = time.monotonic() + 120.0
    while _writer_running(rrd) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _writer_running(rrd)
    _verify(rrd)
    ticks, texts = _robot_rows(rrd, missing_ok=True)
    assert any(t.startswith("mission started") for t in texts)  # the first frame: at start
    recorded = len(read_tum(d / "slam.tum").poses)  # every tick (flushed at the crash)
    assert recorded >= 50 and len(ticks) <= recorded
    assert ticks == list(range(1, len(ticks) + 1))
    assert not any(t.startswith("mission ended") for t in texts)


def test_ctrl_c_ends_the_mission_and_leaves_a_complete_rrd(tmp_path: Path) -> None:
    """Ctrl-C (SIGINT to the terminal's process group): the mission ends in order and waits
    for its rrd writer, which the signal does not reach (a session of its own)."""
    d = tmp_path / "D"
    proc = subprocess.Popen(
        _ariadne_run(d, "--explore-time", "30"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: the "terminal" the test presses in
    )
    try:
        deadline = time.monotonic() + 300.0
        slam = d / "slam.tum"
        while time.monotonic() < deadline and proc.poll() is None:
            if slam.is_file() and slam.read_text().count("\n") >= 60:  # 3 s of mission
                break
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    result = json.loads(out)
    assert result["outcome"] == "aborted" and "interrupted" in result["reason"], err[-2000:]
    assert "failed" not in err  # no writer warning
    rrd = d / "mission.rrd"
    assert not _writer_running(rrd)
    _verify(rrd)
    ticks, texts = _robot_rows(rrd)
    assert ticks == list(range(1, result["ticks"] + 1))
    assert any(t.startswith("mission ended: aborted (interrupted") for t in texts)


def test_view_rebuilds_the_rrd_of_an_older_recording(
    mission: tuple[Path, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    directory, result = mission
    old = tmp_path / "old"
    shutil.copytree(directory, old, ignore=shutil.ignore_patterns("mission.rrd"))
    assert main(["view", str(old), "--no-open"]) == 0
    assert (old / "mission.rrd").is_file() and "wrote" in capsys.readouterr().out
    _check_rrd(old / "mission.rrd", old, result.ticks, live=False)


def test_view_rejects_what_is_not_a_recording(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["view", str(tmp_path), "--no-open"]) == 2
    err = capsys.readouterr().err
    assert "not a mission recording" in err and "config.yaml" in err


# RViz map colours (Rerun's RvizMap colormap): unknown cells, free cells
_UNKNOWN_RGB = np.array([112, 137, 134])
_VIEW_BACKGROUND = np.array([28, 30, 36])  # the mission view's background (the blueprint's)


def map_pixels(png: bytes) -> tuple[float, float]:
    """Fractions of the screenshot's pixels drawn as unknown and as free map cells.

    Free cells are white and unknown ones grey-green; the mission view's background is
    near-black, so neither colour appears there without a map.
    """
    from tests.browser import png_pixels

    px = png_pixels(png).astype(np.int16)
    unknown = np.all(np.abs(px - _UNKNOWN_RGB) <= 10, axis=-1)
    free = np.all(px >= 245, axis=-1)
    return float(unknown.mean()), float(free.mean())


def test_web_viewer_shows_the_map(mission: tuple[Path, Any], tmp_path: Path) -> None:
    """Rerun's web viewer, served on loopback, opens the recording in headless Chromium
    (software WebGL): the screenshot's mission view shows the map's unknown and free cells."""
    import time

    from mission.viewer.web import serve_web_viewer
    from tests.browser import WEBGL_ARGS, Browser, require_chromium

    chromium = require_chromium()
    directory, _ = mission
    width, height = 1024, 640
    with serve_web_viewer(directory / "mission.rrd") as viewer:
        with Browser(chromium, extra_args=WEBGL_ARGS, timeout_s=300) as browser:
            page = browser.new_page(width=width, height=height)
            page.goto(viewer.url, timeout_s=120)
            # the mission view is the left 3/5 of the window (the blueprint's shares)
            view = {"x": 0, "y": 60, "width": width * 0.55, "height": height - 120}
            fractions = (0.0, 0.0)
            deadline = time.monotonic() + 240
            while time.monotonic() < deadline:
                time.sleep(10)
                png = page.screenshot(clip=view)
                fractions = map_pixels(png)
                if fractions[0] > 0.02 and fractions[1] > 0.01:
                    break
            (tmp_path / "viewer.png").write_bytes(png)
            requests = page.requests
    unknown, free = fractions
    assert unknown > 0.02 and free > 0.01, f"no map in the view: {fractions} ({tmp_path})"
    # the recording came from this machine; the only other hosts the page asked for are the
    # viewer's web font and examples list (the test browser resolves no outside host)
    assert any(u.startswith(f"http://localhost:{viewer.web_port}/") for u in requests)
    outside = {urllib.parse.urlsplit(u).hostname for u in requests if u.startswith("http")}
    assert outside - {"localhost"} <= {"fonts.googleapis.com", "app.rerun.io"}, outside


def test_map_pixels_of_a_view_without_a_map() -> None:
    """The pixel check cannot pass on the empty view (its background) or a white page."""
    import io

    from PIL import Image

    def png(rgb: tuple[int, int, int]) -> bytes:
        buf = io.BytesIO()
        Image.new("RGB", (64, 48), rgb).save(buf, format="PNG")
        return buf.getvalue()

    empty = map_pixels(png(tuple(int(v) for v in _VIEW_BACKGROUND)))  # type: ignore[arg-type]
    assert empty == (0.0, 0.0)
    white = map_pixels(png((255, 255, 255)))
    assert white[0] == 0.0  # a blank white page has no unknown cells: the check fails

"""Soak: a 2-hour simulated mission keeps memory and per-tick time flat (issue 22).

The robot explores the office (frontier exploration, as in the default tree), then drives a
round of places it has mapped, again and again, with the path-local consistency check
watching the way home every 20 s, until the executive's mission time limit ends the mission:
hours in the same corridors, the case of a robot that keeps watch over a mine. Printed at
every 10 minutes of mission time: RSS, per-tick CPU time of the executive thread (median,
p95; thread CPU time, the machine is shared and the Rerun recording logs from its own
thread), keyframes, SLAM graph edges, revisits (keyframes not made: the place was held,
`PoseGraphSlam.localize`), contained solver failures and the recording's size; at the end,
why places were not held (``SlamStats.revisit_rejections``).

Acceptance (asserted only with ``make bench``): RSS growth after the first 10 minutes
<= 300 MB; p95 tick time of the last 10 minutes within 1.5x of the first 10 minutes'. In
the normal suite (``--benchmark-disable``) the same mission runs for 3 minutes of mission
time (about 10 s of CPU) and only its bookkeeping is checked.

The round is driven by `SoakPatrol`, a leaf of this benchmark (the product ships no patrol
behaviour): ``waypoints`` keyframe positions spread over the map (farthest-point sampling,
ordered as a round), each leg planned with A* on the current map and followed with the
product's path follower.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from py_trees.common import Status
from pydantic import Field

from behaviors.base import AriadneBehaviour
from behaviors.params import BehaviourParams

SOAK_S = 7200.0  # mission time, s
MARK_S = 600.0  # the 10-minute marks
SHORT_S = 180.0  # the suite's run (--benchmark-disable)
MARK_SHORT_S = 60.0

TREE = """\
sequence:
  name: soak
  memory: true
  children:
    - failure_is_success:
        name: exploration_phase
        child:
          include: explore_only
    - parallel:
        name: patrol_and_monitor
        policy: success_on_one
        children:
          - SoakPatrol: {waypoints: 6}
          - success_is_running:
              name: monitor_map
              child:
                rate_limit:
                  name: every_20s
                  period_s: 20.0
                  child:
                    selector:
                      name: check_path_if_planned
                      memory: false
                      children:
                        - inverter:
                            name: no_path_home_yet
                            child: {PlanPathHome: {name: plan_home_periodic}}
                        - CheckPathConsistency: {name: check_path_periodic}
"""


def rss_mb() -> float:
    """Resident set size now (not the peak), MB."""
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def disk_mb(directory: Path) -> float:
    return sum(f.stat().st_size for f in directory.rglob("*") if f.is_file()) / 1e6


def spread_points(xy: np.ndarray, n: int) -> list[int]:
    """Indices of up to ``n`` points of ``xy`` (M, 2) spread out by farthest-point sampling
    from the first point, then ordered as a round (nearest neighbour from the first)."""
    m = len(xy)
    if m == 0:
        return []
    chosen = [0]
    d = np.hypot(*(xy - xy[0]).T)
    while len(chosen) < min(n, m):
        j = int(np.argmax(d))
        if d[j] <= 0.0:
            break
        chosen.append(j)
        d = np.minimum(d, np.hypot(*(xy - xy[j]).T))
    order = [chosen.pop(0)]
    while chosen:
        last = xy[order[-1]]
        k = min(range(len(chosen)), key=lambda i: float(np.hypot(*(xy[chosen[i]] - last))))
        order.append(chosen.pop(k))
    return order


def test_spread_points_makes_a_round_of_the_far_corners() -> None:
    xy = np.array([[0, 0], [1, 0], [10, 0], [10, 10], [0, 10], [5, 5]], dtype=float)
    order = spread_points(xy, 4)
    assert order[0] == 0
    assert sorted(order) == [0, 2, 3, 4]  # the corners, not the middle or the near point
    assert order in ([0, 2, 3, 4], [0, 4, 3, 2])  # a round: each next corner the nearest


class SoakPatrolParams(BehaviourParams):
    waypoints: int = Field(6, ge=2, description="places in the round")
    no_goal_timeout_s: float = Field(60.0, gt=0, description="FAILURE without a goal, s")
    leg_timeout_s: float = Field(120.0, gt=0, description="a leg is given up after this, s")


class SoakPatrol(AriadneBehaviour[SoakPatrolParams]):
    """Drive round ``waypoints`` mapped places (keyframe positions) until terminated.

    RUNNING while patrolling; FAILURE when no waypoint has been reachable for
    ``no_goal_timeout_s``. ``terminate()`` stops the robot.
    """

    kind = "SoakPatrol"
    Params = SoakPatrolParams
    READS = ("robot", "world", "config")
    WRITES = ("mission",)

    def initialise(self) -> None:
        from planning.controller import PathFollower
        from planning.footprint import Footprint

        cfg = self.config
        self._follower = PathFollower(cfg.controller, cfg.robot, Footprint.of(cfg))
        kfs = list(self.world.keyframes)
        xy = np.array([[k.T_map_base.x, k.T_map_base.y] for k in kfs]).reshape(-1, 2)
        self._round = [
            (float(xy[i, 0]), float(xy[i, 1])) for i in spread_points(xy, self.params.waypoints)
        ]
        self._next = 0
        self._leg: tuple[float, float] | None = None
        self._no_goal_since: float | None = None
        self._leg_started_s = self.mission.now()
        self.legs = 0
        self.mission.log("patrol_started", waypoints=[list(w) for w in self._round])

    def _plan_next(self) -> tuple[float, float] | None:
        from behaviors.maps import costmap_for, plan_xy
        from perception.errors import PerceptionError
        from planning.errors import PlanningError

        try:
            costmap = costmap_for(self.world, self.config, self.mission)
        except (PlanningError, PerceptionError):
            return None
        pose = self.world.pose()
        for _ in range(len(self._round)):
            goal = self._round[self._next]
            self._next = (self._next + 1) % len(self._round)
            if math.hypot(goal[0] - pose.x, goal[1] - pose.y) < 0.5:
                continue
            try:
                result = plan_xy(costmap, (pose.x, pose.y), goal)
            except PlanningError:
                continue
            self._follower.set_path(result.path_xy)
            return goal
        return None

    def update(self) -> Status:
        now = self.mission.now()
        if not self._round:
            return self.fail("no mapped place to patrol")
        timed_out = now - self._leg_started_s > self.params.leg_timeout_s
        if self._leg is None or self._follower.done or timed_out:
            self._leg = self._plan_next()
            self._leg_started_s = now
            if self._leg is not None:
                self.legs += 1
                self.mission.log("patrol_leg", x=self._leg[0], y=self._leg[1], leg=self.legs)
        if self._leg is None:
            self.robot.stop()
            if self._no_goal_since is None:
                self._no_goal_since = now
            if now - self._no_goal_since > self.params.no_goal_timeout_s:
                return self.fail(f"no reachable waypoint for {self.params.no_goal_timeout_s:.0f} s")
            return self.running("no reachable waypoint; waiting for the map")
        self._no_goal_since = None
        v, w = self._follower.compute(self.world.pose(), self.mission.dt_s)
        self.robot.command(v, w)
        return self.running(f"patrolling: leg {self.legs}")

    def terminate(self, new_status: Status) -> None:
        self.stop_robot()


@pytest.mark.slow
@pytest.mark.timeout(3 * 3600)  # the full soak is tens of minutes of CPU (the suite's: ~10 s)
def test_bench_two_hour_soak(benchmark: Any, tmp_path: Path, monkeypatch: Any) -> None:
    pytest.importorskip("mission.hardware.sim.robot")
    from behaviors.registry import register
    from mission.executive import Executive
    from mission.runner import RunOptions, run_mission

    register(SoakPatrol)
    full = not benchmark.disabled
    total_s, mark_s = (SOAK_S, MARK_S) if full else (SHORT_S, MARK_SHORT_S)
    ticks: list[tuple[float, float]] = []  # (mission time s, executive-thread CPU s)
    marks: list[dict[str, float]] = []
    real_tick = Executive.tick
    rec = tmp_path / "rec"

    def tick(self: Executive) -> Status:
        c0 = time.thread_time()
        status = real_tick(self)
        t = self.mission.elapsed_s()
        ticks.append((t, time.thread_time() - c0))
        if t >= mark_s * (len(marks) + 1):
            recent = np.array([d for tt, d in ticks if tt > t - mark_s]) * 1e3
            slam = self.world.slam
            row = {
                "t_s": t,
                "rss_mb": rss_mb(),
                "tick_p50_ms": float(np.percentile(recent, 50)),
                "tick_p95_ms": float(np.percentile(recent, 95)),
                "keyframes": float(len(self.world.keyframes)),
                "edges": float(len(slam.edges)),
                "revisits": float(slam.stats.revisits),
                "solver_failures": float(slam.stats.solver_failures),
                "disk_mb": disk_mb(rec),
            }
            marks.append(row)
            print(
                f"t={t / 60:5.0f} min  RSS {row['rss_mb']:7.1f} MB  tick p50"
                f" {row['tick_p50_ms']:6.2f} ms p95 {row['tick_p95_ms']:6.2f} ms  keyframes"
                f" {row['keyframes']:5.0f}  edges {row['edges']:6.0f}  revisits"
                f" {row['revisits']:6.0f}  disk {row['disk_mb']:7.1f} MB",
                flush=True,
            )
        if not worlds:
            worlds.append(self.world)
        return status

    monkeypatch.setattr(Executive, "tick", tick)
    tree = tmp_path / "soak.yaml"
    tree.write_text(TREE)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(
        "executive:\n"
        f"  mission_time_limit_s: {total_s}\n"
        f"  explore_time_s: {min(600.0, total_s / 2)}\n"
        f"  battery_capacity_s: {10 * total_s}\n"
        f"  tree: {tree}\n"  # the default SLAM: the revisit rule from 1,000 keyframes
    )
    results = []
    cpu: list[float] = []
    worlds: list[Any] = []  # the mission's world model

    def mission() -> None:
        c0 = time.process_time()
        results.append(
            run_mission(RunOptions(world="office", seed=1, config_path=cfg, record_dir=rec))
        )
        cpu.append(time.process_time() - c0)

    benchmark.pedantic(mission, rounds=1, iterations=1)
    r = results[-1]
    revisit_rejections = dict(worlds[0].slam.stats.revisit_rejections)  # why not held
    t = np.array([a for a, _ in ticks])
    d = np.array([b for _, b in ticks]) * 1e3
    first = float(np.percentile(d[t <= mark_s], 95))
    last = float(np.percentile(d[t > t[-1] - mark_s], 95))
    growth = marks[-1]["rss_mb"] - marks[0]["rss_mb"]
    benchmark.extra_info.update(
        marks=marks, p95_first_ms=first, p95_last_ms=last, rss_growth_mb=growth,
        keyframes=r.keyframes, collisions=r.collisions, wall_s=r.wall_time_s, cpu_s=cpu[-1],
        revisit_rejections=dict(revisit_rejections),
    )  # fmt: skip
    print(
        f"RSS growth after the first mark {growth:.1f} MB; p95 tick first {mark_s / 60:.0f} min"
        f" {first:.2f} ms, last {last:.2f} ms ({last / first:.2f}x); {r.keyframes} keyframes;"
        f" {r.collisions} collisions; wall {r.wall_time_s:.0f} s, CPU {cpu[-1]:.0f} s;"
        f" places not held: {revisit_rejections}"
    )
    # the mission ran to its time limit, patrolling after the exploration, without a crash
    assert r.mission_time_s == pytest.approx(total_s, abs=1.0)
    assert r.reason.startswith("mission time limit")
    assert len(marks) == int(total_s // mark_s)
    assert r.collisions == 0
    if full:
        assert growth <= 300.0  # issue 22
        assert last <= 1.5 * first  # issue 22

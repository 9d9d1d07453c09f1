"""Campaigns: the cross product trees x worlds x seeds x faults, one process per mission.

Each mission runs as ``ariadne run ... --json`` in its own process, so a mission that
crashes, hangs or leaks cannot take the campaign with it; a per-mission time limit turns a
hang into a recorded ``timeout``. Locally the processes are forked from a server that has
already imported everything and loaded the compiled kernels (`mission.fork_server`), so a
mission does not pay the start-up; ``fork_server=False`` starts each as a new interpreter
(``python -m mission.cli run``). Missions run on a local thread pool that
waits on those processes (``jobs`` at a time) or, with ``scheduler``, as tasks on a Dask
distributed cluster whose workers start the same processes. Results stream to
``DIR/results.jsonl`` as they arrive (one line per mission, flushed), so a campaign that
is interrupted and started again with the same ``DIR`` runs only the missing missions.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import logging
import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from perception.errors import InputError

log = logging.getLogger(__name__)

# Fields of a result row that depend on the machine or the folder, not on the mission:
# wall-clock and compute times (``time_s`` of a consistency check is its compute time,
# while ``mission_time_s`` is simulated time and stays) and paths.
NONDETERMINISTIC_FIELDS = frozenset(
    {
        "wall_time_s",
        "campaign_wall_time_s",
        "recording",
        "time_s",
        "host",
        "exit_code",
        "startup_s",
        "executive_cpu_s",
        "telemetry_cpu_s",
        "telemetry_wait_s",
    }
)


def deterministic_view(value: Any) -> Any:
    """A result row without its machine-dependent fields (any ``*_ms`` timing included),
    so that two runs of the same mission compare equal."""
    if isinstance(value, dict):
        return {
            k: deterministic_view(v)
            for k, v in value.items()
            if k not in NONDETERMINISTIC_FIELDS and not k.endswith("_ms")
        }
    if isinstance(value, list):
        return [deterministic_view(v) for v in value]
    return value


def _stem(name: str) -> str:
    """A file's stem (``trees/x.yaml`` -> ``x``); other names as they are, so that
    ``tunnels:width=1.0`` and ``tunnels:width=1.2`` keep distinct keys."""
    p = Path(name)
    return p.stem if p.suffix.lower() in (".yaml", ".yml", ".pgm", ".png") else name


def display_names(names: Iterable[str]) -> dict[str, str]:
    """How each world or tree is named to a reader: a name or generator spec as it is
    (``office``, ``tunnels:width=0.9``), a file by its stem (``/data/mine.yaml`` -> ``mine``),
    with its folder added where two different files share a stem (``a/mine``, ``b/mine``)."""
    stems = {w: _stem(w) for w in dict.fromkeys(names)}
    shared = [s for s in stems.values() if list(stems.values()).count(s) > 1]
    return {
        w: f"{Path(w).parent.name}/{s}" if s in shared and s != w else s for w, s in stems.items()
    }


@dataclass(frozen=True, slots=True)
class MissionSpec:
    """One mission of a campaign; ``fault`` is ``"none"`` or a fault spec string."""

    tree: str
    world: str
    seed: int
    fault: str = "none"

    @property
    def key(self) -> str:
        """Stable identifier, used to resume and to name the recording folder."""
        safe = lambda s: "".join(c if c.isalnum() or c in "-_.@" else "_" for c in s)  # noqa: E731
        return (
            f"{safe(_stem(self.tree))}__{safe(_stem(self.world))}__s{self.seed}__{safe(self.fault)}"
        )


@dataclass(slots=True)
class CampaignSettings:
    """How each mission runs.

    :param explore_time_s: exploration budget passed to ``ariadne run --explore-time``.
    :param timeout_s: wall-clock limit per mission; exceeded -> outcome ``timeout``.
    :param config: optional configuration file passed to every mission.
    :param keep_recordings: keep each mission's recording under ``DIR/missions/<key>``.
    :param fork_server: fork each mission process from a server that has imported
        everything and loaded the compiled kernels (`mission.fork_server`: no start-up cost
        per mission, the same isolation); False starts each as a new interpreter. Dask
        workers always start new interpreters.
    """

    explore_time_s: float | None = None
    timeout_s: float = 900.0
    config: Path | None = None
    keep_recordings: bool = True
    extra_args: list[str] = field(default_factory=list)
    fork_server: bool = True


def parse_seeds(text: str) -> list[int]:
    """``"1-5,8,10-12"`` -> ``[1, 2, 3, 4, 5, 8, 10, 11, 12]``."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                lo, hi = (int(v) for v in part.split("-", 1))
                if hi < lo or lo < 0:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise InputError(f"--seeds: cannot parse {part!r} (use e.g. 1-50 or 1,2,7)") from None
    if not seeds:
        raise InputError("--seeds: no seeds given")
    return list(dict.fromkeys(seeds))


def parse_list(text: str, option: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise InputError(f"{option}: empty list")
    return items


def expand(
    trees: Sequence[str], worlds: Sequence[str], seeds: Sequence[int], faults: Sequence[str]
) -> list[MissionSpec]:
    """The cross product, in a stable order (tree, world, fault, seed)."""
    return [
        MissionSpec(t, w, s, f) for t, w, f, s in itertools.product(trees, worlds, faults, seeds)
    ]


def mission_command(
    spec: MissionSpec, settings: CampaignSettings, record_dir: Path | None
) -> list[str]:
    cmd = [
        sys.executable,
        "-m",
        "mission.cli",
        "run",
        "--world",
        spec.world,
        "--seed",
        str(spec.seed),
        "--tree",
        spec.tree,
        "--json",
    ]
    if spec.fault != "none":
        cmd += ["--fault", spec.fault]
    if settings.explore_time_s is not None:
        cmd += ["--explore-time", f"{settings.explore_time_s:g}"]
    if settings.config is not None:
        cmd += ["--config", str(settings.config)]
    if record_dir is not None:
        cmd += ["--record", str(record_dir)]
    return cmd + list(settings.extra_args)


def run_mission(
    spec: MissionSpec, settings: CampaignSettings, out_dir: str | None
) -> dict[str, Any]:
    """Run one mission in its own process and return its result row (never raises).

    The row is the mission's ``--json`` object plus ``key``, ``tree``, ``world``, ``seed``,
    ``fault`` and ``status`` (``ok``, ``crashed`` or ``timeout``).
    """
    record_dir = None
    if out_dir is not None and settings.keep_recordings:
        record_dir = Path(out_dir) / "missions" / spec.key
        record_dir.parent.mkdir(parents=True, exist_ok=True)
        if record_dir.exists():
            # Left by a campaign killed mid-mission: that mission is not in results.jsonl
            # and runs again from the start.
            shutil.rmtree(record_dir)
    row: dict[str, Any] = {"key": spec.key, **asdict(spec)}
    from mission.fork_server import SINGLE_THREAD_ENV, run_forked

    command = mission_command(spec, settings, record_dir)
    t0 = time.perf_counter()
    if settings.fork_server:
        done = run_forked(command[3:], settings.timeout_s)  # argv after "python -m mission.cli"
        code, stdout, stderr = done.exit_code, done.stdout, done.stderr
    else:
        env = dict(os.environ)
        # One mission per process, one core per mission: stop BLAS/numba/Open3D from
        # oversubscribing the cores the pool already shares out.
        for var in SINGLE_THREAD_ENV:
            env.setdefault(var, "1")
        try:
            proc = subprocess.run(
                command,
                capture_output=True,
                text=True,
                timeout=settings.timeout_s,
                env=env,
                check=False,
            )
            code, stdout, stderr = proc.returncode, proc.stdout, proc.stderr
        except subprocess.TimeoutExpired:
            code, stdout, stderr = None, "", ""
    row["campaign_wall_time_s"] = time.perf_counter() - t0
    if code is None:
        row.update(status="timeout", outcome="failed", error=f"exceeded {settings.timeout_s:g} s")
        return row
    result = _last_json_object(stdout)
    if result is None:
        tail = (stderr or "").strip().splitlines()[-1:] or [f"exit code {code}"]
        row.update(status="crashed", outcome="failed", error=tail[0][:500], exit_code=code)
        return row
    row.update(result)
    row["status"] = "ok"
    row["exit_code"] = code
    return row


def _last_json_object(stdout: str) -> dict[str, Any] | None:
    text = stdout.strip()
    if not text:
        return None
    try:
        obj = json.loads(text)
        return obj if isinstance(obj, dict) else None
    except json.JSONDecodeError:
        start = text.rfind("\n{")
        try:
            obj = json.loads(text[start + 1 :] if start >= 0 else text)
            return obj if isinstance(obj, dict) else None
        except json.JSONDecodeError:
            return None


def load_results(path: Path) -> list[dict[str, Any]]:
    """Rows of a results.jsonl; a truncated last line (killed campaign) is ignored."""
    return [row for _, row in numbered_results(path)]


def numbered_results(path: Path) -> list[tuple[int, Any]]:
    """``(line number, parsed JSON)`` of each complete line of a results.jsonl."""
    rows: list[tuple[int, Any]] = []
    if not path.is_file():
        return rows
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append((n, json.loads(line)))
        except json.JSONDecodeError:
            log.warning("%s:%d: ignoring an incomplete result line", path, n)
    return rows


Runner = Callable[[MissionSpec, CampaignSettings, "str | None"], dict[str, Any]]


def _executor_local(
    specs: Sequence[MissionSpec],
    settings: CampaignSettings,
    out_dir: str,
    jobs: int,
    runner: Runner,
) -> Iterator[dict[str, Any]]:
    from concurrent.futures import ThreadPoolExecutor, as_completed

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = [pool.submit(runner, s, settings, out_dir) for s in specs]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            for fut in futures:
                fut.cancel()


def _executor_dask(
    specs: Sequence[MissionSpec],
    settings: CampaignSettings,
    out_dir: str,
    scheduler: Any,
    runner: Runner,
) -> Iterator[dict[str, Any]]:
    from dask.distributed import Client, as_completed

    client = scheduler if isinstance(scheduler, Client) else Client(scheduler, timeout="20s")
    try:
        futures = [
            client.submit(runner, s, settings, out_dir, key=f"ariadne-{s.key}", pure=False)
            for s in specs
        ]
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        if client is not scheduler:
            client.close()


def run_campaign(
    specs: Sequence[MissionSpec],
    settings: CampaignSettings,
    out_dir: Path,
    jobs: int = 1,
    scheduler: Any = None,
    on_result: Callable[[dict[str, Any], int, int], None] | None = None,
    runner: Runner = run_mission,
) -> list[dict[str, Any]]:
    """Run the missions not yet in ``out_dir/results.jsonl``; return all rows of the campaign.

    :param scheduler: ``None`` for the local pool, a ``tcp://host:port`` address or a
        ``dask.distributed.Client``.
    :param on_result: called as ``on_result(row, done, total)`` after each mission.
    :param runner: runs one mission; the default, `run_mission`, starts a separate process.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    results_path = out_dir / "results.jsonl"
    wanted = {s.key for s in specs}
    previous = [r for r in load_results(results_path) if r.get("key") in wanted]
    done_keys = {r["key"] for r in previous}
    todo = [s for s in specs if s.key not in done_keys]
    rows = list(previous)
    total = len(specs)
    if todo:
        source: Iterable[dict[str, Any]]
        if scheduler is None:
            source = _executor_local(todo, settings, str(out_dir), jobs, runner)
        else:
            # a Dask worker may be a daemonic process, which cannot have a fork server
            remote = dataclasses.replace(settings, fork_server=False)
            source = _executor_dask(todo, remote, str(out_dir), scheduler, runner)
        with results_path.open("a") as fh:
            for row in source:
                fh.write(json.dumps(row) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
                rows.append(row)
                if on_result is not None:
                    on_result(row, len(rows), total)
    order = {s.key: i for i, s in enumerate(specs)}
    rows.sort(key=lambda r: order.get(r["key"], len(order)))
    return rows


# --- statistics -------------------------------------------------------------------------


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion (better than normal near 0 or 1)."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _percentile(values: Sequence[float | None], q: float) -> float | None:
    vals = sorted(v for v in values if v is not None and math.isfinite(v))
    if not vals:
        return None
    pos = (len(vals) - 1) * q / 100.0
    lo, hi = math.floor(pos), math.ceil(pos)
    return vals[lo] + (vals[hi] - vals[lo]) * (pos - lo)


def fault_detected(row: dict[str, Any]) -> bool:
    """Did a fault mission find its map broken? The executive's own verdict when it gave
    one (a check after the fault said inconsistent), else any inconsistent check."""
    if isinstance(row.get("fault_detected"), bool):
        return bool(row["fault_detected"])
    checks = row.get("consistency_checks") or []
    return any(c.get("consistent") is False for c in checks)


def fault_applied(row: dict[str, Any]) -> bool:
    """Was a fault mission's fault applied? A mission that ended before the fault's time
    (``applied_at_s`` null in every entry of its ``faults``) had nothing to detect: it is
    counted apart, not as a miss. Rows without ``faults`` (older campaigns) count as applied.
    """
    faults = row.get("faults")
    if not isinstance(faults, list) or not faults:
        return True
    return any(isinstance(f, dict) and f.get("applied_at_s") is not None for f in faults)


def false_alarm(row: dict[str, Any]) -> bool:
    """Did a mission call its map inconsistent before any fault was applied?"""
    if isinstance(row.get("false_alarm"), bool):
        return bool(row["false_alarm"])
    checks = row.get("consistency_checks") or []
    return any(c.get("consistent") is False for c in checks)


def rewind_deviations(rows: Iterable[dict[str, Any]]) -> list[float]:
    """The rewind's mean deviation from the forward path (ground truth, m) of every mission
    that rewound and measured it."""
    return [
        float(r["rewind"]["mean_deviation_m"])
        for r in rows
        if isinstance(r.get("rewind"), dict) and r["rewind"].get("mean_deviation_m") is not None
    ]


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per-tree statistics of a campaign (the table the CLI prints)."""
    by_tree: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_tree.setdefault(r["tree"], []).append(r)
    trees = {}
    for tree, rs in by_tree.items():
        n = len(rs)
        home = sum(1 for r in rs if r.get("outcome") == "home")
        lo, hi = wilson_interval(home, n)
        faulty = [r for r in rs if r.get("fault", "none") != "none"]
        clean = [r for r in rs if r.get("fault", "none") == "none"]
        modes: dict[str, int] = {}
        for r in rs:
            mode = r.get("homing_mode") or "none"
            modes[mode] = modes.get(mode, 0) + 1
        deviations = rewind_deviations(rs)
        applied = [r for r in faulty if fault_applied(r)]
        detected = sum(map(fault_detected, applied))
        alarms = sum(map(false_alarm, clean))
        trees[tree] = {
            "missions": n,
            "home": home,
            "home_rate": home / n if n else None,
            "home_rate_ci95": [lo, hi],
            "homing_modes": modes,
            "fault_missions": len(faulty),
            # missions that ended before their fault's time: nothing to detect
            "faults_not_applied": len(faulty) - len(applied),
            "fault_detected": detected,
            "fault_detection_rate": detected / len(applied) if applied else None,
            "clean_missions": len(clean),
            "false_alarms": alarms,
            "false_alarm_rate": alarms / len(clean) if clean else None,
            "missions_with_collisions": sum(1 for r in rs if int(r.get("collisions") or 0) > 0),
            "collisions": sum(int(r.get("collisions") or 0) for r in rs),
            "crashed": sum(1 for r in rs if r.get("status") == "crashed"),
            "timeouts": sum(1 for r in rs if r.get("status") == "timeout"),
            "final_distance_median_m": _percentile(
                [r.get("final_distance_to_start_m") for r in rs], 50
            ),
            "rewind_deviation_median_m": _percentile(deviations, 50),
            "rewind_deviation_p95_m": _percentile(deviations, 95),
            "mission_time_mean_s": _mean([r.get("mission_time_s") for r in rs]),
            "wall_time_mean_s": _mean(
                [r.get("campaign_wall_time_s") or r.get("wall_time_s") for r in rs]
            ),
        }
    return {"missions": len(rows), "trees": trees}


def _mean(values: Iterable[Any]) -> float | None:
    vals = [float(v) for v in values if isinstance(v, int | float) and math.isfinite(v)]
    return sum(vals) / len(vals) if vals else None

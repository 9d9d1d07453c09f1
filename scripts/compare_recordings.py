#!/usr/bin/env python
"""Are two mission recordings the same mission? For speed work that must not move results.

Compares every file of two recording directories (`ariadne run --record DIR`): byte for
byte, except JSON / JSONL files (events, state, keyframe index), which are compared after
dropping wall-clock fields (``wall``, ``time_s``, any key containing ``wall``) and
replacing durations in feedback text (``"..., 14 ms"``). ``mission.rrd`` holds wall-clock
stamps and is skipped. Exit status 0 when identical, 1 otherwise (the first differences
printed), 2 on bad arguments.

    .venv/bin/python scripts/compare_recordings.py runs/before runs/after
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

#: keys whose values are wall-clock times or durations, not mission results
WALL_KEYS = {
    "wall",
    "time_s",
    "wall_time_s",
    "startup_s",
    "executive_cpu_s",
    "telemetry_cpu_s",
    "telemetry_wait_s",
}
SKIPPED = {"mission.rrd"}
_MS = re.compile(r"[0-9.]+ ms\b")


def _strip(o: Any) -> Any:
    if isinstance(o, dict):
        return {k: _strip(v) for k, v in o.items() if k not in WALL_KEYS and "wall" not in k}
    if isinstance(o, list):
        return [_strip(v) for v in o]
    if isinstance(o, str):
        return _MS.sub("<ms>", o)
    return o


def _load(p: Path) -> Any:
    if p.suffix == ".jsonl":
        return [_strip(json.loads(line)) for line in p.read_text().splitlines() if line.strip()]
    return _strip(json.loads(p.read_text()))


def compare(a: Path, b: Path, show: int = 3) -> list[str]:
    """Differences between recordings ``a`` and ``b``, one line each (empty: identical)."""
    fa = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    fb = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    out = [f"only in {a if rel in fa else b}: {rel}" for rel in sorted(fa ^ fb)]
    for rel in sorted(fa & fb):
        if rel.name in SKIPPED:
            continue
        pa, pb = a / rel, b / rel
        if rel.suffix not in (".json", ".jsonl"):
            if pa.read_bytes() != pb.read_bytes():
                out.append(f"{rel}: bytes differ")
            continue
        ja, jb = _load(pa), _load(pb)
        if ja == jb:
            continue
        if isinstance(ja, list) and isinstance(jb, list):
            diff = [i for i, (x, y) in enumerate(zip(ja, jb, strict=False)) if x != y]
            out.append(f"{rel}: {len(diff)} lines differ, {len(ja)} vs {len(jb)} lines")
            out += [f"  line {i + 1}: {ja[i]} != {jb[i]}" for i in diff[:show]]
        else:
            out.append(f"{rel}: differs")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    args = ap.parse_args()
    for d in (args.a, args.b):
        if not d.is_dir():
            print(f"{d}: not a recording directory", file=sys.stderr)
            sys.exit(2)
    diff = compare(args.a, args.b)
    n = sum(1 for p in args.a.rglob("*") if p.is_file() and p.name not in SKIPPED)
    if diff:
        print("\n".join(diff))
        sys.exit(1)
    print(f"identical: {n} files ({', '.join(sorted(SKIPPED))} skipped)")


if __name__ == "__main__":
    main()

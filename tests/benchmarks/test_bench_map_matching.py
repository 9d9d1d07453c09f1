"""One map-matching correction (paper 3.2) with the configured window: target <= 50 ms.

Run with ``pytest tests/benchmarks/test_bench_map_matching.py --benchmark-enable``.
"""

from __future__ import annotations

import numpy as np

from perception.config import MapMatchingConfig
from perception.map_matching import MapMatcher
from tests.perception.test_map_matching import LOOP, loop_run, raycast


def test_bench_one_correction(benchmark) -> None:
    rng = np.random.default_rng(3)
    true, odom = loop_run(rng, laps=1)
    cfg = MapMatchingConfig()
    m = MapMatcher(cfg)
    # stop before a matching step so the benchmarked attempt sees a full window + static map
    for i, (t, o) in enumerate(zip(true, odom, strict=True)):
        m.update(o, raycast(t, LOOP, noise_m=0.02, rng=rng) if i % 2 == 0 else None)
    m.match(apply=False)  # warm up (scipy imports, numba)
    result = benchmark(m.match, apply=False)
    assert result.features_temporary >= cfg.min_features
    assert result.applied, result.reason
    if benchmark.stats is not None and benchmark.enabled:
        assert benchmark.stats.stats.median < 0.05

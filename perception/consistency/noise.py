"""Per-scan noise parameters of the consistency test (module docstring of
:mod:`perception.consistency`, step 4): (mu, sigma^2) from the "incremental" map, and their
cache across the checks of a mission."""

from __future__ import annotations

import numpy as np

from perception.config import ConsistencyConfig
from perception.consistency.pairs import MODE_EXACT, MODE_NOISE, pair_statistics
from perception.consistency.polygons import LocalPolygon, PolygonCache
from perception.consistency.statistics import half_normal_moments, z_threshold
from perception.geometry import FloatArray


def window_pairs(targets: np.ndarray, n: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Unordered pairs (a < b) of sequence positions inside the targets' windows [i-w, i+w)."""
    off = np.r_[np.arange(-w, 0), np.arange(1, w)]
    ti = np.repeat(targets, len(off))
    tj = ti + np.tile(off, len(targets))
    ok = (tj >= 0) & (tj < n)
    a, b = np.minimum(ti[ok], tj[ok]), np.maximum(ti[ok], tj[ok])
    key = np.unique(a * n + b)
    return key // n, key % n


def estimate_noise(
    polys: PolygonCache,
    poses_odom: FloatArray,
    targets: np.ndarray,
    config: ConsistencyConfig,
) -> tuple[FloatArray, FloatArray]:
    """Per-scan (mu, sigma^2) from the incremental map (module docstring, step 4).

    :param polys: local polygons of the whole (subsampled) sequence, in trajectory order.
    :param poses_odom: (n, 3) their odometry poses.
    :param targets: positions in the sequence to estimate for.
    :returns: (mu (T,), sigma^2 (T,)) for ``targets``.
    """
    n, w = len(poses_odom), config.noise_window
    prior_mu, prior_var = half_normal_moments(config.prior_variance_m2)
    mu = np.full(len(targets), prior_mu)
    var = np.full(len(targets), prior_var)
    if n < 2 or len(targets) == 0:
        return mu, var
    ua, ub = window_pairs(targets, n, w)
    idx = np.unique(np.concatenate([ua, ub, targets]))
    placed = polys.placed(idx, poses_odom[idx])
    pos = np.full(n, -1, dtype=np.int64)
    pos[idx] = np.arange(len(idx))
    pa_, pb_ = pos[ua], pos[ub]
    bb = placed.bbox
    overlap = (
        (bb[pa_, 0] <= bb[pb_, 2])
        & (bb[pb_, 0] <= bb[pa_, 2])
        & (bb[pa_, 1] <= bb[pb_, 3])
        & (bb[pb_, 1] <= bb[pa_, 3])
    )
    sel = np.flatnonzero(overlap)
    zq = z_threshold(config.noise_alpha)
    # pairs whose bounds keep them under the prior floor cannot change any (mu, sigma^2):
    # only the others need exact statistics (MODE_NOISE; needs zq >= 0)
    mode = MODE_NOISE if zq >= 0.0 else MODE_EXACT
    st = pair_statistics(
        placed, pa_[sel], pb_[sel], config.min_occluding_points, 0, mode, None, None,
        (zq, prior_var, prior_mu),
    )  # fmt: skip
    c, m_all, v_all, exact = st.count, st.mean_all, st.var_all, st.exact
    good = (c >= config.min_occluding_points) & (exact != 0)
    ua, ub, c, m_all, v_all = ua[sel][good], ub[sel][good], c[good], m_all[good], v_all[good]
    # pair (a, b) serves target i if the other scan is in i's window [i - w, i + w)
    tpos = np.full(n, -1, dtype=np.int64)
    tpos[targets] = np.arange(len(targets))
    rows_t, rows_p = [], []
    for me, other in ((ua, ub), (ub, ua)):
        d = other - me
        ok = (tpos[me] >= 0) & (d >= -w) & (d < w)
        rows_t.append(tpos[me][ok])
        rows_p.append(np.flatnonzero(ok))
    rt = np.concatenate(rows_t)
    rp = np.concatenate(rows_p)
    if len(rt) == 0:
        return mu, var
    np.maximum.at(var, rt, v_all[rp])  # sigma^2: the largest sample variance, >= prior
    np.maximum.at(mu, rt, m_all[rp] - np.sqrt(var[rt] / c[rp]) * zq)  # mu, >= prior
    return mu, var


class NoiseCache:
    """Per-scan noise parameters (mu, sigma^2) kept between checks of a growing map.

    They come from the incremental map (odometry poses and scans of the window), which SLAM
    re-optimisation does not change, so a mission re-uses them (homing paper IV: "most of
    the computations can be cached"). Keyed by the scan id, the ids of its window and the
    parameters that matter; a scan whose window changed (new keyframes) is recomputed. The
    scans' local polygons are kept too.
    """

    def __init__(self) -> None:
        self._values: dict[tuple[int, int, tuple[float, ...]], tuple[float, float]] = {}
        #: local free-space polygons by (scan id, max range), pose independent
        self.polygons: dict[tuple[int, float], LocalPolygon] = {}

    def __len__(self) -> int:
        return len(self._values)

    def get(self, key: tuple[int, int, tuple[float, ...]]) -> tuple[float, float] | None:
        return self._values.get(key)

    def put(self, key: tuple[int, int, tuple[float, ...]], value: tuple[float, float]) -> None:
        self._values[key] = value


def cached_noise(
    cache: NoiseCache,
    polys: PolygonCache,
    poses_odom: FloatArray,
    seq: np.ndarray,
    targets: np.ndarray,
    id_list: list[int],
    config: ConsistencyConfig,
) -> tuple[FloatArray, FloatArray]:
    n, w = len(seq), config.noise_window
    params = (
        config.max_range_m, float(w), config.noise_alpha, config.prior_variance_m2,
        float(config.min_occluding_points),
    )  # fmt: skip
    seq_ids = [id_list[int(k)] for k in seq]
    keys = [
        (seq_ids[int(t)], hash(tuple(seq_ids[max(0, int(t) - w) : min(n, int(t) + w)])), params)
        for t in targets
    ]
    mu = np.empty(len(targets))
    var = np.empty(len(targets))
    missing = []
    for u, key in enumerate(keys):
        hit = cache.get(key)
        if hit is None:
            missing.append(u)
        else:
            mu[u], var[u] = hit
    if missing:
        m = np.asarray(missing)
        mu[m], var[m] = estimate_noise(polys, poses_odom, targets[m], config)
        for u in missing:
            cache.put(keys[u], (float(mu[u]), float(var[u])))
    return mu, var

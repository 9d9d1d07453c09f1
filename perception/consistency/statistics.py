"""Statistical pieces of the consistency test (homing paper III-A, eq. 1), each unit-tested
against hand-computed values."""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import Any

import numpy as np


def half_normal_moments(s2: float) -> tuple[float, float]:
    """Mean and variance of |X|, X ~ N(0, s2): (sqrt(2 s2 / pi), s2 (1 - 2 / pi))."""
    return math.sqrt(2.0 * s2 / math.pi), s2 * (1.0 - 2.0 / math.pi)


def z_threshold(alpha: float) -> float:
    """One-sided critical value Phi^-1(1 - alpha) of the pairwise test."""
    return NormalDist().inv_cdf(1.0 - alpha)


def z_statistic(mean_d: float, n: int, mu: float, var: float) -> float:
    """z = (mean d - mu) / sqrt(var / n) (homing paper III-A; -inf for n = 0)."""
    if n <= 0:
        return -math.inf
    return (mean_d - mu) / math.sqrt(var / n)


def binomial_cutoff(r: int, p: float, alpha_prime: float) -> int:
    """Homing paper eq. 1: the smallest xi in [0, r] with P(Binom(r, p) > xi) <= alpha'.

    A scan with r tested pairs of which k failed is inconsistent if k > xi.
    """
    if r <= 0:
        return 0
    log_p, log_q = math.log(p), math.log1p(-p)
    lg_r = math.lgamma(r + 1)
    tail = 0.0  # P(X > xi), accumulated from the top
    for xi in range(r, -1, -1):
        # tail currently holds P(X > xi); if it already exceeds alpha', xi + 1 is the answer
        if tail > alpha_prime:
            return xi + 1
        pmf = math.exp(
            lg_r - math.lgamma(xi + 1) - math.lgamma(r - xi + 1) + xi * log_p + (r - xi) * log_q
        )
        tail += pmf
    return 0


def _binom_isf() -> Any:
    """scipy's ``binom.isf`` for 0 < q < 1 and n > 0: the ufunc it calls
    (``scipy.special._ufuncs._binom_isf``, Boost's quantile), without importing
    ``scipy.stats`` (about a second of start-up); ``binom.isf`` itself if scipy moves it."""
    try:
        from scipy.special._ufuncs import _binom_isf

        return lambda q, n, p: _binom_isf(q, n, p)
    except ImportError:  # pragma: no cover - another scipy layout
        from scipy.stats import binom

        return binom.isf


def binomial_cutoffs(r: np.ndarray, p: float, alpha_prime: float) -> np.ndarray:
    """Vectorised :func:`binomial_cutoff` (scipy's ``binom.isf``, the same definition)."""
    r = np.asarray(r, dtype=np.int64)
    out = np.zeros(r.shape, dtype=np.int64)
    pos = r > 0
    if pos.any():
        out[pos] = np.asarray(_binom_isf()(alpha_prime, r[pos], p), dtype=np.int64)
    return out

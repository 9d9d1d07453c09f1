"""Why a pair of scans failed the consistency test: the points, distances and z-score behind
one pairwise z-test (``ariadne check --explain``; issue 16).

For a pair (A, B) of a finished test (:func:`perception.consistency.check_consistency`) it
recomputes, with the test's own compiled geometry (:mod:`._geometry`: the polar lookup
``locate`` and the boundary walk ``boundary_distance``), the occluding endpoints of A that lie
inside B's free-space polygon and those of B inside A's, each with its inconsistency
distance d(p) to the other polygon's boundary (module docstring of
:mod:`perception.consistency`, steps 1-3), then the pair's statistic: the mean of d after
dropping the ``outliers_dropped`` largest, and the z-score against the noise (mu, sigma^2)
of whichever scan has the larger mu + 3 sigma (step 5; homing paper III-A). A real
misalignment shows as a wall of points a few decimetres inside the other's free space; a
person walking by as a small cluster.

The recomputation is exact (the test decides clearly passing pairs from bounds, never the
failing ones), so a pair the test failed is explained with ``failed`` true; the tests check
it on real data. Offline only (a user judging a verdict), never on a mission.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from perception.config import ConsistencyConfig
from perception.consistency._geometry import (
    S_CX,
    S_CY,
    V_X,
    V_Y,
    boundary_distance,
    locate,
)
from perception.consistency.check import ConsistencyResult
from perception.consistency.polygons import place_polygons, scan_polygon
from perception.consistency.statistics import z_threshold
from perception.errors import InputError
from perception.geometry import FloatArray
from perception.observation import LaserScan


@njit(cache=True, nogil=True)
def _inside_distances(P, lo, hi, j, V, S, voff, loff, lut, BB):  # type: ignore[no-untyped-def]
    """d(p) (m) of the points ``P[lo:hi]`` inside polygon ``j``; -1 for points outside."""
    out = np.full(hi - lo, -1.0)
    for q in range(lo, hi):
        k = locate(P[q, 0], P[q, 1], j, V, S, voff, loff, lut)
        if k >= 0:
            out[q - lo] = boundary_distance(P[q, 0], P[q, 1], j, k, V, S, voff, BB)
    return out


@dataclass(slots=True)
class PairExplanation:
    """One pairwise z-test, explained (map frame, metres).

    :param scan_a, scan_b: the scans' ids (as the test reports them).
    :param occluding_points: endpoints of either scan inside the other's polygon.
    :param tested: ``occluding_points >= min_occluding_points`` (else the pair is not tested).
    :param points_used: distances left after dropping the ``outliers_dropped`` largest.
    :param mean_distance_m: their mean, m (the pair statistic).
    :param noise_mean_m, noise_var_m2, noise_from: the noise (mu m, sigma^2 m^2) the pair is
        tested against and the scan it comes from.
    :param z, z_threshold: the z-score and the cut-off Phi^-1(1 - alpha); ``failed``: z > it.
    :param a_in_b, b_in_a: (n, 2) the occluding points of A inside B's polygon and back.
    :param d_a_in_b, d_b_in_a: (n,) their distances to the other polygon's boundary, m.
    :param polygon_a, polygon_b: (m, 2) the free-space polygons, viewpoint first.
    :param points_a, points_b: (k, 2) all valid endpoints of the scans.
    """

    scan_a: int
    scan_b: int
    occluding_points: int
    tested: bool
    points_used: int
    mean_distance_m: float
    noise_mean_m: float
    noise_var_m2: float
    noise_from: int
    z: float
    z_threshold: float
    failed: bool
    a_in_b: FloatArray
    b_in_a: FloatArray
    d_a_in_b: FloatArray
    d_b_in_a: FloatArray
    polygon_a: FloatArray
    polygon_b: FloatArray
    points_a: FloatArray
    points_b: FloatArray

    def summary(self, points: bool = False) -> dict[str, Any]:
        """JSON-friendly; with ``points`` the occluding points and their distances too."""
        out: dict[str, Any] = {
            "scans": [self.scan_a, self.scan_b],
            "failed": self.failed,
            "z": self.z,
            "z_threshold": self.z_threshold,
            "mean_distance_m": self.mean_distance_m,
            "points_used": self.points_used,
            "occluding_points": self.occluding_points,
            "a_in_b": len(self.a_in_b),
            "b_in_a": len(self.b_in_a),
            "max_distance_m": float(
                max(self.d_a_in_b.max(initial=0.0), self.d_b_in_a.max(initial=0.0))
            ),
            "noise_mean_m": self.noise_mean_m,
            "noise_sigma_m": float(np.sqrt(self.noise_var_m2)),
            "noise_from": self.noise_from,
        }
        if points:
            out["a_in_b_points"] = np.column_stack([self.a_in_b, self.d_a_in_b]).tolist()
            out["b_in_a_points"] = np.column_stack([self.b_in_a, self.d_b_in_a]).tolist()
        return out


def _world_points(scan: LaserScan, pose: FloatArray) -> FloatArray:
    pts = scan.points()
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.asarray(pts @ np.array([[c, s], [-s, c]]) + pose[:2], dtype=np.float64)


class PairExplainer:
    """Explains pairs of a finished test over ``scans`` at ``poses_map`` with ``ids``.

    :param result: the test's result (its per-scan noise, ``scan_stats``, is needed).
    :param config: the settings the test ran with (``max_range_m``, the drop, alpha).
    :raises InputError: a result without per-scan statistics (nothing was tested).
    """

    def __init__(
        self,
        poses_map: FloatArray,
        scans: Sequence[LaserScan],
        ids: Sequence[int],
        result: ConsistencyResult,
        config: ConsistencyConfig,
    ) -> None:
        st = result.scan_stats
        if st is None:
            raise InputError("the consistency test tested no scan: no pair to explain")
        self.poses = np.asarray(poses_map, dtype=np.float64).reshape(-1, 3)
        self.scans = scans
        self.config = config
        self.index = {int(i): k for k, i in enumerate(ids)}
        self.noise = {
            int(i): (float(m), float(v))
            for i, m, v in zip(st.ids, st.noise_mean_m, st.noise_var_m2, strict=True)
        }
        self.zth = float(z_threshold(config.alpha))

    @property
    def tested_ids(self) -> list[int]:
        return list(self.noise)

    def explain(self, a: int, b: int) -> PairExplanation:
        """The pair of scan ids ``a``, ``b`` (both tested by the test).

        :raises InputError: an id the test did not test.
        """
        for s in (a, b):
            if s not in self.noise:
                raise InputError(f"scan {s} was not tested (tested: {len(self.noise)} scans)")
        ka, kb = self.index[a], self.index[b]
        pa = scan_polygon(self.scans[ka], self.config.max_range_m)
        pb = scan_polygon(self.scans[kb], self.config.max_range_m)
        if pa is None or pb is None:  # tested scans have polygons; kept for safety
            raise InputError(f"scan {a if pa is None else b} has no free-space polygon")
        placed = place_polygons([pa, pb], self.poses[[ka, kb]], prefilters=False)
        P, poff = placed.P, placed.poff
        args = (placed.V, placed.S, placed.voff, placed.loff, placed.lut, placed.BB)
        d_ab = _inside_distances(P, poff[0], poff[1], 1, *args)
        d_ba = _inside_distances(P, poff[1], poff[2], 0, *args)
        in_ab, in_ba = d_ab >= 0, d_ba >= 0
        d = np.sort(np.concatenate([d_ab[in_ab], d_ba[in_ba]]))
        count = len(d)
        cfg = self.config
        kept = d[: max(count - cfg.outliers_dropped, 0)]
        (mu_a, var_a), (mu_b, var_b) = self.noise[a], self.noise[b]
        # the scan with the larger mu + 3 sigma sets the pair's null distribution (Consist)
        use_b = mu_b + 3.0 * np.sqrt(var_b) > mu_a + 3.0 * np.sqrt(var_a)
        mu, var = (mu_b, var_b) if use_b else (mu_a, var_a)
        tested = count >= cfg.min_occluding_points
        mean = float(kept.mean()) if len(kept) else 0.0
        z = float((mean - mu) / np.sqrt(var / len(kept))) if len(kept) and tested else -np.inf
        V, S, voff = placed.V, placed.S, placed.voff

        def polygon(j: int) -> FloatArray:
            rows = V[voff[j] : voff[j + 1]]
            return np.vstack([[S[j, S_CX], S[j, S_CY]], rows[:, [V_X, V_Y]]])

        return PairExplanation(
            scan_a=a,
            scan_b=b,
            occluding_points=count,
            tested=bool(tested),
            points_used=len(kept),
            mean_distance_m=mean,
            noise_mean_m=float(mu),
            noise_var_m2=float(var),
            noise_from=b if use_b else a,
            z=z,
            z_threshold=self.zth,
            failed=bool(tested and z > self.zth),
            a_in_b=P[poff[0] : poff[1]][in_ab],
            b_in_a=P[poff[1] : poff[2]][in_ba],
            d_a_in_b=d_ab[in_ab],
            d_b_in_a=d_ba[in_ba],
            polygon_a=polygon(0),
            polygon_b=polygon(1),
            points_a=_world_points(self.scans[ka], self.poses[ka]),
            points_b=_world_points(self.scans[kb], self.poses[kb]),
        )

    def pairs_of(self, scan: int) -> list[PairExplanation]:
        """Every pair of ``scan`` the test tested (enough occluding points), by z, largest
        first: why scan N passed or failed the cascaded test."""
        if scan not in self.noise:
            raise InputError(f"scan {scan} was not tested (tested: {len(self.noise)} scans)")
        k = self.index[scan]
        reach = 2.0 * self.config.max_range_m  # polygons farther apart cannot overlap
        out = []
        for other in self.noise:
            if other == scan:
                continue
            if np.hypot(*(self.poses[self.index[other], :2] - self.poses[k, :2])) > reach:
                continue
            e = self.explain(scan, other)
            if e.tested:
                out.append(e)
        return sorted(out, key=lambda e: -e.z)


def plot_pair(e: PairExplanation, out: Any, title: str = "") -> None:
    """PNG of one pair: both scans' endpoints and free-space polygons, the occluding points
    of each inside the other's polygon coloured by their distance d(p), the largest labelled,
    and the pair's statistic and z-score in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 8))
    for poly, pts, colour, sid in (
        (e.polygon_a, e.points_a, "tab:blue", e.scan_a),
        (e.polygon_b, e.points_b, "tab:green", e.scan_b),
    ):
        ring = np.vstack([poly, poly[:1]])
        ax.fill(ring[:, 0], ring[:, 1], color=colour, alpha=0.08, lw=0)
        ax.plot(ring[:, 0], ring[:, 1], "-", color=colour, lw=0.5, alpha=0.6)
        ax.plot(pts[:, 0], pts[:, 1], ".", ms=2, color=colour, label=f"scan {sid}")
        ax.plot(poly[0, 0], poly[0, 1], "^", ms=9, color=colour)
    d_all = np.concatenate([e.d_a_in_b, e.d_b_in_a])
    vmax = float(d_all.max(initial=0.05))
    sc = None
    for pts, dist, marker, name in (
        (e.a_in_b, e.d_a_in_b, "o", f"{e.scan_a} in {e.scan_b}'s free space"),
        (e.b_in_a, e.d_b_in_a, "s", f"{e.scan_b} in {e.scan_a}'s free space"),
    ):
        if len(pts):
            sc = ax.scatter(
                pts[:, 0], pts[:, 1], c=dist, cmap="autumn_r", vmin=0.0, vmax=vmax, s=22,
                marker=marker, edgecolors="k", linewidths=0.3, label=name, zorder=3,
            )  # fmt: skip
    if sc is not None:
        fig.colorbar(sc, ax=ax, shrink=0.7, label="distance inside the other's free space d [m]")
    pts_all = np.vstack([e.a_in_b, e.b_in_a])
    for q in np.argsort(-d_all)[:1]:  # the deepest point
        ax.annotate(f"{d_all[q]:.2f}", pts_all[q], fontsize=7, xytext=(3, 3),
                    textcoords="offset points")  # fmt: skip
    verdict = "FAILED" if e.failed else "passed"
    ax.set_title(
        (title + ": " if title else "")
        + f"scans {e.scan_a} / {e.scan_b}: z = {e.z:.2f} vs {e.z_threshold:.2f} ({verdict})\n"
        f"mean d {e.mean_distance_m:.3f} m over {e.points_used} of {e.occluding_points}"
        " occluding points (largest dropped)\n"
        f"noise mu {e.noise_mean_m:.3f} m, sigma {np.sqrt(e.noise_var_m2):.3f} m"
        f" (scan {e.noise_from})",
        fontsize=9,
    )
    # the view: both free-space polygons (max range) and the occluding points, not every
    # far endpoint
    box = np.vstack([e.polygon_a, e.polygon_b, pts_all])
    lo, hi = box.min(axis=0) - 1.0, box.max(axis=0) + 1.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=7, markerscale=2)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)

"""Free-space polygons of scans (Consist's rule, module docstring of
:mod:`perception.consistency`, step 1): local polygons, placed polygons as the kernels' flat
arrays, candidate pairs by bounding box, and the lazily built polygons of a test's sequence.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from perception.errors import InputError
from perception.geometry import FloatArray
from perception.observation import LaserScan

#: Occluding points must lie this much inside max range (Consist: maxRange - 1e-5).
_RANGE_EPS_M = 1e-5
#: Consecutive kept beams further apart than this get two virtual vertices next to the
#: viewpoint so every wedge stays convex (the polygon has no free space in such a gap).
_MAX_WEDGE_RAD = math.pi / 2
#: Cells of the per-scan candidate raster (see :mod:`._polygon_kernels`).
_RASTER_CELLS = 2048


@dataclass(slots=True)
class LocalPolygon:
    """Free-space polygon of one scan in its sensor frame.

    :param x, y: (m,) vertices in bearing order (m >= 2), metres.
    :param pa: (m,) pseudo-angles of the vertices measured from ``ref_rad``.
    :param occluding: (m,) True for real endpoints within max range (the points tested).
    :param ref_rad: reference bearing (just before the first vertex), radians.
    :param seam: the polygon spans more than pi.
    :param ux, uy, rho: (m,) unit bearing and range of each vertex.
    :param il2: (m,) 1 / squared length of the edge to the next vertex (0 for the last).
    :param lut: wedge lookup table over the pseudo-angle, ``lscale`` bins per unit from pa[0].
    """

    x: FloatArray
    y: FloatArray
    pa: FloatArray
    occluding: np.ndarray
    ref_rad: float
    seam: bool
    ux: FloatArray
    uy: FloatArray
    rho: FloatArray
    il2: FloatArray
    lut: np.ndarray
    lscale: float


def scan_polygon(scan: LaserScan, max_range_m: float) -> LocalPolygon | None:
    """Consist's polygon rule (module docstring, step 1); None if fewer than 2 valid beams."""
    a = np.asarray(scan.angles_rad, dtype=np.float64)
    r = np.asarray(scan.ranges_m, dtype=np.float64)
    if a.shape != r.shape:
        raise InputError(f"scan has {len(a)} angles but {len(r)} ranges")
    with np.errstate(invalid="ignore"):
        valid = scan.valid_mask() & np.isfinite(a)
    a, r = a[valid], r[valid]
    if len(a) < 2:
        return None
    from perception.consistency import _polygon_kernels as kern

    # one compiled call (sorting, clamping, virtual vertices next to the viewpoint across
    # gaps wider than _MAX_WEDGE_RAD, pseudo-angles, the wedge lookup table)
    x, y, pa, occ, ref, seam, ux, uy, rc, il2, lut, lscale = kern.local_polygon(
        a, r, float(max_range_m), _RANGE_EPS_M, _MAX_WEDGE_RAD
    )
    if len(x) < 2:
        return None
    return LocalPolygon(x, y, pa, occ, float(ref), bool(seam), ux, uy, rc, il2, lut, lscale)


@dataclass(slots=True)
class PlacedPolygons:
    """Polygons of a set of scans placed in one frame: the kernels' flat arrays.

    See :mod:`perception.consistency._geometry` for the layout of ``V``, ``S``, ``lut``, ``P``.
    """

    V: FloatArray
    S: FloatArray
    voff: np.ndarray
    loff: np.ndarray
    lut: np.ndarray
    P: FloatArray
    poff: np.ndarray
    R: np.ndarray
    roff: np.ndarray
    rdim: np.ndarray
    rcell: FloatArray
    BB: FloatArray

    @property
    def bbox(self) -> FloatArray:
        """(n, 4) xmin, ymin, xmax, ymax."""
        return self.S[:, 5:9]

    def kernel_args(self) -> tuple[Any, ...]:
        return (
            self.P, self.poff, self.V, self.S, self.voff, self.loff, self.lut,
            self.R, self.roff, self.rdim, self.rcell, self.BB,
        )  # fmt: skip


LocalArrays = tuple[FloatArray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, FloatArray,
                    FloatArray, np.ndarray]  # fmt: skip


def local_arrays(polys: Sequence[LocalPolygon]) -> LocalArrays:
    """The pose-independent flat arrays of a set of local polygons (for :func:`place_polygons`;
    the noise and the pairwise stage of a full test place the same set twice)."""
    n = len(polys)
    voff = np.zeros(n + 1, dtype=np.int64)
    np.cumsum([len(p.x) for p in polys], out=voff[1:])
    loff = np.zeros(n + 1, dtype=np.int64)
    np.cumsum([len(p.lut) for p in polys], out=loff[1:])
    cat = np.concatenate
    L = np.empty((int(voff[-1]), 7))
    for c, name in enumerate(("x", "y", "pa", "ux", "uy", "rho", "il2")):
        L[:, c] = cat([getattr(p, name) for p in polys])
    occ = cat([p.occluding for p in polys])
    lut = cat([p.lut for p in polys])
    ref = np.array([p.ref_rad for p in polys])
    lscale = np.array([p.lscale for p in polys])
    seam = np.array([p.seam for p in polys], dtype=np.bool_)
    return L, occ, voff, loff, lut, ref, lscale, seam


def place_polygons(
    polys: Sequence[LocalPolygon] | None,
    poses: FloatArray,
    local: LocalArrays | None = None,
    prefilters: bool = True,
) -> PlacedPolygons:
    """Transform local polygons to the frame of ``poses`` (n, 3) (laser poses).

    :param polys: the polygons (None when ``local`` is given).
    :param local: ``local_arrays(polys)`` when already at hand.
    :param prefilters: build the pair kernel's candidate rasters; without (for few pairs) each
        scan gets a one-cell raster.
    """
    from perception.consistency import _polygon_kernels as kern

    if local is None:
        if polys is None:
            raise TypeError("place_polygons: give the polygons, or their local arrays")
        local = local_arrays(polys)
    L, occ, voff, loff, lut, ref, lscale, seam = local
    n = len(voff) - 1
    poses = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).reshape(n, 3))
    V, S, P, poff = kern.place(L, occ, voff, ref, lscale, seam, poses)
    if prefilters:
        R, roff, rdim, rcell = kern.build_rasters(V, S, voff, loff, lut, _RASTER_CELLS)
    else:
        R, roff = np.ones(n, dtype=np.uint8), np.arange(n + 1, dtype=np.int64)
        rdim, rcell = np.ones((n, 2), dtype=np.int64), np.full(n, np.inf)
    BB = kern.block_boxes(V)
    return PlacedPolygons(V, S, voff, loff, lut, P, poff, R, roff, rdim, rcell, BB)


def bbox_overlap_pairs(bbox: FloatArray) -> tuple[np.ndarray, np.ndarray]:
    """All pairs i < j whose bounding boxes overlap (closed intervals, as Consist)."""
    n = len(bbox)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    ii, jj = [], []
    chunk = max(1, 4_000_000 // n)
    for s in range(0, n, chunk):
        b = bbox[s : s + chunk]
        ok = (
            (b[:, None, 0] <= bbox[None, :, 2])
            & (bbox[None, :, 0] <= b[:, None, 2])
            & (b[:, None, 1] <= bbox[None, :, 3])
            & (bbox[None, :, 1] <= b[:, None, 3])
        )
        ok &= np.arange(s, s + len(b))[:, None] < np.arange(n)[None, :]
        a, c = np.nonzero(ok)
        ii.append(a + s)
        jj.append(c)
    return np.concatenate(ii).astype(np.int64), np.concatenate(jj).astype(np.int64)


class PolygonCache:
    """Builds the local polygons of the sequence lazily (path-local tests need few).

    :param scans: all scans; ``seq`` (n,) the rows of the test's sequence.
    :param ids: ids of all scans (with ``keep``).
    :param keep: polygons kept across calls, keyed by (scan id, max range): a mission's
        :attr:`perception.consistency.NoiseCache.polygons`.
    """

    def __init__(
        self,
        scans: Sequence[LaserScan],
        seq: np.ndarray,
        max_range_m: float,
        ids: list[int] | None = None,
        keep: dict[tuple[int, float], LocalPolygon] | None = None,
    ) -> None:
        self._scans, self._seq, self._r = scans, seq, max_range_m
        self._cache: dict[int, LocalPolygon] = {}
        self._ids, self._keep = ids, keep
        self._local: tuple[bytes, LocalArrays] | None = None

    def placed(
        self, positions: np.ndarray, poses: FloatArray, prefilters: bool = True
    ) -> PlacedPolygons:
        """The polygons at sequence ``positions`` placed at ``poses`` (the flat local arrays
        of the last set are kept: a full test places the same set at two poses)."""
        key = np.asarray(positions, dtype=np.int64).tobytes()
        if self._local is None or self._local[0] != key:
            if self._keep is None:  # nothing to keep between calls: one compiled call
                self._local = (key, self._batch(positions))
            else:
                self._local = (key, local_arrays([self[int(k)] for k in positions]))
        return place_polygons(None, poses, self._local[1], prefilters)

    def _batch(self, positions: np.ndarray) -> LocalArrays:
        from perception.consistency import _polygon_kernels as kern

        rows = [int(self._seq[int(k)]) for k in positions]
        scans = [self._scans[k] for k in rows]
        for k, sc in zip(rows, scans, strict=True):
            if np.shape(sc.angles_rad) != np.shape(sc.ranges_m):
                raise InputError(
                    f"scan {k} has {len(sc.angles_rad)} angles but {len(sc.ranges_m)} ranges"
                )
        aoff = np.zeros(len(scans) + 1, dtype=np.int64)
        np.cumsum([len(sc.ranges_m) for sc in scans], out=aoff[1:])
        cat = np.concatenate
        *local, ok = kern.local_arrays_batch(
            cat([np.asarray(sc.angles_rad, dtype=np.float64) for sc in scans]),
            cat([np.asarray(sc.ranges_m, dtype=np.float64) for sc in scans]),
            aoff,
            np.array([sc.range_min_m for sc in scans], dtype=np.float64),
            np.array([sc.range_max_m for sc in scans], dtype=np.float64),
            float(self._r), _RANGE_EPS_M, _MAX_WEDGE_RAD,
        )  # fmt: skip
        if not ok.all():  # cannot happen for usable scans
            raise InputError(f"scan {rows[int(np.argmin(ok))]} has fewer than 2 valid beams")
        return tuple(local)

    def __getitem__(self, k: int) -> LocalPolygon:
        p = self._cache.get(k)
        if p is not None:
            return p
        key = None
        if self._keep is not None and self._ids is not None:
            key = (self._ids[int(self._seq[k])], self._r)
            p = self._keep.get(key)
        if p is None:
            p = scan_polygon(self._scans[int(self._seq[k])], self._r)
            if p is None:  # cannot happen for usable scans
                raise InputError(f"scan {int(self._seq[k])} has fewer than 2 valid beams")
            if key is not None and self._keep is not None:
                self._keep[key] = p
        self._cache[k] = p
        return p

"""The ``levels`` generator: two levels joined by a ramp, a gallery over an underpass.

Depth-camera paper IV: "a multi-level environment" whose robot drives under an underpass and
on an upper level. Layout (positions, widths and sizes drawn from the seed):

- level 0 (``lower``, floor at 0 m, 2.2 m headroom): a start room, a corridor east to the
  foot of the ramp, a corridor north from it (the *underpass*) to a lower room, and a
  corridor back west and south to the start room, so the lower level is a loop;
- the ramp: a 1.6 m corridor north from the east end of the lower corridor, rising
  ``UPPER_FLOOR_M`` at the ``incline`` option (degrees, default 15); its cells belong to
  both levels;
- level 1 (``upper``, floor at 1.3 m, 2.0 m headroom): a loop — a landing at the top of the
  ramp, a gallery west from it over the underpass corridor (there the lower corridor's
  headroom drops to 1.0 m: the slab of the gallery above), an upper room, a second gallery
  back east over the underpass corridor and a corridor down to the landing — and a dead-end
  room off it;
- uneven floors everywhere: a smooth random height field of amplitude ``roughness`` (m,
  default 0.03), on the ramp too.

The robot starts in the lower start room facing east along the corridor.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from mission.hardware.sim.generators import RESOLUTION_M, Carver
from mission.hardware.sim.terrain import Level, Terrain
from mission.hardware.sim.world import World
from perception.geometry import Pose2
from perception.grid import FREE, OCCUPIED, GridMap

UPPER_FLOOR_M = 1.3
LOWER_HEADROOM_M = 2.2
UPPER_HEADROOM_M = 2.0
SLAB_M = 0.3  # between a lower ceiling and the floor of the level above
RAMP_WIDTH_M = 1.6


def smooth_field(
    rng: np.random.Generator, shape: tuple[int, int], res: float, amplitude: float
) -> NDArray[np.float64]:
    """(H, W) smooth random heights in [-amplitude, amplitude]: a sum of Gaussian bumps
    (1-2.5 m wide) normalised to the amplitude."""
    h, w = shape
    if amplitude <= 0:
        return np.zeros(shape)
    y = (np.arange(h) + 0.5) * res
    x = (np.arange(w) + 0.5) * res
    out = np.zeros(shape)
    n = max(8, int(h * w * res * res / 12.0))
    for cx, cy, s, a in zip(
        rng.uniform(0, w * res, n),
        rng.uniform(0, h * res, n),
        rng.uniform(1.0, 2.5, n),
        rng.uniform(-1.0, 1.0, n),
        strict=True,
    ):
        out += a * np.exp(-((x[None, :] - cx) ** 2 + (y[:, None] - cy) ** 2) / (2 * s * s))
    peak = float(np.abs(out).max())
    return out * (amplitude / peak) if peak > 0 else out


def levels(seed: int, incline: float = 15.0, roughness: float = 0.03) -> World:
    """Levels: two levels joined by a ramp, an upper gallery over a low underpass.

    ``incline`` is the ramp's slope in degrees (3-35), ``roughness`` the amplitude of the
    uneven floors in metres (0-0.1). See the module docstring for the layout.
    """
    if not (3.0 <= incline <= 35.0):
        from mission.errors import WorldError

        raise WorldError(f"levels: incline must be 3-35 degrees, got {incline}")
    if not (0.0 <= roughness <= 0.1):
        from mission.errors import WorldError

        raise WorldError(f"levels: roughness must be 0-0.1 m, got {roughness}")
    rng = np.random.default_rng([seed, 909])
    z1 = UPPER_FLOOR_M
    ramp_len = z1 / math.tan(math.radians(incline))
    w1 = float(rng.uniform(1.4, 1.8))  # lower corridor
    wu = float(rng.uniform(1.4, 1.7))  # underpass corridor
    wg = float(rng.uniform(1.4, 1.7))  # upper gallery
    yc1 = 4.0 + float(rng.uniform(-0.4, 0.4))
    x_u = float(rng.uniform(15.0, 18.0))  # underpass corridor centre
    x_r = x_u + float(rng.uniform(7.5, 9.0))  # ramp centre
    y_ramp0 = yc1 + w1 / 2 - 0.05
    y_top = y_ramp0 + ramp_len
    y_g = y_top + 1.5  # the first gallery leaves the landing here
    y_g2 = y_g + float(rng.uniform(3.2, 4.0))  # the second gallery, closing the upper loop
    y_n0 = y_g2 + wg / 2 + float(rng.uniform(2.0, 3.0))  # the lower room north of both
    width = x_r + 4.0
    height = y_n0 + 7.0
    lower, upper = Carver(width, height), Carver(width, height)
    res = RESOLUTION_M

    # level 0: start room, corridor east, underpass corridor north, room, the way back
    sx0, sy0 = 1.5, yc1 - 2.0 + float(rng.uniform(-0.3, 0.3))
    lower.rect(sx0, sy0, sx0 + float(rng.uniform(4.0, 5.0)), sy0 + 4.0)
    lower.rect(sx0 + 1.0, yc1 - w1 / 2, x_r + RAMP_WIDTH_M / 2, yc1 + w1 / 2)
    lower.rect(x_u - wu / 2, yc1, x_u + wu / 2, y_n0 + 0.2)
    nw, nd = float(rng.uniform(5.0, 7.0)), float(rng.uniform(4.0, 5.0))
    lower.rect(x_u - nw / 2, y_n0, x_u + nw / 2, y_n0 + nd)
    y_c3 = y_n0 + float(rng.uniform(1.0, nd - 1.0))
    x_c2 = sx0 + 1.2
    w3 = float(rng.uniform(1.4, 1.7))
    lower.rect(x_c2 - w3 / 2, y_c3 - w3 / 2, x_u - nw / 2 + 0.2, y_c3 + w3 / 2)
    lower.rect(x_c2 - w3 / 2, sy0 + 3.8, x_c2 + w3 / 2, y_c3 + w3 / 2)
    # the ramp (both levels)
    ramp_box = (x_r - RAMP_WIDTH_M / 2, y_ramp0, x_r + RAMP_WIDTH_M / 2, y_top)
    for carver in (lower, upper):
        carver.rect(ramp_box[0], ramp_box[1] - 0.05, ramp_box[2], ramp_box[3] + 0.05)
    # level 1: a loop over the underpass corridor (landing, gallery west, the upper room,
    # gallery back east, corridor down to the landing) and a dead-end room off it
    upper.rect(x_r - 1.6, y_top, x_r + 1.6, y_top + 3.0)
    x_w1 = float(rng.uniform(10.0, 12.0))
    upper.rect(x_w1, y_g - wg / 2, x_r, y_g + wg / 2)
    rw = float(rng.uniform(4.0, 5.0))
    upper.rect(x_w1 - rw + 0.2, y_g - 1.8, x_w1 + 0.2, y_g2 + wg / 2)
    upper.rect(x_w1, y_g2 - wg / 2, x_r + wg / 2, y_g2 + wg / 2)
    upper.rect(x_r - wg / 2, y_top + 2.8, x_r + wg / 2, y_g2 + wg / 2)
    upper.rect(x_r - 2.6, y_g2 + wg / 2 - 0.1, x_r - 0.6, y_g2 + wg / 2 + 2.0)

    free0 = lower.finish() == FREE
    free1 = upper.finish() == FREE
    shape = free0.shape
    yy = (np.arange(shape[0]) + 0.5) * res
    xx = (np.arange(shape[1]) + 0.5) * res
    ramp = (
        (xx[None, :] >= ramp_box[0])
        & (xx[None, :] <= ramp_box[2])
        & (yy[:, None] >= ramp_box[1] - 0.05)
        & (yy[:, None] <= ramp_box[3] + 0.05)
    )
    ramp &= free0 & free1
    rise = np.clip((yy[:, None] - y_ramp0) / ramp_len, 0.0, 1.0) * z1 * np.ones((1, shape[1]))
    bumps = smooth_field(rng, shape, res, roughness)
    # on the ramp the unevenness is blended between its two ends, so the ramp keeps its
    # incline and meets the uneven floors at both ends without a step
    r_lo = min(max(int(y_ramp0 / res) - 1, 0), shape[0] - 1)
    r_hi = min(int(y_top / res) + 1, shape[0] - 1)
    s_ramp = np.clip((yy[:, None] - y_ramp0) / ramp_len, 0.0, 1.0)
    blend = (1.0 - s_ramp) * bumps[r_lo][None, :] + s_ramp * bumps[r_hi][None, :]
    bumps = np.where(ramp, blend, bumps)
    floor0 = bumps + np.where(ramp, rise, 0.0)
    floor1 = bumps + np.where(ramp, rise, z1)
    head0 = np.full(shape, LOWER_HEADROOM_M)
    head1 = np.full(shape, UPPER_HEADROOM_M)
    # under the upper level (0.6 m around its own cells) the lower ceiling is the slab's
    # underside: the lower corridor there is the underpass
    from scipy import ndimage

    upper_only = free1 & ~ramp
    near_upper = ndimage.distance_transform_edt(~upper_only) * res <= 0.6
    low = free0 & near_upper & ~ramp
    head0 = np.where(low, np.minimum(head0, z1 - SLAB_M - floor0 + bumps), head0)
    terrain = Terrain(
        [Level("lower", free0, floor0, head0), Level("upper", free1, floor1, head1)], res
    )
    union = terrain.union_free()
    grid = GridMap(np.where(union, FREE, OCCUPIED).astype(np.int8), res, (0.0, 0.0))
    labels, n_low = ndimage.label(low)
    underpasses = []
    for i in range(1, n_low + 1):
        rows, cols = np.nonzero(labels == i)
        box = [cols.min() * res, rows.min() * res, (cols.max() + 1) * res, (rows.max() + 1) * res]
        underpasses.append({"box": [round(float(v), 3) for v in box], "headroom_m": z1 - SLAB_M})
    features = {
        "levels": [
            {"name": "lower", "floor_m": 0.0, "headroom_m": LOWER_HEADROOM_M},
            {"name": "upper", "floor_m": z1, "headroom_m": UPPER_HEADROOM_M},
        ],
        "ramps": [{"box": [round(v, 3) for v in ramp_box], "incline_deg": incline, "rise_m": z1}],
        "underpasses": underpasses,
        # centre lines (world frame, m) for scripted drives: start -> top of the ramp, and
        # the upper loop from the landing (west, the room, back east, down to the landing)
        "route_up": [[sx0 + 1.2, yc1], [x_r, yc1], [x_r, y_top + 0.8]],
        "upper_loop": [
            [x_r, y_g],
            [x_w1 - 1.0, y_g],
            [x_w1 - 1.0, y_g2],
            [x_r, y_g2],
            [x_r, y_g],
        ],
        "roughness_m": roughness,
    }
    start = Pose2(sx0 + 1.2, yc1, 0.0)
    world = World("levels", grid, UPPER_HEADROOM_M, start, seed, "generator:levels", features)
    world.terrain = terrain
    return world

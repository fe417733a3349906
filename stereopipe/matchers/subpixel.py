"""Sub-pixel refinement of a disparity map against the full-resolution matching cost (CFP-Net's output).

The network regresses its disparity from a cost volume built at a quarter of the resolution and
upsampled, so its estimates are often a pixel or so off where the full-resolution images would say
better (bad-1 30 % against SGM's 16 % on the held-out table, MODEL_CARD.md). This refinement keeps
the network as the prior and lets the images decide the last pixel: per pixel it compares the cost of
the integer disparities ``round(d) + k`` for ``|k| <= radius``, takes the cheapest and fits a parabola
through it and its two neighbours for the sub-pixel part. Where the cost curve has no clear minimum (its
best and second-best values closer than ``min_gap``: texture too weak or repeated to decide) the
network's value stays.

The cost is the fusion's (:mod:`stereopipe.fusion.features`): 5x5 census Hamming distance plus truncated
absolute differences of grey level and x-derivative, each averaged over a ``window`` x ``window`` box and
scaled to [0, 1]. ``radius = 1``, ``window = 11`` and ``min_gap = 0.01`` were chosen on the training
families (Middlebury 2005/2006 and the KITTI 2012 frames: radius 0 to 3, windows 3 to 13, gaps 0 to
0.06; MODEL_CARD.md, "Sub-pixel refinement").
"""

from __future__ import annotations

import numpy as np

from stereopipe.config import CFPNET_SUBPIXEL
from stereopipe.fusion.features import _signal, census, census_cost, grey, matching_cost

#: the ways :class:`~stereopipe.matchers.cfpnet.CFPNetMatcher` can finish its disparity (the configuration's)
SUBPIXEL_METHODS: tuple[str, ...] = CFPNET_SUBPIXEL
#: integer offsets searched around the rounded disparity (px), the cost's box (px) and the cost margin
#: that decides
SUBPIXEL_RADIUS = 1
SUBPIXEL_WINDOW = 11
SUBPIXEL_MIN_GAP = 0.01


def refine_against_cost(disparity: np.ndarray, left: np.ndarray, right: np.ndarray,
                        radius: int = SUBPIXEL_RADIUS, min_gap: float = SUBPIXEL_MIN_GAP,
                        window: int = SUBPIXEL_WINDOW) -> np.ndarray:
    """H x W float32 disparity (px, NaN invalid) of the rectified pair ``left``/``right`` (H x W x 3 uint8
    RGB or H x W grey, disparity along x), moved to the cheapest of ``round(d) + k``, ``|k| <= radius``,
    plus its parabola's sub-pixel offset (within ±0.5 px), where that minimum is clear by ``min_gap``;
    elsewhere, and on NaN pixels, the input. ``window``: the box (px) the pixel costs are averaged over."""
    d = np.asarray(disparity, dtype=np.float32)
    valid = np.isfinite(d)
    if not valid.any():
        return d.copy()
    gl, gr = grey(left), grey(right)
    sl, sr = _signal(gl), _signal(gr)
    cl, cr = census(gl), census(gr)
    d0 = np.rint(np.where(valid, d, 0.0)).astype(np.float32)
    costs = np.stack([census_cost(cl, cr, d0 + k, window) + matching_cost(sl, sr, d0 + k, window)
                      for k in range(-radius - 1, radius + 2)])  # (2 radius + 3) x H x W
    inner = costs[1:-1]
    best = inner.argmin(axis=0)
    # the best cost and its neighbours: inner[best] = costs[best + 1], between costs[best] and costs[best + 2]
    cm, c0, cp = (np.take_along_axis(costs, best[None] + k, axis=0)[0] for k in range(3))
    curvature = cm - 2.0 * c0 + cp
    offset = np.clip(np.where(curvature > 1e-6, 0.5 * (cm - cp) / np.maximum(curvature, 1e-6), 0.0), -0.5, 0.5)
    if radius > 0:  # clear: the second-best of the searched costs is at least min_gap above the best
        clear = np.partition(inner, 1, axis=0)[1] - c0 >= min_gap
    else:
        clear = curvature > min_gap
    out = np.where(valid & clear, d0 + (best - radius) + offset, d)
    return out.astype(np.float32)

"""Edge-aware refinement of the fused disparity: a weighted median guided by the left image.

Each pixel takes the weighted median of the disparities in its ``(2 * radius + 1)^2`` window, a
neighbour's vote weighted by ``exp(-|I_p - I_q|^2 / (2 sigma^2))`` of the colour difference (OpenCV's
``ximgproc.weightedMedianFilter``, the constant-time algorithm of Zhang et al. 2014). Pixels of one
surface look alike, so a wrong value inside a surface (a fattened foreground edge, a pixel where the
fusion chose the wrong candidate) takes its surface's disparity, and depth edges stay where the image
edges are. OpenCV works on 256 value levels spread over the map's range, and a pixel takes a
disparity of its median's level (within range / 256 of the median: 0.1 px for a 0-25 px map, 0.6 px for
0-150 px; keeping each pixel's own value where it is within one level of the median measured the same
held-out bad-2 and EPE), so the output stays inside the search range. Invalid (NaN) pixels do not vote
and stay NaN.

Chosen on the training families (radius 3/5/7/11, full and half resolution: radius 5 at full
resolution was best on both); measured on the held-out scenes in FUSION_CARD.md.
"""

from __future__ import annotations

import numpy as np

from stereopipe.cloud import colors_to_uint8
from stereopipe.config import FUSION_REFINE

#: the refinements :class:`~stereopipe.fusion.matcher.LearnedFusionMatcher` offers (the configuration's)
REFINE_METHODS: tuple[str, ...] = FUSION_REFINE
#: the window radius (px) and the colour scale (grey levels) of the weighted median
WMF_RADIUS = 5
WMF_SIGMA = 25.0
#: what a fusion record that predates the refinement was measured with
REFINE_BEFORE_FIELD = "none"


def guide_image(image: np.ndarray) -> np.ndarray:
    """The 8-bit, 1- or 3-channel, contiguous guide OpenCV's filter needs from an H x W (x 3) image:
    uint8 as is, uint16 as ``value // 257`` (the image readers' 16-to-8-bit rule), floats in [0, 1] as
    :func:`~stereopipe.cloud.colors_to_uint8` scales them, other values clipped to [0, 255]; one-channel
    3-D arrays squeezed."""
    g = np.asarray(image)
    if g.ndim == 3 and g.shape[2] == 1:
        g = g[..., 0]
    if g.ndim == 3 and g.shape[2] > 3:
        g = g[..., :3]
    if g.dtype == np.uint16:
        g = (g.astype(np.uint32) // 257).astype(np.uint8)
    elif g.dtype != np.uint8:
        f = np.nan_to_num(g.astype(np.float32))
        unit = np.issubdtype(g.dtype, np.floating) and f.size and f.min() >= 0.0 and f.max() <= 1.0
        g = colors_to_uint8(f) if unit else np.clip(np.rint(f), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(g)


def weighted_median(disparity: np.ndarray, image: np.ndarray, radius: int = WMF_RADIUS,
                    sigma: float = WMF_SIGMA) -> np.ndarray:
    """H x W float32 disparity (px, NaN invalid) refined by the image-guided weighted median.

    Args:
        disparity: H x W disparity in px, NaN where invalid.
        image: H x W x 3 (or H x W) left image the disparity belongs to, uint8.
        radius: window radius in px.
        sigma: colour scale of the weights, in grey levels.
    """
    import cv2

    d = np.asarray(disparity, dtype=np.float32)
    guide = guide_image(image)
    if guide.shape[:2] != d.shape:
        raise ValueError(f"refinement: image {guide.shape[:2]} and disparity {d.shape} differ in size")
    valid = np.isfinite(d)
    if not valid.any():
        return d.copy()
    out = cv2.ximgproc.weightedMedianFilter(guide, np.where(valid, d, 0.0).astype(np.float32), int(radius),
                                            sigma=float(sigma), mask=valid.astype(np.uint8))
    out[~valid] = np.nan
    return out

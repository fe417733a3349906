"""Edge-aware refinement of the fused disparity: a weighted median guided by the left image.

Each pixel takes the weighted median of the disparities in its ``(2 * radius + 1)^2`` window, a
neighbour's vote weighted by ``exp(-|I_p - I_q|^2 / (2 sigma^2))`` of the colour difference (OpenCV's
``ximgproc.weightedMedianFilter``, the constant-time algorithm of Zhang et al. 2014). Pixels of one
surface look alike, so a wrong value inside a surface (a fattened foreground edge, a pixel where the
fusion chose the wrong candidate) takes its surface's disparity, and depth edges stay where the image
edges are. The filter runs on 256 value levels spread over the map's range (the map is passed as 8-bit
levels, ``lo + level * (hi - lo) / 255``), so a pixel's output is within half a level of its median
(0.05 px for a 0-25 px map, 0.3 px for 0-150 px) and stays inside the search range. The guide's colours
are divided by :data:`GUIDE_STEP` (64 levels per channel, ``sigma`` scaled with them; a colour difference
is then known to within 4 grey levels per channel): OpenCV's cost grows with the number of distinct guide
colours, and this halves it (measured in FUSION_CARD.md, "Cost": 0.01 points of bad-2 on the training
families). Invalid (NaN) pixels do not vote and stay NaN.
With a colour guide OpenCV clusters the colours from its global random generator, so the same input gave
other outputs on 6-8 % of the pixels from call to call; the generator is seeded (:data:`WMF_SEED`) before
each call, which makes the refinement reproducible (and resets OpenCV's generator, ``cv2.setRNGSeed``, of
the calling thread). OpenCV's filter is not thread-safe (two calls at once corrupted the heap and aborted
the process, `tests/test_fusion_refine.py`), so calls from several threads take turns (:data:`_WMF_LOCK`).

Chosen on the training families (radius 3/5/7/11, full and half resolution: radius 5 at full
resolution was best on both); measured on the held-out scenes in FUSION_CARD.md. ``"wmf-confident"``
(:func:`refine_fused`) lets only the pixels the fusion is confident of vote (``weighted_median(voters=)``).
"""

from __future__ import annotations

import threading

import numpy as np

from stereopipe.cloud import colors_to_uint8
from stereopipe.config import FUSION_REFINE

#: the refinements :class:`~stereopipe.fusion.matcher.LearnedFusionMatcher` offers (the configuration's)
REFINE_METHODS: tuple[str, ...] = FUSION_REFINE
#: the window radius (px) and the colour scale (grey levels) of the weighted median
WMF_RADIUS = 5
WMF_SIGMA = 25.0
#: OpenCV's weightings of a neighbour's colour difference (``cv2.ximgproc.WMF_*``); "exp" is the shipped one
WMF_WEIGHTS: dict[str, str] = {"exp": "WMF_EXP", "iv1": "WMF_IV1", "iv2": "WMF_IV2", "cos": "WMF_COS",
                               "jac": "WMF_JAC", "off": "WMF_OFF"}
#: the guide's colours are divided by this before filtering (64 levels per channel)
GUIDE_STEP = 4
#: the seed of OpenCV's random generator before each filter call (its colour clustering draws from it)
WMF_SEED = 0
#: what a fusion record that predates the refinement was measured with
REFINE_BEFORE_FIELD = "none"
#: ``"wmf-confident"`` (an option, not the default; FUSION_CARD.md, "Confident voters"): only the pixels
#: with the fusion's confidence at least this vote, in a window of this radius (px)
VOTER_CONFIDENCE = 0.5
VOTER_RADIUS = 5
#: one weighted-median call at a time in this process (OpenCV's filter shares state between calls)
_WMF_LOCK = threading.Lock()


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
                    sigma: float = WMF_SIGMA, guide_step: int = GUIDE_STEP, weight: str = "exp",
                    voters: np.ndarray | None = None) -> np.ndarray:
    """H x W float32 disparity (px, NaN invalid) refined by the image-guided weighted median.

    Args:
        disparity: H x W disparity in px, NaN where invalid.
        image: H x W x 3 (or H x W) left image the disparity belongs to (see :func:`guide_image`).
        radius: window radius in px.
        sigma: colour scale of the weights, in grey levels of the full 0-255 scale.
        guide_step: the guide's colours are divided by this (1: all 256 levels per channel).
        weight: OpenCV's weight of a neighbour's colour difference: ``"exp"`` (the Gaussian above; the
            shipped one), ``"iv1"``, ``"iv2"``, ``"cos"``, ``"jac"`` or ``"off"`` (``cv2.ximgproc.WMF_*``).
        voters: H x W bool, the pixels whose disparity votes (None: every valid one). Every valid pixel
            still gets the median of the voters in its window, or keeps its value where none is there.
    """
    import cv2

    if weight not in WMF_WEIGHTS:
        raise ValueError(f"refinement: weight must be one of {', '.join(WMF_WEIGHTS)}, got {weight!r}")
    d = np.asarray(disparity, dtype=np.float32)
    guide = guide_image(image)
    if guide.shape[:2] != d.shape:
        raise ValueError(f"refinement: image {guide.shape[:2]} and disparity {d.shape} differ in size")
    valid = np.isfinite(d)
    if not valid.any():
        return d.copy()
    step = max(int(guide_step), 1)
    if step > 1:
        guide = guide // np.uint8(step)
    lo, hi = float(d[valid].min()), float(d[valid].max())
    level = (hi - lo) / 255.0 if hi > lo else 1.0
    levels = np.zeros(d.shape, np.uint8)
    levels[valid] = np.clip(np.rint((d[valid] - lo) / level), 0, 255).astype(np.uint8)
    vote = valid if voters is None else valid & np.asarray(voters, dtype=bool)
    if voters is not None and not vote.any():
        return d.copy()
    mask = vote.astype(np.uint8)
    with _WMF_LOCK:
        cv2.setRNGSeed(WMF_SEED)
        out = cv2.ximgproc.weightedMedianFilter(guide, levels, int(radius), sigma=float(sigma) / step,
                                                weightType=getattr(cv2.ximgproc, WMF_WEIGHTS[weight]), mask=mask)
    refined = (lo + level * out.astype(np.float64)).astype(np.float32)
    if voters is not None:  # no voter in the window: the pixel keeps its own value
        k = 2 * int(radius) + 1
        alone = cv2.boxFilter(mask, cv2.CV_32F, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT) < 0.5
        refined[alone] = d[alone]
    refined[~valid] = np.nan
    return refined


def refine_fused(disparity: np.ndarray, image: np.ndarray, confidence: np.ndarray, method: str) -> np.ndarray:
    """The fused H x W disparity (px, NaN invalid) after the refinement ``method`` (:data:`REFINE_METHODS`):
    ``"wmf-confident"``, the weighted median in which only the pixels whose ``confidence`` (H x W, the
    fusion's probability of being within 1 px) is at least :data:`VOTER_CONFIDENCE` vote, so that a wrong
    region the model doubts takes the value of the confident pixels of its colour around it, where there
    are any; ``"wmf"``, every valid pixel votes; ``"none"``, unchanged."""
    if method not in REFINE_METHODS:
        raise ValueError(f"refinement: method must be one of {', '.join(REFINE_METHODS)}, got {method!r}")
    if method == "wmf-confident":
        voters = np.nan_to_num(np.asarray(confidence, dtype=np.float32), nan=0.0) >= VOTER_CONFIDENCE
        return weighted_median(disparity, image, radius=VOTER_RADIUS, voters=voters)
    if method == "wmf":
        return weighted_median(disparity, image)
    return np.asarray(disparity, dtype=np.float32)

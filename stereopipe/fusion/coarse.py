"""The third candidate a fusion gate may take (stereopipe.fusion.weights): SGM on the pair at half resolution.

At half resolution SGBM's 5x5 block covers a 10x10 patch and its paths integrate over twice the
distance, so it matches textureless walls, road and sky that the full-resolution pass leaves to hole
filling or gets wrong, and it fails elsewhere than the network does (on the training families a
per-pixel oracle of network, SGM and this candidate is 0.6-0.9 points of bad-2 below the oracle of the
first two; FUSION_CARD.md). It costs about an eighth of the full-resolution SGM (half the rows, half the
columns, half the disparities).
"""

from __future__ import annotations

import math
import warnings

import cv2
import numpy as np

from stereopipe.matchers.sgm import SGMMatcher, SGMTooSmallError


def coarse_sgm(sgm: SGMMatcher, left: np.ndarray, right: np.ndarray, top: int) -> tuple[np.ndarray, np.ndarray]:
    """SGM (``sgm``'s options) on the pair halved in both directions, brought back to full resolution.

    Args:
        sgm: the fusion's SGM matcher (its parameters are used; the matcher itself is not changed).
        left, right: the rectified pair, H x W x 3 uint8 RGB (or H x W grey), disparity along x.
        top: the largest disparity (px, full resolution) the fusion searches.

    Returns:
        ``(disparity, matched)``: H x W float32 px at full resolution (holes filled as SGM fills them;
        NaN where it has none, and everywhere when the halved pair is too small for SGM) and H x W bool,
        where SGBM itself matched the pixel.
    """
    h, w = np.asarray(left).shape[:2]
    half = ((w + 1) // 2, (h + 1) // 2)
    small = [cv2.resize(np.ascontiguousarray(img), half, interpolation=cv2.INTER_AREA) for img in (left, right)]
    matcher = SGMMatcher(sgm.params, keep_layers=True)
    try:
        with warnings.catch_warnings():  # the full-resolution SGM already said what its range means
            warnings.simplefilter("ignore")
            result = matcher.match(small[0], small[1], max_disparity=max(1, math.ceil(top / 2)))
    except SGMTooSmallError:
        return np.full((h, w), np.nan, dtype=np.float32), np.zeros((h, w), dtype=bool)
    disp = cv2.resize(result.disparity * 2.0, (w, h), interpolation=cv2.INTER_NEAREST)
    matched = cv2.resize(np.isfinite(result.layers["raw"]).astype(np.uint8), (w, h),
                         interpolation=cv2.INTER_NEAREST).astype(bool)
    return disp.astype(np.float32), matched

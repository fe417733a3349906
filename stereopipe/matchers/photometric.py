"""Photometric normalisation of an image pair before SGM (``SGMParams.photometric``).

OpenCV's SGBM compares grey levels and their x-derivatives directly, so a pair whose two views saw
different exposure or lighting (cameras with their own auto-exposure, Middlebury's ``E``/``L`` pairs)
matches poorly. :func:`normalize_contrast` replaces each channel by a mix of itself and its local
contrast: ``(1 - a) * x + a * ((x - mean_w(x)) / (std_w(x) + eps) * gain + 128)`` over a ``w x w`` box,
whose second term is unchanged by a gain and offset that vary slowly across the image (the first keeps
some of the absolute grey level, which helps on pairs shot alike). Which input SGM uses is
decided per pair by SGBM itself (:mod:`stereopipe.matchers.sgm`, ``photometric="auto"``): the input
under which more pixels pass its uniqueness and speckle checks.

The constants were chosen on the training families only (Middlebury 2005/2006, KITTI 2012, each as
shot and with a synthetic lighting change of the right view): README, "SGM disparity".
"""

from __future__ import annotations

import cv2
import numpy as np

#: Box size (px) of the local mean and standard deviation.
WINDOW = 7
#: Weight of the normalised image in the mix (the rest is the image itself).
MIX = 0.7
#: Grey levels per local standard deviation, and the deviation (grey levels) added below it.
GAIN = 32.0
EPS = 4.0


def normalize_contrast(img: np.ndarray) -> np.ndarray:
    """``img`` (H x W or H x W x C uint8) mixed with its local-contrast normalisation (same shape, uint8)."""
    x = img.astype(np.float32)
    mean = cv2.blur(x, (WINDOW, WINDOW), borderType=cv2.BORDER_REFLECT)
    sq = cv2.blur(x * x, (WINDOW, WINDOW), borderType=cv2.BORDER_REFLECT)
    std = np.sqrt(np.maximum(sq - mean * mean, 0.0))
    y = (1.0 - MIX) * x + MIX * ((x - mean) / (std + EPS) * GAIN + 128.0)
    return np.clip(np.rint(y), 0, 255).astype(np.uint8)

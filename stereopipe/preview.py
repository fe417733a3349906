"""Colour-mapped previews of disparity (and depth) maps for people to look at."""

from __future__ import annotations

import cv2
import numpy as np

#: Colour maps by name (OpenCV's).
COLORMAPS = {
    "turbo": cv2.COLORMAP_TURBO,
    "jet": cv2.COLORMAP_JET,
    "magma": cv2.COLORMAP_MAGMA,
    "viridis": cv2.COLORMAP_VIRIDIS,
    "inferno": cv2.COLORMAP_INFERNO,
}


def colorize(
    values: np.ndarray,
    vmin: float | None = None,
    vmax: float | None = None,
    colormap: str = "turbo",
    invalid_color: tuple[int, int, int] = (0, 0, 0),
) -> np.ndarray:
    """H x W float (NaN invalid) to H x W x 3 uint8 RGB through ``colormap``.

    ``vmin``/``vmax`` default to the 1st and 99th percentiles of the finite values, so a few outliers
    do not wash the preview out. Large values map to the warm end of the colour map (near objects
    are red for disparity).
    """
    if colormap not in COLORMAPS:
        raise ValueError(f"unknown colour map {colormap!r}; known: {', '.join(COLORMAPS)}")
    v = np.asarray(values, dtype=np.float32)
    if v.ndim != 2:
        raise ValueError(f"expected an H x W map, got shape {v.shape}")
    finite = np.isfinite(v)
    out = np.zeros((*v.shape, 3), dtype=np.uint8)
    out[:] = invalid_color
    if not finite.any():
        return out
    lo = float(np.percentile(v[finite], 1)) if vmin is None else float(vmin)
    hi = float(np.percentile(v[finite], 99)) if vmax is None else float(vmax)
    if hi <= lo:
        hi = lo + 1e-6
    scaled = np.clip((np.nan_to_num(v, nan=lo) - lo) / (hi - lo), 0.0, 1.0)
    bgr = cv2.applyColorMap(np.round(scaled * 255).astype(np.uint8), COLORMAPS[colormap])
    out[finite] = bgr[..., ::-1][finite]
    return out


def colorize_disparity(
    disparity: np.ndarray, max_disparity: float | None = None, colormap: str = "turbo"
) -> np.ndarray:
    """Preview of H x W disparity (px, NaN invalid, shown black) as H x W x 3 uint8 RGB.

    The colour scale runs from 0 (or the 1st percentile) to ``max_disparity`` (or the 99th percentile).
    """
    return colorize(
        disparity, vmin=0.0 if max_disparity is not None else None, vmax=max_disparity, colormap=colormap
    )


#: Agreement-map colours (RGB): both matchers valid and within the threshold, both valid and apart.
AGREE_COLOUR = (0, 160, 0)
DIFFER_COLOUR = (255, 0, 0)


def colorize_agreement(differs: np.ndarray, both_valid: np.ndarray) -> np.ndarray:
    """H x W x 3 uint8 RGB agreement map of two matchers: :data:`AGREE_COLOUR` where both are valid and
    agree, :data:`DIFFER_COLOUR` where both are valid and differ, black where either is invalid."""
    out = np.zeros((*np.shape(differs), 3), np.uint8)
    out[np.asarray(both_valid, dtype=bool)] = AGREE_COLOUR
    out[np.asarray(differs, dtype=bool)] = DIFFER_COLOUR
    return out

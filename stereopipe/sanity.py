"""Checks that say when a result cannot be trusted: pure numpy functions that return warning text.

Each returns a list of human-readable warnings (empty when all is well); the stages record them with
:meth:`~stereopipe.frame.StereoFrame.warn`, so they reach ``report.json`` and the CLI's stderr.

- :func:`pair_warnings`: the two images are blank or identical (nothing to match, no parallax).
- :func:`density_warnings`: few pixels were matched before hole filling.
- :func:`search_limit_warnings`: many disparities sit at the ends of the search window.
- :func:`depth_range_warnings`: the requested depth range misses most of the scene.
- :func:`units_warnings`: the calibration has no metric scale.

The thresholds come from real scenes (Middlebury 2014, KITTI 2015, ETH3D with SGM): a correct pair
matches 61-84 % of its pixels with at most 10 % of them at the search limits; the same pairs with the
images swapped match 12-47 % with 30-66 % at the limits.

Example:
    >>> import numpy as np
    >>> pair_warnings(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4, 3), np.uint8))[0][:26]
    'the left image is blank (a'
"""

from __future__ import annotations

import numpy as np

#: Below this fraction of measured (matched, not hole-filled) pixels the result is flagged.
MIN_MEASURED_FRACTION = 0.5
#: Above this fraction of measured disparities within 1 px of a search limit the result is flagged.
MAX_AT_LIMITS_FRACTION = 0.25
#: Below this fraction of valid depths inside the requested depth range the range is said to miss.
MIN_IN_RANGE_FRACTION = 0.1
#: An image whose grey levels span less than this is blank.
BLANK_SPREAD = 2.0
#: Two images whose mean absolute difference is below this (grey levels) are identical.
IDENTICAL_MEAN_DIFFERENCE = 0.5


def _grey(image: np.ndarray, samples: int = 250_000) -> np.ndarray:
    """Grey levels (float32) of an H x W [x C] image on a regular grid of about ``samples`` pixels."""
    a = np.asarray(image)
    h, w = a.shape[:2]
    step = max(1, int(np.sqrt(h * w / samples)))
    a = a[::step, ::step]
    return a.mean(axis=2, dtype=np.float32) if a.ndim == 3 else a.astype(np.float32)


def pair_warnings(left: np.ndarray, right: np.ndarray) -> list[str]:
    """Warnings for a blank image (one grey level) and for two identical images (no parallax).

    Both are judged on a grid of about 250 000 pixels (cheap for large images).

    Args:
        left, right: H x W [x C] numpy images of the same shape (uint8 grey levels assumed for the
            thresholds); anything else gives no warning.
    """
    if not (isinstance(left, np.ndarray) and isinstance(right, np.ndarray)):
        return []  # tensors (possibly on a GPU) are not judged here
    out: list[str] = []
    greys = {}
    for name, img in (("left", left), ("right", right)):
        g = _grey(img)
        greys[name] = g
        lo, hi = (float(v) for v in np.percentile(g, [0.5, 99.5])) if g.size else (0.0, 0.0)
        if hi - lo < BLANK_SPREAD:
            out.append(f"the {name} image is blank (a single grey level, about {0.5 * (lo + hi):.0f}): "
                       "there is nothing to match, disparity and depth are meaningless")
    if np.shape(left) == np.shape(right) and not out:
        diff = float(np.mean(np.abs(greys["left"] - greys["right"])))
        if diff < IDENTICAL_MEAN_DIFFERENCE:
            out.append(f"the left and right images are identical (mean difference {diff:.2f} grey levels): "
                       "there is no parallax, disparity and depth are meaningless")
    return out


def density_warnings(measured_fraction: float, filled_fraction: float = 0.0) -> list[str]:
    """A warning when fewer than :data:`MIN_MEASURED_FRACTION` of the pixels were measured."""
    if measured_fraction >= MIN_MEASURED_FRACTION:
        return []
    fill = f", {100 * filled_fraction:.0f} % were filled in from neighbours" if filled_fraction > 0 else ""
    return [f"only {100 * measured_fraction:.0f} % of the pixels were matched{fill}: the rest is a guess or "
            "missing (textureless surfaces, swapped left/right images, a wrong calibration?)"]


def search_limit_warnings(
    disparity: np.ndarray, min_disparity: float, max_disparity: float, measured: np.ndarray | None = None
) -> list[str]:
    """A warning when more than :data:`MAX_AT_LIMITS_FRACTION` of the measured disparities lie within
    1 px of either end of the searched window ``[min_disparity, max_disparity]``.

    Args:
        disparity: H x W float disparity, NaN invalid.
        min_disparity, max_disparity: the searched window (inclusive, pixels).
        measured: optional H x W bool mask of measured pixels (default: every finite one).
    """
    d = np.asarray(disparity)
    ok = np.isfinite(d) if measured is None else (np.asarray(measured, dtype=bool) & np.isfinite(d))
    v = d[ok]
    if v.size == 0:
        return []
    low = float(np.mean(v <= min_disparity + 1))
    high = float(np.mean(v >= max_disparity - 1))
    if low + high <= MAX_AT_LIMITS_FRACTION:
        return []
    return [f"{100 * (low + high):.0f} % of the disparities sit at the search limits ({100 * low:.0f} % at "
            f"{min_disparity:g} px, {100 * high:.0f} % at {max_disparity:g} px): the scene is probably "
            "outside the searched range, or the images are swapped or identical"]


def depth_range_warnings(depth: np.ndarray, z_range: tuple[float | None, float | None] | None) -> list[str]:
    """A warning when fewer than :data:`MIN_IN_RANGE_FRACTION` of the valid depths lie in ``z_range``.

    Args:
        depth: H x W depth before the range was applied, NaN invalid.
        z_range: ``(z_min, z_max)``, either end may be None.
    """
    if z_range is None:
        return []
    z = np.asarray(depth)
    z = z[np.isfinite(z)]
    if z.size == 0:
        return []
    lo, hi = z_range
    inside = np.ones(z.shape, dtype=bool)
    if lo is not None:
        inside &= z >= lo
    if hi is not None:
        inside &= z <= hi
    frac = float(inside.mean())
    if frac >= MIN_IN_RANGE_FRACTION:
        return []
    p05, p50, p95 = (float(v) for v in np.percentile(z, [5, 50, 95]))
    rng = f"[{'-' if lo is None else f'{lo:g}'}, {'-' if hi is None else f'{hi:g}'}]"
    return [f"the depth range {rng} misses the scene: only {100 * frac:.1f} % of the measured depths lie in "
            f"it (the scene spans {p05:.3g} .. {p95:.3g}, median {p50:.3g})"]


def units_warnings(source_units: str | None) -> list[str]:
    """A warning when a calibration's lengths have no known metric unit (chessboard squares, unknown)."""
    if source_units == "squares":
        return ["the calibration has no metric scale (translations in chessboard squares): depth and points "
                "are in squares; pass --square-size (and --calib-units) to get metres"]
    if not source_units or str(source_units).lower() in ("unknown", "none", "?"):
        return ["the calibration does not say its length unit: depth and points are in the unit of its "
                "translation T, which may not be metres"]
    return []


def orientation_warnings(first_camera: str) -> list[str]:
    """A warning for a rig whose first camera is on the right (below): the pair is matched mirrored."""
    where = {"right": ("to the right of", "horizontally"), "bottom": ("below", "vertically")}.get(first_camera)
    if where is None:
        return []
    return [f"the first camera (K1, the LEFT image) is {where[0]} the second: the pair is matched mirrored "
            f"{where[1]} so that disparities are positive; disparity, depth and points are in the first "
            "camera's frame (if the images were passed the wrong way round, swap them)"]

"""A plain-numbers summary of a stereo rig, for sanity checks (``stereopipe info``, reports).

Examples:
    >>> from calib.io import load_calibration
    >>> from calib.summary import rig_summary
    >>> s = rig_summary(load_calibration("calib.txt"), disparity_range=(10, 70))
    >>> s["baseline"], s["rectified"]["hfov_deg"], s["depth_range"]["z_min"]
"""

from __future__ import annotations

from typing import Any

import numpy as np

from calib.errors import CalibrationError
from calib.model import StereoCalibration
from calib.rectification import first_camera_side, is_mirrored, rectify_calibration
from calib.units import SQUARES

_OPPOSITE = {"left": "right", "right": "left", "top": "bottom", "bottom": "top"}

_DIST_NAMES = {
    0: "none",
    4: "k1 k2 p1 p2",
    5: "k1 k2 p1 p2 k3",
    8: "rational (k1..k6, p1 p2)",
    12: "rational + thin prism",
    14: "rational + thin prism + tilt",
}


def _camera(K: np.ndarray, D: np.ndarray) -> dict[str, Any]:
    return {
        "fx": float(K[0, 0]),
        "fy": float(K[1, 1]),
        "cx": float(K[0, 2]),
        "cy": float(K[1, 2]),
        "skew": float(K[0, 1]),
        "distortion": [float(v) for v in D],
        "distortion_model": _DIST_NAMES.get(int(D.size), f"{D.size} coefficients"),
    }


def _fov_deg(f: float, c: float, n: int) -> float:
    """Field of view (degrees) across ``n`` pixels (centres 0..n-1), focal ``f``, principal point ``c``."""
    return float(np.degrees(np.arctan((c + 0.5) / f) + np.arctan((n - 0.5 - c) / f)))


def plausible_ndisp(ndisp: float | None, width: int) -> int | None:
    """``ndisp`` if it is a plausible disparity bound for an image ``width`` pixels wide, else None.

    A bound must satisfy ``0 < ndisp < width``; ETH3D's calib.txt, for one, writes the image width.
    """
    if ndisp is None:
        return None
    n = int(ndisp)
    return n if 0 < n < width else None


def sane_ndisp(calib: StereoCalibration) -> int | None:
    """The file's ``ndisp`` if it is a plausible bound for the calibration's image width, else None."""
    return plausible_ndisp(calib.ndisp, calib.image_size[0])


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle of the rotation ``R`` in degrees (accurate for small angles too)."""
    R = np.asarray(R, dtype=np.float64)
    sin = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    cos = 0.5 * (np.trace(R) - 1)
    return float(np.degrees(np.arctan2(sin, cos)))


def rectified_geometry(calib: StereoCalibration, alpha: float = 0.0) -> dict[str, Any]:
    """Rectified focal length, principal points, doffs, camera order and fields of view of the rig.

    ``first_camera`` is where the first camera (``K1``, the LEFT image) sits relative to the second
    ("left", "right", "top" or "bottom"); ``mirrored`` is True when it is on the right (below), the
    order the pipeline matches mirrored. ``doffs_px`` is for positive disparities in either order:
    ``z = f B / (d + doffs)``.

    Already rectified rigs use their own matrices; others :func:`calib.rectification.rectify_calibration`
    with ``CALIB_ZERO_DISPARITY`` and ``alpha`` (default 0, every rectified pixel valid): what the
    rectify stage of ``stereopipe process`` computes with the same ``alpha``.
    """
    w, h = calib.image_size
    if calib.is_rectified:
        P1 = np.hstack([calib.K1, np.zeros((3, 1))])
        P2 = np.hstack([calib.K2, np.zeros((3, 1))])
        P2[0, 3] = calib.K2[0, 0] * calib.T[0]
        vertical = False  # an already rectified rig has T along x
        how = "already rectified (file intrinsics)"
    else:
        rect = rectify_calibration(calib, alpha)
        P1, P2, vertical = rect.P1, rect.P2, rect.vertical
        how = f"Bouguet (alpha={alpha:g})"
    axis = 1 if vertical else 0
    f = float(P1[axis, axis])
    mirrored = is_mirrored(P2, vertical)
    doffs = float(P2[axis, 2] - P1[axis, 2]) * (-1.0 if mirrored else 1.0) + 0.0  # + 0.0: no -0.0
    side = first_camera_side(P2, vertical)
    return {
        "method": how,
        "vertical": bool(vertical),
        "first_camera": side,
        "second_camera": _OPPOSITE[side],
        "mirrored": mirrored,
        "focal_px": f,
        "cx": float(P1[0, 2]),
        "cy": float(P1[1, 2]),
        "doffs_px": doffs,
        "hfov_deg": _fov_deg(float(P1[0, 0]), float(P1[0, 2]), w),
        "vfov_deg": _fov_deg(float(P1[1, 1]), float(P1[1, 2]), h),
    }


def depth_range(
    focal_px: float, baseline: float, doffs_px: float, disparity_range: tuple[float, float]
) -> dict[str, float]:
    """Depths for a disparity range: ``z = f B / (d + doffs)``, in the baseline's unit.

    ``z_max`` is ``inf`` when ``d_min + doffs <= 0``. ``dz_per_px_at_z_min`` is the depth step of one
    pixel of disparity at the nearest depth (``z^2 / (f B)``).
    """
    dmin, dmax = (float(v) for v in disparity_range)
    if not (np.isfinite(dmin) and np.isfinite(dmax)) or dmax <= dmin:
        raise CalibrationError(
            f"disparity range must be DMIN < DMAX, got ({dmin}, {dmax})", field="disparity_range"
        )
    fb = focal_px * baseline
    z_min = fb / (dmax + doffs_px) if dmax + doffs_px > 0 else float("inf")
    z_max = fb / (dmin + doffs_px) if dmin + doffs_px > 0 else float("inf")
    return {
        "d_min": dmin,
        "d_max": dmax,
        "z_min": float(z_min),
        "z_max": float(z_max),
        "dz_per_px_at_z_min": float(z_min**2 / fb) if np.isfinite(z_min) else float("inf"),
    }


def rig_summary(
    calib: StereoCalibration, disparity_range: tuple[float, float] | None = None, alpha: float = 0.0
) -> dict[str, Any]:
    """What a user needs to sanity-check a rig, as plain JSON-friendly values.

    Keys: ``image_size``, ``source``, ``source_units``, ``metric`` (False for a board calibration in
    squares), ``units`` (of baseline and depths: "m" or "squares"), ``left``/``right`` (fx fy cx cy skew
    distortion), ``baseline``, ``T``, ``rotation_deg`` (angle of R), ``is_rectified``, ``rectified``
    (see :func:`rectified_geometry`, with ``alpha``), ``ndisp`` (file value) and ``ndisp_sane`` (None if implausible),
    and ``depth_range`` for ``disparity_range`` (or for ``(1, ndisp)`` when the file's ndisp is sane).
    """
    metric = calib.source_units != SQUARES
    rect = rectified_geometry(calib, alpha)
    out: dict[str, Any] = {
        "source": calib.source,
        "image_size": [int(calib.image_size[0]), int(calib.image_size[1])],
        "source_units": calib.source_units,
        "metric": bool(metric),
        "units": "m" if metric else SQUARES,
        "left": _camera(calib.K1, calib.D1),
        "right": _camera(calib.K2, calib.D2),
        "baseline": calib.baseline,
        "T": [float(v) for v in calib.T],
        "rotation_deg": rotation_angle_deg(calib.R),
        "is_rectified": calib.is_rectified,
        "rectified": rect,
        "ndisp": calib.ndisp,
        "ndisp_sane": sane_ndisp(calib),
    }
    rng = disparity_range
    if rng is None and out["ndisp_sane"] is not None:
        rng = (1.0, float(out["ndisp_sane"]))
        out["depth_range_from"] = "ndisp"
    elif rng is not None:
        out["depth_range_from"] = "disparity_range"
    if rng is not None:
        out["depth_range"] = depth_range(rect["focal_px"], calib.baseline, rect["doffs_px"], rng)
    return out

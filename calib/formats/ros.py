"""ROS ``camera_info`` YAML pairs (``left.yaml`` + ``right.yaml``), as ``camera_calibration`` writes them.

Each file holds one camera::

    image_width: 640
    image_height: 480
    camera_name: narrow_stereo/left
    camera_matrix: {rows: 3, cols: 3, data: [...]}          # K
    distortion_model: plumb_bob                             # or rational_polynomial
    distortion_coefficients: {rows: 1, cols: 5, data: [...]}
    rectification_matrix: {rows: 3, cols: 3, data: [...]}   # R1 (left) / R2 (right)
    projection_matrix: {rows: 3, cols: 4, data: [...]}      # P1 / P2, P2[0,3] = -fx' * B (metres)

The rig follows from the rectification: with ``t = (P2[0,3] / P2[0,0], P2[1,3] / P2[1,1], 0)`` the
rectified right camera sits at ``-t`` in the rectified left frame, so ``R = R2^T R1`` and ``T = R2^T t``.
Fisheye (``equidistant``) and other distortion models are not supported.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from calib.errors import CalibrationError
from calib.formats._common import ReadOptions, as_array, build, check_rotation, size_or_error
from calib.model import StereoCalibration, q_from_projections

_MODELS = {"plumb_bob": (5,), "rational_polynomial": (8,), "": (0,), "none": (0,)}
_NAME_PAIRS = (("left", "right"), ("Left", "Right"), ("LEFT", "RIGHT"))


def sniff(data: dict[str, Any]) -> bool:
    """True for a camera_info mapping (camera_matrix and projection_matrix)."""
    return "camera_matrix" in data and "projection_matrix" in data


def _mat(data: dict[str, Any], key: str, path: str, shape: tuple[int, int]) -> np.ndarray:
    value = data.get(key)
    if isinstance(value, dict):
        value = value.get("data")
    return as_array(value, path, key, shape)


def pair_paths(path: Path) -> tuple[Path, Path]:
    """(left, right) files for a path naming either file of the pair, or their folder."""
    if path.is_dir():
        for ext in (".yaml", ".yml"):
            left, right = path / f"left{ext}", path / f"right{ext}"
            if left.is_file() and right.is_file():
                return left, right
        raise CalibrationError("no left.yaml + right.yaml camera_info pair in this folder", str(path))
    name = path.name
    for lw, rw in _NAME_PAIRS:
        if lw in name:
            other = path.with_name(name.replace(lw, rw))
            if other.is_file():
                return path, other
            raise CalibrationError(
                f"ROS camera_info holds one camera; its partner {other.name} is missing", str(path)
            )
        if rw in name:
            other = path.with_name(name.replace(rw, lw))
            if other.is_file():
                return other, path
            raise CalibrationError(
                f"ROS camera_info holds one camera; its partner {other.name} is missing", str(path)
            )
    raise CalibrationError(
        "ROS camera_info holds one camera; name the left file (…left….yaml, with …right….yaml next to it) "
        "or the folder holding left.yaml and right.yaml",
        str(path),
    )


def _camera(data: dict[str, Any], path: str) -> dict[str, Any]:
    model = str(data.get("distortion_model", "plumb_bob") or "").strip().lower()
    if model not in _MODELS:
        raise CalibrationError(
            f"distortion model {model!r} is not supported (plumb_bob and rational_polynomial are; "
            "fisheye/equidistant needs cv2.fisheye, not implemented)",
            path,
            "distortion_model",
        )
    D = data.get("distortion_coefficients")
    if isinstance(D, dict):
        D = D.get("data")
    D = as_array(D if D is not None else [], path, "distortion_coefficients", sizes=(0, 4, 5, 8, 12, 14))
    size = None
    if "image_width" in data and "image_height" in data:
        size = (data["image_width"], data["image_height"])
    return {
        "K": _mat(data, "camera_matrix", path, (3, 3)),
        "D": D,
        "R": check_rotation(_mat(data, "rectification_matrix", path, (3, 3)), path, "rectification_matrix"),
        "P": _mat(data, "projection_matrix", path, (3, 4)),
        "size": size,
        "name": data.get("camera_name"),
    }


def read(
    left_path: Path, left: dict[str, Any], right_path: Path, right: dict[str, Any], options: ReadOptions
) -> StereoCalibration:
    """Build the rig from the two parsed camera_info mappings."""
    lp, rp = str(left_path), str(right_path)
    where = f"{lp} + {rp}"
    cl, cr = _camera(left, lp), _camera(right, rp)
    if cl["size"] and cr["size"] and tuple(cl["size"]) != tuple(cr["size"]):
        raise CalibrationError(
            f"image size {cr['size']} differs from the left camera's {cl['size']}", rp, "image_width"
        )
    P2 = cr["P"]
    t = np.array([P2[0, 3] / P2[0, 0], P2[1, 3] / P2[1, 1], 0.0])
    if not np.any(t):
        raise CalibrationError(
            "P[0,3] = -fx*B is 0: the right camera has no baseline", rp, "projection_matrix"
        )
    if abs(cl["P"][0, 3]) > 1e-9 * abs(P2[0, 3]) or abs(cl["P"][1, 3]) > 1e-9 * abs(P2[0, 3]):
        raise CalibrationError(
            "the left (reference) camera's P[:,3] must be 0; are left and right swapped?",
            lp,
            "projection_matrix",
        )
    R1, R2 = cl["R"], cr["R"]
    size = size_or_error(tuple(cl["size"]) if cl["size"] else None, options, lp)
    return build(
        where,
        K1=cl["K"],
        D1=cl["D"],
        K2=cr["K"],
        D2=cr["D"],
        R=R2.T @ R1,
        T=R2.T @ t,
        image_size=size,
        R1=R1,
        R2=R2,
        P1=cl["P"],
        P2=P2,
        Q=q_from_projections(cl["P"], P2),
        source_units="m",
        extra={"camera_names": [cl["name"], cr["name"]]} if cl["name"] or cr["name"] else {},
    )

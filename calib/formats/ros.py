"""ROS ``camera_info``: YAML pairs (``left.yaml`` + ``right.yaml``, as ``camera_calibration`` writes them) and
``sensor_msgs/CameraInfo`` messages (from a bag, :func:`camera_info_mapping`).

Each file holds one camera::

    image_width: 640
    image_height: 480
    camera_name: narrow_stereo/left
    camera_matrix: {rows: 3, cols: 3, data: [...]}          # K
    distortion_model: plumb_bob                             # or rational_polynomial
    distortion_coefficients: {rows: 1, cols: 5, data: [...]}
    rectification_matrix: {rows: 3, cols: 3, data: [...]}   # R1 (left) / R2 (right)
    projection_matrix: {rows: 3, cols: 4, data: [...]}      # P1 / P2, P2[0,3] = -fx' * B (metres)

:func:`rig_from_camera_infos` builds the rig from two such mappings, whatever they came from. The rig
follows from the rectification: with ``t = (P2[0,3] / P2[0,0], P2[1,3] / P2[1,1], 0)`` the rectified right
camera sits at ``-t`` in the rectified left frame, so ``R = R2^T R1`` and ``T = R2^T t``. Cameras that are
already rectified (no distortion, ``R = I`` and ``K = P[:, :3]`` for both, as cameras publishing rectified
images send them) give the rectified rig of :func:`calib.formats._common.rectified_rig`, whose images pass
through rectification unchanged. Fisheye (``equidistant``) and other distortion models, binning and
regions of interest are not supported.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from calib.errors import CalibrationError
from calib.formats._common import ReadOptions, as_array, build, check_rotation, rectified_rig, size_or_error
from calib.model import StereoCalibration, q_from_projections

_MODELS = {"plumb_bob": (5,), "rational_polynomial": (8,), "": (0,), "none": (0,)}
_NAME_PAIRS = (("left", "right"), ("Left", "Right"), ("LEFT", "RIGHT"))


def sniff(data: dict[str, Any]) -> bool:
    """True for a camera_info mapping (camera_matrix and projection_matrix)."""
    return "camera_matrix" in data and "projection_matrix" in data


def _mat(data: Mapping[str, Any], key: str, path: str, shape: tuple[int, int]) -> np.ndarray:
    value = data.get(key)
    if isinstance(value, Mapping):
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


def camera_info_mapping(msg: Any) -> dict[str, Any]:
    """A ``sensor_msgs/CameraInfo`` message (ROS 1 fields ``D K R P`` or ROS 2 ``d k r p``, any object with
    those attributes) as the camera_info YAML mapping that :func:`rig_from_camera_infos` takes."""

    def field(*names: str) -> Any:
        for name in names:
            if hasattr(msg, name):
                return getattr(msg, name)
        return None

    def data(*names: str) -> list[float] | None:
        value = field(*names)
        return None if value is None else [float(v) for v in np.asarray(value).reshape(-1)]

    header = field("header")
    roi = field("roi")
    mapping: dict[str, Any] = {
        "image_width": int(field("width") or 0),
        "image_height": int(field("height") or 0),
        "camera_name": getattr(header, "frame_id", None) or None,
        "camera_matrix": {"data": data("k", "K")},
        "distortion_model": field("distortion_model") or "",
        "distortion_coefficients": {"data": data("d", "D") or []},
        "rectification_matrix": {"data": data("r", "R")},
        "projection_matrix": {"data": data("p", "P")},
        "binning_x": int(field("binning_x") or 0),
        "binning_y": int(field("binning_y") or 0),
    }
    if roi is not None:
        mapping["roi"] = {k: int(getattr(roi, k, 0) or 0) for k in ("x_offset", "y_offset", "width", "height")}
    return mapping


def same_camera_info(a: Mapping[str, Any], b: Mapping[str, Any], rtol: float = 1e-9) -> bool:
    """True when two camera_info mappings describe the same camera (size, model and K D R P)."""
    if (a.get("image_width"), a.get("image_height"), a.get("distortion_model")) != (
        b.get("image_width"), b.get("image_height"), b.get("distortion_model")
    ):
        return False
    for key in ("camera_matrix", "distortion_coefficients", "rectification_matrix", "projection_matrix"):
        va, vb = (np.asarray((m.get(key) or {}).get("data") or [], dtype=float) for m in (a, b))
        if va.shape != vb.shape or not np.allclose(va, vb, rtol=rtol, atol=0):
            return False
    return True


def _camera(data: Mapping[str, Any], path: str) -> dict[str, Any]:
    model = str(data.get("distortion_model", "plumb_bob") or "").strip().lower()
    if model not in _MODELS:
        raise CalibrationError(
            f"distortion model {model!r} is not supported (plumb_bob and rational_polynomial are; "
            "fisheye/equidistant needs cv2.fisheye, not implemented)",
            path,
            "distortion_model",
        )
    for key in ("binning_x", "binning_y"):
        if int(data.get(key) or 0) > 1:
            raise CalibrationError(
                f"binning {data[key]} is not supported (the intrinsics are for the full-resolution image)",
                path, key,
            )  # fmt: skip
    roi = data.get("roi")
    if isinstance(roi, Mapping) and (roi.get("x_offset") or roi.get("y_offset")):
        raise CalibrationError("a region of interest (roi offsets) is not supported", path, "roi")
    D = data.get("distortion_coefficients")
    if isinstance(D, Mapping):
        D = D.get("data")
    D = as_array(D if D is not None else [], path, "distortion_coefficients", sizes=(0, 4, 5, 8, 12, 14))
    size = None
    if data.get("image_width") and data.get("image_height"):
        size = (data["image_width"], data["image_height"])
    return {
        "K": _mat(data, "camera_matrix", path, (3, 3)),
        "D": D,
        "R": check_rotation(_mat(data, "rectification_matrix", path, (3, 3)), path, "rectification_matrix"),
        "P": _mat(data, "projection_matrix", path, (3, 4)),
        "size": size,
        "name": data.get("camera_name"),
    }


def _is_rectified_camera(cam: dict[str, Any]) -> bool:
    """No distortion, no rectifying rotation, and K equal to the projection's left 3x3 block."""
    K, P = cam["K"], cam["P"]
    return (not np.any(cam["D"]) and np.allclose(cam["R"], np.eye(3), atol=1e-9)
            and np.allclose(K, P[:, :3], rtol=1e-9, atol=1e-9 * abs(K[0, 0])))


def rig_from_camera_infos(
    left: Mapping[str, Any],
    right: Mapping[str, Any],
    left_where: str,
    right_where: str,
    options: ReadOptions | None = None,
) -> StereoCalibration:
    """The stereo rig of two camera_info mappings (YAML keys, see the module docstring).

    Args:
        left, right: the left (reference) and right camera.
        left_where, right_where: where each came from (a file, ``bag:topic``), for messages and ``source``.
        options: the image size where the mappings do not give one.

    Raises:
        CalibrationError: naming the camera and the field (no baseline, left and right swapped, sizes differ,
            unsupported distortion model, binning or ROI, malformed matrices).
    """
    options = options if options is not None else ReadOptions()
    lp, rp = left_where, right_where
    where = f"{lp} + {rp}"
    cl, cr = _camera(left, lp), _camera(right, rp)
    if cl["size"] and cr["size"] and tuple(cl["size"]) != tuple(cr["size"]):
        raise CalibrationError(
            f"image size {cr['size']} differs from the left camera's {cl['size']}", rp, "image_width"
        )
    for cam, path in ((cl, lp), (cr, rp)):
        fx, fy = cam["P"][0, 0], cam["P"][1, 1]
        if not (fx > 0 and fy > 0):  # the baseline is P[0,3] / fx: a zero fx gave "T contains NaN"
            raise CalibrationError(f"P[0,0] and P[1,1] (the rectified camera's fx, fy) must be positive, "
                                   f"got {fx:g} and {fy:g}", path, "projection_matrix")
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
    size = size_or_error(tuple(cl["size"]) if cl["size"] else None, options, lp)
    extra = {"camera_names": [cl["name"], cr["name"]]} if cl["name"] or cr["name"] else {}
    if _is_rectified_camera(cl) and _is_rectified_camera(cr) and t[1] == 0 and P2[2, 3] == 0:
        if t[0] >= 0:
            raise CalibrationError(
                f"P[0,3] = {P2[0, 3]:g} must be negative (-fx*B) for the right camera; are left and right "
                "swapped?", rp, "projection_matrix",
            )  # fmt: skip
        return rectified_rig(cl["P"][:, :3], P2[:, :3], -float(t[0]), size, where, "projection_matrix",
                             source_units="m", extra=extra)
    R1, R2 = cl["R"], cr["R"]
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
        extra=extra,
    )


def read(
    left_path: Path, left: dict[str, Any], right_path: Path, right: dict[str, Any], options: ReadOptions
) -> StereoCalibration:
    """Build the rig from the two parsed camera_info YAML files."""
    return rig_from_camera_infos(left, right, str(left_path), str(right_path), options)

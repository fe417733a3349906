"""The rectified geometry in the files other tools read: OpenCV FileStorage, ROS camera_info, Open3D.

- :func:`write_rectification_yml`: ``R1 R2 P1 P2 Q`` (OpenCV's names and conventions: ``Q`` maps
  OpenCV's signed disparity ``x1 - x2``), ``image_width``/``image_height``, ``baseline`` in metres and
  ``focal`` in pixels, as a ``cv2.FileStorage`` YAML file (read back with ``cv2.FileStorage``).
- :func:`write_camera_info`: ROS ``camera_info`` YAML of the rectified cameras (what
  ``camera_calibration`` writes and ``camera_info_manager`` reads): ``K = P[:, :3]``, no distortion,
  ``R = I``, ``P = P1`` / ``P2`` (``P2[0,3] = -f·B``), i.e. the cameras of the rectified images.
- :func:`write_pinhole_intrinsic`: Open3D's ``PinholeCameraIntrinsic`` JSON of the rectified first
  camera (``open3d.io.read_pinhole_camera_intrinsic``): with ``depth.npy`` it gives back the cloud,
  which is in that camera's frame.

All three are written atomically, with no Open3D or ROS installed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np

from stereopipe.export.atomic import atomic_path
from stereopipe.geometry import RectifiedGeometry


def write_rectification_yml(geometry: RectifiedGeometry, path: str | os.PathLike) -> Path:
    """Write ``geometry`` as an OpenCV FileStorage YAML file (see the module docstring)."""
    w, h = (int(v) for v in geometry.image_size)
    fs = cv2.FileStorage("rectification.yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.writeComment("stereopipe: rectified stereo geometry (OpenCV conventions, metres and pixels)")
    for name in ("R1", "R2", "P1", "P2", "Q"):
        fs.write(name, np.asarray(getattr(geometry, name), dtype=np.float64))
    fs.write("image_width", w)
    fs.write("image_height", h)
    fs.write("baseline", float(geometry.baseline))
    fs.write("focal", float(geometry.focal))
    fs.write("doffs", float(geometry.doffs))
    fs.write("vertical", int(geometry.vertical))
    fs.write("mirrored", int(geometry.mirrored))
    fs.write("passthrough", int(geometry.passthrough))
    text = fs.releaseAndGetString()
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def _matrix(name: str, m: np.ndarray) -> str:
    values = ", ".join(repr(float(v)) for v in np.asarray(m, dtype=np.float64).ravel())
    rows, cols = np.asarray(m).reshape(np.asarray(m).shape[0], -1).shape
    return f"{name}:\n  rows: {rows}\n  cols: {cols}\n  data: [{values}]\n"


def camera_info_yaml(geometry: RectifiedGeometry, camera: int, name: str) -> str:
    """The ROS camera_info YAML text of rectified camera ``camera`` (0: first, 1: second)."""
    P = np.asarray(geometry.P1 if camera == 0 else geometry.P2, dtype=np.float64)
    w, h = (int(v) for v in geometry.image_size)
    return (
        f"image_width: {w}\nimage_height: {h}\ncamera_name: {name}\n"
        + _matrix("camera_matrix", P[:, :3])
        + "distortion_model: plumb_bob\n"
        + _matrix("distortion_coefficients", np.zeros((1, 5)))
        + _matrix("rectification_matrix", np.eye(3))
        + _matrix("projection_matrix", P)
    )


def write_camera_info(geometry: RectifiedGeometry, camera: int, path: str | os.PathLike, name: str = "") -> Path:
    """Write the ROS camera_info YAML of rectified camera ``camera`` (0: first/left, 1: second/right)."""
    text = camera_info_yaml(geometry, camera, name or ("left" if camera == 0 else "right"))
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_pinhole_intrinsic(geometry: RectifiedGeometry, path: str | os.PathLike) -> Path:
    """Write the rectified first camera as Open3D's ``PinholeCameraIntrinsic`` JSON (column-major K)."""
    K = np.asarray(geometry.P1, dtype=np.float64)[:, :3]
    w, h = (int(v) for v in geometry.image_size)
    doc = {"width": w, "height": h, "intrinsic_matrix": [float(v) for v in K.T.ravel()]}
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return Path(path)

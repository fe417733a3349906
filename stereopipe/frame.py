"""`StereoFrame`: the one data object that flows through the pipeline."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calib.model import StereoCalibration
from stereopipe.cloud import PointCloud, TriangleMesh
from stereopipe.geometry import RectifiedGeometry
from stereopipe.results import Comparison


@dataclass
class StereoFrame:
    """Images, calibration and everything the stages compute from them.

    Arrays are numpy at this level (file I/O, OpenCV); stages convert to torch or Open3D internally.

    Attributes:
        left, right: input images, H x W x 3 uint8 RGB (grayscale inputs are replicated to 3 channels).
        calibration: the rig, or None for already-rectified pairs with no calibration.
        name: a label (file stem or frame index) used in reports.
        geometry: rectified geometry (P1, P2, Q, ...), set by the rectify stage.
        rectified_left, rectified_right: H' x W' x 3 uint8 RGB rectified images.
        rectify_valid: (left, right) H' x W' bool masks of the rectified pixels that come from inside
            the source images (set by the rectify stage; None when no resampling was done).
        disparity: H' x W' float32 disparity in pixels of the rectified left image, NaN where invalid.
        confidence: H' x W' float32 in [0, 1], higher is more reliable (matcher-specific, documented there).
        comparison: both matchers' results and their disagreement map (``--method compare`` only).
        depth: H' x W' float32 depth along the optical axis in metres, NaN where invalid.
        points: H' x W' x 3 float32 3-D points in metres in the rectified left camera frame, NaN invalid.
        cloud: a :class:`~stereopipe.cloud.PointCloud` (numpy: N x 3 float32 ``points`` in metres,
            N x 3 uint8 ``colors``, N x 3 float32 ``normals`` or None; invalid points dropped);
            ``cloud.to_open3d()`` gives Open3D's.
        mesh: a :class:`~stereopipe.cloud.TriangleMesh` (``vertices``, ``triangles``, ``colors``,
            ``normals``); ``mesh.to_open3d()`` gives Open3D's.
        timings: seconds per stage name.
        warnings: human-readable warnings collected by the stages.
        info: per-stage report entries (e.g. ``info["disparity"] = {"method": "sgm", "why": ...}``).
    """

    left: np.ndarray
    right: np.ndarray
    calibration: StereoCalibration | None = None
    name: str = ""
    geometry: RectifiedGeometry | None = None
    rectified_left: np.ndarray | None = None
    rectified_right: np.ndarray | None = None
    rectify_valid: tuple[np.ndarray, np.ndarray] | None = None
    disparity: np.ndarray | None = None
    confidence: np.ndarray | None = None
    comparison: Comparison | None = None
    depth: np.ndarray | None = None
    points: np.ndarray | None = None
    cloud: PointCloud | None = None
    mesh: TriangleMesh | None = None
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.calibration is not None and not isinstance(self.calibration, StereoCalibration):
            from stereopipe.errors import InputError

            raise InputError(f"StereoFrame.calibration: expected a calib.model.StereoCalibration (read one with "
                             f"calib.io.load_calibration) or None, got {type(self.calibration).__name__}")

    def warn(self, message: str) -> None:
        """Record a warning for the report."""
        self.warnings.append(message)

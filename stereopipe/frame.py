"""`StereoFrame`: the one data object that flows through the pipeline."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calib.model import StereoCalibration
from stereopipe.rectify.geometry import RectifiedGeometry


@dataclass
class StereoFrame:
    """Images, calibration and everything the stages compute from them.

    Arrays are numpy at this level (file I/O, OpenCV, Open3D); stages convert to torch internally.

    Attributes:
        left, right: input images, H x W x 3 uint8 RGB (grayscale inputs are replicated to 3 channels).
        calibration: the rig, or None for already-rectified pairs with no calibration.
        name: a label (file stem or frame index) used in reports.
        geometry: rectified geometry (P1, P2, Q, ...), set by the rectify stage.
        rectified_left, rectified_right: H' x W' x 3 uint8 RGB rectified images.
        disparity: H' x W' float32 disparity in pixels of the rectified left image, NaN where invalid.
        confidence: H' x W' float32 in [0, 1], higher is more reliable (matcher-specific, documented there).
        depth: H' x W' float32 depth along the optical axis in metres, NaN where invalid.
        points: H' x W' x 3 float32 3-D points in metres in the rectified left camera frame, NaN invalid.
        cloud: an ``open3d.geometry.PointCloud`` (coloured, invalid points dropped).
        mesh: an ``open3d.geometry.TriangleMesh``.
        timings: seconds per stage name.
        warnings: human-readable warnings collected by the stages.
        info: per-stage report entries (e.g. ``info["disparity"] = {"method": "sgm", "why": ...}``).
        extras: anything else a stage wants to pass on (e.g. both disparities in compare mode).
    """

    left: np.ndarray
    right: np.ndarray
    calibration: StereoCalibration | None = None
    name: str = ""
    geometry: RectifiedGeometry | None = None
    rectified_left: np.ndarray | None = None
    rectified_right: np.ndarray | None = None
    disparity: np.ndarray | None = None
    confidence: np.ndarray | None = None
    depth: np.ndarray | None = None
    points: np.ndarray | None = None
    cloud: Any = None
    mesh: Any = None
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, Any] = field(default_factory=dict)

    def warn(self, message: str) -> None:
        """Record a warning for the report."""
        self.warnings.append(message)

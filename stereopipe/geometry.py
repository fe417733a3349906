"""The geometry of a rectified stereo pair: what disparity-to-depth needs.

A plain record (numpy only) beside :class:`~stereopipe.frame.StereoFrame`, which carries it; the
rectify stage computes it, the matchers and the depth stage read it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.model import StereoCalibration, q_from_projections


@dataclass
class RectifiedGeometry:
    """Rectified projection matrices and the quantities derived from them.

    Attributes:
        R1, R2: 3x3 rectifying rotations (left, right).
        P1, P2: 3x4 projection matrices of the rectified cameras (pixels; P2[0,3] = -f*B for a
            horizontal rig, P2[1,3] = -f*B for a vertical one, B in metres).
        Q: 4x4 disparity-to-depth matrix (``cv2.reprojectImageTo3D`` convention).
        image_size: (width, height) of the rectified images.
        roi1, roi2: valid rectangles (x, y, w, h) in the rectified images.
        vertical: True for a vertical rig (disparity along y).
        passthrough: True when the input was already rectified and no resampling was done.
        ndisp: the calibration's disparity bound (e.g. Middlebury's ``ndisp``), if it has one; matchers
            sanitise it (it may be nonsense, e.g. ETH3D's ndisp = image width).
    """

    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    image_size: tuple[int, int]
    roi1: tuple[int, int, int, int]
    roi2: tuple[int, int, int, int]
    vertical: bool = False
    passthrough: bool = False
    ndisp: int | None = None

    @property
    def focal(self) -> float:
        """Rectified focal length in pixels."""
        return float(self.P1[0, 0])

    @property
    def baseline(self) -> float:
        """Baseline in the calibration's units (metres for metric calibrations)."""
        i = 1 if self.vertical else 0
        return float(abs(self.P2[i, 3] / self.P2[i, i]))

    @property
    def cx(self) -> float:
        return float(self.P1[0, 2])

    @property
    def cy(self) -> float:
        return float(self.P1[1, 2])

    @property
    def doffs(self) -> float:
        """Principal-point offset (right minus left, along the baseline) in pixels: Z = f B / (d + doffs)."""
        i = 1 if self.vertical else 0
        return float(self.P2[i, 2] - self.P1[i, 2])

    @classmethod
    def from_rectified_calibration(cls, calib: StereoCalibration) -> RectifiedGeometry:
        """Geometry of a calibration whose images are already rectified (Middlebury, KITTI)."""
        w, h = calib.image_size
        P1 = np.hstack([calib.K1, np.zeros((3, 1))])
        P2 = np.hstack([calib.K2, np.zeros((3, 1))])
        P2[0, 3] = calib.K2[0, 0] * calib.T[0]
        return cls(
            R1=np.eye(3),
            R2=np.eye(3),
            P1=P1,
            P2=P2,
            Q=q_from_projections(P1, P2),
            image_size=(w, h),
            roi1=(0, 0, w, h),
            roi2=(0, 0, w, h),
            passthrough=True,
            ndisp=calib.ndisp,
        )

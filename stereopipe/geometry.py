"""The geometry of a rectified stereo pair: what disparity-to-depth needs.

A plain record (numpy only) beside :class:`~stereopipe.frame.StereoFrame`, which carries it; the
rectify stage computes it, the matchers and the depth stage read it.

Rigs in either order: when the first camera (``K1``, the LEFT image) is on the right of the second
(below it, for a vertical rig), :attr:`RectifiedGeometry.mirrored` is True, the one place that decides
it. The disparity stage then hands the matcher both images mirrored along the baseline together with
:meth:`RectifiedGeometry.as_matched` (the standard left-to-right geometry of those mirrored images) and
mirrors the result back, so disparities are positive, in the first camera's pixels; :attr:`doffs`,
:attr:`baseline` and :attr:`Q_positive` turn them into positive depth in the first camera's frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from calib.model import StereoCalibration, q_from_projections
from calib.rectification import first_camera_side, is_mirrored


@dataclass
class RectifiedGeometry:
    """Rectified projection matrices and the quantities derived from them.

    Attributes:
        R1, R2: 3x3 rectifying rotations (left, right).
        P1, P2: 3x4 projection matrices of the rectified cameras (pixels; P2[0,3] = -f*B for a
            horizontal rig, P2[1,3] = -f*B for a vertical one, B in metres).
        Q: 4x4 disparity-to-depth matrix (``cv2.reprojectImageTo3D`` convention, OpenCV's signed
            disparity ``x1 - x2``; the pipeline's positive disparities take :attr:`Q_positive`).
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
    def mirrored(self) -> bool:
        """True when the first camera is on the right of the second (below it, for a vertical rig).

        Decided by :func:`calib.rectification.is_mirrored` from the sign of ``P2``'s translation.
        """
        return is_mirrored(self.P2, self.vertical)

    @property
    def first_camera(self) -> str:
        """Where the first camera sits relative to the second: "left", "right", "top" or "bottom"."""
        return first_camera_side(self.P2, self.vertical)

    @property
    def doffs(self) -> float:
        """Principal-point offset along the baseline in pixels, for positive disparities: Z = f B / (d + doffs).

        Second minus first camera for a standard rig, first minus second for a mirrored one.
        """
        i = 1 if self.vertical else 0
        d = float(self.P2[i, 2] - self.P1[i, 2])
        return -d + 0.0 if self.mirrored else d

    @property
    def Q_positive(self) -> np.ndarray:
        """4x4 Q for the pipeline's positive disparities: :attr:`Q` itself for a standard rig, and Q with
        its disparity column negated for a mirrored one (whose OpenCV disparity ``x1 - x2`` is negative)."""
        q = np.array(self.Q, dtype=np.float64)
        if self.mirrored:
            q[:, 2] = -q[:, 2]
        return q

    def as_matched(self) -> RectifiedGeometry:
        """The geometry of the pair as a matcher sees it: ``self`` for a standard rig; for a mirrored one
        the geometry of both images mirrored along the baseline (x -> W-1-x, or y -> H-1-y), which is a
        standard rig (second camera on the right / below) with the same focal length, baseline and
        :attr:`doffs`. Its ``Q`` gives points in the mirrored world: use this record's own for depth."""
        if not self.mirrored:
            return self
        i = 1 if self.vertical else 0
        n = self.image_size[i]
        P1, P2 = self.P1.copy(), self.P2.copy()
        P1[i, 2] = n - 1 - P1[i, 2]
        P2[i, 2] = n - 1 - P2[i, 2]
        P2[i, 3] = -P2[i, 3]

        def flip(roi: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
            r = list(roi)
            if r[2 + i] > 0:
                r[i] = n - r[i] - r[2 + i]
            return (r[0], r[1], r[2], r[3])

        return replace(self, P1=P1, P2=P2, Q=q_from_projections(P1, P2), roi1=flip(self.roi1), roi2=flip(self.roi2))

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

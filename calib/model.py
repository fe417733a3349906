"""The stereo-rig model: two pinhole cameras with distortion and their relative pose."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from calib.errors import CalibrationError


def _as_matrix(name: str, value, shape: tuple[int, ...] | None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if shape is not None and arr.shape != shape:
        try:
            arr = arr.reshape(shape)
        except ValueError as exc:
            raise CalibrationError(f"expected shape {shape}, got {arr.shape}", field=name) from exc
    if not np.all(np.isfinite(arr)):
        raise CalibrationError("contains NaN or infinite values", field=name)
    return arr


#: Largest accepted image side in pixels (a guard against nonsense sizes such as 1e30).
MAX_IMAGE_SIDE = 1 << 20
#: Shortest baseline accepted (metres, or chessboard squares): below it the cameras coincide for any real
#: rig (a 1 µm baseline gives 0.001 px of disparity at 1 m with a 1000 px focal length).
MIN_BASELINE = 1e-6


def _image_size(size, source: str | None) -> tuple[int, int]:
    """``(width, height)`` as positive integers no larger than :data:`MAX_IMAGE_SIDE`, else CalibrationError."""
    try:
        w, h = size
        ok = all(float(v) == int(v) and 0 < int(v) <= MAX_IMAGE_SIDE for v in (w, h))
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise CalibrationError(
            f"image size must be two whole numbers of pixels in 1..{MAX_IMAGE_SIDE}, got {size!r}",
            source, "image_size",
        )  # fmt: skip
    return int(w), int(h)


@dataclass
class StereoCalibration:
    """A calibrated stereo rig, in OpenCV's conventions.

    Attributes:
        K1, K2: 3x3 camera matrices of the left and right camera (pixels).
        D1, D2: distortion coefficients (OpenCV order k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [tx ty]]]]),
            1-D arrays of length 0, 4, 5, 8, 12 or 14.
        R: 3x3 rotation and T: 3-vector translation mapping left-camera coordinates into the right
            camera (X_r = R X_l + T), T in metres.
        image_size: (width, height) in pixels of the images the intrinsics belong to.
        R1, R2, P1, P2, Q: optional rectification (as ``cv2.stereoRectify`` returns them), if the file
            carried it.
        source_units: the unit translations had in the source file ("m", "mm", "squares", ...).
            ``T`` is always stored in metres, except for ``"squares"`` (no metric scale known).
        ndisp: an optional disparity search bound from the file (e.g. Middlebury's ``ndisp``).
        source: where the calibration came from (file path or a description).
    """

    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    image_size: tuple[int, int]
    R1: np.ndarray | None = None
    R2: np.ndarray | None = None
    P1: np.ndarray | None = None
    P2: np.ndarray | None = None
    Q: np.ndarray | None = None
    source_units: str = "m"
    ndisp: int | None = None
    source: str = ""
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.K1 = _as_matrix("K1", self.K1, (3, 3))
        self.K2 = _as_matrix("K2", self.K2, (3, 3))
        self.D1 = _as_matrix("D1", self.D1, None).reshape(-1)
        self.D2 = _as_matrix("D2", self.D2, None).reshape(-1)
        self.R = _as_matrix("R", self.R, (3, 3))
        self.T = _as_matrix("T", self.T, None).reshape(-1)
        for name in ("R1", "R2"):
            if getattr(self, name) is not None:
                setattr(self, name, _as_matrix(name, getattr(self, name), (3, 3)))
        for name in ("P1", "P2"):
            if getattr(self, name) is not None:
                setattr(self, name, _as_matrix(name, getattr(self, name), (3, 4)))
        if self.Q is not None:
            self.Q = _as_matrix("Q", self.Q, (4, 4))
        self.validate()

    def validate(self) -> None:
        """Raise :class:`CalibrationError` unless the rig is physically meaningful."""
        src = self.source or None
        for name in ("K1", "K2"):
            K = getattr(self, name)
            if K[0, 0] <= 0 or K[1, 1] <= 0:
                raise CalibrationError("focal lengths must be positive", src, name)
            if not np.allclose(K[2], [0, 0, 1]):
                raise CalibrationError("last row must be [0, 0, 1]", src, name)
        for name in ("D1", "D2"):
            if getattr(self, name).size not in (0, 4, 5, 8, 12, 14):
                raise CalibrationError(
                    f"expected 0, 4, 5, 8, 12 or 14 coefficients, got {getattr(self, name).size}", src, name
                )
        if self.T.shape != (3,):
            raise CalibrationError(f"expected 3 values, got {self.T.size}", src, "T")
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-5) or abs(np.linalg.det(self.R) - 1) > 1e-5:
            raise CalibrationError("not a proper rotation (R R^T = I, det R = +1 expected)", src, "R")
        if not self.baseline >= MIN_BASELINE:
            raise CalibrationError(
                f"baseline |T| = {self.baseline:.3g} {'squares' if self.source_units == 'squares' else 'm'}: "
                f"the two cameras coincide (at least {MIN_BASELINE:g} expected; the same images given for "
                "both cameras?)", src, "T")
        self.image_size = _image_size(self.image_size, src)

    @property
    def baseline(self) -> float:
        """Distance between the optical centres, in metres (or source units if not metric)."""
        return float(np.linalg.norm(self.T))

    @property
    def is_rectified(self) -> bool:
        """True when the images are already row-aligned: no distortion, R = I, T along x, equal fy, cy."""
        no_dist = not np.any(self.D1) and not np.any(self.D2)
        return bool(
            no_dist
            and np.allclose(self.R, np.eye(3), atol=1e-9)
            and abs(self.T[1]) <= 1e-9 * self.baseline
            and abs(self.T[2]) <= 1e-9 * self.baseline
            and np.isclose(self.K1[1, 1], self.K2[1, 1])
            and np.isclose(self.K1[1, 2], self.K2[1, 2])
            and np.isclose(self.K1[0, 0], self.K2[0, 0])
        )

    def swapped(self) -> StereoCalibration:
        """The same rig with the cameras' roles exchanged: the second camera becomes the first.

        ``K1 <-> K2``, ``D1 <-> D2``, ``R -> R^T``, ``T -> -R^T T`` (so ``X_1 = R^T X_2 - R^T T``); a
        rectification the file carried is dropped (it belongs to the other order). Useful for a rig whose
        cameras were wired or named the other way round; the pipeline handles either order.
        """
        return replace(
            self, K1=self.K2, D1=self.D2, K2=self.K1, D2=self.D1, R=self.R.T, T=-self.R.T @ self.T,
            R1=None, R2=None, P1=None, P2=None, Q=None, extra=dict(self.extra),
        )  # fmt: skip

    def scaled(self, new_size: tuple[int, int]) -> StereoCalibration:
        """The same rig for images resized to ``new_size`` = (width, height).

        Intrinsics scale with the pixel grid (pixel centres at integer coordinates, so
        ``c' = (c + 0.5) * s - 0.5``); distortion, R and T are unchanged. P1/P2/Q scale likewise.
        """
        w, h = self.image_size
        nw, nh = _image_size(new_size, self.source or None)
        sx, sy = nw / w, nh / h
        S = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1]])
        kw = {"K1": S @ self.K1, "K2": S @ self.K2, "image_size": (nw, nh)}
        if self.P1 is not None:
            kw["P1"] = S @ self.P1
        if self.P2 is not None:
            kw["P2"] = S @ self.P2
        if self.Q is not None and self.P1 is not None and self.P2 is not None:
            kw["Q"] = None  # recomputed below from the scaled P matrices
        out = replace(self, **kw)
        if self.Q is not None and out.P1 is not None and out.P2 is not None:
            out.Q = q_from_projections(out.P1, out.P2)
        if self.ndisp is not None:
            out.ndisp = int(np.ceil(self.ndisp * sx))
        return out


def q_from_projections(P1: np.ndarray, P2: np.ndarray) -> np.ndarray:
    """The 4x4 disparity-to-depth matrix Q of a horizontal rectified pair, as ``cv2.stereoRectify``.

    ``[X Y Z W]^T = Q [x y d 1]^T``; for vertical rigs (P2[1,3] != 0) the y terms are used.
    """
    f = P1[0, 0]
    cx, cy = P1[0, 2], P1[1, 2]
    if abs(P2[1, 3]) > abs(P2[0, 3]):  # vertical rig
        ty = P2[1, 3] / P2[1, 1]
        cy2 = P2[1, 2]
        return np.array(
            [[1, 0, 0, -cx], [0, 1, 0, -cy], [0, 0, 0, f], [0, 0, -1 / ty, (cy - cy2) / ty]], dtype=np.float64
        )
    tx = P2[0, 3] / P2[0, 0]
    cx2 = P2[0, 2]
    return np.array(
        [[1, 0, 0, -cx], [0, 1, 0, -cy], [0, 0, 0, f], [0, 0, -1 / tx, (cx - cx2) / tx]], dtype=np.float64
    )

"""Bouguet's stereo rectification in numpy, reproducing ``cv2.stereoRectify``.

One implementation for everything that needs the rectified geometry: ``stereopipe info`` (through
:func:`calib.summary.rig_summary`) and the rectify stage of ``stereopipe process``, which builds its
remapping maps in torch from these matrices.

The algorithm (J.-Y. Bouguet's calibration toolbox, as OpenCV documents and implements it):

1. Split the rig rotation in two: each camera turns by half of ``R``'s angle (the left one forward, the
   right one backward), so both look the same way and distortion of the re-sampling is shared evenly.
2. Turn both by one more rotation that brings the (half-rotated) baseline onto the x axis (horizontal
   rig) or the y axis (vertical rig, chosen when ``|Ty| >= |Tx|`` after step 1).
3. New common focal length: the mean of the two cameras' focal lengths across the epipolar direction
   (fy for a horizontal rig, fx for a vertical one), scaled by the new/old image size along that axis.
4. New principal points: the ones that centre the four undistorted, rotated image corners; with
   ``zero_disparity`` both cameras share them, otherwise only the coordinate across the baseline.
5. ``alpha`` scales the focal length between "only valid pixels" (0) and "all source pixels" (1),
   using the inscribed and bounding rectangles of the undistorted image border (9 samples per side,
   over the pixel centres 0 .. w-1, 0 .. h-1); the valid ROIs are the inscribed rectangles after that
   scaling.

OpenCV >= 3.4.2 no longer shrinks the focal length for barrel distortion, and it holds the undistorted
corners (step 4) in float32; both are reproduced here (``tests/test_rectify_bouguet.py`` compares with
``cv2.stereoRectify``). Everything is computed in float64.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calib.errors import CalibrationError
from calib.model import StereoCalibration

#: ``cv2.undistortPoints`` iterates 5 times by default (no convergence test).
OPENCV_UNDISTORT_ITERATIONS = 5
#: OpenCV's distortion vector lengths.
DISTORTION_LENGTHS = (0, 4, 5, 8, 12, 14)
_BORDER_SAMPLES = 9  # border sample points per side, as OpenCV uses for the rectangles


@dataclass
class StereoRectification:
    """Output of :func:`stereo_rectify` (float64 numpy).

    Attributes:
        R1, R2: 3x3 rectifying rotations.
        P1, P2: 3x4 rectified projections (pixels; ``P2[i, 3] = f * T'`` in T's units, i = 1 if vertical).
        Q: 4x4 disparity-to-depth matrix (``cv2.reprojectImageTo3D`` convention).
        roi1, roi2: valid rectangles (x, y, w, h) in the rectified images.
        vertical: True for a vertical rig (disparity along y).
        image_size: (width, height) of the rectified images.
    """

    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    roi1: tuple[int, int, int, int]
    roi2: tuple[int, int, int, int]
    vertical: bool
    image_size: tuple[int, int]


def _distortion(D: np.ndarray) -> np.ndarray:
    """OpenCV coefficients (n in 0, 4, 5, 8, 12, 14) padded with zeros to 14."""
    d = np.asarray(D, dtype=np.float64).ravel()
    if d.size not in DISTORTION_LENGTHS:
        raise ValueError(f"expected 0, 4, 5, 8, 12 or 14 distortion coefficients, got {d.size}")
    return np.pad(d, (0, 14 - d.size))


def _inverse_tilt(tau_x: float, tau_y: float) -> np.ndarray:
    """Inverse of OpenCV's sensor-tilt projection ``Pz(R) @ R`` with ``R = Ry(tau_y) @ Rx(tau_x)``."""
    cx, sx, cy, sy = math.cos(tau_x), math.sin(tau_x), math.cos(tau_y), math.sin(tau_y)
    rx = np.array([[1.0, 0, 0], [0, cx, sx], [0, -sx, cx]])
    ry = np.array([[cy, 0, -sy], [0, 1.0, 0], [sy, 0, cy]])
    r = ry @ rx
    inv22 = 1.0 / r[2, 2]
    inv_pz = np.array([[inv22, 0, r[0, 2] * inv22], [0, inv22, r[1, 2] * inv22], [0, 0, 1.0]])
    return r.T @ inv_pz


def undistort_normalized(
    points: np.ndarray, K: np.ndarray, D: np.ndarray, iterations: int = OPENCV_UNDISTORT_ITERATIONS
) -> np.ndarray:
    """Distorted pixels ``N x 2`` to ideal normalised image coordinates ``N x 2`` (``z = 1`` plane).

    ``cv2.undistortPoints``' fixed-point iteration (skew ignored, as OpenCV does), including its guard:
    where the radial factor turns negative (far outside the lens' valid radius) the iteration stops and
    keeps the distorted normalised point. Bouguet's rectification samples the image border, where strong
    barrel distortion can reach that regime.
    """
    k = _distortion(D)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    x_raw = (pts[:, 0] - K[0, 2]) / K[0, 0]
    y_raw = (pts[:, 1] - K[1, 2]) / K[1, 1]
    x0, y0 = x_raw, y_raw
    if np.asarray(D).size == 14:
        v = np.stack([x_raw, y_raw, np.ones_like(x_raw)], -1) @ _inverse_tilt(k[12], k[13]).T
        z = np.where(v[:, 2] == 0, 1.0, v[:, 2])
        x0, y0 = v[:, 0] / z, v[:, 1] / z
    x, y = x0, y0
    active = np.ones(x.shape, dtype=bool)
    for _ in range(iterations):
        r2 = x * x + y * y
        icdist = (1 + ((k[7] * r2 + k[6]) * r2 + k[5]) * r2) / (1 + ((k[4] * r2 + k[1]) * r2 + k[0]) * r2)
        stop = active & (icdist < 0)
        x = np.where(stop, x_raw, x)
        y = np.where(stop, y_raw, y)
        active &= ~stop
        dx = 2 * k[2] * x * y + k[3] * (r2 + 2 * x * x) + k[8] * r2 + k[9] * r2 * r2
        dy = k[2] * (r2 + 2 * y * y) + 2 * k[3] * x * y + k[10] * r2 + k[11] * r2 * r2
        x = np.where(active, (x0 - dx) * icdist, x)
        y = np.where(active, (y0 - dy) * icdist, y)
    return np.stack([x, y], -1)


def undistort_points(
    points: np.ndarray,
    K: np.ndarray,
    D: np.ndarray,
    R: np.ndarray | None = None,
    P: np.ndarray | None = None,
    iterations: int = OPENCV_UNDISTORT_ITERATIONS,
) -> np.ndarray:
    """``cv2.undistortPoints(points, K, D, R=R, P=P)``: ``N x 2`` distorted pixels to rectified pixels.

    ``R`` is the rectifying rotation (identity if None); ``P`` a 3x3 or 3x4 new projection (its left 3x3
    is used; None returns normalised coordinates).
    """
    xy = undistort_normalized(points, K, D, iterations)
    if R is None and P is None:
        return xy
    M = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    if P is not None:
        M = np.asarray(P, dtype=np.float64)[:3, :3] @ M
    h = np.c_[xy, np.ones(len(xy))] @ M.T
    return h[:, :2] / h[:, 2:]


def _half_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation by half the angle of ``R`` about the same axis (through the unit quaternion)."""
    tr = np.array(
        [
            1 + R[0, 0] + R[1, 1] + R[2, 2],
            1 + R[0, 0] - R[1, 1] - R[2, 2],
            1 - R[0, 0] + R[1, 1] - R[2, 2],
            1 - R[0, 0] - R[1, 1] + R[2, 2],
        ]
    )  # 4w^2, 4x^2, 4y^2, 4z^2
    a, b, c = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]  # 4wx, 4wy, 4wz
    d, e, f = R[1, 0] + R[0, 1], R[0, 2] + R[2, 0], R[2, 1] + R[1, 2]  # 4xy, 4xz, 4yz
    candidates = np.array([[tr[0], a, b, c], [a, tr[1], d, e], [b, d, tr[2], f], [c, e, f, tr[3]]])
    pivot = int(np.argmax(tr))  # the largest combination is the accurate one for every angle
    q = candidates[pivot] / (2 * math.sqrt(max(tr[pivot], 0.0)))
    q /= np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    h = np.array([1 + q[0], q[1], q[2], q[3]])
    w, x, y, z = h / np.linalg.norm(h)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' formula: a unit axis and an angle (radians) to a 3x3 rotation."""
    kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * (kx @ kx)


def _f32(a: np.ndarray) -> np.ndarray:
    """Round to float32 and back, where OpenCV stores values in float32 (the corners of step 4)."""
    return a.astype(np.float32).astype(np.float64)


def _border_rectangles(
    K: np.ndarray, D: np.ndarray, R: np.ndarray, P: np.ndarray, image_size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Inscribed and bounding rectangles (x, y, w, h) of the rectified image border.

    The source border is sampled at the 32 border points of a 9 x 9 grid over the pixel centres and
    undistorted, rotated and projected with ``P``. The inscribed rectangle lies inside the left/right
    columns and top/bottom rows (only valid pixels), the bounding one holds every border sample (all
    source pixels). Interior samples are not used: where a strong distortion model is not invertible its
    iterative inverse can throw them far out.
    """
    n = _BORDER_SAMPLES
    w, h = image_size
    gx = np.arange(n) * (w - 1) / (n - 1)
    gy = np.arange(n) * (h - 1) / (n - 1)
    yy, xx = np.meshgrid(gy, gx, indexing="ij")
    p = undistort_points(np.stack([xx, yy], -1).reshape(-1, 2), K, D, R, P).reshape(n, n, 2)
    px, py = p[..., 0], p[..., 1]
    ix0, ix1 = px[:, 0].max(), px[:, -1].min()
    iy0, iy1 = py[0, :].max(), py[-1, :].min()
    border = np.zeros((n, n), dtype=bool)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    bx, by = px[border], py[border]
    inner = np.array([ix0, iy0, ix1 - ix0, iy1 - iy0])
    outer = np.array([bx.min(), by.min(), bx.max() - bx.min(), by.max() - by.min()])
    return inner, outer


def _projection(f: float, c: np.ndarray) -> np.ndarray:
    """A 3x4 projection with focal ``f``, principal point ``c`` and no translation."""
    return np.array([[f, 0, c[0], 0], [0, f, c[1], 0], [0, 0, 1, 0]], dtype=np.float64)


def _intersect_image(x: int, y: int, w: int, h: int, width: int, height: int) -> tuple[int, int, int, int]:
    """``cv::Rect`` intersection with (0, 0, width, height); an empty result is (0, 0, 0, 0)."""
    x1, y1 = max(x, 0), max(y, 0)
    rw, rh = min(x + w, width) - x1, min(y + h, height) - y1
    return (x1, y1, rw, rh) if rw > 0 and rh > 0 else (0, 0, 0, 0)


def stereo_rectify(
    K1: np.ndarray,
    D1: np.ndarray,
    K2: np.ndarray,
    D2: np.ndarray,
    image_size: tuple[int, int],
    R: np.ndarray,
    T: np.ndarray,
    alpha: float = -1.0,
    new_image_size: tuple[int, int] | None = None,
    zero_disparity: bool = True,
) -> StereoRectification:
    """Bouguet rectification of a calibrated stereo rig (``cv2.stereoRectify`` semantics).

    Args:
        K1, K2: 3x3 camera matrices (pixels).
        D1, D2: OpenCV distortion coefficients (0, 4, 5, 8, 12 or 14 of them).
        image_size: (width, height) of the calibrated images.
        R: 3x3 and T: 3 (or 3x1): left-to-right pose, ``X_r = R X_l + T``.
        alpha: free scaling, -1 (or any negative) for OpenCV's default, 0 = only valid pixels are
            visible, 1 = every source pixel is kept, in between interpolates.
        new_image_size: (width, height) of the rectified images; None or (0, 0) keeps ``image_size``.
        zero_disparity: give both rectified cameras the same principal point (``CALIB_ZERO_DISPARITY``).

    Example:
        >>> import numpy as np
        >>> K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        >>> r = stereo_rectify(K, np.zeros(5), K, np.zeros(5), (640, 480), np.eye(3), [-0.1, 0, 0], alpha=0)
        >>> float(r.P2[0, 3])
        -50.0
    """
    if alpha > 1:
        raise ValueError(f"alpha must be -1 (default scaling) or in [0, 1], got {alpha}")
    K1, K2, R = (np.asarray(a, dtype=np.float64) for a in (K1, K2, R))
    T = np.asarray(T, dtype=np.float64).reshape(3)
    D1, D2 = (np.asarray(d, dtype=np.float64).ravel() for d in (D1, D2))
    nx, ny = (int(v) for v in image_size)
    if new_image_size is None or new_image_size[0] * new_image_size[1] == 0:
        new_image_size = (nx, ny)
    nw, nh = (int(v) for v in new_image_size)

    # 1-2: half rotations, then align the baseline with x (or y).
    r_r = _half_rotation(R).T  # rotation by minus half the angle
    t = r_r @ T
    vertical = bool(abs(t[0]) <= abs(t[1]))
    idx = int(vertical)
    c = t[idx]
    uu = np.zeros(3)
    uu[idx] = 1.0 if c > 0 else -1.0
    ww = np.cross(t, uu)
    norm = float(np.linalg.norm(ww))
    wR = _axis_angle(ww / norm, math.atan2(norm, abs(c))) if norm > 0 else np.eye(3)
    R1 = wR @ r_r.T
    R2 = wR @ r_r
    t = R2 @ T

    # 3: common focal length across the epipolar direction (mean of the two, scaled to the new size).
    if vertical:
        fc = (K1[0, 0] + K2[0, 0]) * (nw / nx / 2)
    else:
        fc = (K1[1, 1] + K2[1, 1]) * (nh / ny / 2)

    # 4: principal points centring the undistorted, rotated image corners.
    corners = np.array([[0, 0], [nx - 1, 0], [0, ny - 1], [nx - 1, ny - 1]], dtype=np.float64)
    centre = np.array([(nx - 1) / 2, (ny - 1) / 2])
    cc = []
    for K, D, Rk in ((K1, D1, R1), (K2, D2, R2)):
        X = np.c_[_f32(undistort_normalized(corners, K, D)), np.ones(4)] @ Rk.T
        cc.append(centre - _f32(fc * X[:, :2] / X[:, 2:]).mean(0))
    mean = 0.5 * (cc[0] + cc[1])
    if zero_disparity:
        cc = [mean, mean.copy()]
    else:
        for k in range(2):  # the coordinate across the baseline is shared
            cc[k][1 - idx] = mean[1 - idx]

    P1, P2 = _projection(fc, cc[0]), _projection(fc, cc[1])
    P2[idx, 3] = t[idx] * fc

    # 5: alpha scaling and the valid ROIs.
    inner1, outer1 = _border_rectangles(K1, D1, R1, P1, (nx, ny))
    inner2, outer2 = _border_rectangles(K2, D2, R2, P2, (nx, ny))
    scale = np.array([nw, nh]) / np.array([nx, ny])
    new_wh = np.array([nw, nh], dtype=np.float64) - 1
    cc_s = [cc[0] * scale, cc[1] * scale]

    def ratios(rect: np.ndarray, c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
        lo, hi = rect[:2], rect[:2] + rect[2:]
        return np.r_[c1 / (c0 - lo), (new_wh - c1) / (hi - c0)]

    s = 1.0
    if alpha >= 0:
        s0 = max(ratios(inner1, cc[0], cc_s[0]).max(), ratios(inner2, cc[1], cc_s[1]).max())
        s1 = min(ratios(outer1, cc[0], cc_s[0]).min(), ratios(outer2, cc[1], cc_s[1]).min())
        s = s0 * (1 - alpha) + s1 * alpha
    fc *= s
    P1, P2 = _projection(fc, cc_s[0]), _projection(fc, cc_s[1])
    P2[idx, 3] = t[idx] * fc

    rois = []
    for inner, c0, c1 in ((inner1, cc[0], cc_s[0]), (inner2, cc[1], cc_s[1])):
        corner, size = np.ceil((inner[:2] - c0) * s + c1), np.floor(inner[2:] * s)
        if not (np.isfinite(corner).all() and np.isfinite(size).all()):  # degenerate: checked_rectify says so
            rois.append((0, 0, 0, 0))
            continue
        x0, y0 = (int(v) for v in corner)
        w, h = (int(v) for v in size)
        rois.append(_intersect_image(x0, y0, w, h, nw, nh))

    tb = t[idx]
    Q = np.zeros((4, 4))
    Q[0, 0] = Q[1, 1] = 1
    Q[0, 3], Q[1, 3] = -cc_s[0][0], -cc_s[0][1]
    Q[2, 3] = fc
    Q[3, 2] = -1 / tb
    Q[3, 3] = (cc_s[0][idx] - cc_s[1][idx]) / tb
    return StereoRectification(R1, R2, P1, P2, Q, rois[0], rois[1], vertical, (nw, nh))


def is_mirrored(P2: np.ndarray, vertical: bool) -> bool:
    """True when the first camera sits on the +x side of the second (below it, for a vertical rig).

    That is ``P2[i, 3] > 0`` (``i`` = 1 if vertical): the second camera is to the left of (above) the
    first, so the first image's points appear further right (down) in the second image and OpenCV's
    disparity ``x1 - x2`` is negative. The pipeline then matches the pair mirrored along the baseline.
    """
    i = 1 if vertical else 0
    return bool(np.asarray(P2, dtype=np.float64)[i, 3] > 0)


def first_camera_side(P2: np.ndarray, vertical: bool) -> str:
    """Where the first camera (``K1``, the LEFT image) sits relative to the second: "left", "right",
    "top" or "bottom" (after rectification, image axes: x right, y down)."""
    if vertical:
        return "bottom" if is_mirrored(P2, True) else "top"
    return "right" if is_mirrored(P2, False) else "left"


def rectify_calibration(
    calib: StereoCalibration, alpha: float = 0.0, zero_disparity: bool = True
) -> StereoRectification:
    """:func:`stereo_rectify` of a calibration, checked.

    Raises:
        CalibrationError: the rectification is degenerate (non-finite projections or a focal length
            <= 0), as when the distortion model is not valid over the whole image.
    """
    with np.errstate(all="ignore"):  # a degenerate calibration is reported below, not as numpy warnings
        rect = stereo_rectify(
            calib.K1, calib.D1, calib.K2, calib.D2, tuple(calib.image_size), calib.R, calib.T,
            alpha=alpha, zero_disparity=zero_disparity,
        )  # fmt: skip
    f = float(rect.P1[0, 0])
    if not (np.isfinite(rect.P1).all() and np.isfinite(rect.P2).all() and f > 0):
        hint = ": try alpha=0" if alpha != 0 else ""
        raise CalibrationError(
            f"rectification is degenerate (rectified focal length {f:.4g} px with alpha={alpha}); the "
            f"focal lengths or the distortion model are not valid over the whole image{hint}",
            calib.source or None,
            "K1/K2/D1/D2",
        )
    return rect

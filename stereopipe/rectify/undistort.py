"""Undistortion of pixel coordinates in torch, following ``cv2.undistortPoints``' fixed-point iteration.

Kornia's :func:`kornia.geometry.calibration.undistort_points` runs the same iteration but has no guard for
points where the radial factor turns negative (far outside the lens' valid radius); OpenCV stops iterating
there and keeps the distorted normalised point. Bouguet's rectification samples the image border, where
strong barrel distortion can reach that regime, so the guard matters to reproduce ``cv2.stereoRectify``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from kornia.geometry.calibration.distort import tilt_projection

#: ``cv2.undistortPoints`` iterates 5 times by default (no convergence test).
OPENCV_UNDISTORT_ITERATIONS = 5


def pad_distortion(D: torch.Tensor) -> torch.Tensor:
    """OpenCV coefficients ``B x n`` (n in 0, 4, 5, 8, 12, 14) padded with zeros to ``B x 14``."""
    n = D.shape[-1]
    if n not in (0, 4, 5, 8, 12, 14):
        raise ValueError(f"expected 0, 4, 5, 8, 12 or 14 distortion coefficients, got {n}")
    return F.pad(D, [0, 14 - n])


def undistort_normalized(
    points: torch.Tensor, K: torch.Tensor, D: torch.Tensor, iterations: int = OPENCV_UNDISTORT_ITERATIONS
) -> torch.Tensor:
    """Distorted pixels to ideal normalised image coordinates (``z = 1`` plane).

    Args:
        points: ``B x N x 2`` pixel coordinates (u, v) in the distorted image.
        K: ``B x 3 x 3`` camera matrices (skew ignored, as OpenCV's undistortion does).
        D: ``B x n`` OpenCV distortion coefficients, n in 0, 4, 5, 8, 12, 14.
        iterations: fixed-point steps (OpenCV's default is 5).

    Returns:
        ``B x N x 2`` normalised coordinates (x, y).
    """
    k = pad_distortion(D)[:, None, :]  # B x 1 x 14
    fx, fy = K[:, 0, 0, None], K[:, 1, 1, None]
    cx, cy = K[:, 0, 2, None], K[:, 1, 2, None]
    x_raw = (points[..., 0] - cx) / fx
    y_raw = (points[..., 1] - cy) / fy
    x0, y0 = x_raw, y_raw
    if D.shape[-1] == 14:
        inv_tilt = tilt_projection(k[:, 0, 12], k[:, 0, 13], return_inverse=True)  # B x 3 x 3
        v = torch.stack([x_raw, y_raw, torch.ones_like(x_raw)], -1) @ inv_tilt.transpose(-1, -2)
        z = v[..., 2]
        z = torch.where(z == 0, torch.ones_like(z), z)
        x0, y0 = v[..., 0] / z, v[..., 1] / z
    x, y = x0, y0
    active = torch.ones_like(x, dtype=torch.bool)
    for _ in range(iterations):
        r2 = x * x + y * y
        icdist = (1 + ((k[..., 7] * r2 + k[..., 6]) * r2 + k[..., 5]) * r2) / (
            1 + ((k[..., 4] * r2 + k[..., 1]) * r2 + k[..., 0]) * r2
        )
        # OpenCV stops at a negative radial factor and returns the distorted normalised point.
        stop = active & (icdist < 0)
        x = torch.where(stop, x_raw, x)
        y = torch.where(stop, y_raw, y)
        active = active & ~stop
        dx = 2 * k[..., 2] * x * y + k[..., 3] * (r2 + 2 * x * x) + k[..., 8] * r2 + k[..., 9] * r2 * r2
        dy = k[..., 2] * (r2 + 2 * y * y) + 2 * k[..., 3] * x * y + k[..., 10] * r2 + k[..., 11] * r2 * r2
        x = torch.where(active, (x0 - dx) * icdist, x)
        y = torch.where(active, (y0 - dy) * icdist, y)
    return torch.stack([x, y], -1)


def undistort_rectify_points(
    points: torch.Tensor,
    K: torch.Tensor,
    D: torch.Tensor,
    R: torch.Tensor | None = None,
    P: torch.Tensor | None = None,
    iterations: int = OPENCV_UNDISTORT_ITERATIONS,
) -> torch.Tensor:
    """``cv2.undistortPoints(points, K, D, R=R, P=P)`` in torch: distorted pixels to rectified pixels.

    Args:
        points: ``B x N x 2`` distorted pixel coordinates.
        K: ``B x 3 x 3``; D: ``B x n`` distortion of the source camera.
        R: ``B x 3 x 3`` rectifying rotation (identity if None).
        P: ``B x 3 x 3`` or ``B x 3 x 4`` new projection (its left 3x3 is used); None returns normalised
            rectified coordinates.

    Returns:
        ``B x N x 2`` points.
    """
    xy = undistort_normalized(points, K, D, iterations)
    if R is None and P is None:
        return xy
    M = torch.eye(3, dtype=xy.dtype, device=xy.device).expand(xy.shape[0], 3, 3)
    if R is not None:
        M = R.to(xy.dtype)
    if P is not None:
        M = P[:, :3, :3].to(xy.dtype) @ M
    h = torch.cat([xy, torch.ones_like(xy[..., :1])], -1) @ M.transpose(-1, -2)
    return h[..., :2] / h[..., 2:]

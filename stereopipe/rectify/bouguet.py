"""Bouguet's stereo rectification in torch, batched, reproducing ``cv2.stereoRectify``.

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

Behaviour checked against OpenCV 5.1 (``tests/test_rectify_bouguet.py``): OpenCV >= 3.4.2 no longer
shrinks the focal length for barrel distortion, and it holds the undistorted corners (step 4) in
float32, which is reproduced here; everything else is computed in the input dtype (use float64 to
match OpenCV to ~1e-13).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from stereopipe.rectify.geometry import RectifiedGeometry
from stereopipe.rectify.rotations import axis_angle_to_matrix, half_rotation
from stereopipe.rectify.undistort import undistort_normalized, undistort_rectify_points

_BORDER_SAMPLES = 9  # border sample points per side, as OpenCV uses for the rectangles


@dataclass
class StereoRectification:
    """Output of :func:`stereo_rectify` (all batched, on the input device).

    Attributes:
        R1, R2: ``B x 3 x 3`` rectifying rotations.
        P1, P2: ``B x 3 x 4`` rectified projections (pixels; ``P2[idx, 3] = f * T'`` in T's units).
        Q: ``B x 4 x 4`` disparity-to-depth matrices.
        roi1, roi2: ``B x 4`` int64 valid rectangles (x, y, w, h) in the rectified images.
        vertical: ``B`` bool, True where the rig is vertical (disparity along y).
        image_size: (width, height) of the rectified images.
    """

    R1: torch.Tensor
    R2: torch.Tensor
    P1: torch.Tensor
    P2: torch.Tensor
    Q: torch.Tensor
    roi1: torch.Tensor
    roi2: torch.Tensor
    vertical: torch.Tensor
    image_size: tuple[int, int]

    def geometry(self, i: int = 0) -> RectifiedGeometry:
        """Batch element ``i`` as a numpy :class:`RectifiedGeometry`."""

        def np64(t: torch.Tensor) -> np.ndarray:
            return t[i].detach().cpu().to(torch.float64).numpy()

        return RectifiedGeometry(
            R1=np64(self.R1),
            R2=np64(self.R2),
            P1=np64(self.P1),
            P2=np64(self.P2),
            Q=np64(self.Q),
            image_size=tuple(int(v) for v in self.image_size),
            roi1=tuple(int(v) for v in self.roi1[i].tolist()),
            roi2=tuple(int(v) for v in self.roi2[i].tolist()),
            vertical=bool(self.vertical[i]),
            passthrough=False,
        )


def _f32(t: torch.Tensor) -> torch.Tensor:
    """Round to float32 and back, where OpenCV stores values in float32 (the corners of step 4)."""
    return t.to(torch.float32).to(t.dtype)


def _border_rectangles(
    K: torch.Tensor, D: torch.Tensor, R: torch.Tensor, P: torch.Tensor, image_size: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Inscribed and bounding rectangles of the rectified image border.

    The source border is sampled at the 32 border points of a 9 x 9 grid over the pixel centres and
    undistorted, rotated and projected with ``P``. Returns two ``B x 4`` tensors (x, y, w, h): the
    rectangle inside the image of the left/right columns and top/bottom rows (only valid pixels) and the
    bounding box of the border samples (all source pixels). Interior samples are not used: where a
    strong distortion model is not invertible its iterative inverse can throw them far out.
    """
    n = _BORDER_SAMPLES
    w, h = image_size
    gx = torch.arange(n, dtype=K.dtype, device=K.device) * (w - 1) / (n - 1)
    gy = torch.arange(n, dtype=K.dtype, device=K.device) * (h - 1) / (n - 1)
    yy, xx = torch.meshgrid(gy, gx, indexing="ij")
    pts = torch.stack([xx, yy], -1).reshape(1, n * n, 2).expand(K.shape[0], -1, -1)
    p = undistort_rectify_points(pts, K, D, R, P).reshape(-1, n, n, 2)  # B x row x col x 2
    px, py = p[..., 0], p[..., 1]
    ix0 = px[:, :, 0].amax(1)
    ix1 = px[:, :, -1].amin(1)
    iy0 = py[:, 0, :].amax(1)
    iy1 = py[:, -1, :].amin(1)
    border = torch.zeros(n, n, dtype=torch.bool, device=K.device)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    bx, by = px[:, border], py[:, border]
    ox0, ox1 = bx.amin(1), bx.amax(1)
    oy0, oy1 = by.amin(1), by.amax(1)
    inner = torch.stack([ix0, iy0, ix1 - ix0, iy1 - iy0], -1)
    outer = torch.stack([ox0, oy0, ox1 - ox0, oy1 - oy0], -1)
    return inner, outer


def _projections(fc: torch.Tensor, cc: torch.Tensor) -> torch.Tensor:
    """``B`` focal lengths and ``B x 2`` principal points to ``B x 3 x 4`` projections (no translation)."""
    P = torch.zeros(fc.shape[0], 3, 4, dtype=fc.dtype, device=fc.device)
    P[:, 0, 0] = fc
    P[:, 1, 1] = fc
    P[:, 0, 2] = cc[:, 0]
    P[:, 1, 2] = cc[:, 1]
    P[:, 2, 2] = 1
    return P


def _intersect_image(x, y, w, h, width: int, height: int) -> torch.Tensor:
    """``cv::Rect`` intersection with (0, 0, width, height); empty results become (0, 0, 0, 0)."""
    x1, y1 = x.clamp_min(0), y.clamp_min(0)
    x2, y2 = (x + w).clamp_max(width), (y + h).clamp_max(height)
    rw, rh = x2 - x1, y2 - y1
    ok = (rw > 0) & (rh > 0)
    roi = torch.stack([x1, y1, rw, rh], -1)
    return torch.where(ok[:, None], roi, torch.zeros_like(roi))


def stereo_rectify(
    K1: torch.Tensor,
    D1: torch.Tensor,
    K2: torch.Tensor,
    D2: torch.Tensor,
    image_size: tuple[int, int],
    R: torch.Tensor,
    T: torch.Tensor,
    alpha: float = -1.0,
    new_image_size: tuple[int, int] | None = None,
    zero_disparity: bool = True,
) -> StereoRectification:
    """Bouguet rectification of a batch of calibrated stereo rigs (``cv2.stereoRectify`` semantics).

    Args:
        K1, K2: ``B x 3 x 3`` camera matrices (pixels).
        D1, D2: ``B x n`` OpenCV distortion coefficients (n in 0, 4, 5, 8, 12, 14).
        image_size: (width, height) of the calibrated images.
        R: ``B x 3 x 3`` and T: ``B x 3`` (or ``B x 3 x 1``): left-to-right pose, ``X_r = R X_l + T``.
        alpha: free scaling, -1 (or any negative) for OpenCV's default, 0 = only valid pixels are
            visible, 1 = every source pixel is kept, in between interpolates.
        new_image_size: (width, height) of the rectified images; None or (0, 0) keeps ``image_size``.
        zero_disparity: give both rectified cameras the same principal point (``CALIB_ZERO_DISPARITY``).

    Returns:
        A :class:`StereoRectification`. Computed in the promoted input dtype (at least float32).
    """
    if alpha > 1:
        raise ValueError(f"alpha must be -1 (default scaling) or in [0, 1], got {alpha}")
    dtype = torch.float32
    for tensor in (K1, K2, D1, D2, R, T):
        dtype = torch.promote_types(dtype, tensor.dtype)
    K1, K2, R = K1.to(dtype), K2.to(dtype), R.to(dtype)
    D1, D2 = D1.to(dtype), D2.to(dtype)
    T = T.to(dtype).reshape(-1, 3)
    B = K1.shape[0]
    if not (K2.shape[0] == R.shape[0] == T.shape[0] == D1.shape[0] == D2.shape[0] == B):
        raise ValueError("K1, D1, K2, D2, R and T must share the batch size")
    nx, ny = (int(v) for v in image_size)
    if new_image_size is None or new_image_size[0] * new_image_size[1] == 0:
        new_image_size = (nx, ny)
    nw, nh = (int(v) for v in new_image_size)
    bidx = torch.arange(B, device=K1.device)

    # 1-2: half rotations, then align the baseline with x (or y).
    r_r = half_rotation(R).transpose(-1, -2)  # rotation by minus half the angle
    t = (r_r @ T[..., None])[..., 0]
    vertical = t[:, 0].abs() <= t[:, 1].abs()
    idx = vertical.long()
    c = t[bidx, idx]
    uu = torch.zeros_like(t)
    uu[bidx, idx] = torch.where(c > 0, 1.0, -1.0).to(dtype)
    ww = torch.linalg.cross(t, uu)
    nw_ = ww.norm(dim=-1)
    has_axis = nw_ > 0
    axis = torch.where(has_axis[:, None], ww / nw_.clamp_min(torch.finfo(dtype).tiny)[:, None], uu)
    angle = torch.where(has_axis, torch.atan2(nw_, c.abs()), torch.zeros_like(c))
    wR = axis_angle_to_matrix(axis, angle)
    R1 = wR @ r_r.transpose(-1, -2)
    R2 = wR @ r_r
    t = (R2 @ T[..., None])[..., 0]

    # 3: common focal length across the epipolar direction (mean of the two, scaled to the new size).
    fc_new = torch.where(
        vertical, (K1[:, 0, 0] + K2[:, 0, 0]) * (nw / nx / 2), (K1[:, 1, 1] + K2[:, 1, 1]) * (nh / ny / 2)
    )

    # 4: principal points centring the undistorted, rotated image corners.
    corners = torch.tensor(
        [[0, 0], [nx - 1, 0], [0, ny - 1], [nx - 1, ny - 1]], dtype=dtype, device=K1.device
    ).expand(B, 4, 2)
    centre = torch.tensor([(nx - 1) / 2, (ny - 1) / 2], dtype=dtype, device=K1.device)
    cc = []
    for K, D, Rk in ((K1, D1, R1), (K2, D2, R2)):
        xy = _f32(undistort_normalized(corners, K, D))
        X = torch.cat([xy, torch.ones_like(xy[..., :1])], -1) @ Rk.transpose(-1, -2)
        proj = _f32(fc_new[:, None, None] * X[..., :2] / X[..., 2:])
        cc.append(centre - proj.mean(1))
    mean = 0.5 * (cc[0] + cc[1])
    if zero_disparity:
        cc = [mean, mean.clone()]
    else:
        cross_axis = 1 - idx  # the coordinate across the baseline is shared
        for k in range(2):
            cc[k] = cc[k].clone()
            cc[k][bidx, cross_axis] = mean[bidx, cross_axis]

    P1 = _projections(fc_new, cc[0])
    P2 = _projections(fc_new, cc[1])
    P2[bidx, idx, 3] = t[bidx, idx] * fc_new

    # 5: alpha scaling and the valid ROIs.
    inner1, outer1 = _border_rectangles(K1, D1, R1, P1, (nx, ny))
    inner2, outer2 = _border_rectangles(K2, D2, R2, P2, (nx, ny))
    new_size = torch.tensor([nw, nh], dtype=dtype, device=K1.device)
    old_size = torch.tensor([nx, ny], dtype=dtype, device=K1.device)
    new_wh = new_size - 1
    cc_s = [cc[0] * new_size / old_size, cc[1] * new_size / old_size]

    def ratios(rect: torch.Tensor, c0: torch.Tensor, c1: torch.Tensor) -> torch.Tensor:
        lo = rect[:, :2]
        hi = rect[:, :2] + rect[:, 2:]
        return torch.cat([c1 / (c0 - lo), (new_wh - c1) / (hi - c0)], -1)  # B x 4

    s = torch.ones_like(fc_new)
    if alpha >= 0:
        s0 = torch.maximum(ratios(inner1, cc[0], cc_s[0]).amax(-1), ratios(inner2, cc[1], cc_s[1]).amax(-1))
        s1 = torch.minimum(ratios(outer1, cc[0], cc_s[0]).amin(-1), ratios(outer2, cc[1], cc_s[1]).amin(-1))
        s = s0 * (1 - alpha) + s1 * alpha
    fc_new = fc_new * s
    P1 = _projections(fc_new, cc_s[0])
    P2 = _projections(fc_new, cc_s[1])
    P2[bidx, idx, 3] = t[bidx, idx] * fc_new

    rois = []
    for inner, c0, c1 in ((inner1, cc[0], cc_s[0]), (inner2, cc[1], cc_s[1])):
        xy0 = torch.ceil((inner[:, :2] - c0) * s[:, None] + c1).long()
        wh = torch.floor(inner[:, 2:] * s[:, None]).long()
        rois.append(_intersect_image(xy0[:, 0], xy0[:, 1], wh[:, 0], wh[:, 1], nw, nh))

    tb = t[bidx, idx]
    Q = torch.zeros(B, 4, 4, dtype=dtype, device=K1.device)
    Q[:, 0, 0] = 1
    Q[:, 1, 1] = 1
    Q[:, 0, 3] = -cc_s[0][:, 0]
    Q[:, 1, 3] = -cc_s[0][:, 1]
    Q[:, 2, 3] = fc_new
    Q[:, 3, 2] = -1 / tb
    Q[:, 3, 3] = (cc_s[0][bidx, idx] - cc_s[1][bidx, idx]) / tb
    return StereoRectification(R1, R2, P1, P2, Q, rois[0], rois[1], vertical, (nw, nh))

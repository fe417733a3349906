"""Disparity to depth and to 3-D points, and the stage that fills ``frame.depth`` / ``frame.points``.

Conventions: depth ``Z = f·B / (d + doffs)`` along the optical axis of the rectified first camera;
points ``[X Y Z W]ᵀ = Q [x y d 1]ᵀ`` divided by ``W`` (``cv2.reprojectImageTo3D``'s convention), in
the baseline's units (metres for metric calibrations), OpenCV camera frame (x right, y down, z
forward). Invalid disparities, and disparities with ``d + doffs <= 0`` (at or beyond infinity),
give NaN. The tensor functions take ``B x 1 x H x W`` disparities (they import torch); the numpy
functions and the stage on the CPU compute the same in float32 numpy, without torch.
The pipeline's disparities are positive for rigs in either order (see :mod:`stereopipe.geometry`): the
depth stage uses ``geometry.Q_positive``, which equals OpenCV's ``Q`` unless the rig is mirrored.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from stereopipe import sanity
from stereopipe.errors import ConfigError, EmptyResultError, InputError
from stereopipe.frame import StereoFrame
from stereopipe.geometry import RectifiedGeometry
from stereopipe.stage import Stage

if TYPE_CHECKING:
    import torch


def _check_disparity(disparity: torch.Tensor) -> None:
    if disparity.ndim != 4 or disparity.shape[1] != 1:
        raise ValueError(f"expected a B x 1 x H x W disparity tensor, got shape {tuple(disparity.shape)}")


def depth_from_disparity(
    disparity: torch.Tensor, focal: float | torch.Tensor, baseline: float | torch.Tensor,
    doffs: float | torch.Tensor = 0.0,
) -> torch.Tensor:
    """Depth ``f·B / (d + doffs)`` of a ``B x 1 x H x W`` disparity (px); NaN where invalid.

    ``focal`` (px), ``baseline`` and ``doffs`` (px) are scalars or ``B``-vectors; the result has the
    baseline's units and the disparity's shape, device and (floating) dtype.
    """
    import torch

    _check_disparity(disparity)
    d = disparity if disparity.is_floating_point() else disparity.float()

    def per_batch(v: float | torch.Tensor) -> torch.Tensor:
        t = torch.as_tensor(v, dtype=d.dtype, device=d.device)
        return t.reshape(-1, 1, 1, 1) if t.ndim else t

    denom = d + per_batch(doffs)
    depth = per_batch(focal) * per_batch(baseline) / denom
    return torch.where(torch.isfinite(denom) & (denom > 0), depth, torch.full_like(depth, float("nan")))


def points_from_disparity(disparity: torch.Tensor, Q: torch.Tensor) -> torch.Tensor:
    """3-D points ``Q [x y d 1]ᵀ`` (homogeneous, divided by W) of a ``B x 1 x H x W`` disparity.

    Args:
        disparity: ``B x 1 x H x W`` disparity in px (NaN invalid).
        Q: ``4 x 4`` or ``B x 4 x 4`` disparity-to-depth matrix.

    Returns:
        ``B x 3 x H x W`` points (X, Y, Z) in the baseline's units, in the disparity's floating dtype;
        NaN where the disparity is invalid or the point lies at or behind infinity (W <= 0).
    """
    import torch

    _check_disparity(disparity)
    d = disparity if disparity.is_floating_point() else disparity.float()
    b, _, h, w = d.shape
    q = torch.as_tensor(Q, device=d.device).to(d.dtype)
    if q.ndim == 2:
        q = q.unsqueeze(0).expand(b, 4, 4)
    if q.shape != (b, 4, 4):
        raise ValueError(f"expected Q of shape 4 x 4 or {b} x 4 x 4, got {tuple(q.shape)}")
    xs = torch.arange(w, dtype=d.dtype, device=d.device).view(1, 1, 1, w)
    ys = torch.arange(h, dtype=d.dtype, device=d.device).view(1, 1, h, 1)
    qq = q.reshape(b, 16, 1, 1, 1)  # one scalar per entry and sample, broadcastable to B x 1 x H x W

    def row(i: int) -> torch.Tensor:  # Q[i] . [x y d 1], B x 1 x H x W; the x, y terms on small vectors
        base = (qq[:, 4 * i] * xs + qq[:, 4 * i + 3]) + qq[:, 4 * i + 1] * ys
        return torch.addcmul(base, qq[:, 4 * i + 2], d)

    inv_w = row(3).reciprocal_()
    invalid = ~(inv_w > 0) | torch.isinf(inv_w)  # W <= 0 or NaN (no disparity), W = 0
    inv_w.masked_fill_(invalid, float("nan"))
    return torch.cat([row(0).mul_(inv_w), row(1).mul_(inv_w), row(2).mul_(inv_w)], dim=1)


def _as_disparity(disparity: np.ndarray) -> np.ndarray:
    arr = np.asarray(disparity, dtype=np.float32)
    if arr.ndim != 2:
        raise InputError(f"disparity must be an H x W array, got shape {arr.shape}")
    return arr


def _to_tensor(disparity: np.ndarray) -> torch.Tensor:
    import torch

    return torch.from_numpy(np.ascontiguousarray(_as_disparity(disparity)))[None, None]


def points_from_disparity_numpy(disparity: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """:func:`points_from_disparity` of one H x W disparity in float32 numpy: H x W x 3 points, NaN invalid."""
    d = _as_disparity(disparity)
    h, w = d.shape
    q = np.asarray(Q, dtype=np.float64).astype(np.float32)
    if q.shape != (4, 4):
        raise ValueError(f"expected Q of shape 4 x 4, got {q.shape}")
    xs = np.arange(w, dtype=np.float32)[None, :]
    ys = np.arange(h, dtype=np.float32)[:, None]

    def row(i: int) -> np.ndarray:  # Q[i] . [x y d 1], H x W float32
        return (q[i, 0] * xs + q[i, 3]) + q[i, 1] * ys + q[i, 2] * d

    with np.errstate(divide="ignore", invalid="ignore"):
        inv_w = np.float32(1.0) / row(3)
    invalid = ~(inv_w > 0) | np.isinf(inv_w)  # W <= 0 or NaN (no disparity), W = 0
    inv_w[invalid] = np.nan
    out = np.empty((h, w, 3), np.float32)
    for i in range(3):
        np.multiply(row(i), inv_w, out=out[..., i])
    return out


def disparity_to_depth(disparity: np.ndarray, geometry: RectifiedGeometry) -> np.ndarray:
    """H x W float32 depth (baseline units, metres for metric rigs) of an H x W disparity; NaN invalid."""
    d = _as_disparity(disparity)
    f, b, doffs = np.float32(geometry.focal), np.float32(geometry.baseline), np.float32(geometry.doffs)
    denom = d + doffs
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = f * b / denom
    depth[~(np.isfinite(denom) & (denom > 0))] = np.nan
    return depth


def disparity_to_points(disparity: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """H x W x 3 float32 points, as ``cv2.reprojectImageTo3D(disparity, Q)`` where valid; NaN invalid.

    For the pipeline's disparities pass ``geometry.Q_positive`` (OpenCV's ``Q`` unless the rig is mirrored).
    """
    return points_from_disparity_numpy(disparity, Q)


def depth_statistics(depth: np.ndarray) -> dict[str, float]:
    """Valid fraction and min / 5 % / median / 95 % / max / mean of the finite values of a map (depth
    or disparity; for the report)."""
    z = depth[np.isfinite(depth)]
    out = {"valid_fraction": float(z.size / depth.size) if depth.size else 0.0}
    if z.size:
        q = np.percentile(z, [0, 5, 50, 95, 100])
        out.update(min=float(q[0]), p05=float(q[1]), median=float(q[2]), p95=float(q[3]), max=float(q[4]),
                   mean=float(z.mean()))
    return out


class DepthStage(Stage):
    """Fills ``frame.depth`` (H x W, m) and ``frame.points`` (H x W x 3, m) from ``frame.disparity``.

    Args:
        z_range: optional ``(z_min, z_max)``; depths outside become NaN in both outputs
            (either bound may be None).
        device: torch device for the computation ("cpu", "cuda", ...).
    """

    name = "depth"

    def __init__(self, z_range: tuple[float | None, float | None] | None = None, device: str = "cpu") -> None:
        if z_range is not None:
            lo, hi = z_range
            if lo is not None and hi is not None and not hi > lo:
                raise ConfigError(f"depth range must satisfy z_min < z_max, got {z_range}")
        self.z_range = z_range
        if str(device) != "cpu":  # the rectify stage's check (torch only for another device)
            from stereopipe.rectify.stage import Rectifier

            Rectifier._check_device(device, "depth.device")
        self.device = device

    def __repr__(self) -> str:
        return f"DepthStage(z_range={self.z_range})"

    def run(self, frame: StereoFrame) -> StereoFrame:
        if frame.disparity is None:
            raise ConfigError("the depth stage needs a disparity: run a disparity stage first")
        if frame.geometry is None:
            raise ConfigError("the depth stage needs the rectified geometry (a calibration): none was given")
        g = frame.geometry
        if str(self.device) == "cpu":
            pts = points_from_disparity_numpy(frame.disparity, g.Q_positive)
        else:
            import torch

            disp = _to_tensor(frame.disparity).to(self.device)
            pts = points_from_disparity(disp, torch.as_tensor(g.Q_positive))[0].permute(1, 2, 0).cpu().numpy()
        # pts[..., 2] = f·B / (d + doffs) for the geometry's own Q (tested against calib.txt)
        range_warnings = sanity.depth_range_warnings(pts[..., 2], self.z_range)
        for w in range_warnings:
            frame.warn(w)
        if self.z_range is not None:
            lo, hi = self.z_range
            z = pts[..., 2]
            drop = np.zeros(z.shape, bool)
            with np.errstate(invalid="ignore"):
                if lo is not None:
                    drop |= z < lo
                if hi is not None:
                    drop |= z > hi
            pts[drop] = np.nan  # X, Y and Z
        frame.depth = np.ascontiguousarray(pts[..., 2])
        frame.points = np.ascontiguousarray(pts)
        stats = depth_statistics(frame.depth)
        frame.info["depth"] = {"z_range": list(self.z_range) if self.z_range else None, **stats}
        if stats["valid_fraction"] == 0:
            raise EmptyResultError(
                "no valid depth: every disparity is invalid or outside the depth range"
                + (f" {self.z_range}" if self.z_range else "")
                + (f" ({range_warnings[0]})" if range_warnings else "")
            )
        return frame

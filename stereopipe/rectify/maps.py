"""Undistort-rectify maps (OpenCV's, or in torch with Kornia's ``distort_points``) and the two ways
to apply them.

A map gives, for every pixel of the rectified image, the position to sample in the source
(distorted, unrectified) image, as ``cv2.initUndistortRectifyMap`` defines it: the rectified pixel is
back-projected with ``P``, rotated back by ``R^T``, distorted with the source camera's model (Kornia's
``distort_points``, which takes 4, 5, 8, 12 or 14 OpenCV coefficients, tilt included; no
coefficients is treated as 4 zeros) and projected with ``K``. :func:`undistort_rectify_map_cv2` is
OpenCV's own function (the CPU path: no torch); :func:`undistort_rectify_map` the same in torch, batched,
on any device (the Kornia path). They agree within 1e-5 px (tests/test_rectify_maps.py).

Applying a map:

- :func:`remap_torch` uses ``kornia.geometry.transform.remap`` on ``B x C x H x W`` tensors on any
  device. Kornia normalises pixel maps with the ``align_corners=True`` convention, so it must be
  called with ``align_corners=True`` (with False every pixel is shifted by a fraction of a pixel).
- :func:`remap_cv2` uses ``cv2.remap`` with the map converted once by :func:`to_cv2_maps`. By default
  that is one CV_32FC2 float map, whose output equals a float64 bilinear reference; the CV_16SC2 +
  CV_16UC1 fixed-point maps of ``cv2.convertMaps`` (``fixed_point=True``) quantise positions to 1/32
  pixel and halve the map memory. ``benchmarks/bench_remap.py`` measures the speed and error of each
  option (results in ``benchmarks/README.md``).

Only the torch functions import torch and Kornia, when called.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

if TYPE_CHECKING:
    import torch

#: interpolation names accepted by the rectifier, with their OpenCV flags and torch modes.
INTERPOLATIONS = {
    "linear": (cv2.INTER_LINEAR, "bilinear"),
    "nearest": (cv2.INTER_NEAREST, "nearest"),
    "cubic": (cv2.INTER_CUBIC, "bicubic"),
}


def undistort_rectify_map(
    K: torch.Tensor, D: torch.Tensor, R: torch.Tensor, P: torch.Tensor, image_size: tuple[int, int]
) -> torch.Tensor:
    """``cv2.initUndistortRectifyMap`` in torch, batched.

    Args:
        K: ``B x 3 x 3`` source camera matrices (skew ignored, as OpenCV does).
        D: ``B x n`` OpenCV distortion coefficients, n in 0, 4, 5, 8, 12, 14.
        R: ``B x 3 x 3`` rectifying rotations (R1 or R2).
        P: ``B x 3 x 3`` or ``B x 3 x 4`` new camera / projection (P1 or P2).
        image_size: (width, height) of the rectified image.

    Returns:
        ``B x H x W x 2`` source pixel coordinates (x, y), in the dtype of the inputs (at least float32;
        pass float64 for OpenCV-identical maps, then cast).
    """
    import torch
    from kornia.geometry.calibration import distort_points

    dtype = torch.float32
    for tensor in (K, D, R, P):
        dtype = torch.promote_types(dtype, tensor.dtype)
    K, D, R, P = K.to(dtype), D.to(dtype), R.to(dtype), P.to(dtype)
    w, h = (int(v) for v in image_size)
    B = K.shape[0]
    if D.shape[-1] == 0:
        D = torch.zeros(B, 4, dtype=dtype, device=K.device)
    iR = torch.linalg.inv(P[:, :3, :3] @ R)  # rectified pixel -> source camera ray
    rows = torch.arange(h, dtype=dtype, device=K.device)
    cols = torch.arange(w, dtype=dtype, device=K.device)
    v, u = torch.meshgrid(rows, cols, indexing="ij")
    pix = torch.stack([u, v, torch.ones_like(u)], -1).reshape(1, h * w, 3)
    rays = pix @ iR.transpose(-1, -2)  # B x HW x 3
    normalized = rays[..., :2] / rays[..., 2:]
    eye = torch.eye(3, dtype=dtype, device=K.device).expand(B, 3, 3)
    src = distort_points(normalized, K, D, new_K=eye)  # new_K = I: the input points are normalised
    return src.reshape(B, h, w, 2)


def undistort_rectify_map_cv2(
    K: np.ndarray, D: np.ndarray, R: np.ndarray, P: np.ndarray, image_size: tuple[int, int]
) -> np.ndarray:
    """``cv2.initUndistortRectifyMap`` as one ``H x W x 2`` float32 map of source pixel positions (x, y).

    Args:
        K: 3 x 3 source camera matrix; D: 0, 4, 5, 8, 12 or 14 OpenCV distortion coefficients.
        R: 3 x 3 rectifying rotation (R1 or R2); P: 3 x 3 or 3 x 4 new camera (P1 or P2).
        image_size: (width, height) of the rectified image.
    """
    d = np.asarray(D, dtype=np.float64).reshape(-1)
    m, _ = cv2.initUndistortRectifyMap(
        np.asarray(K, np.float64), d if d.size else None, np.asarray(R, np.float64),
        np.asarray(P, np.float64), tuple(int(v) for v in image_size), cv2.CV_32FC2,
    )  # fmt: skip
    return m


def map_valid_mask(maps: Any, source_size: tuple[int, int]) -> Any:
    """``B x H x W`` bool: where a ``B x H x W x 2`` map (tensor or array) lands inside the source
    image's pixel centres."""
    w, h = source_size
    x, y = maps[..., 0], maps[..., 1]
    return (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)


def remap_torch(images: torch.Tensor, maps: torch.Tensor, interpolation: str = "linear") -> torch.Tensor:
    """Sample ``B x C x H x W`` images at ``B x h x w x 2`` pixel maps with Kornia; zeros outside.

    uint8 images are interpolated in float32 and rounded back to uint8 (Kornia alone would truncate).
    """
    import torch
    from kornia.geometry.transform import remap

    mode = INTERPOLATIONS[interpolation][1]
    x = images if images.is_floating_point() else images.float()
    maps = maps.to(device=x.device, dtype=x.dtype)
    out = remap(x, maps[..., 0], maps[..., 1], mode=mode, padding_mode="zeros", align_corners=True)
    if images.dtype == torch.uint8:
        return out.round_().clamp_(0, 255).to(torch.uint8)
    return out.to(images.dtype)


@dataclass
class CvMaps:
    """One image's map in the form ``cv2.remap`` takes.

    Attributes:
        map1: H x W x 2 float32 source positions, or int16 integer positions (fixed point).
        map2: None, or H x W uint16 indices of the 1/32-pixel interpolation table (fixed point).
    """

    map1: np.ndarray
    map2: np.ndarray | None = None


def to_cv2_maps(maps: Any, fixed_point: bool = False, interpolation: str = "linear") -> CvMaps:
    """A ``H x W x 2`` map (numpy or torch) to OpenCV maps for :func:`remap_cv2` (float32, or fixed point)."""
    if hasattr(maps, "detach"):  # a torch tensor
        maps = maps.detach().cpu().numpy()
    m = np.ascontiguousarray(maps, dtype=np.float32)
    if not fixed_point:
        return CvMaps(m)
    nearest = interpolation == "nearest"
    map1, map2 = cv2.convertMaps(m, None, cv2.CV_16SC2, nninterpolation=nearest)
    return CvMaps(map1, None if nearest else map2)


def remap_cv2(image: np.ndarray, maps: CvMaps, interpolation: str = "linear") -> np.ndarray:
    """``cv2.remap`` of an H x W [x C] numpy image with fixed-point maps; zeros outside."""
    flag = INTERPOLATIONS[interpolation][0]
    return cv2.remap(image, maps.map1, maps.map2, flag, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

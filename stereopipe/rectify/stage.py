"""The rectification stage: Bouguet rectification with cached maps, and pass-through of rectified pairs.

The geometry (R1 R2 P1 P2 Q, ROIs) comes from :func:`calib.rectification.stereo_rectify`, the same
numpy implementation that ``stereopipe info`` reports; the undistort-rectify maps are built in torch.

Which remap runs (``backend="auto"``):

- numpy images and no device (or ``device="cpu"``): ``cv2.remap`` with the float32 maps built once in
  torch (the fastest correct CPU option, see ``benchmarks/bench_remap.py`` and
  :mod:`stereopipe.rectify.maps`);
- torch tensors, or a non-CPU ``device``: ``kornia.geometry.transform.remap`` on that device, both
  images in one batched call.

``alpha`` defaults to 0: every rectified pixel then comes from inside both source images, so the
matcher never sees the black wedges that ``alpha=1`` (or OpenCV's default ``-1``) leaves at the borders
of distorted images and that turn into spurious matches and points at the image edges. Use
``alpha=1`` to keep every source pixel (the valid areas are then in ``frame.rectify_valid``).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import torch

from calib.model import StereoCalibration
from calib.rectification import StereoRectification, rectify_calibration
from stereopipe.errors import ConfigError, InputError
from stereopipe.frame import StereoFrame
from stereopipe.geometry import RectifiedGeometry
from stereopipe.rectify.maps import (
    INTERPOLATIONS,
    CvMaps,
    map_valid_mask,
    remap_cv2,
    remap_torch,
    to_cv2_maps,
    undistort_rectify_map,
)
from stereopipe.stage import Stage

BACKENDS = ("auto", "cv2", "kornia")
_CACHE_SIZE = 4


@dataclass
class RectificationMaps:
    """Everything computed once per calibration and image size.

    Attributes:
        geometry: the rectified geometry (numpy).
        maps: ``2 x H x W x 2`` float32 source positions for the left (0) and right (1) camera.
        valid: ``2 x H x W`` bool numpy masks, where each map lands inside its source image.
        cv_maps: the maps in OpenCV's form, made on first use of the cv2 path.
    """

    geometry: RectifiedGeometry
    maps: torch.Tensor
    valid: np.ndarray
    cv_maps: tuple[CvMaps, CvMaps] | None = None
    _on_device: dict[str, torch.Tensor] = field(default_factory=dict, repr=False)

    def maps_on(self, device: torch.device) -> torch.Tensor:
        """The maps on ``device`` (copied once per device, never recomputed)."""
        key = str(device)
        if key not in self._on_device:
            self._on_device[key] = self.maps.to(device)
        return self._on_device[key]


def calibration_key(calib: StereoCalibration) -> str:
    """A digest of the fields that determine the rectification (intrinsics, pose, image size)."""
    h = hashlib.sha1()
    for arr in (calib.K1, calib.D1, calib.K2, calib.D2, calib.R, calib.T):
        a = np.ascontiguousarray(arr, dtype=np.float64)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(str(tuple(calib.image_size)).encode())
    return h.hexdigest()


def _image_size(image, what: str) -> tuple[int, int]:
    """(width, height) of an H x W [x C] array or a [B x] C x H x W tensor."""
    if isinstance(image, torch.Tensor):
        if image.dim() not in (3, 4):
            shape = tuple(image.shape)
            raise InputError(f"{what}: expected a C x H x W or B x C x H x W tensor, got shape {shape}")
        return int(image.shape[-1]), int(image.shape[-2])
    arr = np.asarray(image)
    if arr.ndim not in (2, 3):
        raise InputError(f"{what}: expected an H x W or H x W x C image, got shape {arr.shape}")
    return int(arr.shape[1]), int(arr.shape[0])


class Rectifier:
    """Rectifies image pairs of calibrated rigs, computing the maps once per calibration and size.

    Args:
        alpha: free scaling of :func:`~calib.rectification.stereo_rectify`: 0 (default) shows only
            valid pixels, 1 keeps all source pixels, -1 is OpenCV's default scaling.
        interpolation: "linear" (default), "cubic" or "nearest".
        zero_disparity: give both rectified cameras the same principal point (``doffs = 0``).
        device: torch device for the maps and the Kornia path (None: CPU).
        backend: "auto" (cv2 for numpy images on the CPU, Kornia otherwise), "cv2" or "kornia".
        fixed_point: use OpenCV's fixed-point maps on the cv2 path (less memory, 1/32 px positions).

    Attributes:
        map_computations: how many times maps were computed (one per calibration and image size).
    """

    def __init__(
        self,
        alpha: float = 0.0,
        interpolation: str = "linear",
        zero_disparity: bool = True,
        device: str | torch.device | None = None,
        backend: str = "auto",
        fixed_point: bool = False,
    ) -> None:
        alpha = float(alpha)
        if not (alpha == -1.0 or 0.0 <= alpha <= 1.0):
            raise ConfigError(f"rectify.alpha: expected -1 or a value in [0, 1], got {alpha}")
        if interpolation not in INTERPOLATIONS:
            raise ConfigError(
                f"rectify.interpolation: expected one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}"
            )
        if backend not in BACKENDS:
            raise ConfigError(f"rectify.backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
        self.alpha = alpha
        self.interpolation = interpolation
        self.zero_disparity = bool(zero_disparity)
        try:
            self.device = torch.device(device) if device is not None else torch.device("cpu")
            torch.empty(1, device=self.device)
        except (RuntimeError, AssertionError) as exc:
            raise ConfigError(f"rectify.device: {device!r} is not usable here ({exc})") from exc
        self.backend = backend
        self.fixed_point = bool(fixed_point)
        self.map_computations = 0
        self._cache: OrderedDict[str, RectificationMaps] = OrderedDict()
        self._rect_cache: OrderedDict[str, StereoRectification] = OrderedDict()

    def __repr__(self) -> str:
        return (
            f"Rectifier(alpha={self.alpha}, interpolation={self.interpolation!r}, "
            f"zero_disparity={self.zero_disparity}, device={str(self.device)!r}, backend={self.backend!r})"
        )

    # ----------------------------------------------------------------- geometry and maps
    def check_size(self, calib: StereoCalibration, size: tuple[int, int], what: str = "images") -> None:
        """Raise :class:`InputError` unless ``size`` = (width, height) is the calibration's image size."""
        cw, ch = calib.image_size
        if tuple(size) != (cw, ch):
            src = f" ({calib.source})" if calib.source else ""
            raise InputError(
                f"{what} are {size[0]}x{size[1]} but the calibration{src} is for {cw}x{ch} images; "
                "if the images were resized from the calibrated ones, use "
                f"calibration.scaled(({size[0]}, {size[1]}))"
            )

    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=torch.float64, device=self.device)[None]

    def rectification(self, calib: StereoCalibration) -> StereoRectification:
        """The cached :func:`~calib.rectification.rectify_calibration` output of ``calib``."""
        key = calibration_key(calib)
        rect = self._rect_cache.get(key)
        if rect is None:
            rect = rectify_calibration(calib, self.alpha, self.zero_disparity)
            self._rect_cache[key] = rect
            while len(self._rect_cache) > _CACHE_SIZE:
                self._rect_cache.popitem(last=False)
        return rect

    def maps(self, calib: StereoCalibration) -> RectificationMaps:
        """The cached :class:`RectificationMaps` of ``calib`` (computed on first request, on ``device``)."""
        key = calibration_key(calib)
        entry = self._cache.get(key)
        if entry is not None:
            self._cache.move_to_end(key)
            return entry
        t = self._tensor
        rect = self.rectification(calib)
        maps = torch.cat(
            [
                undistort_rectify_map(t(calib.K1), t(calib.D1), t(rect.R1), t(rect.P1), rect.image_size),
                undistort_rectify_map(t(calib.K2), t(calib.D2), t(rect.R2), t(rect.P2), rect.image_size),
            ]
        )
        valid = map_valid_mask(maps, tuple(calib.image_size)).cpu().numpy()
        maps = maps.to(torch.float32)
        entry = RectificationMaps(self._geometry(calib, rect), maps, valid)
        entry._on_device[str(maps.device)] = maps
        self.map_computations += 1
        self._cache[key] = entry
        while len(self._cache) > _CACHE_SIZE:
            self._cache.popitem(last=False)
        return entry

    @staticmethod
    def _geometry(calib: StereoCalibration, rect: StereoRectification) -> RectifiedGeometry:
        return RectifiedGeometry(
            R1=rect.R1,
            R2=rect.R2,
            P1=rect.P1,
            P2=rect.P2,
            Q=rect.Q,
            image_size=rect.image_size,
            roi1=rect.roi1,
            roi2=rect.roi2,
            vertical=rect.vertical,
            passthrough=False,
            ndisp=calib.ndisp,  # the calibration's disparity bound, at the (unchanged) image scale
        )

    def geometry(self, calib: StereoCalibration) -> RectifiedGeometry:
        """The rectified geometry of ``calib`` (pass-through geometry for already rectified rigs).

        Cheap: it does not build the maps.
        """
        if calib.is_rectified:
            return RectifiedGeometry.from_rectified_calibration(calib)
        key = calibration_key(calib)
        if key in self._cache:
            return self._cache[key].geometry
        return self._geometry(calib, self.rectification(calib))

    # ----------------------------------------------------------------- images
    def _use_kornia(self, image) -> bool:
        if self.backend != "auto":
            return self.backend == "kornia"
        return isinstance(image, torch.Tensor) or self.device.type != "cpu"

    def rectify(self, left, right, calib: StereoCalibration):
        """Rectify one pair.

        Args:
            left, right: H x W x C (or H x W) uint8/float numpy images, or C x H x W / B x C x H x W
                tensors; both the same size, the calibration's image size.
            calib: the rig.

        Returns:
            (rectified_left, rectified_right, geometry): images of the input's kind, dtype and layout
            (the input objects themselves for an already rectified rig), and the geometry.
        """
        size_l, size_r = _image_size(left, "left image"), _image_size(right, "right image")
        if size_l != size_r:
            raise InputError(
                f"left and right images differ in size: {size_l[0]}x{size_l[1]} vs {size_r[0]}x{size_r[1]}"
            )
        self.check_size(calib, size_l)
        if calib.is_rectified:
            return left, right, RectifiedGeometry.from_rectified_calibration(calib)
        if self._use_kornia(left):
            return (*self._rectify_torch(left, right, calib), self.maps(calib).geometry)
        entry = self.maps(calib)
        if entry.cv_maps is None:
            maps = entry.maps_on(torch.device("cpu"))
            entry.cv_maps = (
                to_cv2_maps(maps[0], self.fixed_point, self.interpolation),
                to_cv2_maps(maps[1], self.fixed_point, self.interpolation),
            )
        out = [
            remap_cv2(np.ascontiguousarray(img), m, self.interpolation)
            for img, m in zip((left, right), entry.cv_maps, strict=True)
        ]
        return out[0], out[1], entry.geometry

    def _rectify_torch(self, left, right, calib: StereoCalibration):
        as_numpy = not isinstance(left, torch.Tensor)
        device = self.device if as_numpy else left.device
        maps_all = self.maps(calib).maps_on(device)
        if as_numpy:
            arrs = [np.asarray(a) for a in (left, right)]
            gray = arrs[0].ndim == 2
            x = torch.stack([torch.from_numpy(np.ascontiguousarray(a)) for a in arrs]).to(device)
            x = x[:, None] if gray else x.permute(0, 3, 1, 2)
            out = remap_torch(x, maps_all, self.interpolation)
            out = out[:, 0] if gray else out.permute(0, 2, 3, 1)
            out = out.cpu().numpy()
            return out[0], out[1]
        results = []
        for img, i in ((left, 0), (right, 1)):
            batched = img if img.dim() == 4 else img[None]
            maps = maps_all[i : i + 1].expand(batched.shape[0], -1, -1, -1)
            res = remap_torch(batched, maps, self.interpolation)
            results.append(res if img.dim() == 4 else res[0])
        return results[0], results[1]

    def valid_masks(self, calib: StereoCalibration) -> tuple[np.ndarray, np.ndarray] | None:
        """H x W bool masks of rectified pixels that come from inside the sources (None: pass-through)."""
        if calib.is_rectified:
            return None
        valid = self.maps(calib).valid
        return valid[0], valid[1]


class RectifyStage(Stage):
    """Pipeline stage "rectify": fills ``frame.geometry`` and ``frame.rectified_left/right``.

    Already rectified rigs (``calibration.is_rectified``: Middlebury, KITTI) pass through without
    resampling. Frames without a calibration pass through too, with a warning and no geometry.
    ``frame.rectify_valid`` holds the (left, right) H x W bool masks of pixels that come from
    inside the source images (None when nothing was resampled). Arguments as :class:`Rectifier`.
    """

    name = "rectify"

    def __init__(
        self,
        alpha: float = 0.0,
        interpolation: str = "linear",
        zero_disparity: bool = True,
        device: str | torch.device | None = None,
        backend: str = "auto",
        fixed_point: bool = False,
        rectifier: Rectifier | None = None,
    ) -> None:
        if rectifier is None:
            rectifier = Rectifier(alpha, interpolation, zero_disparity, device, backend, fixed_point)
        self.rectifier = rectifier

    def __repr__(self) -> str:
        return f"RectifyStage({self.rectifier!r})"

    def run(self, frame: StereoFrame) -> StereoFrame:
        calib = frame.calibration
        what = f"frame {frame.name!r}: " if frame.name else ""
        if frame.left is None or frame.right is None:
            raise InputError(f"{what}the rectify stage needs both a left and a right image")
        if calib is None:
            frame.rectified_left, frame.rectified_right = frame.left, frame.right
            frame.warn(f"{what}no calibration: images used as they are, no metric geometry")
            frame.info[self.name] = {"passthrough": True, "calibrated": False}
            frame.rectify_valid = None
            return frame
        computed_before = self.rectifier.map_computations
        try:
            left, right, geometry = self.rectifier.rectify(frame.left, frame.right, calib)
        except InputError as exc:
            raise InputError(f"{what}{exc}") from exc
        frame.rectified_left, frame.rectified_right, frame.geometry = left, right, geometry
        frame.rectify_valid = self.rectifier.valid_masks(calib)
        r = self.rectifier
        frame.info[self.name] = {
            "passthrough": geometry.passthrough,
            "alpha": r.alpha,
            "interpolation": r.interpolation,
            "backend": "none" if geometry.passthrough else ("kornia" if r._use_kornia(frame.left) else "cv2"),
            "vertical": geometry.vertical,
            "focal_px": geometry.focal,
            "roi_left": list(geometry.roi1),
            "roi_right": list(geometry.roi2),
            "maps_reused": self.rectifier.map_computations == computed_before,
        }
        return frame

"""The rectification stage: Bouguet rectification with cached maps, and pass-through of rectified pairs.

The geometry (R1 R2 P1 P2 Q, ROIs) comes from :func:`calib.rectification.stereo_rectify`, the same
numpy implementation that ``stereopipe info`` reports.

Which maps and which remap (``backend="auto"``):

- no device (or ``device="cpu"``): maps from ``cv2.initUndistortRectifyMap``; numpy images are
  remapped with ``cv2.remap`` on the float32 maps (the fastest correct CPU option, see
  ``benchmarks/bench_remap.py`` and :mod:`stereopipe.rectify.maps`). This path imports no torch;
- a non-CPU ``device`` (or ``backend="kornia"``): maps built in torch on that device, images remapped
  with ``kornia.geometry.transform.remap``, both in one batched call; torch tensors always take this
  remap (with whichever maps).

An already rectified rig (``calibration.is_rectified``: identity R, no distortion, the same K) is not
resampled at all. Maps are computed once per calibration and image size and kept in memory; torch's
maps (the Kornia path, slow to build) are also stored on disk (:mod:`stereopipe.rectify.cache`,
``~/.cache/stereopipe/maps/``), so the next run with the same rig loads them instead of building them
again. OpenCV's maps are built faster than they load (``benchmarks/README.md``), so they are not stored.

``alpha`` defaults to 0: every rectified pixel then comes from inside both source images, so the
matcher never sees the black wedges that ``alpha=1`` (or OpenCV's default ``-1``) leaves at the borders
of distorted images and that turn into spurious matches and points at the image edges. Use
``alpha=1`` to keep every source pixel (the valid areas are then in ``frame.rectify_valid``).
"""

from __future__ import annotations

import hashlib
import sys
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from calib.model import StereoCalibration
from calib.rectification import StereoRectification, rectify_calibration
from stereopipe import sanity
from stereopipe.errors import ConfigError, InputError
from stereopipe.frame import StereoFrame
from stereopipe.geometry import RectifiedGeometry
from stereopipe.rectify import cache
from stereopipe.rectify.maps import (
    INTERPOLATIONS,
    CvMaps,
    map_valid_mask,
    remap_cv2,
    remap_torch,
    to_cv2_maps,
    undistort_rectify_map,
    undistort_rectify_map_cv2,
)
from stereopipe.stage import Stage

if TYPE_CHECKING:
    import torch

BACKENDS = ("auto", "cv2", "kornia")
_CACHE_SIZE = 4


@dataclass
class RectificationMaps:
    """Everything computed once per calibration and image size.

    Attributes:
        geometry: the rectified geometry (numpy).
        maps: ``2 x H x W x 2`` float32 numpy source positions for the left (0) and right (1) camera.
        valid: ``2 x H x W`` bool numpy masks, where each map lands inside its source image.
        source: where the maps came from: "computed" or "disk" (the on-disk cache).
        cv_maps: the maps in OpenCV's form, made on first use of the cv2 path.
    """

    geometry: RectifiedGeometry
    maps: np.ndarray
    valid: np.ndarray
    source: str = "computed"
    cv_maps: tuple[CvMaps, CvMaps] | None = None
    _on_device: dict[str, Any] = field(default_factory=dict, repr=False)

    def maps_on(self, device: torch.device | str) -> torch.Tensor:
        """The maps as a torch tensor on ``device`` (copied once per device, never recomputed)."""
        import torch

        key = str(device)
        if key not in self._on_device:
            self._on_device[key] = torch.from_numpy(self.maps).to(device)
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


def _is_tensor(image: Any) -> bool:
    """True for a torch tensor (without importing torch: no tensor exists before torch is imported)."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(image, torch.Tensor)


def _image_size(image: Any, what: str) -> tuple[int, int]:
    """(width, height) of an H x W [x C] array or a [B x] C x H x W tensor."""
    if _is_tensor(image):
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
        device: torch device for the maps and the Kornia path (None: CPU, no torch).
        backend: "auto" (cv2 maps and remap on the CPU, Kornia on other devices and for tensors),
            "cv2" or "kornia".
        fixed_point: use OpenCV's fixed-point maps on the cv2 path (less memory, 1/32 px positions).
        cache: the on-disk maps cache for the maps that are slow to build (torch's, see
            :data:`stereopipe.rectify.cache.CACHED_BUILDERS`): True (default:
            :func:`stereopipe.rectify.cache.cache_dir`, unless ``STEREOPIPE_CACHE=off``), False
            (none), or a folder.

    Attributes:
        map_computations: how many times maps were computed (at most once per calibration and image
            size; maps loaded from the disk cache are not computed).
        map_loads: how many times maps were loaded from the disk cache.
    """

    def __init__(
        self,
        alpha: float = 0.0,
        interpolation: str = "linear",
        zero_disparity: bool = True,
        device: str | torch.device | None = None,
        backend: str = "auto",
        fixed_point: bool = False,
        cache: bool | str | Path = True,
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
        self._device = None if device is None or str(device) == "cpu" else self._check_device(device)
        self.backend = backend
        self.fixed_point = bool(fixed_point)
        self._cache_setting = cache
        self.map_computations = 0
        self.map_loads = 0
        self._cache: OrderedDict[str, RectificationMaps] = OrderedDict()
        self._rect_cache: OrderedDict[str, StereoRectification] = OrderedDict()

    @staticmethod
    def _check_device(device: str | torch.device, where: str = "rectify.device") -> torch.device:
        """``device`` as a torch device torch can compute on here, else a ConfigError naming ``where``
        (also the depth stage's check)."""
        import torch

        try:
            dev = torch.device(device)
            torch.empty(1, device=dev)
        except (RuntimeError, AssertionError) as exc:
            raise ConfigError(f"{where}: {device!r} is not usable here ({exc})") from exc
        if dev.type == "meta":
            raise ConfigError(f"{where}: {device!r} holds no data (use cpu or cuda)")
        return dev

    @property
    def device(self) -> torch.device:
        """The torch device of the Kornia path (imports torch; CPU when none was given)."""
        import torch

        return self._device if self._device is not None else torch.device("cpu")

    @property
    def builder(self) -> str:
        """Who builds the maps: "kornia" (torch, on the device) or "cv2" (OpenCV, on the CPU)."""
        return "kornia" if self.backend == "kornia" or (self.backend == "auto" and self._device is not None) else "cv2"

    def cache_dir(self) -> Path | None:
        """The on-disk maps cache folder in use, or None."""
        if self._cache_setting is False:
            return None
        if self._cache_setting is True:
            return cache.cache_dir()
        return Path(self._cache_setting)

    def __repr__(self) -> str:
        device = "cpu" if self._device is None else str(self._device)
        return (
            f"Rectifier(alpha={self.alpha}, interpolation={self.interpolation!r}, "
            f"zero_disparity={self.zero_disparity}, device={device!r}, backend={self.backend!r})"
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

    def _build_maps(self, calib: StereoCalibration, rect: StereoRectification) -> np.ndarray:
        """``2 x H x W x 2`` float32 maps of both cameras, by :attr:`builder`."""
        cams = ((calib.K1, calib.D1, rect.R1, rect.P1), (calib.K2, calib.D2, rect.R2, rect.P2))
        if self.builder == "cv2":
            return np.stack([undistort_rectify_map_cv2(*cam, rect.image_size) for cam in cams])
        import torch

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=torch.float64, device=self.device)[None]

        maps = torch.cat([undistort_rectify_map(*(t(a) for a in cam), rect.image_size) for cam in cams])
        return maps.to(torch.float32).cpu().numpy()

    def maps(self, calib: StereoCalibration) -> RectificationMaps:
        """The :class:`RectificationMaps` of ``calib``: from memory, else from the disk cache, else
        computed by :attr:`builder` (and stored in both)."""
        key = calibration_key(calib)
        entry = self._cache.get(key)
        if entry is not None:
            self._cache.move_to_end(key)
            return entry
        rect = self.rectification(calib)
        folder = self.cache_dir() if self.builder in cache.CACHED_BUILDERS else None
        disk_key = cache.maps_key(calib, self.alpha, self.zero_disparity, self.builder)
        maps = cache.load_maps(disk_key, rect.image_size, folder)
        source = "disk"
        if maps is None:
            maps = self._build_maps(calib, rect)
            self.map_computations += 1
            cache.save_maps(disk_key, maps, folder)
            source = "computed"
        else:
            self.map_loads += 1
        valid = map_valid_mask(maps, tuple(calib.image_size))
        entry = RectificationMaps(self._geometry(calib, rect), maps, valid, source)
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
    def _use_kornia(self, image: Any) -> bool:
        if self.backend != "auto":
            return self.backend == "kornia"
        return _is_tensor(image) or self._device is not None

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
            entry.cv_maps = (
                to_cv2_maps(entry.maps[0], self.fixed_point, self.interpolation),
                to_cv2_maps(entry.maps[1], self.fixed_point, self.interpolation),
            )
        out = [
            remap_cv2(np.ascontiguousarray(img), m, self.interpolation)
            for img, m in zip((left, right), entry.cv_maps, strict=True)
        ]
        return out[0], out[1], entry.geometry

    def _rectify_torch(self, left: Any, right: Any, calib: StereoCalibration) -> tuple[Any, Any]:
        import torch

        as_numpy = not _is_tensor(left)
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

    Warnings (:mod:`stereopipe.sanity`): blank or identical input images, a calibration without metric
    units, and a rig whose first camera is on the right (below), which is matched mirrored.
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
        cache: bool | str | Path = True,
        rectifier: Rectifier | None = None,
    ) -> None:
        if rectifier is None:
            rectifier = Rectifier(alpha, interpolation, zero_disparity, device, backend, fixed_point, cache)
        self.rectifier = rectifier

    def __repr__(self) -> str:
        return f"RectifyStage({self.rectifier!r})"

    def run(self, frame: StereoFrame) -> StereoFrame:
        calib = frame.calibration
        what = f"frame {frame.name!r}: " if frame.name else ""
        if frame.left is None or frame.right is None:
            raise InputError(f"{what}the rectify stage needs both a left and a right image")
        if calib is None:
            for w in sanity.pair_warnings(frame.left, frame.right):
                frame.warn(w)
            frame.rectified_left, frame.rectified_right = frame.left, frame.right
            frame.warn(f"{what}no calibration: images used as they are, no metric geometry")
            frame.info[self.name] = {"passthrough": True, "calibrated": False}
            frame.rectify_valid = None
            return frame
        for w in [*sanity.pair_warnings(frame.left, frame.right), *sanity.units_warnings(calib.source_units)]:
            if w not in frame.warnings:
                frame.warn(w)
        r = self.rectifier
        prepared_before = r.map_computations + r.map_loads
        try:
            left, right, geometry = self.rectifier.rectify(frame.left, frame.right, calib)
        except InputError as exc:
            raise InputError(f"{what}{exc}") from exc
        frame.rectified_left, frame.rectified_right, frame.geometry = left, right, geometry
        frame.rectify_valid = r.valid_masks(calib)
        reused = r.map_computations + r.map_loads == prepared_before
        frame.info[self.name] = {
            "passthrough": geometry.passthrough,
            "alpha": r.alpha,
            "interpolation": r.interpolation,
            "backend": "none" if geometry.passthrough else ("kornia" if r._use_kornia(frame.left) else "cv2"),
            "vertical": geometry.vertical,
            "first_camera": geometry.first_camera,
            "mirrored": geometry.mirrored,
            "focal_px": geometry.focal,
            "roi_left": list(geometry.roi1),
            "roi_right": list(geometry.roi2),
            "maps_reused": reused,
            # where the maps came from: none (pass-through), memory (this run), disk cache, computed
            "maps": "none" if geometry.passthrough else ("memory" if reused else r.maps(calib).source),
        }
        for w in sanity.orientation_warnings(geometry.first_camera):
            frame.warn(f"{what}{w}")
        return frame

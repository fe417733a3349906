"""The common return convention of every stereo dataset, and the base class the readers share.

A sample is a dict:

- ``left``, ``right``: ``3 x H x W`` ``torch.uint8`` RGB (the files' own pixels, lossless; grey images
  are replicated to 3 channels). Use :func:`to_float` for ``[0, 1]`` float32.
- ``disparity``: ``H x W`` float32 disparity of the left image in pixels (``x_right = x_left - d``),
  NaN where there is no ground truth (a scene without ground truth is all NaN).
- ``valid``: ``H x W`` bool, ``isfinite(disparity)``.
- ``masks``: dict of ``H x W`` bool evaluation regions, each a subset of ``valid``: ``"all"`` (every
  pixel with ground truth) always, ``"noc"`` (non-occluded) where the dataset gives it or it can be
  derived from right-view ground truth by a left-right check (``meta["noc_source"]`` says which).
- ``meta``: dict with ``name``, ``family``, ``left_path``, ``right_path``, ``disparity_path`` (or None),
  ``calibration`` (path of the calibration file or None), ``disparity_scale`` (the file encoding's
  divisor, e.g. 256 for KITTI, 1.0 for PFM), ``ndisp`` (a disparity search bound the dataset states,
  or None), ``noc_source`` and family-specific extras.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from cfpnet.data.disparity_io import read_disparity, read_raw
from cfpnet.errors import DatasetError

#: Left-right check tolerance (pixels) used to derive a non-occlusion mask from right-view ground truth.
LR_CHECK_TOLERANCE = 1.0


@dataclass
class SceneFiles:
    """The files of one stereo pair.

    Attributes:
        name: scene name (unique within its dataset).
        left, right: image paths.
        disparity: left-view ground-truth file, or None.
        disparity_right: right-view ground truth (for a left-right-check noc mask), or None.
        noc_disparity: a second ground-truth file covering non-occluded pixels only (KITTI ``disp_noc``).
        masks: mask files by region name, with the pixel values that mean "in the region".
        calibration: calibration file, or None.
        extra: family-specific metadata.
    """

    name: str
    left: Path
    right: Path
    disparity: Path | None = None
    disparity_right: Path | None = None
    noc_disparity: Path | None = None
    masks: dict[str, tuple[Path, tuple[int, ...]]] = field(default_factory=dict)
    calibration: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def read_rgb(path: Path) -> np.ndarray:
    """Read an image as ``H x W x 3`` uint8 RGB (grey replicated, alpha dropped, 16-bit scaled to 8), with
    the project's one safe decoder (:mod:`calib.image_file`)."""
    from calib.errors import FileReadError
    from calib.image_file import to_rgb8

    try:
        return to_rgb8(read_raw(path), path)
    except FileReadError as exc:
        raise DatasetError(str(exc)) from None


def read_mask(path: Path, values: Sequence[int]) -> np.ndarray:
    """``H x W`` bool: pixels of the mask image (channel 0) whose value is one of ``values``."""
    raw = read_raw(path)
    if raw.ndim == 3:
        raw = raw[..., 0]
    return np.isin(raw, np.asarray(values, dtype=raw.dtype))


def lr_consistent(
    disp_left: np.ndarray, disp_right: np.ndarray, tol: float = LR_CHECK_TOLERANCE
) -> np.ndarray:
    """``H x W`` bool: left pixels whose ground truth agrees with the right view's at ``x - d``.

    This is the non-occlusion test the Middlebury 2005/2006 README suggests (``|d1(x) - d5(x - d1)| <= 1``),
    with the right-view disparity sampled at the nearest pixel and tolerance ``tol`` pixels.
    """
    h, w = disp_left.shape
    xs = np.arange(w, dtype=np.float32)[None, :]
    with np.errstate(invalid="ignore"):
        xr = np.rint(xs - disp_left)
    inside = np.isfinite(xr) & (xr >= 0) & (xr <= w - 1)
    xr_i = np.where(inside, xr, 0).astype(np.int64)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    d_r = disp_right[rows, xr_i]
    with np.errstate(invalid="ignore"):
        return inside & np.isfinite(d_r) & (np.abs(disp_left - d_r) <= tol)


def to_float(image: torch.Tensor) -> torch.Tensor:
    """``uint8`` image tensor (any shape) -> float32 in ``[0, 1]``; float tensors are returned unchanged."""
    return image.float().div_(255.0) if image.dtype == torch.uint8 else image


class StereoDataset(Dataset):
    """Base class: a list of :class:`SceneFiles` and the code that loads one into a sample dict.

    Subclasses set ``family`` and fill ``self.scenes`` in ``__init__`` (raising :class:`DatasetError`
    with what was expected where when nothing matches), and may override :meth:`disparity_scale`
    and :meth:`read_gt`.

    Args:
        transform: optional callable applied to each sample dict (e.g. an augmentation).
    """

    family: str = "stereo"

    def __init__(self, root: str | os.PathLike, transform: Callable[[dict], dict] | None = None) -> None:
        self.root = Path(root)
        self.transform = transform
        self.scenes: list[SceneFiles] = []

    def __len__(self) -> int:
        return len(self.scenes)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.root)!r}, {len(self)} scenes)"

    def disparity_scale(self, scene: SceneFiles) -> float:
        """The divisor that turns the stored ground-truth values into pixels (1.0 for float files)."""
        return 1.0

    def ndisp(self, scene: SceneFiles) -> int | None:
        """A disparity search bound stated by the dataset (Middlebury's ``ndisp``), or None."""
        return scene.extra.get("ndisp")

    def read_gt(self, path: Path, scene: SceneFiles) -> np.ndarray:
        """Read one ground-truth file as ``H x W`` float32 pixels, NaN = unknown."""
        return read_disparity(path, scale=self.disparity_scale(scene))

    def load(self, index: int) -> dict[str, Any]:
        """Load scene ``index`` without the transform."""
        scene = self.scenes[index]
        left, right = read_rgb(scene.left), read_rgb(scene.right)
        if left.shape != right.shape:
            raise DatasetError(
                f"{scene.right}: right image is {right.shape[1]}x{right.shape[0]}, "
                f"left image {scene.left} is {left.shape[1]}x{left.shape[0]}"
            )
        h, w = left.shape[:2]
        noc_source = None
        if scene.disparity is not None:
            disp = self._checked(self.read_gt(scene.disparity, scene), scene.disparity, (h, w))
        else:
            disp = np.full((h, w), np.nan, dtype=np.float32)
        valid = np.isfinite(disp)
        masks = {"all": valid.copy()}
        for region, (path, values) in scene.masks.items():
            m = read_mask(path, values)
            if m.shape != (h, w):
                raise DatasetError(
                    f"{path}: mask is {m.shape[1]}x{m.shape[0]}, expected {w}x{h} like {scene.left}"
                )
            masks[region] = m & valid
            if region == "noc":
                noc_source = f"mask file {path.name}"
        if "noc" not in masks and scene.noc_disparity is not None:
            noc = self._checked(self.read_gt(scene.noc_disparity, scene), scene.noc_disparity, (h, w))
            masks["noc"] = np.isfinite(noc) & valid
            noc_source = f"ground truth file {scene.noc_disparity.name}"
        if "noc" not in masks and scene.disparity_right is not None:
            disp_r = self._checked(self.read_gt(scene.disparity_right, scene), scene.disparity_right, (h, w))
            masks["noc"] = lr_consistent(disp, disp_r) & valid
            noc_source = (
                f"left-right check against {scene.disparity_right.name} (tolerance {LR_CHECK_TOLERANCE} px)"
            )
        meta = {
            "name": scene.name,
            "family": self.family,
            "left_path": str(scene.left),
            "right_path": str(scene.right),
            "disparity_path": str(scene.disparity) if scene.disparity is not None else None,
            "calibration": str(scene.calibration) if scene.calibration is not None else None,
            "disparity_scale": self.disparity_scale(scene),
            "ndisp": self.ndisp(scene),
            "noc_source": noc_source,
            **{k: v for k, v in scene.extra.items() if k != "ndisp"},
        }
        return {
            "left": torch.from_numpy(np.ascontiguousarray(left.transpose(2, 0, 1))),
            "right": torch.from_numpy(np.ascontiguousarray(right.transpose(2, 0, 1))),
            "disparity": torch.from_numpy(disp),
            "valid": torch.from_numpy(valid),
            "masks": {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in masks.items()},
            "meta": meta,
        }

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} scenes")
        sample = self.load(index % len(self))
        return self.transform(sample) if self.transform is not None else sample

    @staticmethod
    def _checked(disp: np.ndarray, path: Path, shape: tuple[int, int]) -> np.ndarray:
        if disp.shape != shape:
            raise DatasetError(
                f"{path}: ground truth is {disp.shape[1]}x{disp.shape[0]}, images are {shape[1]}x{shape[0]}"
            )
        return disp.astype(np.float32, copy=False)


def stereo_collate(samples: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Batch samples of one size: stacks ``left``/``right`` (B x 3 x H x W), ``disparity``/``valid``
    (B x H x W) and the masks every sample has; ``meta`` becomes a list of dicts."""
    common = set.intersection(*(set(s["masks"]) for s in samples)) if samples else set()
    return {
        "left": torch.stack([s["left"] for s in samples]),
        "right": torch.stack([s["right"] for s in samples]),
        "disparity": torch.stack([s["disparity"] for s in samples]),
        "valid": torch.stack([s["valid"] for s in samples]),
        "masks": {k: torch.stack([s["masks"][k] for s in samples]) for k in sorted(common)},
        "meta": [s["meta"] for s in samples],
    }


def scene_folders(root: Path, is_scene: Callable[[Path], bool], layout: str, expected: str) -> list[Path]:
    """``[root]`` if ``root`` is a scene folder, else its sorted sub-folders that are; raises if none."""
    if not root.is_dir():
        raise DatasetError(f"{root}: no such folder (expected a {layout} scene or a folder of scenes)")
    if is_scene(root):
        return [root]
    found = sorted(p for p in root.iterdir() if p.is_dir() and is_scene(p))
    if not found:
        raise DatasetError(
            f"{root}: no {layout} scene found: expected {expected} in {root} or in its sub-folders"
        )
    return found

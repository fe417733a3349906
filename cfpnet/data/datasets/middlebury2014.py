"""Middlebury 2014 / MiddEval3 scenes: ``im0.png``, ``im1.png``, ``disp0GT.pfm``, ``calib.txt``, mask.

The non-occlusion mask is ``mask0nocc.png``.

``disp0GT.pfm`` is float32 with +inf = unknown (read with a plain PFM reader; the header's scale
magnitude is ignored). ``mask0nocc.png``: 255 = non-occluded, 128 = occluded, 0 = no ground truth.
``disp1GT.pfm`` (right view) is used only when the mask is missing. ``calib.txt`` gives ``ndisp``
(a conservative search bound) and the rig (``cam0``, ``cam1``, ``doffs``, ``baseline`` in mm).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cfpnet.data.datasets.base import SceneFiles, StereoDataset, scene_folders
from cfpnet.errors import DatasetError

IMAGES = ("im0.png", "im1.png")
GT_NAMES = ("disp0GT.pfm", "disp0.pfm")


def read_middlebury_calib(path: Path) -> dict[str, float | np.ndarray]:
    """The fields of a Middlebury/ETH3D ``calib.txt``: matrices as 3x3 float arrays, the rest as floats.

    Parsed by :func:`calib.formats.middlebury.parse_values`, the reader ``load_calibration`` uses (imported
    here, not at module level: ``import cfpnet`` loads no ``calib``).
    """
    from calib.errors import CalibrationError
    from calib.formats.middlebury import parse_values

    try:
        text = path.read_text()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read calibration ({exc.strerror})") from exc
    try:
        return parse_values(text, str(path))
    except CalibrationError as exc:
        raise DatasetError(str(exc)) from exc


def _gt_file(folder: Path, gt_folder: Path | None) -> Path | None:
    for base in (folder, gt_folder):
        if base is None:
            continue
        for name in GT_NAMES:
            if (base / name).is_file():
                return base / name
    return None


class _TwoViewPFM(StereoDataset):
    """Shared reader of the im0/im1 + disp0GT.pfm + calib.txt layout (MiddEval3 and ETH3D)."""

    layout = "im0/im1"

    def __init__(self, root: str | os.PathLike, transform: Callable[[dict], dict] | None = None) -> None:
        super().__init__(root, transform)
        # ETH3D's download keeps the ground truth in a sibling tree: two_view_training_gt/<scene>/
        gts = " or ".join(GT_NAMES)
        expected = f"{' + '.join(IMAGES)} + {gts} (ground truth may also be in '<root>_gt/<scene>/')"
        folders = scene_folders(self.root, lambda p: self.is_scene(p), self.layout, expected)
        for folder in folders:
            gt_folder = folder.parent.parent / (folder.parent.name + "_gt") / folder.name
            gt = _gt_file(folder, gt_folder if gt_folder.is_dir() else None)
            gt_dir = gt.parent if gt is not None else folder
            masks = {}
            if (gt_dir / "mask0nocc.png").is_file():
                masks["noc"] = (gt_dir / "mask0nocc.png", (255,))
            calib = folder / "calib.txt"
            extra: dict = {}
            if calib.is_file():
                fields = read_middlebury_calib(calib)
                extra = {k: float(v) for k, v in fields.items() if not isinstance(v, np.ndarray)}
                if "ndisp" in extra:
                    extra["ndisp"] = int(extra["ndisp"])
            right_gt = gt_dir / "disp1GT.pfm"
            self.scenes.append(
                SceneFiles(
                    name=folder.name,
                    left=folder / IMAGES[0],
                    right=folder / IMAGES[1],
                    disparity=gt,
                    disparity_right=right_gt if right_gt.is_file() else None,
                    masks=masks,
                    calibration=calib if calib.is_file() else None,
                    extra=extra,
                )
            )

    @staticmethod
    def is_scene(folder: Path) -> bool:
        return all((folder / n).is_file() for n in IMAGES)


class Middlebury2014(_TwoViewPFM):
    """MiddEval3 / Middlebury 2014 scenes (resolution F, H or Q; disparities in that resolution's pixels)."""

    family = "middlebury2014"
    layout = "Middlebury 2014 (MiddEval3)"


def is_middlebury2014_calib(path: Path) -> bool:
    """MiddEval3 calib.txt files carry ``vmin``/``vmax``/``isint``; ETH3D's do not."""
    try:
        fields = read_middlebury_calib(path)
    except DatasetError:
        return False
    return any(k in fields for k in ("vmin", "vmax", "isint", "dyavg"))

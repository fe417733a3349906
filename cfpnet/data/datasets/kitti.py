"""KITTI Stereo 2012 and 2015 in the devkit layout.

- 2012: ``training/image_0`` (left, grey), ``image_1`` (right), ``disp_occ`` (all pixels with ground
  truth), ``disp_noc`` (non-occluded only), ``calib/NNNNNN.txt``.
- 2015: ``training/image_2`` (left, colour), ``image_3``, ``disp_occ_0``, ``disp_noc_0``,
  ``calib_cam_to_cam/NNNNNN.txt``.

Only ``NNNNNN_10.png`` frames have ground truth. Disparity = uint16 value / 256, 0 = unknown. The
ground truth returned is ``disp_occ`` when present (else ``disp_noc``); ``masks["noc"]`` comes from
``disp_noc``. ``root`` may be the dataset folder (holding ``training/``) or the split folder itself.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from cfpnet.data.datasets.base import SceneFiles, StereoDataset
from cfpnet.errors import DatasetError


class _Kitti(StereoDataset):
    left_dir = ""
    right_dir = ""
    occ_dir = ""
    noc_dir = ""
    calib_dir = ""
    calib_suffix = ".txt"

    def __init__(
        self,
        root: str | os.PathLike,
        split: str = "training",
        transform: Callable[[dict], dict] | None = None,
    ) -> None:
        super().__init__(root, transform)
        base = self.split_folder(self.root, split)
        if base is None:
            raise DatasetError(
                f"{self.root}: not a {self.family} folder: expected {self.left_dir}/ and {self.right_dir}/ "
                f"(with NNNNNN_10.png frames) in {self.root} or in {self.root / split}"
            )
        self.split = base.name
        for left in sorted((base / self.left_dir).glob("*_10.png")):
            right = base / self.right_dir / left.name
            if not right.is_file():
                raise DatasetError(f"{right}: missing right image for {left}")
            occ, noc = base / self.occ_dir / left.name, base / self.noc_dir / left.name
            frame = left.stem[:-3]
            calib = base / self.calib_dir / f"{frame}{self.calib_suffix}"
            self.scenes.append(
                SceneFiles(
                    name=left.stem,
                    left=left,
                    right=right,
                    disparity=occ if occ.is_file() else (noc if noc.is_file() else None),
                    noc_disparity=noc if noc.is_file() else None,
                    calibration=calib if calib.is_file() else None,
                    extra={"gt_region": "all" if occ.is_file() else ("noc" if noc.is_file() else None)},
                )
            )
        if not self.scenes:
            raise DatasetError(f"{base / self.left_dir}: no NNNNNN_10.png frames")

    @classmethod
    def split_folder(cls, root: Path, split: str = "training") -> Path | None:
        """The folder holding ``left_dir`` and ``right_dir``: ``root`` or ``root/split``; None if neither."""
        for base in (root, root / split):
            if (base / cls.left_dir).is_dir() and (base / cls.right_dir).is_dir():
                return base
        return None

    def disparity_scale(self, scene: SceneFiles) -> float:
        return 256.0


class Kitti2012(_Kitti):
    """KITTI Stereo 2012 (grey pairs image_0/image_1; disp_occ / disp_noc)."""

    family = "kitti2012"
    left_dir, right_dir, occ_dir, noc_dir, calib_dir = "image_0", "image_1", "disp_occ", "disp_noc", "calib"


class Kitti2015(_Kitti):
    """KITTI Stereo 2015 (colour pairs image_2/image_3; disp_occ_0 / disp_noc_0)."""

    family = "kitti2015"
    left_dir, right_dir, occ_dir, noc_dir = "image_2", "image_3", "disp_occ_0", "disp_noc_0"
    calib_dir = "calib_cam_to_cam"

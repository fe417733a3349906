"""A stereo scene seen from the other camera: the mirrored pair, a second exact training sample.

A dataset that gives the right view's ground truth too (``SceneFiles.disparity_right``: Middlebury
2005/2006's ``disp5``, and Middlebury 2001/2014 where their right-view file is present) holds a second
pair per scene. Flipping both views left-right and swapping them turns
the right view into a left one: with width ``W``, the new left pixel ``x' = W - 1 - x_r`` of a right
pixel ``x_r`` (which matches the left view at ``x_r + d_r``) matches the new right view at ``x' - d_r``,
so the flipped right-view ground truth is the new pair's disparity, in the usual convention. Its
occlusions lie on the other side of each object and its left strip is the original right strip: a
sample that adds what the left view alone does not show.
"""

from __future__ import annotations

from collections.abc import Iterable
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch

from cfpnet.data.datasets.base import StereoDataset, lr_consistent
from cfpnet.errors import DatasetError


def mirrored_pair(left: torch.Tensor, right: torch.Tensor, disp_left: np.ndarray,
                  disp_right: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, np.ndarray, np.ndarray]:
    """``(new_left, new_right, new_disparity, new_noc)`` of a pair seen from the other camera.

    Args:
        left, right: 3 x H x W image tensors of the original pair.
        disp_left: H x W float32 left ground truth (px, NaN unknown; left pixel x matches right x - d).
        disp_right: H x W float32 right ground truth (right pixel x matches left x + d).

    Returns:
        The flipped right view and flipped left view (3 x H x W), the flipped right ground truth (the
        new left's disparity, H x W float32) and its non-occluded mask (H x W bool, a left-right check
        against the flipped left ground truth).
    """
    new_left = torch.flip(right, dims=[-1]).contiguous()
    new_right = torch.flip(left, dims=[-1]).contiguous()
    disp = np.ascontiguousarray(disp_right[:, ::-1], dtype=np.float32)
    other = np.ascontiguousarray(disp_left[:, ::-1], dtype=np.float32)
    return new_left, new_right, disp, lr_consistent(disp, other) & np.isfinite(disp)


class MirroredScenes:
    """The scenes of ``dataset`` that have right-view ground truth, each as its mirrored pair
    (:func:`mirrored_pair`). Same family; scene names ``<name>~mirrored``; masks ``all`` and ``noc``.

    Args:
        dataset: a :class:`~cfpnet.data.datasets.base.StereoDataset`.
    """

    def __init__(self, dataset: StereoDataset) -> None:
        self.dataset = dataset
        self.family = dataset.family
        self.index = [i for i, sc in enumerate(dataset.scenes) if sc.disparity_right is not None]
        self.scenes = [SimpleNamespace(name=f"{dataset.scenes[i].name}~mirrored") for i in self.index]

    def __len__(self) -> int:
        return len(self.index)

    def __repr__(self) -> str:
        return f"MirroredScenes({self.dataset!r}, {len(self)} scenes)"

    def __getitem__(self, k: int) -> dict[str, Any]:
        if not -len(self) <= k < len(self):
            raise IndexError(f"index {k} out of range for {len(self)} mirrored scenes")
        i = self.index[k % len(self)]
        scene = self.dataset.scenes[i]
        sample = self.dataset.load(i)
        disp_r = self.dataset.read_gt(scene.disparity_right, scene)
        if disp_r.shape != tuple(sample["disparity"].shape):
            raise DatasetError(f"{scene.disparity_right}: right-view ground truth is {disp_r.shape[1]}x"
                               f"{disp_r.shape[0]}, the left one {sample['disparity'].shape[1]}x"
                               f"{sample['disparity'].shape[0]}")
        left, right, disp, noc = mirrored_pair(sample["left"], sample["right"], sample["disparity"].numpy(), disp_r)
        valid = np.isfinite(disp)
        meta = {**sample["meta"], "name": self.scenes[k % len(self)].name, "mirrored": True,
                "left_path": sample["meta"]["right_path"], "right_path": sample["meta"]["left_path"],
                "disparity_path": str(scene.disparity_right),
                "noc_source": "left-right check against the flipped left ground truth"}
        return {"left": left, "right": right, "disparity": torch.from_numpy(disp), "valid": torch.from_numpy(valid),
                "masks": {"all": torch.from_numpy(valid.copy()), "noc": torch.from_numpy(noc)}, "meta": meta}


def mirrored_datasets(datasets: Iterable[Any]) -> list[MirroredScenes]:
    """The :class:`MirroredScenes` of each dataset in ``datasets`` (the parts of a ``ConcatDataset``
    counted one by one) that has scenes with right-view ground truth; the others are left out."""
    parts: list[Any] = []
    for d in datasets:
        parts += list(d.datasets) if isinstance(d, torch.utils.data.ConcatDataset) else [d]
    mirrored = (MirroredScenes(p) for p in parts if isinstance(p, StereoDataset))
    return [m for m in mirrored if len(m)]

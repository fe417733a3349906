"""The network's input convention: RGB in [0, 1], normalised per channel with ImageNet's mean and std."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

IMAGENET_MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD: tuple[float, float, float] = (0.229, 0.224, 0.225)
#: what checkpoints store in ``metadata["normalisation"]``
IMAGENET_NORMALISATION: dict[str, Any] = {
    "space": "RGB, values scaled to [0, 1], then (x - mean) / std per channel",
    "mean": list(IMAGENET_MEAN),
    "std": list(IMAGENET_STD),
}


def normalise(images: torch.Tensor, mean: Sequence[float] = IMAGENET_MEAN,
              std: Sequence[float] = IMAGENET_STD) -> torch.Tensor:
    """B x 3 x H x W RGB in [0, 1] -> ``(x - mean) / std`` per channel (same shape, dtype, device)."""
    m = torch.tensor(tuple(mean), device=images.device, dtype=images.dtype).view(-1, 1, 1)
    s = torch.tensor(tuple(std), device=images.device, dtype=images.dtype).view(-1, 1, 1)
    return (images - m) / s

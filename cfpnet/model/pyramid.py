"""Cross-form spatial pyramid (CFSPP) and its single-branch ablations (SPP, ASPP).

Runs on the 128-channel 1/4-resolution map ("inPooling"). Per level i: a dilated branch ``dilate{i}``
(convbn 3x3 128->32 dilation d1, ReLU, convbn 3x3 32->32 dilation d2, ReLU) and a pooling branch
``branch{i}`` (avg-pool k x k stride k, convbn 1x1 128->32, ReLU, bilinear upsample back). With both
branches ("cfsp") the two are concatenated [dilated, pooled] and fused by **one** module shared by all
levels, ``concat_dilate_pool`` (convbn 3x3 64->32, ReLU, 1x1 conv 32->32 without bias). The head
``lastconv`` takes [layer1_final, stage-2 sum, inPooling, level1..levelN] (352 channels in the paper)
to convbn 3x3 352->128, ReLU, 1x1 conv 128->32 (no BN, no ReLU).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from cfpnet.config import CFPNetConfig
from cfpnet.model.blocks import convbn


class ClampedAvgPool2d(nn.Module):
    """Average pool with kernel = stride = ``k``, the kernel clamped to the map size per axis.

    On maps at least ``k`` high and wide this is exactly ``nn.AvgPool2d(k, k)`` (the authors' layer,
    which drops the remainder rows/columns); on a smaller map it pools the whole extent of that axis
    (one output cell), where the authors' layer would raise. Shapes: B x C x H x W -> B x C x H' x W'.
    """

    def __init__(self, kernel: int) -> None:
        super().__init__()
        self.kernel = int(kernel)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        kh = min(self.kernel, int(x.shape[-2]))
        kw = min(self.kernel, int(x.shape[-1]))
        return F.avg_pool2d(x, (kh, kw), stride=(kh, kw))

    def extra_repr(self) -> str:
        return f"kernel={self.kernel} (clamped to the map size)"


def upsample_bilinear(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear resize with ``align_corners=False`` (torch's default since 0.4, as the authors ran)."""
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


class CrossFormPyramid(nn.Module):
    """The pyramid modules, registered flat (``dilate1``, ``branch1``, ``concat_dilate_pool``,
    ``lastconv``) so that :class:`~cfpnet.model.features.FeatureExtraction`, which inherits them,
    keeps the authors' flat ``feature_extraction.*`` key layout."""

    def _build_pyramid(self, cfg: CFPNetConfig, c_final: int, c_stage2: int, c_in: int) -> None:
        cb = cfg.channels(32)
        self.pyramid_kind = cfg.pyramid
        self.levels = len(cfg.pool_sizes)
        for i, ((d1, d2), k) in enumerate(zip(cfg.dilations, cfg.pool_sizes, strict=True), start=1):
            if cfg.pyramid in ("cfsp", "aspp"):
                self.add_module(f"dilate{i}", nn.Sequential(
                    convbn(c_in, cb, 3, 1, d1), nn.ReLU(inplace=True),
                    convbn(cb, cb, 3, 1, d2), nn.ReLU(inplace=True)))
            if cfg.pyramid in ("cfsp", "spp"):
                self.add_module(f"branch{i}", nn.Sequential(
                    ClampedAvgPool2d(k), convbn(c_in, cb, 1, 1), nn.ReLU(inplace=True)))
        if cfg.pyramid == "cfsp":
            self.concat_dilate_pool = nn.Sequential(
                convbn(2 * cb, cb, 3), nn.ReLU(inplace=True), nn.Conv2d(cb, cb, 1, bias=False))
        c_cat = c_final + c_stage2 + c_in + self.levels * cb
        c_mid, c_out = cfg.channels(128), cfg.channels(32)
        self.lastconv = nn.Sequential(convbn(c_cat, c_mid, 3), nn.ReLU(inplace=True),
                                      nn.Conv2d(c_mid, c_out, 1, bias=False))

    def pyramid_levels(self, x: torch.Tensor) -> list[torch.Tensor]:
        """B x C x H x W (inPooling) -> one B x 32 x H x W map per level."""
        size = (int(x.shape[-2]), int(x.shape[-1]))
        out = []
        for i in range(1, self.levels + 1):
            parts = []
            if self.pyramid_kind in ("cfsp", "aspp"):
                parts.append(getattr(self, f"dilate{i}")(x))
            if self.pyramid_kind in ("cfsp", "spp"):
                parts.append(upsample_bilinear(getattr(self, f"branch{i}")(x), size))
            if self.pyramid_kind == "cfsp":
                out.append(self.concat_dilate_pool(torch.cat(parts, dim=1)))
            else:
                out.append(parts[0])
        return out

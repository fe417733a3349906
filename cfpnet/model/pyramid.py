"""Cross-form spatial pyramid (CFSPP) and its single-branch ablations (SPP, ASPP).

Runs on the 128-channel 1/4-resolution map ("inPooling"). :class:`CrossFormPyramid` holds one
:class:`PyramidLevel` per entry of ``cfg.pool_sizes`` (``levels``, an ``nn.ModuleList``) and, with both
branches, the level fusion ``fuse`` that all levels share:

    level i:  dilated = convbn 3x3 128->32 (dilation d1), ReLU, convbn 3x3 32->32 (dilation d2), ReLU
              pooled  = avg-pool k x k stride k, convbn 1x1 128->32, ReLU, bilinear upsample back
    "cfsp":   fuse([dilated, pooled]) with fuse = convbn 3x3 64->32, ReLU, 1x1 conv 32->32 (no bias)
    "aspp":   dilated only;  "spp": pooled only (no fusion: nothing to fuse)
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


class PyramidLevel(nn.Module):
    """One pyramid level: a dilated branch and/or a pooling branch (``None`` where the variant has none).

    ``dilated``: ``Sequential(convbn, ReLU, convbn, ReLU)``; ``pooled``: ``Sequential(pool, convbn, ReLU)``.
    """

    def __init__(self, c_in: int, c_out: int, dilations: tuple[int, int] | None, pool: int | None) -> None:
        super().__init__()
        self.dilated: nn.Sequential | None = None
        self.pooled: nn.Sequential | None = None
        if dilations is not None:
            d1, d2 = dilations
            self.dilated = nn.Sequential(convbn(c_in, c_out, 3, 1, d1), nn.ReLU(inplace=True),
                                         convbn(c_out, c_out, 3, 1, d2), nn.ReLU(inplace=True))
        if pool is not None:
            self.pooled = nn.Sequential(ClampedAvgPool2d(pool), convbn(c_in, c_out, 1, 1), nn.ReLU(inplace=True))

    def branches(self, x: torch.Tensor) -> list[torch.Tensor]:
        """B x C_in x H x W -> the branch outputs [dilated, pooled] (those present), each B x C_out x H x W."""
        out = []
        if self.dilated is not None:
            out.append(self.dilated(x))
        if self.pooled is not None:
            out.append(upsample_bilinear(self.pooled(x), (int(x.shape[-2]), int(x.shape[-1]))))
        return out


class CrossFormPyramid(nn.Module):
    """The pyramid: ``levels`` (one :class:`PyramidLevel` per pool size) and, for "cfsp", the shared
    level fusion ``fuse``. ``forward``: B x C_in x H x W -> one B x C_out x H x W map per level."""

    def __init__(self, cfg: CFPNetConfig, c_in: int) -> None:
        super().__init__()
        cb = cfg.channels(32)
        dilated = cfg.pyramid in ("cfsp", "aspp")
        pooled = cfg.pyramid in ("cfsp", "spp")
        self.levels = nn.ModuleList(
            PyramidLevel(c_in, cb, d if dilated else None, k if pooled else None)
            for d, k in zip(cfg.dilations, cfg.pool_sizes, strict=True))
        self.fuse: nn.Sequential | None = None
        if dilated and pooled:
            self.fuse = nn.Sequential(convbn(2 * cb, cb, 3), nn.ReLU(inplace=True), nn.Conv2d(cb, cb, 1, bias=False))
        self.out_channels = len(self.levels) * cb

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        out = []
        for level in self.levels:
            parts = level.branches(x)
            out.append(parts[0] if self.fuse is None else self.fuse(torch.cat(parts, dim=1)))
        return out

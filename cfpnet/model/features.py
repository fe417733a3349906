"""Feature extraction: image -> 32-channel feature at 1/4. Three named parts:

``backbone`` (:class:`LocalFeatureExtraction`, the LFE as the authors' code builds it)

    x0 = stem(img)                                  3->32, full resolution
    s1 = stage1(x0)   = blocks(x0) + shortcut(x0)   3 BasicBlocks (first stride 2), 1/2
    s2 = stage2(s1)                                 8 BasicBlocks 32->64, 1/4
    s3 = stage3(s2)                                 3 BasicBlocks 64->128, 1/8
    f1 = skip(s1)                                   convbn-ReLU 32->32 stride 2, 1/4

``pyramid`` (:class:`~cfpnet.model.pyramid.CrossFormPyramid`) on p = bilinear(s3, size(s2)) ("inPooling",
128 channels at 1/4), and ``head``: [f1, s2, p, level_1..level_N] (352 channels in the paper) ->
convbn 3x3 352->128, ReLU, 1x1 conv 128->32 (no BN, no ReLU).
"""

from __future__ import annotations

import torch
from torch import nn

from cfpnet.config import CFPNetConfig
from cfpnet.model.blocks import convbn, convbn_relu, make_stage
from cfpnet.model.pyramid import CrossFormPyramid, upsample_bilinear


class ResidualStage(nn.Module):
    """``blocks`` (BasicBlocks, the first with stride 2) plus a strided convbn-ReLU ``shortcut``.

    B x cin x H x W -> B x cout x H/2 x W/2.
    """

    def __init__(self, cin: int, cout: int, n_blocks: int) -> None:
        super().__init__()
        self.blocks = make_stage(cin, cout, n_blocks, 2)
        self.shortcut = convbn_relu(cin, cout, 3, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.blocks(x) + self.shortcut(x)


class LocalFeatureExtraction(nn.Module):
    """The LFE backbone. B x 3 x H x W -> (f1 B x c1 x H/4 x W/4, s2 B x c2 x H/4 x W/4, s3 B x c3 x H/8 x W/8)."""

    def __init__(self, cfg: CFPNetConfig) -> None:
        super().__init__()
        c1, c2, c3 = cfg.channels(32), cfg.channels(64), cfg.channels(128)
        n1, n2, n3 = cfg.blocks
        self.stem = convbn_relu(3, c1, 3, 1)
        self.stage1 = ResidualStage(c1, c1, n1)
        self.stage2 = ResidualStage(c1, c2, n2)
        self.stage3 = ResidualStage(c2, c3, n3)
        self.skip = convbn_relu(c1, c1, 3, 2)
        self.channels = (c1, c2, c3)

    def forward(self, img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        s1 = self.stage1(self.stem(img))
        s2 = self.stage2(s1)
        return self.skip(s1), s2, self.stage3(s2)


class FeatureExtraction(nn.Module):
    """Shared (siamese) feature extractor: ``backbone``, ``pyramid``, ``head``.

    B x 3 x H x W (H, W multiples of 32) -> B x 32w x H/4 x W/4.
    """

    def __init__(self, cfg: CFPNetConfig) -> None:
        super().__init__()
        self.backbone = LocalFeatureExtraction(cfg)
        c1, c2, c3 = self.backbone.channels
        self.pyramid = CrossFormPyramid(cfg, c_in=c3)
        c_cat = c1 + c2 + c3 + self.pyramid.out_channels
        c_mid, self.out_channels = cfg.channels(128), cfg.channels(32)
        self.head = nn.Sequential(convbn(c_cat, c_mid, 3), nn.ReLU(inplace=True),
                                  nn.Conv2d(c_mid, self.out_channels, 1, bias=False))

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        f1, s2, s3 = self.backbone(img)
        pooled_in = upsample_bilinear(s3, (int(s2.shape[-2]), int(s2.shape[-1])))
        levels = self.pyramid(pooled_in)
        return self.head(torch.cat([f1, s2, pooled_in, *levels], dim=1))

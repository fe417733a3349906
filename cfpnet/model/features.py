"""Local feature extraction (LFE) + cross-form pyramid: image -> 32-channel feature at 1/4.

LFE as the authors' code builds it:

    x0 = layer0(img)                               3->32, full resolution
    s1 = layer1(x0) + layer1_after(x0)             3 BasicBlocks (first stride 2), 1/2
    s2 = layer2(s1) + layer2_after(s1)             8 BasicBlocks 32->64, 1/4
    s3 = layer3(s2) + layer3_after(s2)             3 BasicBlocks 64->128, 1/8
    f1 = layer1_final(s1)                          32->32 stride 2, 1/4
    p  = bilinear(s3, size(s2))                    "inPooling", 128 channels at 1/4
    out = lastconv([f1, s2, p, level_1..level_4])  352 -> 128 -> 32 channels at 1/4
"""

from __future__ import annotations

import torch

from cfpnet.config import CFPNetConfig
from cfpnet.model.blocks import convbn_relu, make_stage
from cfpnet.model.pyramid import CrossFormPyramid, upsample_bilinear


class FeatureExtraction(CrossFormPyramid):
    """Shared (siamese) feature extractor. B x 3 x H x W (H, W multiples of 32) -> B x 32w x H/4 x W/4."""

    def __init__(self, cfg: CFPNetConfig) -> None:
        super().__init__()
        c1, c2, c3 = cfg.channels(32), cfg.channels(64), cfg.channels(128)
        n1, n2, n3 = cfg.blocks
        self.layer0 = convbn_relu(3, c1, 3, 1)
        self.layer1 = make_stage(c1, c1, n1, 2)
        self.layer1_after = convbn_relu(c1, c1, 3, 2)
        self.layer2 = make_stage(c1, c2, n2, 2)
        self.layer2_after = convbn_relu(c1, c2, 3, 2)
        self.layer3 = make_stage(c2, c3, n3, 2)
        self.layer3_after = convbn_relu(c2, c3, 3, 2)
        self.layer1_final = convbn_relu(c1, c1, 3, 2)
        self._build_pyramid(cfg, c_final=c1, c_stage2=c2, c_in=c3)
        self.out_channels = cfg.channels(32)

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        x0 = self.layer0(img)
        s1 = self.layer1(x0) + self.layer1_after(x0)
        s2 = self.layer2(s1) + self.layer2_after(s1)
        s3 = self.layer3(s2) + self.layer3_after(s2)
        f1 = self.layer1_final(s1)
        pooled_in = upsample_bilinear(s3, (int(s2.shape[-2]), int(s2.shape[-1])))
        levels = self.pyramid_levels(pooled_in)
        return self.lastconv(torch.cat([f1, s2, pooled_in, *levels], dim=1))

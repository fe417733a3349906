"""Multi-scale 3D matching and fusion module.

Encoder on the 64-channel volume at (D/4, H/4, W/4):

    cost0 = dres0(vol)                 64->32
    cost1 = dres1(cost0) + cost0       32, 1/4
    cost2 = dres2(cost1)               32, 1/8   (stride 2)
    cost3 = dres3(cost2)               64, 1/16
    cost4 = dres4(cost3)               64, 1/32

Path A (kernel 3) / path B (kernel 5), transposed convs shared across scales, no ReLU after them:

    a = classif1([conv1_1(cost1), deconv5_1(cost2), deconv5_1(deconv4_1(cost3)),
                  deconv5_1(deconv4_1(deconv3_1(cost4)))])            128 -> 64 -> 32 (last conv biased)
    b = classif2([conv2_1(cost1), deconv5_2(cost2), ...])             same with kernel-5 deconvs
    fused = dres5([a, b])                                             64 -> 32
    cost = deconv2(deconv1(fused))                                    32 -> 32 -> 1 at (D, H, W)

The modules are registered flat on :class:`MatchingAggregation` (which :class:`CFPNet` inherits), so
their state-dict keys have no prefix: ``dres0.0.0.weight``, ``deconv5_1.0.weight``, ``classif1.2.bias``...
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from cfpnet.config import CFPNetConfig
from cfpnet.model.blocks import convbn_3d, deconvbn_3d


def _relu() -> nn.ReLU:
    return nn.ReLU(inplace=True)


class MatchingAggregation(nn.Module):
    """Holds and runs the 3D part. :meth:`aggregate` maps B x 2C x D/4 x H/4 x W/4 to the cost
    B x Dv x H x W (float, ``Dv = cfg.volume_disparities``) with the plain modules (training and the
    reference path); the fast inference path is in :mod:`cfpnet.model.fast`."""

    def _build_aggregation(self, cfg: CFPNetConfig, c_volume: int) -> None:
        c32, c64 = cfg.channels(32), cfg.channels(64)
        self.upsampling = cfg.upsampling
        self.dres0 = nn.Sequential(convbn_3d(c_volume, c32), _relu())
        self.dres1 = nn.Sequential(convbn_3d(c32, c32), _relu(), convbn_3d(c32, c32))
        self.dres2 = nn.Sequential(convbn_3d(c32, c32, 3, 2), _relu(), convbn_3d(c32, c32))
        self.dres3 = nn.Sequential(convbn_3d(c32, c64, 3, 2), _relu(), convbn_3d(c64, c64))
        self.dres4 = nn.Sequential(convbn_3d(c64, c64, 3, 2), _relu(), convbn_3d(c64, c64))
        self.conv1_1 = nn.Sequential(convbn_3d(c32, c32), _relu())
        self.conv2_1 = nn.Sequential(convbn_3d(c32, c32), _relu())
        self.deconv3_1 = deconvbn_3d(c64, c64, 3)
        self.deconv4_1 = deconvbn_3d(c64, c32, 3)
        self.deconv5_1 = deconvbn_3d(c32, c32, 3)
        self.deconv3_2 = deconvbn_3d(c64, c64, 5)
        self.deconv4_2 = deconvbn_3d(c64, c32, 5)
        self.deconv5_2 = deconvbn_3d(c32, c32, 5)
        if cfg.keep_unused:  # built but never used by the authors' code; only for strict loading
            self.deconv6_1 = deconvbn_3d(c32, c32, 3)
            self.deconv6_2 = deconvbn_3d(c32, c32, 5)
        self.classif1 = self._classif(cfg)
        self.classif2 = self._classif(cfg)
        self.dres5 = nn.Sequential(convbn_3d(2 * c32, c32), _relu())
        if cfg.upsampling == "deconv":
            self.deconv1 = deconvbn_3d(c32, c32, 3)
            self.deconv2 = deconvbn_3d(c32, 1, 3)
        else:
            self.classify = nn.Conv3d(c32, 1, 1, bias=False)

    @staticmethod
    def _classif(cfg: CFPNetConfig) -> nn.Sequential:
        c32, c64 = cfg.channels(32), cfg.channels(64)
        return nn.Sequential(convbn_3d(4 * c32, c64), _relu(), nn.Conv3d(c64, c32, 3, 1, 1, bias=True))

    def encode(self, vol: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Volume -> (cost1, cost2, cost3, cost4) at 1/4, 1/8, 1/16, 1/32."""
        cost0 = self.dres0(vol)
        cost1 = self.dres1(cost0) + cost0
        cost2 = self.dres2(cost1)
        cost3 = self.dres3(cost2)
        cost4 = self.dres4(cost3)
        return cost1, cost2, cost3, cost4

    def path(self, costs: tuple[torch.Tensor, ...], which: int) -> torch.Tensor:
        """One multi-scale path (1: kernel 3, 2: kernel 5) -> B x 32 x D/4 x H/4 x W/4."""
        cost1, cost2, cost3, cost4 = costs
        conv = getattr(self, f"conv{which}_1")
        d3, d4, d5 = (getattr(self, f"deconv{k}_{which}") for k in (3, 4, 5))
        s1 = conv(cost1)
        s2 = d5(cost2)
        s3 = d5(d4(cost3))
        s4 = d5(d4(d3(cost4)))
        return getattr(self, f"classif{which}")(torch.cat([s1, s2, s3, s4], dim=1))

    def fuse(self, vol: torch.Tensor) -> torch.Tensor:
        """Volume -> fused 32-channel cost at 1/4 (dres5 output)."""
        costs = self.encode(vol)
        return self.dres5(torch.cat([self.path(costs, 1), self.path(costs, 2)], dim=1))

    def upsample(self, fused: torch.Tensor, size: tuple[int, int, int]) -> torch.Tensor:
        """Fused cost -> B x D x H x W float32 logits (``size`` = (D, H, W)), as the authors compute it:
        deconv1, deconv2, then a trilinear resize to ``size`` (identity at valid sizes)."""
        if self.upsampling == "deconv":
            cost = self.deconv2(self.deconv1(fused))
        else:
            cost = self.classify(fused)
        cost = cost.float()
        if tuple(cost.shape[-3:]) != tuple(size) or self.upsampling != "deconv":
            cost = F.interpolate(cost, size=size, mode="trilinear", align_corners=False)
        return cost.squeeze(1)

    def aggregate(self, vol: torch.Tensor, size: tuple[int, int, int]) -> torch.Tensor:
        return self.upsample(self.fuse(vol), size)

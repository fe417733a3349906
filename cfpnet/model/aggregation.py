"""Multi-scale 3D matching and fusion: :class:`CostAggregation` and its named parts.

On the concatenation volume (2C channels at D/4 x H/4 x W/4), ``c`` = 32 and ``C2`` = 64 channels in
the paper's network:

``encoder`` (:class:`CostEncoder`)

    cost0 = stem(vol)                   2C -> c
    cost1 = refine(cost0) + cost0       c, 1/4
    cost2 = down8(cost1)                c, 1/8   (stride 2)
    cost3 = down16(cost2)               C2, 1/16
    cost4 = down32(cost3)               C2, 1/32

``path_a`` (kernel-3 transposed convolutions) and ``path_b`` (kernel 5), each a :class:`DecoderPath`
whose transposed convolutions are shared across scales and have no ReLU after them:

    path(costs) = classif([lateral(cost1), up4(cost2), up4(up8(cost3)), up4(up8(up16(cost4)))])
                  (4c -> C2 -> c, the last conv with a bias)

``fusion``: convbn-ReLU over [path_a, path_b] (2c -> c), and ``upsample`` (:class:`CostUpsampling`):
two transposed convolutions c -> c -> 1 back to (D, H, W) ("deconv", the paper), or a 1x1x1 conv c -> 1
and a trilinear resize ("trilinear").
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from cfpnet.config import CFPNetConfig
from cfpnet.model.blocks import SafeConv3d, convbn_3d, deconvbn_3d


def _relu() -> nn.ReLU:
    return nn.ReLU(inplace=True)


class CostEncoder(nn.Module):
    """The 3D encoder. B x 2C x D x H x W (1/4) -> (cost1, cost2, cost3, cost4) at 1/4, 1/8, 1/16, 1/32."""

    def __init__(self, c_volume: int, c: int, c2: int) -> None:
        super().__init__()
        self.stem = nn.Sequential(convbn_3d(c_volume, c), _relu())
        self.refine = nn.Sequential(convbn_3d(c, c), _relu(), convbn_3d(c, c))
        self.down8 = nn.Sequential(convbn_3d(c, c, 3, 2), _relu(), convbn_3d(c, c))
        self.down16 = nn.Sequential(convbn_3d(c, c2, 3, 2), _relu(), convbn_3d(c2, c2))
        self.down32 = nn.Sequential(convbn_3d(c2, c2, 3, 2), _relu(), convbn_3d(c2, c2))

    def forward(self, vol: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        cost0 = self.stem(vol)
        cost1 = self.refine(cost0) + cost0
        cost2 = self.down8(cost1)
        cost3 = self.down16(cost2)
        return cost1, cost2, cost3, self.down32(cost3)


class DecoderPath(nn.Module):
    """One multi-scale path with transposed convolutions of one kernel size.

    ``lateral`` (convbn-ReLU at 1/4), ``up16`` / ``up8`` / ``up4`` (stride-2 transposed convbn to 1/16,
    1/8, 1/4; ``up4`` and ``up8`` shared by the coarser levels), ``classif`` (4c -> C2 -> c). With
    ``keep_unused`` also ``unused``, a transposed convbn the authors' code builds but never calls.
    (cost1, cost2, cost3, cost4) -> B x c x D x H x W at 1/4.
    """

    def __init__(self, c: int, c2: int, kernel: int, keep_unused: bool = False) -> None:
        super().__init__()
        self.lateral = nn.Sequential(convbn_3d(c, c), _relu())
        self.up16 = deconvbn_3d(c2, c2, kernel)
        self.up8 = deconvbn_3d(c2, c, kernel)
        self.up4 = deconvbn_3d(c, c, kernel)
        self.classif = nn.Sequential(convbn_3d(4 * c, c2), _relu(), SafeConv3d(c2, c, 3, 1, 1, bias=True))
        if keep_unused:
            self.unused = deconvbn_3d(c, c, kernel)

    def forward(self, costs: tuple[torch.Tensor, ...]) -> torch.Tensor:
        cost1, cost2, cost3, cost4 = costs
        s1 = self.lateral(cost1)
        s2 = self.up4(cost2)
        s3 = self.up4(self.up8(cost3))
        s4 = self.up4(self.up8(self.up16(cost4)))
        return self.classif(torch.cat([s1, s2, s3, s4], dim=1))


class CostUpsampling(nn.Module):
    """The fused cost (B x c x D/4 x H/4 x W/4) back to one logit per (d, y, x).

    "deconv": ``to_half`` (transposed convbn c -> c, 1/4 -> 1/2) and ``to_full`` (c -> 1, 1/2 -> 1);
    "trilinear": ``classify`` (1x1x1 conv c -> 1, no bias) and a trilinear resize.
    """

    def __init__(self, c: int, mode: str) -> None:
        super().__init__()
        self.mode = mode
        if mode == "deconv":
            self.to_half = deconvbn_3d(c, c, 3)
            self.to_full = deconvbn_3d(c, 1, 3)
        else:
            self.classify = nn.Conv3d(c, 1, 1, bias=False)

    def logits(self, fused: torch.Tensor) -> torch.Tensor:
        """B x c x D4 x H4 x W4 -> B x 1 x D' x H' x W' float32, before any resize (D' = 4 D4 for
        "deconv", D4 for "trilinear")."""
        if self.mode == "deconv":
            return self.to_full(self.to_half(fused)).float()
        return self.classify(fused).float()

    def forward(self, fused: torch.Tensor, size: tuple[int, int, int]) -> torch.Tensor:
        """-> B x D x H x W float32 logits (``size`` = (D, H, W)), as the authors compute them: the
        layers, then a trilinear resize to ``size`` (skipped where it is the identity)."""
        cost = self.logits(fused)
        if tuple(cost.shape[-3:]) != tuple(size):
            cost = F.interpolate(cost, size=size, mode="trilinear", align_corners=False)
        return cost.squeeze(1)


class CostAggregation(nn.Module):
    """The 3D part: ``encoder``, ``path_a``, ``path_b``, ``fusion``, ``upsample``.

    ``forward(vol, size)``: B x 2C x D/4 x H/4 x W/4 volume -> B x D x H x W float32 cost (``size`` =
    (D, H, W), D = ``cfg.volume_disparities``), with the plain modules (training and the reference path);
    the fast inference path is :mod:`cfpnet.model.fast`.
    """

    def __init__(self, cfg: CFPNetConfig, c_volume: int) -> None:
        super().__init__()
        c, c2 = cfg.channels(32), cfg.channels(64)
        self.encoder = CostEncoder(c_volume, c, c2)
        self.path_a = DecoderPath(c, c2, 3, cfg.keep_unused)
        self.path_b = DecoderPath(c, c2, 5, cfg.keep_unused)
        self.fusion = nn.Sequential(convbn_3d(2 * c, c), _relu())
        self.upsample = CostUpsampling(c, cfg.upsampling)

    def fuse(self, vol: torch.Tensor) -> torch.Tensor:
        """Volume -> fused B x c x D/4 x H/4 x W/4 cost (the ``fusion`` output)."""
        costs = self.encoder(vol)
        return self.fusion(torch.cat([self.path_a(costs), self.path_b(costs)], dim=1))

    def forward(self, vol: torch.Tensor, size: tuple[int, int, int]) -> torch.Tensor:
        return self.upsample(self.fuse(vol), size)

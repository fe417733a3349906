"""The fusion model: a small dilated CNN over the per-pixel evidence of :mod:`stereopipe.fusion.features`.

Per pixel it outputs three maps (all full resolution, 1 x H x W each):

- ``select``: logit that the network's candidate is the better one (SGM's otherwise);
- ``residual``: a sub-pixel correction added to the chosen candidate, ``±max_residual`` px (tanh);
- ``confidence``: logit of the probability that the final disparity is within ``confidence_px`` of
  the truth (trained as such, so its sigmoid is a calibrated probability on the training families).

Four 3x3 convolutions with dilations 1, 2, 4, 8 (receptive field 31 px) of ``width`` channels and a 1x1
head: about 10k multiply-adds per pixel at width 16, a few percent of the network's. A model may hold
several such members trained with different seeds (``members``); their raw outputs are averaged.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class FusionModelConfig:
    """Shape of :class:`FusionModel`.

    Attributes:
        in_channels: number of feature channels (``len(FEATURE_NAMES)``).
        width: channels of the hidden layers.
        dilations: dilation of each 3x3 layer.
        max_residual: bound of the sub-pixel correction (px).
        confidence_px: the error bound (px) the confidence is a probability of staying within.
        members: number of independently trained members whose outputs are averaged.
    """

    in_channels: int
    width: int = 16
    dilations: tuple[int, ...] = (1, 2, 4, 8)
    max_residual: float = 1.5
    confidence_px: float = 1.0
    members: int = 1

    def to_dict(self) -> dict:
        return {**asdict(self), "dilations": list(self.dilations)}

    @classmethod
    def from_dict(cls, data: dict) -> FusionModelConfig:
        return cls(**{**data, "dilations": tuple(data.get("dilations", (1, 2, 4, 8)))})


class FusionMember(nn.Module):
    """One member: the dilated convolutions and the 1x1 head (B x C x H x W -> B x 3 x H x W raw)."""

    def __init__(self, config: FusionModelConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = config.in_channels
        for dil in config.dilations:
            layers += [nn.Conv2d(c, config.width, 3, padding=dil, dilation=dil), nn.ReLU(inplace=True)]
            c = config.width
        self.body = nn.Sequential(*layers)
        self.head = nn.Conv2d(c + config.in_channels, 3, 1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.body(features), features], dim=1))


class FusionModel(nn.Module):
    """``features`` (B x C x H x W) -> ``(select, residual, confidence)``, each B x 1 x H x W."""

    def __init__(self, config: FusionModelConfig) -> None:
        super().__init__()
        self.config = config
        self.members = nn.ModuleList(FusionMember(config) for _ in range(config.members))

    @classmethod
    def ensemble(cls, models: list[FusionModel]) -> FusionModel:
        """One model whose members are those of ``models`` (same shape), outputs averaged."""
        first = models[0].config
        out = cls(FusionModelConfig.from_dict({**first.to_dict(), "members": sum(m.config.members for m in models)}))
        members = [mem for m in models for mem in m.members]
        for dst, src in zip(out.members, members, strict=True):
            dst.load_state_dict(src.state_dict())
        return out

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.members[0](features)
        for member in self.members[1:]:
            out = out + member(features)
        if len(self.members) > 1:
            out = out / len(self.members)
        select, residual, confidence = out[:, 0:1], out[:, 1:2], out[:, 2:3]
        return select, self.config.max_residual * torch.tanh(residual), confidence

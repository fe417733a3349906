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

import json
from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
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
        scale: 1, or 2 to run on features averaged over 2x2 blocks (outputs interpolated back).
    """

    in_channels: int
    width: int = 16
    dilations: tuple[int, ...] = (1, 2, 4, 8)
    max_residual: float = 1.5
    confidence_px: float = 1.0
    members: int = 1
    #: 1: the model runs at the features' resolution; 2: on 2x2-averaged features, its raw outputs
    #: brought back by bilinear interpolation (a quarter of the convolutions; a gate's choice)
    scale: int = 1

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


def _at_scale(scale: int, raw: Any, features: torch.Tensor) -> torch.Tensor:
    """``raw(features)`` at full resolution, computed at ``1/scale`` of it when ``scale > 1``."""
    if scale == 1:
        return raw(features)
    h, w = features.shape[-2:]
    small = F.avg_pool2d(features, scale, ceil_mode=True)
    return F.interpolate(raw(small), size=(h, w), mode="bilinear", align_corners=False)


def _split(config: FusionModelConfig, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Raw B x 3 x H x W -> ``(select logit, residual px, confidence logit)``, each B x 1 x H x W."""
    return raw[:, 0:1], config.max_residual * torch.tanh(raw[:, 1:2]), raw[:, 2:3]


class FusionModel(nn.Module):
    """``features`` (B x C x H x W) -> ``(select, residual, confidence)``, each B x 1 x H x W."""

    def __init__(self, config: FusionModelConfig) -> None:
        super().__init__()
        self.config = config
        self.members = nn.ModuleList(FusionMember(config) for _ in range(config.members))

    @classmethod
    def ensemble(cls, models: list[FusionModel]) -> FusionModel:
        """One model whose members are those of ``models``, outputs averaged.

        Raises:
            ValueError: the models differ in shape (features, width, depth, bounds or scale).
        """
        first = models[0].config
        shapes = {json.dumps({**m.config.to_dict(), "members": 1}, sort_keys=True) for m in models}
        if len(shapes) > 1:
            raise ValueError("the models differ in shape (features, width, depth, bounds or scale); "
                             "an ensemble needs models of one shape")
        out = cls(FusionModelConfig.from_dict({**first.to_dict(), "members": sum(m.config.members for m in models)}))
        members = [mem for m in models for mem in m.members]
        for dst, src in zip(out.members, members, strict=True):
            dst.load_state_dict(src.state_dict())
        return out

    def _raw(self, features: torch.Tensor) -> torch.Tensor:
        out = self.members[0](features)
        for member in self.members[1:]:
            out = out + member(features)
        return out / len(self.members) if len(self.members) > 1 else out

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return _split(self.config, _at_scale(self.config.scale, self._raw, features))


class FusedEnsemble(nn.Module):
    """The same function as a :class:`FusionModel` with several members, computed as one network: the
    first layer of all members as one convolution, the others as grouped convolutions (one group per
    member), and the averaged 1x1 heads as one convolution over the members' hidden maps plus one over
    the features (the head is linear, so averaging its outputs is averaging its weights). About 2x
    faster on CPU than running the members one after another. Built by :meth:`from_model`."""

    def __init__(self, model: FusionModel) -> None:
        super().__init__()
        cfg = model.config
        self.config = cfg
        k = len(model.members)
        layers: list[nn.Module] = []
        for i, dil in enumerate(cfg.dilations):
            convs = [m.body[2 * i] for m in model.members]
            conv = nn.Conv2d(convs[0].in_channels * (1 if i == 0 else k), cfg.width * k, 3, padding=dil,
                             dilation=dil, groups=1 if i == 0 else k)
            with torch.no_grad():
                conv.weight.copy_(torch.cat([c.weight for c in convs]))
                conv.bias.copy_(torch.cat([c.bias for c in convs]))
            layers += [conv, nn.ReLU(inplace=True)]
        self.body = nn.Sequential(*layers)
        heads = [m.head for m in model.members]
        w = cfg.width
        self.head_hidden = nn.Conv2d(w * k, 3, 1, bias=False)
        self.head_features = nn.Conv2d(cfg.in_channels, 3, 1)
        with torch.no_grad():
            self.head_hidden.weight.copy_(torch.cat([h.weight[:, :w] for h in heads], dim=1) / k)
            self.head_features.weight.copy_(sum(h.weight[:, w:] for h in heads) / k)
            self.head_features.bias.copy_(sum(h.bias for h in heads) / k)

    @classmethod
    def from_model(cls, model: FusionModel) -> nn.Module:
        """``model`` itself when it has one member, else its fused form."""
        return model if len(model.members) == 1 else cls(model).eval()

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raw = _at_scale(self.config.scale, lambda x: self.head_hidden(self.body(x)) + self.head_features(x), features)
        return _split(self.config, raw)

"""Model builders in the torchvision style."""

from __future__ import annotations

from typing import Any

from cfpnet.config import CFPNetConfig
from cfpnet.errors import CFPNetError
from cfpnet.model.network import CFPNet


def build(config: CFPNetConfig | dict[str, Any] | None = None, **overrides: Any) -> CFPNet:
    """Build a CFP-Net from a config, a config dict (``CFPNetConfig.to_dict()`` form) or defaults,
    with optional field overrides: ``build({"width": 0.5}, max_disparity=96)``."""
    if config is None:
        cfg = CFPNetConfig()
    elif isinstance(config, CFPNetConfig):
        cfg = config
    elif isinstance(config, dict):
        cfg = CFPNetConfig.from_dict(config)
    else:
        raise CFPNetError(f"cfpnet.build: expected a CFPNetConfig or dict, got {type(config).__name__}")
    if overrides:
        d = cfg.to_dict()
        d.update(overrides)
        cfg = CFPNetConfig.from_dict(d)
    return CFPNet(cfg)


def cfpnet_paper(max_disparity: int = 192, **overrides: Any) -> CFPNet:
    """The paper's network as its authors' code builds it (4,532,738 parameters at any max_disparity)."""
    return build(CFPNetConfig(max_disparity=max_disparity), **overrides)


def cfpnet_spp(max_disparity: int = 192, **overrides: Any) -> CFPNet:
    """Ablation: pooling branches only (no dilated branches, no level fusion)."""
    return build(CFPNetConfig(max_disparity=max_disparity, pyramid="spp"), **overrides)


def cfpnet_aspp(max_disparity: int = 192, **overrides: Any) -> CFPNet:
    """Ablation: dilated branches only (no pooling branches, no level fusion)."""
    return build(CFPNetConfig(max_disparity=max_disparity, pyramid="aspp"), **overrides)


def slim_config(max_disparity: int = 96) -> CFPNetConfig:
    """A half-width network a CPU can train, (the shipped weights' configuration): width 0.5,
    blocks 2/4/2, pyramid dilations 16/8/4/2 and pools 32/16/8/4, trilinear final upsampling."""
    return CFPNetConfig(max_disparity=max_disparity, width=0.5, blocks=(2, 4, 2),
                        dilations=((16, 1), (8, 1), (4, 2), (2, 1)), pool_sizes=(32, 16, 8, 4),
                        upsampling="trilinear")


def cfpnet_slim(max_disparity: int = 96, **overrides: Any) -> CFPNet:
    """Build :func:`slim_config`."""
    return build(slim_config(max_disparity), **overrides)

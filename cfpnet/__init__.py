"""CFP-Net ("Multi-scale Cross-form Pyramid Network for Stereo Matching") in PyTorch.

    >>> import cfpnet
    >>> model = cfpnet.cfpnet_paper().eval()           # 4,532,738 parameters
    >>> disp = model(left, right)                      # B x 3 x H x W ImageNet-normalised -> B x H x W
    >>> disp, conf = model(left, right, return_confidence=True, confidence_radius=2)  # peak mass, B x H x W
    >>> model = cfpnet.load("default")                 # shipped weights with model.metadata
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> the submodule defining it; loaded on first use, so that ``cfpnet.data.disparity_io``
#: or ``cfpnet.errors`` (file formats and errors, numpy only) can be imported without torch.
_EXPORTS = {
    "build": "builder", "cfpnet_aspp": "builder", "cfpnet_paper": "builder", "cfpnet_slim": "builder",
    "cfpnet_spp": "builder", "slim_config": "builder", "CFPNetConfig": "config",
    "available_weights": "hub", "load": "hub", "disparity_loss": "loss", "valid_mask": "loss",
    "estimate_memory": "memory", "CFPNet": "model.network", "count_parameters": "model.network",
}


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'cfpnet' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"cfpnet.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


__all__ = [
    "CFPNet",
    "CFPNetConfig",
    "available_weights",
    "build",
    "cfpnet_aspp",
    "cfpnet_paper",
    "cfpnet_slim",
    "cfpnet_spp",
    "count_parameters",
    "disparity_loss",
    "estimate_memory",
    "load",
    "slim_config",
    "valid_mask",
]

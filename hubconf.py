"""``torch.hub`` entry points for a clone of this repository (nothing is downloaded).

    >>> import torch
    >>> model = torch.hub.load("path/to/stereopipe", "cfpnet", source="local")   # the shipped weights
    >>> disparity = model(left, right)   # B x 3 x H x W ImageNet-normalised RGB -> B x H x W pixels

``cfpnet`` gives the network with the weights shipped in ``cfpnet/weights`` (``cfpnet.load("default")``,
``model.metadata`` describes them; MODEL_CARD.md has their numbers); ``cfpnet_paper`` the paper's
architecture, untrained (no weights of it are published).
"""

from __future__ import annotations

from typing import Any

dependencies = ["torch", "safetensors"]


def cfpnet(pretrained: bool = True, weights: str = "default", map_location: Any = "cpu",
           **overrides: Any) -> Any:
    """The shipped CFP-Net (``cfpnet_slim`` architecture, max disparity 96).

    Args:
        pretrained: load the shipped weights (eval mode, ``model.config`` and ``model.metadata`` set);
            False gives the same architecture with random weights (training mode).
        weights: a shipped weights name or a checkpoint file, with ``pretrained``.
        map_location: device for the loaded weights.
        **overrides: ``cfpnet.CFPNetConfig`` fields for the untrained network (``max_disparity=192``);
            refused with ``pretrained``, whose weights fix the architecture.
    """
    from cfpnet.builder import cfpnet_slim
    from cfpnet.errors import CFPNetError
    from cfpnet.hub import load

    if not pretrained:
        return cfpnet_slim(**overrides)
    if overrides:
        raise CFPNetError(f"hubconf cfpnet: {sorted(overrides)} change the architecture, which the pretrained "
                          "weights fix; pass pretrained=False to build it untrained")
    return load(weights, map_location=map_location)


def cfpnet_paper(pretrained: bool = False, **overrides: Any) -> Any:
    """The paper's CFP-Net as its authors' code builds it (4,532,738 parameters, max disparity 192), untrained.

    Args:
        pretrained: must be False: no weights of the paper's network are published or shipped.
        **overrides: ``cfpnet.CFPNetConfig`` fields (``max_disparity``, ``pyramid``, ``width``, ...).
    """
    from cfpnet.builder import cfpnet_paper as build_paper
    from cfpnet.hub import HOW_TO_GET_WEIGHTS, NoWeightsError

    if pretrained:
        raise NoWeightsError(f"hubconf cfpnet_paper: there are no pretrained weights of the paper's network. "
                             f"{HOW_TO_GET_WEIGHTS}")
    return build_paper(**overrides)

"""CFP-Net ("Multi-scale Cross-form Pyramid Network for Stereo Matching") in PyTorch.

    >>> import cfpnet
    >>> model = cfpnet.cfpnet_paper().eval()           # 4,532,738 parameters
    >>> disp = model(left, right)                      # B x 3 x H x W ImageNet-normalised -> B x H x W
    >>> disp, conf = model(left, right, return_confidence=True, confidence_radius=2)  # peak mass, B x H x W
    >>> model = cfpnet.load("default")                 # shipped weights with model.metadata
"""

from cfpnet.builder import build, cfpnet_aspp, cfpnet_paper, cfpnet_slim, cfpnet_spp, slim_config
from cfpnet.config import CFPNetConfig
from cfpnet.hub import available_weights, load
from cfpnet.loss import disparity_loss, valid_mask
from cfpnet.memory import estimate_memory
from cfpnet.model.network import CFPNet, count_parameters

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

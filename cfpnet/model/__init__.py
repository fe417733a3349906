"""The CFP-Net network and its parts."""

from cfpnet.model.network import CFPNet, count_parameters, pad_to_multiple

__all__ = ["CFPNet", "count_parameters", "pad_to_multiple"]

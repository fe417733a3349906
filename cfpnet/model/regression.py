"""Soft-argmin disparity regression: softmax over **+cost** along D, expectation over 0..D-1."""

from __future__ import annotations

import torch


def disparity_regression(cost: torch.Tensor, return_confidence: bool = False):
    """B x D x H x W cost (logits, higher = more likely) -> B x H x W disparity in pixels (float32).

    Computed in float32 whatever the autocast state. With ``return_confidence`` also returns the
    softmax peak ``max_d p(d)`` in [1/D, 1] (B x H x W).
    """
    with torch.autocast(device_type=cost.device.type, enabled=False):
        prob = torch.softmax(cost.float(), dim=1)
        values = torch.arange(cost.shape[1], device=cost.device, dtype=torch.float32).view(1, -1, 1, 1)
        disp = (prob * values).sum(dim=1)
        if return_confidence:
            return disp, prob.amax(dim=1)
        return disp

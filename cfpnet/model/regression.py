"""Soft-argmin disparity regression and the peak-mass confidence: softmax over **+cost** along D,
expectation over the disparities 0..D-1 (pixels)."""

from __future__ import annotations

import torch


def window_mass(weights: torch.Tensor, peak: torch.Tensor, radius: int) -> torch.Tensor:
    """Sum of ``weights`` over the bins ``peak - radius .. peak + radius`` (clipped to 0..D-1).

    Args:
        weights: B x D x H x W (probabilities, or unnormalised ``exp`` values).
        peak: B x 1 x H x W int64 bin index (the argmax).
        radius: half-width of the window in bins, >= 0.

    Returns:
        B x H x W. One gather of B x 1 x H x W per offset (no D-sized temporaries).
    """
    d = weights.shape[1]
    mass = torch.zeros_like(weights[:, 0])
    for offset in range(-radius, radius + 1):
        idx = peak + offset
        inside = (idx >= 0) & (idx < d)
        mass += (weights.gather(1, idx.clamp(0, d - 1)) * inside)[:, 0]
    return mass


def peak_confidence(prob: torch.Tensor, radius: int = 2) -> torch.Tensor:
    """Probability mass within +-``radius`` bins of the argmax.

    Args:
        prob: B x D x H x W softmax over disparities (sums to 1 along D).
        radius: half-width of the window in disparity bins (pixels at full resolution); 0 gives the
            softmax peak ``max_d p(d)``.

    Returns:
        B x H x W in [0, 1].
    """
    peak = prob.max(dim=1, keepdim=True).indices  # (faster than argmax on CPU)
    return window_mass(prob, peak, radius).clamp(0.0, 1.0)


def disparity_regression(cost: torch.Tensor, return_confidence: bool = False, confidence_radius: int = 0,
                         *, inplace: bool = False):
    """B x D x H x W cost (logits, higher = more likely) -> B x H x W disparity in pixels (float32).

    Computed in float32 whatever the autocast state. With ``return_confidence`` also returns the
    peak-mass confidence (B x H x W in [0, 1]): the probability within +-``confidence_radius`` bins
    of the most likely disparity (radius 0: the softmax peak ``max_d p(d)``, in [1/D, 1]).

    ``inplace=True`` (inference without autograd, ``cost`` a float32 temporary the caller no longer
    needs) overwrites ``cost`` with ``exp(cost - max)`` and takes the expectation as one matrix
    product, so that no second D x H x W volume is allocated. Same function up to float rounding.
    """
    with torch.autocast(device_type=cost.device.type, enabled=False):
        if not (inplace and cost.dtype == torch.float32):
            prob = torch.softmax(cost.float(), dim=1)
            values = torch.arange(cost.shape[1], device=cost.device, dtype=torch.float32).view(1, -1, 1, 1)
            disp = (prob * values).sum(dim=1)
            if return_confidence:
                return disp, peak_confidence(prob, confidence_radius)
            return disp
        b, d, h, w = cost.shape
        e = cost if cost.is_contiguous() else cost.contiguous()
        top, peak = e.max(dim=1, keepdim=True)
        e -= top
        e.exp_()
        flat = e.view(b, d, h * w)
        weights = torch.stack([torch.ones(d, device=e.device),
                               torch.arange(d, device=e.device, dtype=torch.float32)])
        sums = torch.matmul(weights, flat).view(b, 2, h, w)  # [sum_d e, sum_d d * e]
        disp = sums[:, 1] / sums[:, 0]
        if return_confidence:
            return disp, (window_mass(e, peak, confidence_radius) / sums[:, 0]).clamp(0.0, 1.0)
        return disp

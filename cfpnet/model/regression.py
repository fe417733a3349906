"""Soft-argmin disparity regression and the peak-mass confidence: softmax over **+cost** along D,
expectation over the disparities 0..D-1 (pixels).

The expectation over all D disparities (the network's training objective) is pulled toward the other
modes of a multi-modal distribution (a foreground and a background peak at a depth edge, a repeated
texture). At inference it may instead be taken over a window of ``+-regression_radius`` bins around the
most likely disparity, renormalised there ("windowed soft-argmin"): on the training families this
lowered bad-2 of the shipped 192-disparity weights from 16.9 to 16.1 % (Middlebury 2005/2006) and 13.4
to 13.1 % (KITTI 2012) at radius 4 (MODEL_CARD.md, "Windowed regression")."""

from __future__ import annotations

import torch


def window_moments(weights: torch.Tensor, peak: torch.Tensor, radius: int,
                   first: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Sums of ``weights`` and (with ``first``, else None) of ``d * weights`` over the bins
    ``d = peak - radius .. peak + radius`` (those inside 0..D-1).

    Args:
        weights: B x D x H x W (probabilities, or unnormalised ``exp`` values).
        peak: B x 1 x H x W int64 bin index (the argmax).
        radius: half-width of the window in bins, >= 0.

    Returns:
        Two B x H x W tensors. One gather of B x 1 x H x W per offset (no D-sized temporaries).
    """
    d = weights.shape[1]
    mass = torch.zeros_like(weights[:, 0])
    moment = torch.zeros_like(mass) if first else None
    for offset in range(-radius, radius + 1):
        idx = peak + offset
        inside = (idx >= 0) & (idx < d)
        w = (weights.gather(1, idx.clamp(0, d - 1)) * inside)[:, 0]
        mass += w
        if moment is not None:
            moment += w * idx[:, 0]
    return mass, moment


def window_mass(weights: torch.Tensor, peak: torch.Tensor, radius: int) -> torch.Tensor:
    """B x H x W sum of ``weights`` (B x D x H x W) over the bins ``peak - radius .. peak + radius``
    (clipped to 0..D-1; ``peak`` B x 1 x H x W int64, the argmax)."""
    return window_moments(weights, peak, radius, first=False)[0]


def check_regression_radius(radius: int | None) -> int | None:
    """``radius`` as an int >= 0, or None (the expectation over all disparities); ValueError else."""
    if radius is None:
        return None
    if isinstance(radius, bool) or not isinstance(radius, int) or radius < 0:
        raise ValueError(f"regression_radius: expected None or an integer >= 0 bins, got {radius!r}")
    return radius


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
                         *, inplace: bool = False, regression_radius: int | None = None):
    """B x D x H x W cost (logits, higher = more likely) -> B x H x W disparity in pixels (float32).

    Computed in float32 whatever the autocast state. With ``return_confidence`` also returns the
    peak-mass confidence (B x H x W in [0, 1]): the probability within +-``confidence_radius`` bins
    of the most likely disparity (radius 0: the softmax peak ``max_d p(d)``, in [1/D, 1]).
    ``regression_radius`` (bins): the expectation over the window of that radius around the most
    likely disparity only (module docstring); None (default): over all D.

    ``inplace=True`` (inference without autograd, ``cost`` a float32 temporary the caller no longer
    needs) overwrites ``cost`` with ``exp(cost - max)`` and takes the expectation as one matrix
    product, so that no second D x H x W volume is allocated. Same function up to float rounding.
    """
    window = check_regression_radius(regression_radius)
    with torch.autocast(device_type=cost.device.type, enabled=False):
        if window is not None:
            e = cost.float()
            if e is cost and not (inplace and cost.is_contiguous()):  # keep the caller's tensor
                e = e.clone()
            top, peak = e.max(dim=1, keepdim=True)
            e -= top
            e.exp_()
            mass, first = window_moments(e, peak, window)
            disp = first / mass
            if return_confidence:
                return disp, (window_mass(e, peak, confidence_radius) / e.sum(dim=1)).clamp(0.0, 1.0)
            return disp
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

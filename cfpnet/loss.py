"""Training loss: 2.5 x SmoothL1 over valid pixels (the authors' single-output loss)."""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

from cfpnet.errors import CFPNetError

LOSS_WEIGHT = 2.5
MaskMode = Literal["below_max", "positive", "positive_below_max"]


def valid_mask(gt: torch.Tensor, mode: MaskMode = "below_max", max_disparity: int | None = None) -> torch.Tensor:
    """Boolean mask of pixels that count in the loss/metrics. B x H x W -> B x H x W.

    ``below_max``: ``gt < max_disparity`` (SceneFlow convention; NaN excluded), ``positive``: ``gt > 0``
    (KITTI, where 0 marks no ground truth), ``positive_below_max``: both.
    """
    finite = torch.isfinite(gt)
    if mode in ("below_max", "positive_below_max") and max_disparity is None:
        raise CFPNetError(f"valid_mask: mode {mode!r} needs max_disparity")
    if mode == "below_max":
        return finite & (gt < max_disparity)
    if mode == "positive":
        return finite & (gt > 0)
    if mode == "positive_below_max":
        return finite & (gt > 0) & (gt < max_disparity)
    raise CFPNetError(f"valid_mask: mode expected 'below_max', 'positive' or 'positive_below_max', got {mode!r}")


def disparity_loss(
    pred: torch.Tensor,
    gt: torch.Tensor,
    mask: torch.Tensor | MaskMode = "below_max",
    max_disparity: int | None = None,
    weight: float = LOSS_WEIGHT,
) -> torch.Tensor:
    """``weight * smooth_l1(pred[mask], gt[mask])`` (mean over masked pixels, beta 1), in float32.

    pred, gt: B x H x W disparities in pixels. ``mask`` is a mode for :func:`valid_mask` or a boolean
    B x H x W tensor. With no valid pixel the loss is an exact zero that still backpropagates.
    """
    if pred.shape != gt.shape:
        raise CFPNetError(f"disparity_loss: prediction {tuple(pred.shape)} and ground truth "
                          f"{tuple(gt.shape)} differ in shape")
    m = valid_mask(gt, mask, max_disparity) if isinstance(mask, str) else mask.to(torch.bool)
    if m.shape != gt.shape:
        raise CFPNetError(f"disparity_loss: mask {tuple(m.shape)} does not match {tuple(gt.shape)}")
    pred = pred.float()
    if not bool(m.any()):
        return pred.sum() * 0.0
    return weight * F.smooth_l1_loss(pred[m], gt.float()[m], reduction="mean", beta=1.0)

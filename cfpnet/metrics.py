"""Disparity accuracy metrics: EPE, bad-pixel rates, KITTI D1, density.

Every function takes numpy arrays or torch tensors (any device) of the same shape ``(*)`` — an
``H x W`` map, a ``B x H x W`` or ``B x 1 x H x W`` batch — in pixels, and pools all evaluated
pixels of all samples into one number (as the KITTI and Middlebury devkits do for one image, and as
``kornia.metrics`` does for a batch).

Conventions:
    - Ground truth: NaN / inf = no ground truth; such pixels are never evaluated.
    - Prediction: NaN / inf = the matcher gave no disparity there (an *invalid prediction*).
    - ``mask`` / ``valid_mask`` (optional, same shape, bool or nonzero) restricts the evaluated pixels
      further, e.g. to the non-occluded region (``noc``).
    - The evaluated pixels ``E`` are those with finite ground truth inside the mask.
    - ``invalid_as_bad=True`` (default): an invalid prediction in ``E`` counts as a bad pixel / D1
      outlier and the rate is over all of ``E`` (the KITTI devkit's rule, which interpolates and then
      counts; here there is no interpolation, so a sparse matcher is charged for its holes).
      ``invalid_as_bad=False``: rates are over the valid predictions in ``E`` only.
    - EPE is always the mean absolute error over the valid predictions in ``E`` (an invalid prediction
      has no error to average); report it together with :func:`density`.
    - Rates and density are fractions in [0, 1] (multiply by 100 for the percentages benchmarks print).
    - With no evaluated pixel, every metric is NaN.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

#: The bad-pixel thresholds (pixels) reported by :func:`compute_metrics`.
BAD_THRESHOLDS: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0, 4.0)

#: KITTI D1 outlier rule: error > 3 px and > 5 % of the ground truth.
D1_ABS_THRESHOLD = 3.0
D1_REL_THRESHOLD = 0.05

#: Metric keys of :func:`compute_metrics` in table order (plus ``n_pixels``).
METRIC_KEYS: tuple[str, ...] = ("epe", *(f"bad-{t:g}" for t in BAD_THRESHOLDS), "d1", "density")

ArrayLike = np.ndarray | torch.Tensor


def _as_array(x: Any) -> np.ndarray | torch.Tensor:
    """Float view of ``x``: numpy for numpy input and CPU tensors (shared memory, no copy), a tensor
    on its device for accelerator tensors. (Small torch CPU ops are slow on a busy machine.)"""
    if isinstance(x, torch.Tensor):
        t = x.detach()
        if t.device.type != "cpu":
            half = t.dtype in (torch.float16, torch.bfloat16)
            return t.float() if half or not torch.is_floating_point(t) else t
        x = (t.float() if t.dtype in (torch.float16, torch.bfloat16) else t).numpy()
    a = np.asarray(x)
    return a if np.issubdtype(a.dtype, np.floating) else a.astype(np.float32)


def _prepare(pred: ArrayLike, gt: ArrayLike, valid_mask: ArrayLike | None) -> tuple[Any, Any, Any, Any]:
    """Return (abs error, gt, evaluated-pixel mask E, valid-prediction mask), all of one shape and kind."""
    p = _as_array(pred)
    g = _as_array(gt)
    if isinstance(p, torch.Tensor) or isinstance(g, torch.Tensor):  # accelerator: stay in torch
        p, g = torch.as_tensor(p), torch.as_tensor(g)
        g = g.to(p.device)
        isfinite, where = torch.isfinite, torch.where
        m = None if valid_mask is None else torch.as_tensor(valid_mask).to(p.device)
    else:
        isfinite, where = np.isfinite, np.where
        if isinstance(valid_mask, torch.Tensor):
            valid_mask = valid_mask.detach().cpu().numpy()
        m = None if valid_mask is None else np.asarray(valid_mask)
    if tuple(p.shape) != tuple(g.shape):
        raise ValueError(f"prediction and ground truth differ in shape: {tuple(p.shape)} vs {tuple(g.shape)}")
    evaluated = isfinite(g)
    if m is not None:
        if tuple(m.shape) != tuple(g.shape):
            raise ValueError(f"mask shape {tuple(m.shape)} differs from the disparity shape {tuple(g.shape)}")
        evaluated = evaluated & (m != 0)
    pred_valid = isfinite(p) & evaluated
    diff = abs(p - g)
    zeros = torch.zeros_like(diff) if isinstance(diff, torch.Tensor) else np.zeros_like(diff)
    err = where(pred_valid, diff, zeros)  # 0 where not evaluated: NaN never leaks into sums
    return err, g, evaluated, pred_valid


def _sum64(x: Any) -> float:
    return (
        float(x.sum(dtype=torch.float64)) if isinstance(x, torch.Tensor) else float(x.sum(dtype=np.float64))
    )


def _rate(outlier: Any, evaluated: Any, pred_valid: Any, invalid_as_bad: bool) -> float:
    """Fraction of outliers; ``outlier`` is only meaningful where ``pred_valid``."""
    n_bad = int((outlier & pred_valid).sum())
    if invalid_as_bad:
        n_bad += int((evaluated & ~pred_valid).sum())
        n = int(evaluated.sum())
    else:
        n = int(pred_valid.sum())
    return n_bad / n if n else float("nan")


def epe(pred: ArrayLike, gt: ArrayLike, valid_mask: ArrayLike | None = None) -> float:
    """Mean end-point (absolute disparity) error in pixels over the valid predictions with ground truth.

    Args:
        pred: ``(*)`` predicted disparity, NaN = no prediction.
        gt: ``(*)`` ground-truth disparity, NaN = unknown.
        valid_mask: optional ``(*)`` mask of pixels to evaluate.
    """
    err, _, _, pred_valid = _prepare(pred, gt, valid_mask)
    n = int(pred_valid.sum())
    return _sum64(err) / n if n else float("nan")


def bad_pixel_rate(
    pred: ArrayLike,
    gt: ArrayLike,
    threshold: float,
    valid_mask: ArrayLike | None = None,
    invalid_as_bad: bool = True,
) -> float:
    """Fraction of evaluated pixels whose absolute error is strictly greater than ``threshold`` pixels.

    With ``invalid_as_bad`` an invalid prediction counts as bad and the fraction is over all evaluated
    pixels; otherwise it is over the valid predictions only.
    """
    err, _, evaluated, pred_valid = _prepare(pred, gt, valid_mask)
    return _rate(err > threshold, evaluated, pred_valid, invalid_as_bad)


def d1_error(
    pred: ArrayLike,
    gt: ArrayLike,
    valid_mask: ArrayLike | None = None,
    invalid_as_bad: bool = True,
    abs_threshold: float = D1_ABS_THRESHOLD,
    rel_threshold: float = D1_REL_THRESHOLD,
) -> float:
    """KITTI D1: fraction of evaluated pixels with error > 3 px **and** > 5 % of the ground truth.

    A zero ground truth makes the relative criterion always true (the absolute one decides).
    """
    err, g, evaluated, pred_valid = _prepare(pred, gt, valid_mask)
    outlier = (err > abs_threshold) & (err > rel_threshold * abs(g))
    return _rate(outlier, evaluated, pred_valid, invalid_as_bad)


def density(pred: ArrayLike, gt: ArrayLike, valid_mask: ArrayLike | None = None) -> float:
    """Fraction of the evaluated pixels (finite ground truth, inside the mask) with a valid prediction."""
    _, _, evaluated, pred_valid = _prepare(pred, gt, valid_mask)
    n = int(evaluated.sum())
    return int(pred_valid.sum()) / n if n else float("nan")


def compute_metrics(
    pred: ArrayLike, gt: ArrayLike, mask: ArrayLike | None = None, invalid_as_bad: bool = True
) -> dict[str, float]:
    """All metrics of one prediction on one region.

    Returns:
        ``{"epe", "bad-0.5", "bad-1", "bad-2", "bad-3", "bad-4", "d1", "density", "n_pixels"}``:
        EPE in pixels (over valid predictions), rates and density as fractions, ``n_pixels`` the
        number of evaluated pixels (finite ground truth inside ``mask``).
    """
    err, g, evaluated, pred_valid = _prepare(pred, gt, mask)
    n_eval = int(evaluated.sum())
    n_valid = int(pred_valid.sum())
    out: dict[str, float] = {
        "epe": _sum64(err) / n_valid if n_valid else float("nan"),
    }
    for t in BAD_THRESHOLDS:
        out[f"bad-{t:g}"] = _rate(err > t, evaluated, pred_valid, invalid_as_bad)
    d1_outlier = (err > D1_ABS_THRESHOLD) & (err > D1_REL_THRESHOLD * abs(g))
    out["d1"] = _rate(d1_outlier, evaluated, pred_valid, invalid_as_bad)
    out["density"] = n_valid / n_eval if n_eval else float("nan")
    out["n_pixels"] = float(n_eval)
    return out


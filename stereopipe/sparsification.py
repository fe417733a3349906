"""Confidence quality as a number: sparsification curves of a disparity map against ground truth.

Keep the fraction ``f`` of ground-truth pixels the matcher is most confident about and measure the error
of those: a confidence that ranks errors well gives a curve that falls fast as ``f`` shrinks. The
*oracle* curve keeps pixels by their true error (the best any confidence can do); the area between the
two (AUSE) is 0 for a perfect confidence. Pixels without a prediction count as bad and as the least
confident. Error = bad-2 (percent of kept pixels more than 2 px off).
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Kept fractions at which the curve is sampled, from 5 % to all pixels.
FRACTIONS: tuple[float, ...] = tuple(round(0.05 * i, 2) for i in range(1, 21))


def _curve(bad: np.ndarray, order: np.ndarray, fractions: tuple[float, ...]) -> list[float]:
    ranked = np.cumsum(bad[order])
    n = len(bad)
    return [100.0 * float(ranked[max(int(round(f * n)), 1) - 1]) / max(int(round(f * n)), 1) for f in fractions]


def sparsification(
    disparity: np.ndarray,
    confidence: np.ndarray,
    gt: np.ndarray,
    valid: np.ndarray | None = None,
    threshold: float = 2.0,
    fractions: tuple[float, ...] = FRACTIONS,
) -> dict[str, Any]:
    """The sparsification curve of one prediction.

    Args:
        disparity: H x W predicted disparity (px, NaN invalid).
        confidence: H x W confidence (higher = more reliable; NaN counts as lowest).
        gt: H x W ground truth (px); ``valid`` (H x W bool) marks the pixels scored (default: finite gt).
        threshold: the bad-pixel threshold (px).

    Returns:
        ``fractions``, ``curve`` and ``oracle`` (bad-``threshold`` % of the kept pixels), ``auc`` and
        ``oracle_auc`` (trapezoidal areas over the fractions, in %) and ``ause`` = auc - oracle_auc.
    """
    v = np.isfinite(gt) if valid is None else (valid & np.isfinite(gt))
    if not v.any():
        nan = float("nan")
        return {"fractions": list(fractions), "curve": [], "oracle": [], "auc": nan, "oracle_auc": nan, "ause": nan}
    err = np.abs(np.asarray(disparity, dtype=np.float64)[v] - np.asarray(gt, dtype=np.float64)[v])
    err = np.nan_to_num(err, nan=np.inf)
    conf = np.nan_to_num(np.asarray(confidence, dtype=np.float64)[v], nan=-np.inf)
    conf[~np.isfinite(err)] = -np.inf
    bad = (err > threshold).astype(np.float64)
    curve = _curve(bad, np.argsort(-conf, kind="stable"), fractions)
    oracle = _curve(bad, np.argsort(err, kind="stable"), fractions)
    auc, oauc = float(np.trapezoid(curve, fractions)), float(np.trapezoid(oracle, fractions))
    return {"fractions": list(fractions), "curve": curve, "oracle": oracle, "auc": auc, "oracle_auc": oauc,
            "ause": auc - oauc}

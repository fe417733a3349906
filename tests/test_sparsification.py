"""Sparsification curves: a confidence that ranks errors perfectly has AUSE 0; a random one does not."""

from __future__ import annotations

import numpy as np
import pytest

from stereopipe.sparsification import FRACTIONS, sparsification


def _scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    gt = rng.uniform(0, 50, size=(60, 80))
    err = np.where(rng.random(gt.shape) < 0.3, rng.uniform(3, 20, gt.shape), rng.normal(0, 0.3, gt.shape))
    return gt + err, gt


def test_perfect_confidence_has_zero_ause_and_random_does_not():
    pred, gt = _scene()
    err = np.abs(pred - gt)
    perfect = sparsification(pred, -err, gt)
    assert perfect["ause"] == pytest.approx(0.0, abs=1e-9)
    assert perfect["curve"][-1] == pytest.approx(100 * (err > 2).mean())
    assert perfect["curve"][0] == 0.0  # the most confident 5 % are all good
    rand = sparsification(pred, np.random.default_rng(1).random(gt.shape), gt)
    assert rand["ause"] > 10.0
    assert rand["curve"][-1] == pytest.approx(perfect["curve"][-1])  # all pixels kept: same error
    assert len(rand["curve"]) == len(FRACTIONS)
    assert all(a >= b - 1e-9 for a, b in zip(rand["curve"], rand["oracle"], strict=True))


def test_missing_predictions_count_as_bad_and_least_confident():
    pred, gt = _scene()
    pred[:, :8] = np.nan  # 10 % of the pixels without a prediction, given top confidence
    conf = np.ones_like(gt)
    r = sparsification(pred, conf, gt)
    assert r["curve"][-1] >= 10.0 and r["curve"][0] < 40.0
    empty = sparsification(pred, conf, np.full_like(gt, np.nan))
    assert empty["curve"] == [] and np.isnan(empty["auc"])

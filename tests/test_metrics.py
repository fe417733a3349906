"""Disparity metrics against hand-computed values and against kornia.metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from kornia.metrics import kitti_d1_error, mean_absolute_disparity_error, mean_bad_pixel_error

from cfpnet.metrics import METRIC_KEYS, bad_pixel_rate, compute_metrics, d1_error, density, epe

NAN = float("nan")

# 2 x 4 ground truth with one unknown pixel; prediction with one hole.
GT = np.array([[10.0, 20.0, 100.0, NAN], [4.0, 50.0, 30.0, 8.0]], dtype=np.float32)
PRED = np.array([[10.4, 23.5, 104.0, 7.0], [NAN, 51.5, 30.0, 5.0]], dtype=np.float32)
# errors on the 7 pixels with GT: 0.4, 3.5, 4.0, (hole), 1.5, 0.0, 3.0  -> 6 valid predictions


def test_epe_hand_computed() -> None:
    assert epe(PRED, GT) == pytest.approx((0.4 + 3.5 + 4.0 + 1.5 + 0.0 + 3.0) / 6, rel=1e-6)


def test_bad_pixel_rates_hand_computed() -> None:
    # > 1 px: 3.5, 4.0, 1.5, 3.0 bad; the hole counts as bad by default -> 5 of 7
    assert bad_pixel_rate(PRED, GT, 1.0) == pytest.approx(5 / 7)
    assert bad_pixel_rate(PRED, GT, 1.0, invalid_as_bad=False) == pytest.approx(4 / 6)
    # strictly greater: error 3.0 is not bad at threshold 3
    assert bad_pixel_rate(PRED, GT, 3.0, invalid_as_bad=False) == pytest.approx(2 / 6)
    assert bad_pixel_rate(PRED, GT, 0.5) == pytest.approx(5 / 7)


def test_d1_hand_computed() -> None:
    # > 3 px and > 5 %: 3.5 on 20 (17.5 %) yes; 4.0 on 100 (4 %) no; 3.0 not > 3 -> 1 outlier + hole
    assert d1_error(PRED, GT) == pytest.approx(2 / 7)
    assert d1_error(PRED, GT, invalid_as_bad=False) == pytest.approx(1 / 6)


def test_density_and_mask() -> None:
    assert density(PRED, GT) == pytest.approx(6 / 7)
    mask = np.array([[1, 1, 0, 1], [0, 0, 1, 1]], dtype=bool)  # evaluates errors 0.4, 3.5, 0.0, 3.0
    assert density(PRED, GT, mask) == 1.0
    assert epe(PRED, GT, mask) == pytest.approx((0.4 + 3.5 + 0.0 + 3.0) / 4, rel=1e-6)
    assert bad_pixel_rate(PRED, GT, 2.0, mask) == pytest.approx(2 / 4)


def test_compute_metrics_keys_and_values() -> None:
    m = compute_metrics(PRED, GT)
    assert set(METRIC_KEYS) <= set(m)
    assert m["n_pixels"] == 7
    assert m["bad-2"] == pytest.approx(4 / 7)  # 3.5, 4.0, 3.0 and the hole
    assert m["bad-4"] == pytest.approx(1 / 7)  # only the hole (4.0 is not > 4)
    assert m["d1"] == pytest.approx(d1_error(PRED, GT))
    m2 = compute_metrics(PRED, GT, invalid_as_bad=False)
    assert m2["bad-2"] == pytest.approx(3 / 6)
    assert m2["epe"] == m["epe"]


def test_empty_region_is_nan() -> None:
    m = compute_metrics(PRED, GT, mask=np.zeros_like(GT, dtype=bool))
    assert all(math.isnan(m[k]) for k in METRIC_KEYS)


def test_shape_mismatch_raises() -> None:
    with pytest.raises(ValueError, match="shape"):
        epe(PRED, GT[:, :3])


def test_torch_and_numpy_agree_on_batches() -> None:
    g = torch.Generator().manual_seed(0)
    gt = torch.rand(2, 1, 30, 40, generator=g) * 60
    pred = gt + torch.randn(2, 1, 30, 40, generator=g) * 2.5
    pred[0, 0, :5] = float("nan")
    gt[1, 0, :, :3] = float("nan")
    a = compute_metrics(pred, gt)
    b = compute_metrics(pred.numpy(), gt.numpy())
    assert a == pytest.approx(b, nan_ok=True)


@pytest.mark.parametrize("seed", [0, 1])
def test_agrees_with_kornia(seed: int) -> None:
    """With every prediction valid, our rates equal kornia's on the same valid mask."""
    g = torch.Generator().manual_seed(seed)
    gt = 1 + torch.rand(3, 50, 60, generator=g) * 80
    pred = gt + torch.randn(3, 50, 60, generator=g) * 3
    valid = torch.rand(3, 50, 60, generator=g) > 0.3
    gt_nan = torch.where(valid, gt, torch.full_like(gt, float("nan")))
    assert epe(pred, gt_nan) == pytest.approx(float(mean_absolute_disparity_error(pred, gt, valid)), rel=1e-5)
    for t in (0.5, 1.0, 3.0):
        expected = float(mean_bad_pixel_error(pred, gt, t, valid))
        assert bad_pixel_rate(pred, gt_nan, t) == pytest.approx(expected)
    assert d1_error(pred, gt_nan) == pytest.approx(float(kitti_d1_error(pred, gt, valid_mask=valid)))
    # with holes and invalid_as_bad=False, kornia on (valid & finite prediction) gives the same numbers
    pred_holes = pred.clone()
    pred_holes[:, ::7] = float("nan")
    both = valid & torch.isfinite(pred_holes)
    assert d1_error(pred_holes, gt_nan, invalid_as_bad=False) == pytest.approx(
        float(kitti_d1_error(torch.nan_to_num(pred_holes), gt, valid_mask=both))
    )
    assert bad_pixel_rate(pred_holes, gt_nan, 1.0, invalid_as_bad=False) == pytest.approx(
        float(mean_bad_pixel_error(torch.nan_to_num(pred_holes), gt, 1.0, both))
    )


def test_torch_branch_matches_numpy_branch(monkeypatch: pytest.MonkeyPatch) -> None:
    """The code path used for accelerator tensors (kept in torch) gives the numpy path's numbers."""
    import cfpnet.metrics as metrics

    g = torch.Generator().manual_seed(3)
    gt = torch.rand(2, 20, 30, generator=g) * 50
    pred = gt + torch.randn(2, 20, 30, generator=g) * 2
    pred[:, :3] = float("nan")
    gt[0, :, :4] = float("nan")
    mask = torch.rand(2, 20, 30, generator=g) > 0.2
    expected = compute_metrics(pred.numpy(), gt.numpy(), mask.numpy())
    monkeypatch.setattr(
        metrics, "_as_array", lambda x: x.detach().float() if isinstance(x, torch.Tensor) else x
    )
    got = metrics.compute_metrics(pred, gt, mask)
    assert got == pytest.approx(expected, nan_ok=True)

"""The synthetic scene generator: exact ground truth, reproducibility; and the augmentations.

Its speed is measured by ``benchmarks/bench_synthetic.py``, not asserted here.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from cfpnet.data.augment import ColorJitter, OccludeRight, RandomCrop, training_augmentation
from cfpnet.data.synthetic import SyntheticConfig, SyntheticStereo

SMALL = {"height": 96, "width": 128, "max_disparity": 32.0}


def _warp_error(right: np.ndarray, left: np.ndarray, disp: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per-pixel |right(x - d) - left(x)| (bilinear, mean over channels) on ``mask``."""
    h, w = disp.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    warped = cv2.remap(
        right, xs - disp.astype(np.float32), ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    return np.abs(warped - left).mean(-1)[mask]


@pytest.mark.parametrize("index", [0, 1, 2])
def test_integer_fronto_parallel_scenes_warp_exactly(index: int) -> None:
    """Integer disparities: right[y, x - d] equals left[y, x] bit for bit on every non-occluded pixel."""
    ds = SyntheticStereo(seed=7, config=SyntheticConfig(photometric=False, integer_fronto=True, **SMALL))
    sc = ds.scene(index)
    ys, xs = np.nonzero(sc.noc)
    d = sc.disparity[ys, xs]
    assert np.all(d == np.round(d))
    np.testing.assert_array_equal(sc.right[ys, xs - d.astype(int)], sc.left[ys, xs])
    assert 0.4 < sc.noc.mean() < 0.99  # occlusions exist and are excluded, not everything


@pytest.mark.parametrize("index", [0, 1, 2, 3])
def test_slanted_scenes_warp_to_the_left_view(index: int) -> None:
    """Slanted planes: the GT warp reproduces the left view up to bilinear texture interpolation, far
    better than the GT shifted by one pixel (which would pass if the GT were wrong by a pixel)."""
    ds = SyntheticStereo(seed=11, config=SyntheticConfig(photometric=False, **SMALL))
    sc = ds.scene(index)
    assert (sc.layer_left != 0).any()
    err = _warp_error(sc.right, sc.left, sc.disparity, sc.noc)
    err_shift = _warp_error(sc.right, sc.left, sc.disparity + 1.0, sc.noc)
    assert err.mean() < 0.01 and np.percentile(err, 90) < 0.02
    assert err.mean() < 0.4 * err_shift.mean()


def test_occluded_pixels_do_not_warp() -> None:
    """The noc mask is not trivially all-true: on occluded pixels the GT warp does not reproduce the left."""
    ds = SyntheticStereo(seed=7, config=SyntheticConfig(photometric=False, integer_fronto=True, **SMALL))
    errs = []
    for i in range(3):
        sc = ds.scene(i)
        errs.append(_warp_error(sc.right, sc.left, sc.disparity, ~sc.noc & (sc.layer_left >= 0)))
    assert np.concatenate(errs).mean() > 0.03


def test_reproducible_and_distinct() -> None:
    ds = SyntheticStereo(seed=5, config=SyntheticConfig(**SMALL))
    b = ds[2]
    a = ds[1]
    again = SyntheticStereo(seed=5, config=SyntheticConfig(**SMALL))[1]
    for k in ("left", "right", "disparity"):
        assert torch.equal(a[k], again[k])
    assert not torch.equal(a["disparity"], b["disparity"])
    assert not torch.equal(a["left"], SyntheticStereo(seed=6, config=SyntheticConfig(**SMALL))[1]["left"])


def test_sample_convention_and_range() -> None:
    cfg = SyntheticConfig(vertical_shift_prob=1.0, **SMALL)
    s = SyntheticStereo(seed=1, config=cfg)[0]
    assert s["left"].shape == (3, 96, 128) and s["left"].dtype == torch.uint8
    d = s["disparity"]
    assert d.dtype == torch.float32 and bool(s["valid"].all())
    assert float(d.min()) >= cfg.min_disparity - 1e-4 and float(d.max()) < cfg.max_disparity
    assert s["masks"]["noc"].dtype == torch.bool and 0 < abs(s["meta"]["vertical_shift_px"]) <= 1.0


def test_photometric_changes_differ_between_views() -> None:
    ds = SyntheticStereo(seed=2, config=SyntheticConfig(integer_fronto=True, **SMALL))
    s, sc = ds[0], ds.scene(0)
    clean_left = torch.from_numpy(np.rint(sc.left * 255).astype(np.uint8).transpose(2, 0, 1))
    assert (s["left"].float() - clean_left.float()).abs().mean() > 1.0


def test_crop_keeps_disparity_consistent() -> None:
    ds = SyntheticStereo(seed=7, config=SyntheticConfig(photometric=False, integer_fronto=True, **SMALL))
    s = ds[0]
    g = torch.Generator().manual_seed(0)
    c = RandomCrop(64, 80, generator=g)(s)
    x0, y0, w, h = c["meta"]["crop"]
    assert torch.equal(c["disparity"], s["disparity"][y0 : y0 + h, x0 : x0 + w])
    assert torch.equal(c["masks"]["noc"], s["masks"]["noc"][y0 : y0 + h, x0 : x0 + w])
    # the crop still satisfies right[x - d] = left[x] where the match stays inside the crop
    left, right, d, noc = c["left"], c["right"], c["disparity"].long(), c["masks"]["noc"]
    ys, xs = torch.nonzero(noc & (torch.arange(w) - d >= 0), as_tuple=True)
    assert len(ys) > 100 and torch.equal(right[:, ys, xs - d[ys, xs]], left[:, ys, xs])
    padded = RandomCrop(128, 160, generator=g)(s)
    assert padded["disparity"].shape == (128, 160) and torch.isnan(padded["disparity"][100:]).all()


def test_jitter_and_occlusion() -> None:
    s = SyntheticStereo(seed=3, config=SyntheticConfig(**SMALL))[0]
    g = torch.Generator().manual_seed(1)
    sym = ColorJitter(asymmetric_prob=0.0, generator=g)(s)
    assert (
        sym["left"].dtype == torch.float32 and 0 <= float(sym["left"].min()) and float(sym["left"].max()) <= 1
    )
    asym = ColorJitter(brightness=0.5, asymmetric_prob=1.0, generator=g)(s)
    ratio_l = asym["left"].mean() / (s["left"].float().mean() / 255)
    ratio_r = asym["right"].mean() / (s["right"].float().mean() / 255)
    assert abs(float(ratio_l - ratio_r)) > 1e-3
    occ = OccludeRight(prob=1.0, size=(10, 20), generator=g)(s)
    x0, y0, pw, ph = occ["meta"]["right_occlusions"][0]
    patch = occ["right"][:, y0 : y0 + ph, x0 : x0 + pw]
    assert torch.allclose(patch, patch[:, :1, :1].expand_as(patch))
    assert torch.equal(occ["disparity"], s["disparity"]) and torch.equal(occ["left"] * 255, s["left"].float())
    out = training_augmentation(64, 64, generator=g)(s)
    assert out["left"].shape == (3, 64, 64) and out["disparity"].shape == (64, 64)


# -- the realistic style -------------------------------------------------------------------------------

REALISTIC = {"style": "realistic", "photometric": False, "height": 128, "width": 160, "max_disparity": 64.0}


@pytest.mark.parametrize("index", [0, 1, 2, 3, 4, 5])
def test_realistic_scenes_warp_to_the_left_view(index: int) -> None:
    """Curved, thin, road and textureless layers keep exact GT: the GT warp reproduces the left view on
    non-occluded pixels up to bilinear texture interpolation, far better than the GT shifted by 1 px."""
    ds = SyntheticStereo(seed=21, config=SyntheticConfig(**REALISTIC))
    sc = ds.scene(index)
    err = _warp_error(sc.right, sc.left, sc.disparity, sc.noc)
    err_shift = _warp_error(sc.right, sc.left, sc.disparity + 1.0, sc.noc)
    assert err.mean() < 0.012 and np.percentile(err, 90) < 0.03
    assert err.mean() < 0.5 * err_shift.mean()
    assert np.isfinite(sc.disparity).all()
    assert sc.disparity.min() >= 0.5 and sc.disparity.max() < 64.0


def test_curved_layer_inverse_mapping_is_exact() -> None:
    """A quadric layer's right-view inverse ``x_l - d(x_l, y) = x_r`` is solved to float64 rounding."""
    from cfpnet.data.synthetic import Layer

    layer = Layer(0.05, -0.02, 30.0, "ellipse", {"cx": 80.0, "cy": 60.0, "rx": 40.0, "ry": 30.0, "theta": 0.0},
                  quadric=(6.0, 0.5, -0.3, 0.2, 80.0, 60.0, 40.0))
    ys, xs = np.mgrid[30:90, 40:120].astype(np.float64)
    xr = xs - layer.disparity(xs, ys)
    np.testing.assert_allclose(layer.to_left(xr, ys), xs, atol=1e-6)


def test_realistic_style_has_its_features_and_planar_is_the_default() -> None:
    assert SyntheticConfig().style == "planar" and SyntheticConfig().road_prob == 0.0
    cfg = SyntheticConfig(**{**REALISTIC, "road_prob": 0.5})
    ds = SyntheticStereo(seed=5, config=cfg)
    kinds = {"road": 0, "curved": 0, "thin": 0, "specular": 0}
    top = []
    for i in range(12):
        layers = ds.scene(i).layers
        road = any(layer.kind == "plane" for layer in layers)
        kinds["road"] += road
        kinds["curved"] += any(layer.quadric is not None for layer in layers)
        kinds["specular"] += any(layer.specular for layer in layers)
        kinds["thin"] += any(layer.kind == "polygon" and min(np.ptp(layer.params["vx"]), np.ptp(layer.params["vy"])) < 9
                             for layer in layers)
        if road:
            top.append(float(ds.scene(i).disparity.max()))
    assert all(v > 0 for v in kinds.values()), kinds
    assert max(top) > 0.7 * 64  # the ground plane reaches far into the disparity range
    s = ds[0]  # photometric, specular and vignetting paths run
    assert s["left"].shape == (3, 128, 160)

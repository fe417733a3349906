"""SGMMatcher: output convention, modes, LR check, WLS, range derivation, vertical rigs, the factory."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from calib.model import StereoCalibration
from cfpnet.data.disparity_io import read_disparity, read_pfm
from cfpnet.metrics import bad_pixel_rate, density
from stereopipe.config import SGMParams
from stereopipe.errors import ConfigError, InputError
from stereopipe.frame import StereoFrame
from stereopipe.geometry import RectifiedGeometry
from stereopipe.matchers import DisparityStage, SGMMatcher, disparity_range, make_matcher
from stereopipe.matchers.range import DisparityRange, round_up
from stereopipe.matchers.sgm import fill_background, local_agreement
from tests.conftest import data_path


def _rgb(path) -> np.ndarray:
    return np.ascontiguousarray(cv2.imread(str(path), cv2.IMREAD_COLOR)[..., ::-1])


@pytest.fixture(scope="module")
def venus():
    p = data_path("middlebury2001", "venus")
    return _rgb(p / "imL.png"), _rgb(p / "imR.png"), read_disparity(p / "groundtruth.png", 8)


def _geometry(f: float, baseline: float, size: tuple[int, int], doffs: float = 0.0) -> RectifiedGeometry:
    w, h = size
    K1 = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    K2 = K1.copy()
    K2[0, 2] += doffs
    calib = StereoCalibration(K1, np.zeros(5), K2, np.zeros(5), np.eye(3), [-baseline, 0, 0], size)
    return RectifiedGeometry.from_rectified_calibration(calib)


def test_output_is_float_pixels_with_nan_invalid(venus) -> None:
    left, right, gt = venus
    res = SGMMatcher(fill_holes=False).match(left, right, max_disparity=20)
    d = res.disparity
    assert d.dtype == np.float32 and d.shape == gt.shape
    assert np.isnan(d).any() and np.nanmax(d) < 32  # NaN holes, pixels (not x16 fixed point)
    unpadded = SGMMatcher(fill_holes=False, pad_border=False).match(left, right, max_disparity=20).disparity
    assert np.all(np.isnan(unpadded[:, :16]))  # OpenCV alone: no match left of the search range
    band = np.isfinite(d[:, :16])  # padded (default): matched where the block's match lies in the image
    assert band.mean() > 0.2 and bad_pixel_rate(d[:, :16], gt[:, :16], 1.0, invalid_as_bad=False) < 0.05
    assert bad_pixel_rate(d, gt, 1.0, invalid_as_bad=False) < 0.05  # sub-pixel values right where valid
    assert not np.allclose(d[np.isfinite(d)] % 1, 0)  # sub-pixel, not integers
    filled = SGMMatcher().match(left, right, max_disparity=20)
    assert np.isfinite(filled.disparity).all()
    assert filled.info["density_lr"] == pytest.approx(res.info["density"], abs=1e-6)  # matched, then LR-checked
    assert filled.info["filled_fraction"] == pytest.approx(1 - res.info["density"], abs=1e-6)


@pytest.mark.parametrize("mode", ["sgbm", "hh", "sgbm_3way", "hh4"])
def test_all_modes_match_venus(venus, mode: str) -> None:
    left, right, gt = venus
    res = SGMMatcher(mode=mode).match(left, right, max_disparity=20)
    assert res.info["mode"] == mode
    assert bad_pixel_rate(res.disparity, gt, 2.0) < 0.06


def test_penalties_scale_with_channels_and_block() -> None:
    m = SGMMatcher(block_size=7, p1=8, p2=32)
    rng = disparity_range(100, max_disparity=16)
    sgbm = m.create(rng, channels=3)
    assert (sgbm.getP1(), sgbm.getP2()) == (8 * 3 * 49, 32 * 3 * 49)
    assert m.create(rng, channels=1).getP1() == 8 * 49


def test_lr_check_trades_density_for_accuracy(venus) -> None:
    left, right, gt = venus
    base = SGMMatcher(fill_holes=False, disp12_max_diff=-1, lr_check=False).match(left, right, max_disparity=20)
    lr = SGMMatcher(fill_holes=False, disp12_max_diff=-1, lr_check=True).match(left, right, max_disparity=20)
    assert lr.info["density_lr"] < lr.info["density_raw"]
    assert density(lr.disparity, gt) < density(base.disparity, gt)
    e_base = bad_pixel_rate(base.disparity, gt, 1.0, invalid_as_bad=False)
    e_lr = bad_pixel_rate(lr.disparity, gt, 1.0, invalid_as_bad=False)
    assert e_lr < e_base


def test_wls_filter_dense_and_accurate(venus) -> None:
    left, right, gt = venus
    res = SGMMatcher(wls=True, fill_holes=False).match(left, right, max_disparity=20)
    assert res.info["wls"] and "wls" in res.info["timings"]
    raw = SGMMatcher(fill_holes=False).match(left, right, max_disparity=20)
    assert density(res.disparity, gt) > 0.99 > density(raw.disparity, gt)  # the left band too
    assert bad_pixel_rate(res.disparity, gt, 2.0) < bad_pixel_rate(raw.disparity, gt, 2.0) - 0.02
    assert bad_pixel_rate(res.disparity, gt, 2.0, invalid_as_bad=False) < 0.02
    assert np.all((res.confidence >= 0) & (res.confidence <= 1))


def test_range_from_depth_range_and_ndisp() -> None:
    g = _geometry(f=1000.0, baseline=0.1, size=(640, 480), doffs=4.0)
    r = disparity_range(640, g, depth_range=(1.0, 10.0))  # d = 100/z - 4: 96 .. 6
    assert (
        r.min_disparity == 6 and r.num_disparities == round_up(96 - 6 + 1) == 96 and r.source == "depth_range"
    )
    assert r.max_disparity >= 96
    assert disparity_range(640, g, depth_range=(1.0, None)).min_disparity == 0
    assert disparity_range(640, g, max_disparity=70, depth_range=(1.0, 10.0)).num_disparities == 80
    assert disparity_range(640, ndisp=73).num_disparities == 80
    with pytest.raises(ConfigError):
        disparity_range(640, None, depth_range=(1.0, 2.0))
    with pytest.raises(ConfigError):
        disparity_range(640, g, depth_range=(5.0, 2.0))


def test_nonsense_ndisp_is_clamped_with_a_warning() -> None:
    """ETH3D's calib.txt says ndisp = width; the matcher must still work (on the real ETH3D pair)."""
    p = data_path("eth3d", "playground_1l")
    left, right, gt = _rgb(p / "im0.png"), _rgb(p / "im1.png"), read_pfm(p / "disp0.pfm")
    w = left.shape[1]
    assert w == 941
    r = disparity_range(w, ndisp=941)
    assert r.num_disparities < w and r.warnings and "ndisp" in r.warnings[0]
    big = disparity_range(w, ndisp=900)  # < width but > width / 2: clamped
    assert big.num_disparities <= w // 2 and big.warnings
    small = left[::2, ::2].copy(), right[::2, ::2].copy()  # keep the test fast: half size
    with pytest.warns(UserWarning, match="ndisp"):
        res = SGMMatcher(ndisp=small[0].shape[1]).match(*small)
    assert res.info["warnings"] and res.info["num_disparities"] < small[0].shape[1]
    gt_half = gt[::2, ::2] / 2
    assert bad_pixel_rate(res.disparity, gt_half, 2.0) < 0.2


def test_vertical_rig_matches_transposed_pair(venus) -> None:
    left, right, _ = venus
    g = _geometry(1000.0, 0.1, (left.shape[0], left.shape[1]))
    g.vertical = True
    top, bottom = (
        np.ascontiguousarray(left.transpose(1, 0, 2)),
        np.ascontiguousarray(right.transpose(1, 0, 2)),
    )
    res_v = SGMMatcher().match(top, bottom, g, max_disparity=20)
    res_h = SGMMatcher().match(left, right, max_disparity=20)
    np.testing.assert_array_equal(res_v.disparity, res_h.disparity.T)


def test_helpers_fill_and_agreement() -> None:
    d = np.array([[np.nan, 5, np.nan, np.nan, 9, np.nan]], dtype=np.float32)
    np.testing.assert_array_equal(fill_background(d), [[5, 5, 5, 5, 9, 9]])  # background (smaller) side
    flat = np.full((11, 11), 3.0, dtype=np.float32)
    flat[3, 3] = 20.0
    a = local_agreement(flat)
    assert a[3, 3] == 0.0 and a[0, 0] < 1.0 and a[7, 7] == 1.0 and a[4, 4] == pytest.approx(23 / 24)


def test_disparity_stage_and_factory(venus) -> None:
    left, right, gt = venus
    matcher = make_matcher("sgm", mode="hh4", lr_check=True)
    assert isinstance(matcher, SGMMatcher) and matcher.params.mode == "hh4"
    frame = DisparityStage(matcher, max_disparity=20)(StereoFrame(left=left, right=right))
    assert frame.disparity.shape == gt.shape and frame.info["disparity"]["method"] == "sgm"
    assert frame.confidence.shape == gt.shape and "disparity" in frame.timings
    with pytest.raises(ConfigError, match="method: expected one of sgm, cfpnet, fusion, auto, compare, got 'nope'"):
        make_matcher("nope")
    with pytest.raises(ConfigError, match="unknown option 'blocksize'.*or an option of sgm: mode, block_size"):
        make_matcher("sgm", blocksize=5)
    with pytest.raises(ConfigError):
        SGMMatcher(mode="fast")
    with pytest.raises(ConfigError):
        SGMMatcher(block_size=4)
    with pytest.raises(InputError):
        SGMMatcher().match(left, right[:, :-1])
    with pytest.raises(InputError, match="the disparity stage needs both a left and a right image"):
        DisparityStage(matcher)(StereoFrame(left=None, right=None))  # was an AttributeError on .shape
    with pytest.raises(InputError):
        SGMMatcher().match(left.astype(np.float32), right)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        SGMMatcher().match(left, right, max_disparity=20)  # a sane range warns about nothing


def test_sgm_params_are_validated_once_and_shape_the_matcher(venus) -> None:
    left, right, _ = venus
    params = SGMParams(mode="HH4", block_size=7, lr_check=True)
    assert params.mode == "hh4"  # normalised on construction
    m = SGMMatcher(params)
    assert m.params is params
    # keyword fields are a shorthand for the same params (one definition: SGMParams)
    assert SGMMatcher(mode="hh4", block_size=7, lr_check=True).params == params
    assert SGMMatcher(params, fill_holes=False).params == SGMParams(mode="hh4", block_size=7, lr_check=True,
                                                                     fill_holes=False)
    a = SGMMatcher(params).match(left, right, max_disparity=20)
    b = SGMMatcher(mode="hh4", block_size=7, lr_check=True).match(left, right, max_disparity=20)
    np.testing.assert_array_equal(a.disparity, b.disparity)
    assert a.info["mode"] == "hh4" and a.info["lr_check"] is True
    bad = {
        "block_size": (4, "sgm.block_size: expected an odd integer in 1..255, got 4"),
        "mode": ("fast", "sgm.mode: expected one of sgbm, hh, sgbm_3way, hh4, got 'fast'"),
        "lr_check": ("yes", "sgm.lr_check: expected true or false, got 'yes'"),
        "lr_tolerance": (0, "sgm.lr_tolerance: expected a number > 0, got 0"),
        "uniqueness_ratio": (-1, "sgm.uniqueness_ratio: expected an integer >= 0, got -1"),
    }
    for name, (value, message) in bad.items():
        with pytest.raises(ConfigError) as err:
            SGMParams(**{name: value})
        assert str(err.value) == message
    with pytest.raises(ConfigError, match="0 < p1 < p2"):
        SGMParams(p1=40, p2=32)
    with pytest.raises(ConfigError, match="unknown option 'blocksize'"):
        SGMMatcher(blocksize=5)
    with pytest.raises(AttributeError):  # frozen: validated once, changed only through replace()
        params.block_size = 4  # type: ignore[misc]
    with pytest.raises(ConfigError, match="block_size"):
        params.replace(block_size=4)


def test_pad_border_matches_the_left_band_opencv_leaves_unmatched() -> None:
    """OpenCV's SGBM leaves the first num_disparities columns unmatched (step 5 only fills them from the
    right); with pad_border they are matched over the disparities that stay inside the right image, and
    the band's error drops while the rest of the image is unchanged."""
    p = data_path("middlebury2003", "teddy")
    left, right = _rgb(p / "im2.png"), _rgb(p / "im6.png")
    gt = read_disparity(p / "disp2.png", 4)
    plain = SGMMatcher(pad_border=False, lr_check=False).match(left, right, max_disparity=64)
    padded = SGMMatcher(lr_check=False).match(left, right, max_disparity=64)
    n = plain.info["num_disparities"]
    assert padded.info["pad_border"] and not plain.info["pad_border"]
    assert plain.info["density_raw"] < padded.info["density_raw"]
    band = np.zeros_like(gt, dtype=bool)
    band[:, :n] = True
    band &= np.isfinite(gt) & (gt > 0)
    err_plain = np.abs(plain.disparity - gt)[band]
    err_padded = np.abs(padded.disparity - gt)[band]
    assert (err_padded > 1).mean() < 0.5 * (err_plain > 1).mean()
    rest = np.zeros_like(band)
    rest[:, 2 * n :] = True
    same = np.isclose(plain.disparity[rest], padded.disparity[rest], atol=1e-6, equal_nan=True)
    assert same.mean() > 0.99


def test_pad_border_with_negative_min_disparity_matches_both_edges(venus) -> None:
    """A window reaching below 0 px (doffs > 0 rigs) leaves a band on the right too; both are matched."""
    left, right, _ = venus
    res = SGMMatcher(fill_holes=False)._match(left, right, DisparityRange(-16, 48, "test"), 3)
    plain = SGMMatcher(fill_holes=False, pad_border=False)._match(left, right, DisparityRange(-16, 48, "test"), 3)
    assert np.isnan(plain[0][:, -16:]).all() and np.isnan(plain[0][:, :32]).all()
    assert np.isfinite(res[0][:, -16:]).mean() > 0.5 and np.isfinite(res[0][:, :32]).mean() > 0.5

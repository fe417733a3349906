"""SGM's photometric input (``SGMParams.photometric``): local-contrast normalisation and the auto choice."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cfpnet.data.disparity_io import read_disparity, read_pfm
from cfpnet.metrics import bad_pixel_rate
from stereopipe.config import SGMParams
from stereopipe.errors import ConfigError
from stereopipe.images import read_image
from stereopipe.matchers import SGMMatcher
from stereopipe.matchers.photometric import normalize_contrast
from tests.conftest import data_path


@pytest.fixture(scope="module")
def teddy():
    p = data_path("middlebury2003", "teddy")
    return read_image(p / "im2.png"), read_image(p / "im6.png"), read_disparity(p / "disp2.png", 4)


def _relit(img: np.ndarray) -> np.ndarray:
    """A darker exposure with another gamma and a light falling off across the image (uint8)."""
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    light = 1.0 + 0.6 * np.sin(6.0 * xx / w) * np.cos(3.0 * yy / h)
    x = (img.astype(np.float32) / 255.0) ** 1.6 * 0.5 * light[..., None]
    return np.clip(np.rint(x * 255.0), 0, 255).astype(np.uint8)


def _bad2(disparity: np.ndarray, gt: np.ndarray) -> float:
    valid = np.isfinite(gt) & (gt > 0)
    return float(bad_pixel_rate(disparity, gt, 2.0, valid, invalid_as_bad=True))


def test_normalize_contrast_cancels_a_gain_and_offset_in_its_normalised_part() -> None:
    """The normalised term is the same for ``x`` and ``g·x + o``: only the raw share (1 - MIX) differs."""
    from stereopipe.matchers import photometric as ph

    rng = np.random.default_rng(0)
    x = cv2.GaussianBlur(rng.uniform(40, 160, (64, 80)).astype(np.float32), (0, 0), 1.5)
    a = normalize_contrast(np.rint(x).astype(np.uint8)).astype(np.float32)
    b = normalize_contrast(np.rint(0.5 * x + 30).astype(np.uint8)).astype(np.float32)
    # remove the raw share; what is left is the normalised term, equal up to rounding and EPS
    na = (a - (1 - ph.MIX) * np.rint(x)) / ph.MIX
    nb = (b - (1 - ph.MIX) * np.rint(0.5 * x + 30)) / ph.MIX
    assert np.median(np.abs(na - nb)) < 6.0
    assert np.median(np.abs(np.rint(x) - np.rint(0.5 * x + 30))) >= 15  # while the images differ a lot
    assert normalize_contrast(np.zeros((5, 5, 3), np.uint8)).shape == (5, 5, 3)


def test_auto_recovers_a_relit_right_view(teddy) -> None:
    """A right view darker, with another gamma and a light gradient: raw SGBM loses many matches; auto
    takes the normalised input and keeps most of the accuracy of the unchanged pair."""
    left, right, gt = teddy
    relit = _relit(right)
    clean = _bad2(SGMMatcher(photometric="raw").match(left, right, max_disparity=64).disparity, gt)
    raw = _bad2(SGMMatcher(photometric="raw").match(left, relit, max_disparity=64).disparity, gt)
    res = SGMMatcher().match(left, relit, max_disparity=64)
    auto = _bad2(res.disparity, gt)
    assert res.info["photometric_used"] == "normalized"
    assert raw > clean + 0.05, (clean, raw)
    assert auto < raw - 0.04 and auto < clean + 0.03, (clean, raw, auto)


def test_auto_keeps_the_input_with_more_checked_matches(teddy) -> None:
    """``auto`` is exactly the explicit run of the input it reports, which is the one with the larger
    checked-match density; ties go to the raw images."""
    left, right, _ = teddy
    res = SGMMatcher().match(left, right, max_disparity=64)
    dens = res.info["density_raw_by_input"]
    assert set(dens) == {"raw", "normalized"} and res.info["photometric"] == "auto"
    used = res.info["photometric_used"]
    other = "normalized" if used == "raw" else "raw"
    assert dens[used] >= dens[other]
    alone = SGMMatcher(photometric=used).match(left, right, max_disparity=64)
    np.testing.assert_array_equal(alone.disparity, res.disparity)
    np.testing.assert_array_equal(alone.confidence, res.confidence)
    assert list(alone.info["density_raw_by_input"]) == [used]
    assert res.info["density_raw"] == dens[used]


def test_auto_on_a_real_pair_with_other_lighting() -> None:
    """Middlebury 2014 PianoL: the right view was taken under other lighting (quarter size)."""
    p = data_path("middlebury2014_q", "PianoL")
    left, right = read_image(p / "im0.png"), read_image(p / "im1.png")
    gt = read_pfm(p / "disp0GT.pfm")
    raw = _bad2(SGMMatcher(photometric="raw").match(left, right, max_disparity=96).disparity, gt)
    res = SGMMatcher().match(left, right, max_disparity=96)
    assert res.info["photometric_used"] == "normalized"
    assert _bad2(res.disparity, gt) < raw - 0.04, raw


def test_photometric_option_is_validated() -> None:
    assert SGMParams(photometric="RAW").photometric == "raw"
    with pytest.raises(ConfigError, match="sgm.photometric: expected one of auto, raw, normalized"):
        SGMParams(photometric="census")
    with pytest.raises(ConfigError, match="photometric"):
        SGMParams(photometric=1)

"""The network's sub-pixel refinement against the full-resolution matching cost (stereopipe.matchers.subpixel)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stereopipe.errors import MatcherError
from stereopipe.matchers.subpixel import refine_against_cost


def shifted_pair(d: float, h: int = 64, w: int = 160, flat_from: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A textured left image and its right view for a constant disparity ``d`` px (bilinear resampling,
    so ``d`` may be fractional); columns from ``flat_from`` on are one grey level in both views."""
    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (h, w + 32)).astype(np.float32), (0, 0), 1.2)
    xs = np.arange(w, dtype=np.float32)[None, :].repeat(h, 0)
    ys = np.arange(h, dtype=np.float32)[:, None].repeat(w, 1)
    left = cv2.remap(tex, xs + 16, ys, cv2.INTER_LINEAR)
    right = cv2.remap(tex, xs + 16 + d, ys, cv2.INTER_LINEAR)  # right(x - d) = left(x)
    if flat_from is not None:
        left[:, flat_from:] = right[:, flat_from:] = 128.0
    to_rgb = lambda g: np.repeat(np.clip(g, 0, 255).astype(np.uint8)[..., None], 3, axis=2)  # noqa: E731
    return to_rgb(left), to_rgb(right)


def test_a_rough_estimate_moves_to_the_images_sub_pixel_disparity():
    truth = 9.3
    left, right = shifted_pair(truth)
    rng = np.random.default_rng(0)
    # a pixel or so off, smoothly as a network's regression is: one offset per 16 x 16 block
    blocks = rng.uniform(-1.2, 1.2, (left.shape[0] // 16 + 1, left.shape[1] // 16 + 1))
    offsets = np.kron(blocks, np.ones((16, 16)))[: left.shape[0], : left.shape[1]]
    rough = (truth + offsets).astype(np.float32)
    out = refine_against_cost(rough, left, right)
    inner = (slice(4, -4), slice(16, -4))
    before = np.abs(rough[inner] - truth)
    after = np.abs(out[inner] - truth)
    assert np.median(before) > 0.4 and np.median(after) < 0.15
    assert np.mean(after > 1.0) < 0.02 and np.mean(before > 1.0) > 0.1


def test_where_the_cost_cannot_decide_the_estimate_stays_and_nan_stays_nan():
    left, right = shifted_pair(9.0, flat_from=100)
    rough = np.full(left.shape[:2], 8.6, dtype=np.float32)
    rough[:5, :5] = np.nan
    out = refine_against_cost(rough, left, right)
    np.testing.assert_array_equal(out[:, 120:], rough[:, 120:])  # a flat patch has no clear minimum
    assert np.isnan(out[:5, :5]).all()
    assert np.median(np.abs(out[10:-10, 20:90] - 9.0)) < 0.15
    empty = np.full((8, 8), np.nan, dtype=np.float32)
    assert np.isnan(refine_against_cost(empty, left[:8, :8], right[:8, :8])).all()


def test_the_network_matcher_finishes_as_its_weights_say_and_the_fusion_reads_the_raw_estimate():
    from cfpnet.hub import resolve_weights
    from stereopipe.fusion.matcher import LearnedFusionMatcher, default_candidate_matchers
    from stereopipe.matchers.cfpnet import SUBPIXEL_KEY, CFPNetMatcher

    try:
        resolve_weights(None)
    except Exception:  # noqa: BLE001 - no shipped weights in this checkout
        pytest.skip("no shipped CFP-Net weights")
    net = CFPNetMatcher(None)
    assert net.subpixel == net.metadata.get(SUBPIXEL_KEY, "none")
    left, right = shifted_pair(6.0, h=64, w=128)
    raw = CFPNetMatcher(None, subpixel="none").match(left, right, max_disparity=32)
    fine = CFPNetMatcher(None, subpixel="cost").match(left, right, max_disparity=32)
    assert raw.info["subpixel"] == "none" and fine.info["subpixel"] == "cost"
    assert "subpixel_s" in fine.info["timings"]
    inner = (slice(8, -8), slice(40, -8))
    assert np.median(np.abs(fine.disparity[inner] - 6.0)) <= np.median(np.abs(raw.disparity[inner] - 6.0))
    with pytest.raises(MatcherError, match="subpixel must be one of"):
        CFPNetMatcher(None, subpixel="parabola")
    a, sgm = default_candidate_matchers()
    assert a.subpixel == "none"
    fusion = LearnedFusionMatcher(CFPNetMatcher(None, subpixel="cost"), sgm)
    assert fusion.net.subpixel == "none"


def test_the_configuration_names_the_refinement_and_refuses_an_unknown_one():
    from stereopipe.config import CFPNetParams, ConfigError

    assert CFPNetParams().subpixel is None and CFPNetParams(subpixel="none").subpixel == "none"
    with pytest.raises(ConfigError, match="subpixel"):
        CFPNetParams(subpixel="parabola")

"""The fused map's refinement: an image-guided weighted median (stereopipe.fusion.refine)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stereopipe.config import DEFAULT_FUSION_REFINE, DisparityConfig
from stereopipe.errors import ConfigError, MatcherError
from stereopipe.fusion.refine import VOTER_CONFIDENCE, guide_image, refine_fused, weighted_median
from stereopipe.fusion.weights import SHIPPED
from stereopipe.matchers.select import select_matcher
from tests.test_fusion import texture_pair


def two_surfaces(h: int = 60, w: int = 80) -> tuple[np.ndarray, np.ndarray]:
    """A noisy image of two flat regions split at column 40 (dark left, bright right) and its true
    disparity (30 px on the left region, 10 px on the right)."""
    rng = np.random.default_rng(0)
    image = np.where(np.arange(w)[None, :, None] < 40, 60, 190) + rng.normal(0, 4, (h, w, 3))
    disparity = np.where(np.arange(w)[None, :] < 40, 30.0, 10.0) * np.ones((h, 1))
    return np.clip(image, 0, 255).astype(np.uint8), disparity.astype(np.float32)


def test_wrong_blobs_take_their_surfaces_disparity_and_the_edge_stays_on_the_image_edge():
    image, truth = two_surfaces()
    noisy = truth.copy()
    noisy[20:24, 42:46] = 30.0  # the left surface's value fattened into the right one
    noisy[40:43, 10:13] = 55.0  # a wrong match inside the left surface
    out = weighted_median(noisy, image)
    level = (55.0 - 10.0) / 255.0  # the filter works on 256 levels over the map's range
    np.testing.assert_allclose(out, truth, rtol=0, atol=level / 2 + 1e-5)
    plain = weighted_median(noisy, image, guide_step=1)  # all 256 guide levels per channel: the same here
    np.testing.assert_allclose(plain, truth, rtol=0, atol=level / 2 + 1e-5)


def test_the_output_is_one_of_256_levels_over_the_range_and_stays_inside_it():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    d = rng.uniform(3.0, 150.0, (40, 50)).astype(np.float32)
    out = weighted_median(d, image)
    lo, hi = float(d.min()), float(d.max())
    assert out.min() >= lo - 1e-4 and out.max() <= hi + 1e-4
    levels = (out - lo) / ((hi - lo) / 255.0)
    np.testing.assert_allclose(levels, np.rint(levels), atol=2e-3)
    np.testing.assert_array_equal(weighted_median(d, image), out)  # reproducible (OpenCV's clustering is seeded)
    flat = np.full((20, 30), 7.25, np.float32)  # a constant map stays exactly itself
    np.testing.assert_array_equal(weighted_median(flat, image[:20, :30]), flat)


def test_invalid_pixels_stay_invalid_and_do_not_vote():
    image, truth = two_surfaces()
    d = truth.copy()
    d[:, 30:39] = np.nan  # a wide hole next to the edge: its pixels neither change nor vote
    d[5, 5] = 100.0
    out = weighted_median(d, image)
    assert np.array_equal(np.isnan(out), np.isnan(d))
    assert abs(out[5, 5] - 30.0) <= (100.0 - 10.0) / 255.0 / 2 + 1e-5
    assert np.nanmax(out) <= np.nanmax(d) and np.nanmin(out) >= np.nanmin(d)
    everything_invalid = np.full_like(d, np.nan)
    assert np.isnan(weighted_median(everything_invalid, image)).all()


def test_only_the_voters_vote_and_a_pixel_without_voters_keeps_its_value():
    image, truth = two_surfaces()
    d = truth.copy()
    d[10:20, 10:20] = 50.0  # a wrong patch too large for the plain median (10 x 10 in an 11 x 11 window)
    level = (50.0 - 10.0) / 255.0
    plain = weighted_median(d, image)
    assert abs(float(plain[15, 15]) - 50.0) <= level  # its centre keeps the wrong value
    voters = np.ones(d.shape, bool)
    voters[10:20, 10:20] = False  # ... unless the patch does not vote (e.g. it is not confident)
    out = weighted_median(d, image, voters=voters)
    np.testing.assert_allclose(out[10:20, 10:20], 30.0, rtol=0, atol=level / 2 + 1e-5)
    assert np.array_equal(np.isnan(out), np.isnan(d))
    lonely = np.zeros(d.shape, bool)
    lonely[50:, 70:] = True  # voters only in one corner: pixels with none in their window keep their value
    out = weighted_median(d, image, voters=lonely)
    np.testing.assert_array_equal(out[:30, :30], d[:30, :30])
    np.testing.assert_array_equal(weighted_median(d, image, voters=np.zeros(d.shape, bool)), d)


def test_refine_fused_lets_only_confident_pixels_vote_in_wmf_confident():
    image, truth = two_surfaces()
    d = truth.copy()
    d[10:20, 10:20] = 50.0  # wrong, and the model doubts it
    conf = np.full(d.shape, 0.9, np.float32)
    conf[10:20, 10:20] = VOTER_CONFIDENCE / 2
    level = (50.0 - 10.0) / 255.0
    confident = refine_fused(d, image, conf, "wmf-confident")
    np.testing.assert_allclose(confident[10:20, 10:20], 30.0, rtol=0, atol=level / 2 + 1e-5)
    np.testing.assert_array_equal(refine_fused(d, image, conf, "wmf"), weighted_median(d, image))
    assert abs(float(refine_fused(d, image, conf, "wmf")[15, 15]) - 50.0) <= level  # all vote: it stays
    np.testing.assert_array_equal(refine_fused(d, image, conf, "none"), d)
    conf[:] = np.nan  # no confident pixel at all: nothing votes and the map stays as it is
    np.testing.assert_array_equal(refine_fused(d, image, conf, "wmf-confident"), d)
    with pytest.raises(ValueError, match="method"):
        refine_fused(d, image, conf, "bilateral")


def test_guides_of_other_dtypes_and_shapes():
    image, truth = two_surfaces()
    grey16 = image[..., :1].astype(np.uint16)
    g = guide_image(grey16)
    assert g.dtype == np.uint8 and g.shape == truth.shape
    np.testing.assert_allclose(weighted_median(truth, grey16), truth, rtol=0, atol=20.0 / 255.0 / 2 + 1e-5)
    grey8 = image[..., 0]  # the same image at 16 and float bit depths gives the same guide
    np.testing.assert_array_equal(guide_image(grey8.astype(np.uint16) * 257), grey8)
    np.testing.assert_array_equal(guide_image(grey8.astype(np.float32) / 255.0), grey8)
    np.testing.assert_array_equal(guide_image(np.full((4, 4), 300.0)), np.full((4, 4), 255, np.uint8))
    with pytest.raises(ValueError, match="differ in size"):
        weighted_median(truth[:, :-1], image)


def test_the_fusion_matcher_refines_unless_told_not_to():
    left, right = texture_pair(96, 160)
    refined, _ = select_matcher(DisparityConfig(method="fusion"))
    plain, _ = select_matcher(DisparityConfig(method="fusion", fusion_refine="none"))
    a = refined.match(left, right, max_disparity=32)
    b = plain.match(left, right, max_disparity=32)
    assert a.info["fusion"]["refine"] == DEFAULT_FUSION_REFINE and b.info["fusion"]["refine"] == "none"
    assert b.info["timings"]["refine_s"] < a.info["timings"]["refine_s"]
    np.testing.assert_array_equal(a.confidence, b.confidence)  # the confidence stays the model's
    np.testing.assert_array_equal(np.isnan(a.disparity), np.isnan(b.disparity))
    # the refinement only moves values to a neighbour's: on this fronto-parallel scene it changes few
    changed = np.abs(a.disparity - b.disparity) > 0.5
    assert changed.mean() < 0.1
    # the shipped record was measured with the refinement: a run without it is told the record does not apply
    if SHIPPED.is_file():
        assert not any("refine=" in w for w in a.info["warnings"]), a.info["warnings"]
        assert any("refine='none'" in w and "does not apply" in w for w in b.info["warnings"]), b.info["warnings"]


def test_unknown_refinements_are_refused():
    with pytest.raises(ConfigError, match="fusion_refine"):
        DisparityConfig(method="fusion", fusion_refine="bilateral")
    from stereopipe.fusion.matcher import LearnedFusionMatcher, default_candidate_matchers

    net, sgm = default_candidate_matchers()
    with pytest.raises(MatcherError, match="refine must be one of"):
        LearnedFusionMatcher(net, sgm, refine="bilateral")


def test_refinements_from_several_threads_take_turns_and_match_the_serial_ones():
    """OpenCV's weighted median is not thread-safe (two calls at once on 384x1248 strips aborted the
    process with a corrupted heap); the refinement serialises its calls, so threads get the serial result.
    Run in a child process, so that a regression fails this test instead of killing the suite."""
    code = """
import numpy as np, cv2
from concurrent.futures import ThreadPoolExecutor
from stereopipe.fusion.refine import weighted_median
rng = np.random.default_rng(0)
img = (rng.random((384, 1248, 3)) * 255).astype(np.uint8)
d = np.clip(cv2.GaussianBlur(rng.random((384, 1248)).astype(np.float32), (0, 0), 4) * 500, 0, 60)
strips = [(0, 197), (187, 384)] * 4
serial = [weighted_median(d[a:b], img[a:b]) for a, b in strips]
with ThreadPoolExecutor(2) as ex:
    threaded = list(ex.map(lambda s: weighted_median(d[s[0]:s[1]], img[s[0]:s[1]]), strips))
assert all(np.array_equal(s, t, equal_nan=True) for s, t in zip(serial, threaded))
print("same")
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0 and proc.stdout.strip() == "same", proc.stderr[-2000:]


def test_other_weights_of_opencvs_filter_run_and_a_wrong_name_is_refused():
    """``weight`` picks OpenCV's weighting of colour differences (``scripts/refine_variants.py`` compares
    them); the Gaussian one keeps the edge on the image edge where ignoring the colours ("off") does not."""
    image, truth = two_surfaces()
    noisy = truth.copy()
    noisy[:, 40:42] = 30.0  # the left surface fattened 2 px into the right one
    sharp = weighted_median(noisy, image, weight="exp")
    blind = weighted_median(noisy, image, weight="off")
    assert np.abs(sharp[:, 40:42] - 10.0).max() < 0.5
    assert np.abs(blind[:, 40:42] - 10.0).min() > 5.0  # a plain median: 30 is most of each 11x11 window
    for w in ("iv1", "iv2", "cos", "jac"):
        assert weighted_median(noisy, image, weight=w).shape == truth.shape
    with pytest.raises(ValueError, match="weight must be one of"):
        weighted_median(noisy, image, weight="gauss")

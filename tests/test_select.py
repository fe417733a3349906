"""Matcher selection by evidence, the SGM fallback paths, per-pixel fusion and comparison."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import cfpnet
from cfpnet.checkpoint import save_checkpoint
from cfpnet.config import CFPNetConfig
from stereopipe.config import CFPNetParams, DisparityConfig, SGMParams
from stereopipe.errors import ConfigError, MatcherError
from stereopipe.matchers.base import MatchResult
from stereopipe.matchers.cfpnet import CFPNetMatcher
from stereopipe.matchers.select import (
    MATCHER_BUILDERS,
    CompareMatcher,
    FallbackMatcher,
    beats_sgm,
    disagreement,
    fuse_results,
    select_matcher,
)
from stereopipe.matchers.sgm import SGMMatcher
from stereopipe.matchers.validation_record import ValidationRecord

TINY = CFPNetConfig(max_disparity=32, width=0.25, blocks=(1, 2, 1))
SGM_OPTS = {"block_size": 5}


@pytest.fixture(scope="module")
def model() -> torch.nn.Module:
    torch.manual_seed(0)
    return cfpnet.build(TINY).eval()


def texture_pair(h: int = 48, w: int = 96, shift: int = 6, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A random-texture left image and its right view, the whole scene at disparity ``shift``."""
    rng = np.random.default_rng(seed)
    wide = rng.integers(0, 256, size=(h, w + shift, 3), dtype=np.uint8)
    return np.ascontiguousarray(wide[:, :w]), np.ascontiguousarray(wide[:, shift:])  # x_r = x_l - shift


def record(ours: float, sgm: float) -> dict:
    return ValidationRecord.from_scores("bad2_all", {"a": ours, "b": ours}, {"a": sgm, "b": sgm}).to_dict()


def config(method: str, **fields) -> DisparityConfig:
    """A disparity config with the small SGM block these tests use."""
    return DisparityConfig(method=method, sgm=SGMParams(**SGM_OPTS), **fields)


@pytest.fixture
def weights_dir(tmp_path, monkeypatch):
    """An empty shipped-weights folder (the real package folder is never used by these tests)."""
    monkeypatch.setenv("CFPNET_WEIGHTS_DIR", str(tmp_path))
    return tmp_path


class Exploding(torch.nn.Module):
    """Stands in for a network module that raises inside the forward pass."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        raise RuntimeError("simulated failure inside the network")

    def __getitem__(self, index: int) -> torch.nn.Module:  # a path that reads the layers one by one
        raise RuntimeError("simulated failure inside the network")


def test_beats_sgm_verdicts():
    assert beats_sgm({"validation": record(0.1, 0.2)})[0] is True
    assert beats_sgm({"validation": record(0.3, 0.2)})[0] is False
    assert beats_sgm({})[0] is None
    assert beats_sgm({"validation": {"cfpnet_mean": "x"}})[0] is None
    higher = {"validation": {**record(0.9, 0.8), "lower_is_better": False}}
    verdict, text = beats_sgm(higher)
    assert verdict is True and "higher is better" in text and "2 scenes" in text


def test_explicit_methods(weights_dir, model):
    m, reason = select_matcher(config("sgm"))
    assert isinstance(m, SGMMatcher) and "requested" in reason
    with pytest.raises(MatcherError, match="no trained CFP-Net weights.*stereopipe train"):
        select_matcher("cfpnet")
    with pytest.raises(ConfigError, match="disparity.method: expected one of sgm, cfpnet, fusion, auto, compare"):
        select_matcher("magic")
    assert set(MATCHER_BUILDERS) == {"sgm", "cfpnet", "fusion", "auto", "compare"}
    path = save_checkpoint(weights_dir / "default", model)
    m, _ = select_matcher("cfpnet")
    assert isinstance(m, CFPNetMatcher) and m.weights == str(path)


def test_auto_reasons(weights_dir, model):
    m, reason = select_matcher(config("auto"))
    assert isinstance(m, SGMMatcher) and reason.startswith("sgm: no trained CFP-Net weights")
    for method in ("auto", "cfpnet", "fusion", "compare"):  # weights the user named: an error, never a fallback
        with pytest.raises(MatcherError, match=f"--weights: weights file not found: {weights_dir / 'typo'}"):
            select_matcher(config(method, weights=str(weights_dir / "typo.safetensors"), fallback=True))
    not_weights = weights_dir / "im0.png"
    not_weights.write_bytes(b"\x89PNG")
    with pytest.raises(MatcherError, match="im0.png: not a CFP-Net checkpoint"):
        select_matcher(config("auto", weights=str(not_weights)))
    junk = weights_dir / "junk.safetensors"
    junk.write_bytes(b"garbage")
    for method in ("cfpnet", "auto"):  # cfpnet's fallback would have hidden it until the run
        with pytest.raises(MatcherError, match="--weights: .*junk.safetensors is not a readable safetensors"):
            select_matcher(config(method, weights=str(junk), fallback=True))
    save_checkpoint(weights_dir / "default", model)  # no validation record
    m, reason = select_matcher("auto")
    assert isinstance(m, SGMMatcher) and "no validation record" in reason
    save_checkpoint(weights_dir / "default", model, metadata={"validation": record(0.4, 0.3)})
    m, reason = select_matcher("auto")
    assert isinstance(m, SGMMatcher) and "do not beat SGM" in reason and "0.4 vs SGM 0.3" in reason
    save_checkpoint(weights_dir / "default", model, metadata={"validation": record(0.2, 0.3)})
    m, reason = select_matcher("auto", image_size=(96, 48))
    assert isinstance(m, FallbackMatcher)
    assert reason.startswith("cfpnet: weights default.safetensors beat SGM")
    assert "fits" in reason
    est = cfpnet.estimate_memory(TINY, 48, 96)
    m, reason = select_matcher(config("auto", cfpnet=CFPNetParams(memory_limit_bytes=est // 2)), image_size=(96, 48))
    assert isinstance(m, SGMMatcher) and "memory estimate" in reason and "over the limit" in reason


def _check_fell_back(result: MatchResult, error_text: str) -> None:
    assert result.info["method"] == "sgm" and result.info["requested"] == "auto"
    assert error_text in result.info["fallback"]["error"]
    assert any("used sgm instead" in w for w in result.info["warnings"])
    assert np.isfinite(result.disparity).mean() > 0.5
    json.dumps(result.info)  # the report can serialise it


def test_fallback_when_there_are_no_weights(weights_dir):
    left, right = texture_pair()
    fb = FallbackMatcher(lambda: CFPNetMatcher(), SGMMatcher(**SGM_OPTS))
    _check_fell_back(fb.match(left, right, max_disparity=16), "no trained CFP-Net weights")
    assert fb.primary is None  # the construction error is remembered, not retried
    _check_fell_back(fb.match(left, right, max_disparity=16), "no trained CFP-Net weights")


def test_fallback_when_the_memory_estimate_is_over_the_limit(model):
    left, right = texture_pair()
    net = CFPNetMatcher(model=model, memory_limit_bytes=1000, on_memory="refuse")
    result = FallbackMatcher(net, SGMMatcher(**SGM_OPTS)).match(left, right, max_disparity=16)
    _check_fell_back(result, "over the limit")


def test_fallback_on_an_exception_inside_the_network():
    torch.manual_seed(0)
    broken = cfpnet.build(TINY).eval()
    broken.feature_extraction.head = Exploding()  # raises at the end of the feature extraction
    left, right = texture_pair()
    result = FallbackMatcher(CFPNetMatcher(model=broken), SGMMatcher(**SGM_OPTS)).match(left, right,
                                                                                         max_disparity=16)
    _check_fell_back(result, "simulated failure inside the network")
    assert result.info["fallback"]["error_type"] == "MatcherError"


def test_fallback_on_a_device_error():
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    torch.manual_seed(0)
    net = cfpnet.build(TINY).eval()
    left, right = texture_pair()
    fb = FallbackMatcher(lambda: CFPNetMatcher(model=net, device="cuda"), SGMMatcher(**SGM_OPTS))
    _check_fell_back(fb.match(left, right, max_disparity=16), "CUDA is not available")


def test_primary_result_passes_through(model):
    left, right = texture_pair()
    fb = FallbackMatcher(CFPNetMatcher(model=model), SGMMatcher(**SGM_OPTS), reason="why")
    result = fb.match(left, right)
    assert result.info["method"] == "cfpnet" and result.info["selection"] == "why"
    assert "fallback" not in result.info


def test_fusion_takes_sgm_only_where_the_network_is_unsure():
    h, w = 4, 6
    net = MatchResult(np.full((h, w), 5.0, np.float32), np.full((h, w), 0.9, np.float32),
                      {"method": "cfpnet"})
    net.confidence[:2] = 0.1  # unsure in the top half
    net.disparity[3, 5] = np.nan
    net.confidence[3, 5] = 0.0
    sgm_d = np.full((h, w), 7.0, np.float32)
    sgm_c = np.full((h, w), 0.8, np.float32)
    sgm_c[0, :3] = 0.2  # SGM not confident there either
    sgm = MatchResult(sgm_d, sgm_c, {"method": "sgm", "lr_check": True})
    fused, source = fuse_results(net, sgm)
    expect_sgm = np.zeros((h, w), bool)
    expect_sgm[:2] = True
    expect_sgm[0, :3] = False
    expect_sgm[3, 5] = True  # network invalid, SGM confident
    np.testing.assert_array_equal(source == 1, expect_sgm)
    np.testing.assert_array_equal(fused.disparity, np.where(expect_sgm, 7.0, 5.0))
    assert fused.info["fusion"]["sgm_fraction"] == pytest.approx(expect_sgm.mean())
    consistent = np.ones((h, w), bool)
    consistent[1] = False  # inconsistent left-right: keep the network
    _, source2 = fuse_results(net, MatchResult(sgm_d, sgm_c, {"method": "sgm"}), lr_consistent=consistent)
    assert not (source2[1] == 1).any() and (source2[0, 3:] == 1).all()
    with pytest.raises(MatcherError, match="lr_check"):
        fuse_results(net, MatchResult(sgm_d, sgm_c, {"method": "sgm"}))


def test_compare_runs_both_and_maps_disagreement(model):
    left, right = texture_pair()
    cm = CompareMatcher(CFPNetMatcher(model=model), SGMMatcher(**SGM_OPTS))
    result = cm.match(left, right, max_disparity=16)
    cmp = cm.last
    assert set(cmp.results) == {"cfpnet", "sgm"} and not cmp.errors
    a, b = cmp.results["cfpnet"].disparity, cmp.results["sgm"].disparity
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(cmp.differs, np.isfinite(a) & np.isfinite(b) & (np.abs(a - b) > 2))
    summary = result.info["comparison"]
    assert set(summary["timings_s"]) == {"cfpnet", "sgm"}
    assert all(t > 0 for t in summary["timings_s"].values())
    assert 0 <= summary["differ_fraction_of_both_valid"] <= 1
    json.dumps(summary)
    # SGM finds the true shift on this texture; the untrained network does not: they disagree
    assert np.nanmedian(b) == pytest.approx(6, abs=0.5)
    assert summary["differ_fraction_of_both_valid"] > 0.5


def test_disagreement_map():
    a = np.array([[1.0, 2.0, np.nan, 10.0]], np.float32)
    b = np.array([[1.5, 5.0, 3.0, 7.9]], np.float32)
    differs, both = disagreement(a, b, 2.0)
    np.testing.assert_array_equal(differs, [[False, True, False, True]])
    np.testing.assert_array_equal(both, [[True, True, False, True]])


def test_compare_without_weights_keeps_sgm_and_records_the_error(weights_dir):
    left, right = texture_pair()
    matcher, _ = select_matcher(config("compare"))
    result = matcher.match(left, right, max_disparity=16)
    assert result.info["method"] == "sgm" and "cfpnet" not in matcher.last.results
    assert "no trained CFP-Net weights" in matcher.last.errors["cfpnet"]
    assert any("compare: cfpnet failed" in w for w in result.info["warnings"])


def test_fusion_matcher_end_to_end(weights_dir, model):
    save_checkpoint(weights_dir / "default", model, metadata={"validation": record(0.2, 0.3)})
    matcher, _ = select_matcher(config("auto", fusion=True))
    left, right = texture_pair()
    result = matcher.match(left, right, max_disparity=16)
    assert result.info["method"] == "threshold-fusion" and result.info["requested"] == "auto"
    fusion = matcher.primary
    src = fusion.last_source
    assert src.shape == (48, 96)
    # the untrained network is unsure everywhere (peak mass ~5/32), so SGM's confident pixels win
    sgm = SGMMatcher(**SGM_OPTS, lr_check=True).match(left, right, max_disparity=16)
    confident = np.isfinite(sgm.disparity) & (sgm.confidence >= 0.5)
    np.testing.assert_array_equal(src == 1, confident)
    np.testing.assert_array_equal(result.disparity[confident], sgm.disparity[confident])


def test_fusion_default_follows_the_validation_record(weights_dir, model):
    base = record(0.2, 0.3)
    save_checkpoint(weights_dir / "default", model, metadata={"validation": base})
    m, reason = select_matcher("cfpnet")  # no fusion result in the record: off
    assert isinstance(m, CFPNetMatcher) and "fused" not in reason
    save_checkpoint(weights_dir / "default", model, metadata={"validation": {**base, "fusion_mean": 0.25}})
    m, reason = select_matcher("cfpnet")  # fusion worse than the network alone: off
    assert isinstance(m, CFPNetMatcher)
    save_checkpoint(weights_dir / "default", model, metadata={"validation": {**base, "fusion_mean": 0.15}})
    m, reason = select_matcher("cfpnet")
    assert m.name == "threshold-fusion" and reason.endswith("fused per pixel with SGM")
    m, reason = select_matcher(config("auto"))
    assert m.primary.name == "threshold-fusion" and "fused per pixel" in reason
    m, _ = select_matcher(config("cfpnet", fusion=False))  # an explicit choice wins
    assert isinstance(m, CFPNetMatcher)

"""The fusion's optional third candidate, SGM at half resolution: candidate, features, model, training,
weights and matcher of a three-candidate fusion model."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from stereopipe.errors import MatcherError
from stereopipe.fusion.coarse import coarse_sgm
from stereopipe.fusion.data import FusionScene
from stereopipe.fusion.features import COARSE_FEATURE_NAMES, FEATURE_NAMES, feature_names, fusion_features
from stereopipe.fusion.model import FusedEnsemble, FusionModel, FusionModelConfig
from stereopipe.fusion.train import FusionTrainConfig, fusion_losses, train_fusion
from stereopipe.fusion.weights import load_fusion_model, merge_fusion_weights, save_fusion_weights
from stereopipe.matchers.sgm import SGMMatcher
from stereopipe.results import MatchResult
from tests.test_fusion import texture_pair

THREE = len(feature_names(3))


@pytest.mark.parametrize("shape", [(96, 192), (95, 191)])
def test_coarse_sgm_finds_the_disparity_at_full_resolution(shape):
    left, right = texture_pair(*shape, shift=12)
    disp, matched = coarse_sgm(SGMMatcher(), left, right, 32)
    assert disp.shape == matched.shape == shape and disp.dtype == np.float32 and matched.dtype == bool
    inner = (slice(8, -8), slice(40, -8))
    assert matched[inner].mean() > 0.9
    assert np.median(np.abs(disp[inner] - 12.0)) <= 1.0  # half-resolution steps of 2 px, brought back


def test_coarse_sgm_of_a_pair_too_small_for_it_is_empty_and_the_fusion_takes_sgms_value():
    left, right = texture_pair(24, 40, shift=3)
    disp, matched = coarse_sgm(SGMMatcher(), left, right, 16)  # 20 px wide at half size < 5 + 16
    assert np.isnan(disp).all() and not matched.any()
    sgm = SGMMatcher(keep_layers=True).match(left, right, max_disparity=16)
    net = MatchResult(np.full(left.shape[:2], 3.0, np.float32), np.full(left.shape[:2], 0.5, np.float32))
    feats, cand = fusion_features(left, right, net, sgm, 16, (disp, matched))
    assert feats.shape == (THREE, 24, 40) and np.isfinite(feats).all()
    np.testing.assert_array_equal(cand.coarse, cand.sgm)


def test_three_candidate_features_extend_the_two_candidate_ones():
    left, right = texture_pair(64, 128, shift=7)
    sgm = SGMMatcher(keep_layers=True).match(left, right, max_disparity=16)
    net = MatchResult(np.full(left.shape[:2], 7.0, np.float32), np.full(left.shape[:2], 0.5, np.float32))
    two, cand2 = fusion_features(left, right, net, sgm, 16)
    coarse = coarse_sgm(SGMMatcher(), left, right, 16)
    three, cand3 = fusion_features(left, right, net, sgm, 16, coarse)
    assert feature_names(2) == FEATURE_NAMES and feature_names(3) == FEATURE_NAMES + COARSE_FEATURE_NAMES
    np.testing.assert_array_equal(three[: len(FEATURE_NAMES)], two)  # the first channels are the same
    assert cand2.coarse is None and len(cand2.stack()) == 2 and len(cand3.stack()) == 3
    assert np.isfinite(three).all() and np.abs(three).max() <= 2.0
    i = feature_names(3).index("coarse_minus_net")
    assert np.median(np.abs(three[i][8:-8, 30:-8])) < 0.15  # coarse SGM agrees with d = 7 within ~1 px
    with pytest.raises(ValueError, match="2 or 3 candidates"):
        feature_names(4)
    with pytest.raises(ValueError, match="2 or 3 candidates"):
        FusionModelConfig(in_channels=THREE, candidates=4)


def _three_way_scenes(n: int = 3) -> list[FusionScene]:
    """Scenes in three vertical bands, one candidate right in each, and a feature that says the band."""
    rng = np.random.default_rng(2)
    out = []
    for i in range(n):
        h, w = 48, 72
        gt = rng.uniform(5, 40, size=(h, w)).astype(np.float32)
        band = np.repeat(np.arange(3), w // 3)[None, :].repeat(h, 0)
        cands = [np.where(band == k, gt, gt + 6 * (1 + k)).astype(np.float32) for k in range(3)]
        feats = rng.normal(0, 0.1, size=(THREE, h, w)).astype(np.float32)
        feats[0], feats[1] = band == 0, band == 2
        out.append(FusionScene(feats, cands[0], cands[1], gt, f"s{i}", "synthetic", cands[2]))
    return out


def test_a_three_candidate_model_learns_which_candidate_to_take_and_round_trips(tmp_path):
    from stereopipe.fusion.matcher import apply_fusion

    scenes = _three_way_scenes()
    cfg = FusionModelConfig(in_channels=THREE, candidates=3)
    model = train_fusion(scenes, FusionTrainConfig(steps=80, batch=2, crop=32, lr=1e-2), cfg, log=lambda m: None)
    s = scenes[0]
    disp, conf, choice = apply_fusion(model, s.features, s.candidates(), (0.0, 64.0))
    for k, cols in enumerate((slice(2, 20), slice(28, 44), slice(52, 70))):
        assert (choice[:, cols] == k).mean() > 0.9, k
    assert np.median(np.abs(disp - s.gt)) < 0.5 and conf.shape == disp.shape
    with pytest.raises(MatcherError, match="3 candidates, got 2"):
        apply_fusion(model, s.features, s.candidates()[:2], (0.0, 64.0))
    with pytest.raises(ValueError, match="cache the scenes"):  # two-candidate scenes for a three-way model
        train_fusion([FusionScene(s.features, s.net, s.sgm, s.gt, "x", "y")], FusionTrainConfig(steps=1), cfg)
    path = save_fusion_weights(model, tmp_path / "c3.safetensors", {"trained_on": ["synthetic"]})
    again, meta = load_fusion_model(path)
    assert again.config.candidates == 3 and meta["feature_names"] == list(feature_names(3))
    two = save_fusion_weights(FusionModel(FusionModelConfig(in_channels=len(FEATURE_NAMES))), tmp_path / "c2.st", {})
    with pytest.raises(MatcherError, match="differ in shape"):
        merge_fusion_weights([path, two], tmp_path / "mixed.safetensors")
    merged = merge_fusion_weights([path, path], tmp_path / "m.safetensors")
    ens, _ = load_fusion_model(merged)
    fused = FusedEnsemble.from_model(ens)
    x = torch.from_numpy(s.features)[None]
    with torch.inference_mode():
        for a, b in zip(model(x), fused(x), strict=True):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("weighting", ["gap", "bad2"])
def test_the_two_candidate_selection_loss_is_still_the_binary_one(weighting):
    """The K-way loss reduces, for two candidates, to the binary cross-entropy of the shipped models."""
    torch.manual_seed(0)
    model = FusionModel(FusionModelConfig(in_channels=len(FEATURE_NAMES)))
    feats = torch.randn(2, len(FEATURE_NAMES), 16, 16)
    gt = torch.rand(2, 16, 16) * 30
    gt[0, :3] = float("nan")
    net, sgm = gt + torch.randn_like(gt) * 3, gt + torch.randn_like(gt) * 3
    cfg = FusionTrainConfig(select_weighting=weighting)
    got = fusion_losses(model, feats, torch.stack([torch.nan_to_num(net), torch.nan_to_num(sgm)], 1), gt, cfg)
    select = model(feats)[0][:, 0]
    g = torch.nan_to_num(gt)
    e_n, e_s = (torch.nan_to_num(net) - g).abs(), (torch.nan_to_num(sgm) - g).abs()
    w = (e_n - e_s).abs().clamp(max=4.0) / 4.0
    if weighting == "bad2":
        w = ((e_n <= 2.0) ^ (e_s <= 2.0)).float() + 0.1 * w
    w = w * torch.isfinite(gt)
    want = (F.binary_cross_entropy_with_logits(select, (e_n < e_s).float(), reduction="none") * w).sum() / w.sum()
    torch.testing.assert_close(got["select"], want)


def test_the_fusion_matcher_runs_a_three_candidate_model_and_reports_its_shares(tmp_path):
    from stereopipe.fusion.matcher import LearnedFusionMatcher, default_candidate_matchers

    torch.manual_seed(0)
    path = save_fusion_weights(FusionModel(FusionModelConfig(in_channels=THREE, candidates=3)),
                               tmp_path / "c3.safetensors", {})
    net, sgm = default_candidate_matchers()
    matcher = LearnedFusionMatcher(net, sgm, path)
    left, right = texture_pair(96, 160)
    result = matcher.match(left, right, max_disparity=32)
    f = result.info["fusion"]
    assert f["candidates"] == 3 and result.disparity.shape == (96, 160)
    total = f["network_fraction"] + f["sgm_fraction"] + f["coarse_sgm_fraction"]
    assert total == pytest.approx(result.info["valid_fraction"])
    assert {"coarse_sgm_s", "features_s", "model_s", "refine_s"} <= set(result.info["timings"])

"""The fusion's third candidate, SGM at half resolution, and the gate that takes it: the candidate, its
features, gate training, gate files and the matcher with a gate."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stereopipe.errors import MatcherError
from stereopipe.fusion.coarse import coarse_sgm
from stereopipe.fusion.data import FusionScene
from stereopipe.fusion.features import COARSE_FEATURE_NAMES, FEATURE_NAMES, feature_names, fusion_features
from stereopipe.fusion.model import FusionModel, FusionModelConfig
from stereopipe.fusion.train import FusionTrainConfig, gate_scenes, train_fusion
from stereopipe.fusion.weights import (
    load_fusion_gate,
    load_fusion_model,
    merge_fusion_weights,
    read_fusion_metadata,
    save_fusion_weights,
)
from stereopipe.hashing import tensors_sha256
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
    assert cand2.coarse is None and cand3.coarse is not None
    assert np.isfinite(three).all() and np.abs(three).max() <= 2.0
    i = feature_names(3).index("coarse_minus_net")
    assert np.median(np.abs(three[i][8:-8, 30:-8])) < 0.15  # coarse SGM agrees with d = 7 within ~1 px
    with pytest.raises(ValueError, match="2 or 3 candidates"):
        feature_names(4)


def _banded_scenes(n: int = 3) -> list[FusionScene]:
    """Scenes in three vertical bands: the network right in the first, SGM in the second, SGM at half
    resolution in the third; one feature of the first 30 says "first band", one of the last 11 "third"."""
    rng = np.random.default_rng(2)
    out = []
    for i in range(n):
        h, w = 48, 72
        gt = rng.uniform(5, 40, size=(h, w)).astype(np.float32)
        band = np.repeat(np.arange(3), w // 3)[None, :].repeat(h, 0)
        net, sgm, coarse = (np.where(band == k, gt, gt + 6 * (1 + k)).astype(np.float32) for k in range(3))
        feats = rng.normal(0, 0.1, size=(THREE, h, w)).astype(np.float32)
        feats[0], feats[len(FEATURE_NAMES)] = band == 0, band == 2
        out.append(FusionScene(feats, net, sgm, gt, f"s{i}", "synthetic", coarse))
    return out


def test_a_gate_learns_where_to_take_the_third_candidate_and_is_stored_with_its_model(tmp_path):
    """The main model picks network or SGM; its gate, trained only where the main model takes SGM, picks
    SGM or SGM at half resolution there; a fusion file holds both and the fusion applies both."""
    from stereopipe.fusion.features import Candidates
    from stereopipe.fusion.matcher import fuse

    scenes = _banded_scenes()
    quiet = FusionTrainConfig(steps=80, batch=2, crop=32, lr=1e-2)
    two = [FusionScene(s.features[: len(FEATURE_NAMES)], s.net, np.where(s.coarse == s.gt, s.gt, s.sgm), s.gt,
                       s.name, s.family) for s in scenes]  # the main model sees SGM right in bands 2 and 3
    main = train_fusion(two, quiet, log=lambda m: None)
    base = save_fusion_weights(main, tmp_path / "main.safetensors", {"trained_on": ["synthetic"]})
    gated = gate_scenes(scenes, main)
    assert np.isnan(gated[0].gt[:, 2:20]).all() and np.isfinite(gated[0].gt[:, 28:]).all()
    gate = train_fusion(gated, quiet, FusionModelConfig(in_channels=THREE), log=lambda m: None)
    g = save_fusion_weights(gate, tmp_path / "gate.safetensors", {
        "role": "gate", "base_tensors_sha256": tensors_sha256(base)}, features=feature_names(3))
    with pytest.raises(MatcherError, match="other features"):
        load_fusion_model(g)  # a gate file is not a fusion model on its own
    from stereopipe.fusion.weights import update_fusion_metadata

    update_fusion_metadata(g, note="kept")  # a gate file's metadata can be rewritten as a model's
    assert read_fusion_metadata(g)["note"] == "kept" and read_fusion_metadata(g)["role"] == "gate"
    out = merge_fusion_weights([base], tmp_path / "fusion.safetensors", gates=[g, g])
    meta = read_fusion_metadata(out)
    assert meta["trained_on"] == ["synthetic"] and meta["gate"]["feature_names"] == list(feature_names(3))
    model, gate_again = load_fusion_model(out)[0], load_fusion_gate(out)
    assert load_fusion_gate(base) is None and len(gate_again.members) == 2
    assert tensors_sha256(out, skip_prefix="gate.") == tensors_sha256(base)  # the main model unchanged
    s = scenes[0]
    cand = Candidates(s.net, s.sgm, np.ones(s.gt.shape, bool), np.ones(s.gt.shape, bool), s.coarse)
    disp, conf, choice = fuse(model, gate_again, s.features, cand, (0.0, 64.0))
    for k, cols in enumerate((slice(2, 20), slice(28, 44), slice(52, 70))):
        assert (choice[:, cols] == k).mean() > 0.9, k
    assert np.median(np.abs(disp - s.gt)) < 0.5 and conf.shape == disp.shape
    with pytest.raises(MatcherError, match="third candidate"):
        fuse(model, gate_again, s.features, Candidates(s.net, s.sgm, cand.net_valid, cand.sgm_valid), (0.0, 64.0))
    other = save_fusion_weights(FusionModel(FusionModelConfig(in_channels=len(FEATURE_NAMES))),
                                tmp_path / "other.safetensors", {})
    with pytest.raises(MatcherError, match="not a gate trained for these models"):
        merge_fusion_weights([other], tmp_path / "x.safetensors", gates=[g])
    kept = merge_fusion_weights([out], tmp_path / "kept.safetensors")  # re-merging keeps the gate
    assert load_fusion_gate(kept) is not None


def test_the_fusion_matcher_runs_a_gated_model_and_reports_its_shares(tmp_path):
    from stereopipe.fusion.matcher import LearnedFusionMatcher, default_candidate_matchers
    from stereopipe.fusion.weights import update_fusion_metadata

    torch.manual_seed(0)
    base = save_fusion_weights(FusionModel(FusionModelConfig(in_channels=len(FEATURE_NAMES))),
                               tmp_path / "main.safetensors", {})
    g = save_fusion_weights(FusionModel(FusionModelConfig(in_channels=THREE)), tmp_path / "gate.safetensors",
                            {"role": "gate", "base_tensors_sha256": tensors_sha256(base)}, features=feature_names(3))
    path = merge_fusion_weights([base], tmp_path / "fusion.safetensors", gates=[g])
    update_fusion_metadata(path, cloud_min_confidence=0.4)  # a rewrite keeps the gate
    assert load_fusion_gate(path) is not None and read_fusion_metadata(path)["cloud_min_confidence"] == 0.4
    net, sgm = default_candidate_matchers()
    matcher = LearnedFusionMatcher(net, sgm, path)
    left, right = texture_pair(96, 160)
    result = matcher.match(left, right, max_disparity=32)
    f = result.info["fusion"]
    assert f["gate"] and result.disparity.shape == (96, 160)
    total = f["network_fraction"] + f["sgm_fraction"] + f["coarse_sgm_fraction"]
    assert total == pytest.approx(result.info["valid_fraction"])
    assert {"coarse_sgm_s", "features_s", "model_s", "refine_s"} <= set(result.info["timings"])
    assert result.layers["coarse_sgm"].shape == (96, 160)
    # the features array is kept and refilled for the next pair of the same size: the same output
    kept = matcher._buffers.features
    again = matcher.match(left, right, max_disparity=32)
    assert matcher._buffers.features is kept
    np.testing.assert_array_equal(again.disparity, result.disparity)
    np.testing.assert_array_equal(again.confidence, result.confidence)
    matcher.match(*texture_pair(64, 160), max_disparity=32)  # another size: a new array
    assert matcher._buffers.features.shape[1:] == (64, 160)


def test_a_model_at_half_resolution_keeps_the_shape_and_its_fused_form():
    """``scale=2`` (a gate's option): the convolutions run on 2x2-averaged features, the outputs come
    back at the input's size, odd sizes included, and the grouped form computes the same."""
    from stereopipe.fusion.model import FusedEnsemble

    torch.manual_seed(0)
    model = FusionModel(FusionModelConfig(in_channels=THREE, members=2, scale=2)).eval()
    x = torch.randn(1, THREE, 37, 53)
    with torch.inference_mode():
        out, fused = model(x), FusedEnsemble(model)(x)
        small = model.members[0](torch.nn.functional.avg_pool2d(x, 2, ceil_mode=True))
    assert all(t.shape == (1, 1, 37, 53) for t in out)
    for a, b in zip(out, fused, strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
    assert small.shape[-2:] == (19, 27)  # the convolutions see the halved grid, its last blocks partial


def test_re_merging_a_merged_file_keeps_its_members_record(tmp_path):
    """Storing a gate with a shipped (merged) model keeps that model's members, the files they came from
    and the fields all inputs agree on, instead of one summary of the merged file."""
    cfg = FusionModelConfig(in_channels=len(FEATURE_NAMES))
    a = save_fusion_weights(FusionModel(cfg), tmp_path / "a.safetensors",
                            {"seed": 0, "command": "train a", "cloud_min_confidence": 0.5})
    b = save_fusion_weights(FusionModel(cfg), tmp_path / "b.safetensors",
                            {"seed": 1, "command": "train b", "cloud_min_confidence": 0.5})
    pair = merge_fusion_weights([a, b], tmp_path / "pair.safetensors")
    meta = read_fusion_metadata(pair)
    assert [m["seed"] for m in meta["members"]] == [0, 1] and "command" not in meta  # the commands differ
    assert meta["cloud_min_confidence"] == 0.5
    again = read_fusion_metadata(merge_fusion_weights([pair], tmp_path / "again.safetensors"))
    assert again["members"] == meta["members"] and again["members_from"] == [str(a), str(b)]
    assert again["cloud_min_confidence"] == 0.5
    half = save_fusion_weights(FusionModel(FusionModelConfig(in_channels=len(FEATURE_NAMES), scale=2)),
                               tmp_path / "half.safetensors", {})
    with pytest.raises(MatcherError, match="differ in shape"):  # not averaged into one model's scale
        merge_fusion_weights([a, half], tmp_path / "mixed.safetensors")


def test_the_third_candidate_runs_beside_the_features_and_its_errors_reach_the_caller(monkeypatch, tmp_path):
    """The half-resolution SGM runs in a thread while the other features are computed: its result is the
    one a direct call gives, and an exception it raises comes out of ``combine`` (no thread left behind)."""
    import threading

    import stereopipe.fusion.coarse as coarse_module
    from stereopipe.fusion.matcher import BackgroundCall, LearnedFusionMatcher, default_candidate_matchers

    call = BackgroundCall(lambda a, b: a + b, 2, 3)
    assert call.result() == 5 and call.result() == 5 and call.seconds >= 0.0
    failing = BackgroundCall(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        failing.result()
    base = save_fusion_weights(FusionModel(FusionModelConfig(in_channels=len(FEATURE_NAMES))),
                               tmp_path / "main.safetensors", {})
    g = save_fusion_weights(FusionModel(FusionModelConfig(in_channels=THREE)), tmp_path / "gate.safetensors",
                            {"role": "gate", "base_tensors_sha256": tensors_sha256(base)}, features=feature_names(3))
    path = merge_fusion_weights([base], tmp_path / "fusion.safetensors", gates=[g])
    net, sgm = default_candidate_matchers()
    matcher = LearnedFusionMatcher(net, sgm, path)
    left, right = texture_pair(64, 128)
    result = matcher.match(left, right, max_disparity=32)
    direct = coarse_sgm(sgm, left, right, 32)[0]
    np.testing.assert_array_equal(result.layers["coarse_sgm"], direct)

    def broken(*args: object) -> None:
        raise MatcherError("coarse SGM failed")

    monkeypatch.setattr(coarse_module, "coarse_sgm", broken)
    with pytest.raises(MatcherError, match="coarse SGM failed"):
        matcher.match(left, right, max_disparity=32)
    assert not any(t.name == "stereopipe-coarse-sgm" for t in threading.enumerate())

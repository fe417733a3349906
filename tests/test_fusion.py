"""The learned fusion of CFP-Net and SGM: features, model, training, weights, matcher, selection."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from stereopipe.config import DEFAULT_FUSION_REFINE, DisparityConfig, SGMParams
from stereopipe.errors import MatcherError
from stereopipe.fusion.data import FusionScene
from stereopipe.fusion.features import FEATURE_NAMES, _signal, census, census_cost, fusion_features, grey, matching_cost
from stereopipe.fusion.model import FusionModel, FusionModelConfig
from stereopipe.fusion.train import FusionTrainConfig, sampling_weights, train_fusion
from stereopipe.fusion.weights import SHIPPED, load_fusion_model, read_fusion_metadata, save_fusion_weights
from stereopipe.matchers.select import select_matcher
from stereopipe.matchers.sgm import SGMMatcher
from stereopipe.results import MatchResult

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def texture_pair(h: int = 64, w: int = 128, shift: int = 7, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random texture and its right view, the whole scene at disparity ``shift``."""
    import cv2

    rng = np.random.default_rng(seed)
    wide = cv2.GaussianBlur(rng.integers(0, 256, size=(h, w + shift, 3)).astype(np.uint8), (3, 3), 0)
    return np.ascontiguousarray(wide[:, :w]), np.ascontiguousarray(wide[:, shift:])  # x_r = x_l - shift


def test_costs_are_lowest_at_the_true_disparity():
    left, right = texture_pair()
    gl, gr = grey(left), grey(right)
    sl, sr = _signal(gl), _signal(gr)
    cl, cr = census(gl), census(gr)
    inner = (slice(5, -5), slice(20, -5))
    for cost in (lambda d: matching_cost(sl, sr, d), lambda d: census_cost(cl, cr, d)):
        at = [float(cost(np.full(gl.shape, d, np.float32))[inner].mean()) for d in (5.0, 6.0, 7.0, 8.0, 9.0)]
        assert int(np.argmin(at)) == 2 and at[2] < 0.25 * min(at[0], at[4])


def test_census_counts_darker_neighbours():
    g = np.zeros((5, 5), np.float32)
    g[2, 2] = 10.0  # a bright centre: all 24 neighbours darker
    assert int(np.bitwise_count(census(g)[2, 2])) == 24
    assert int(np.bitwise_count(census(-g)[2, 2])) == 0


def test_features_of_a_real_pair_are_finite_and_named():
    left, right = texture_pair()
    sgm = SGMMatcher(block_size=5, keep_layers=True).match(left, right, max_disparity=16)
    assert set(sgm.layers) == {"raw", "lr_delta"}
    plain = SGMMatcher(block_size=5).match(left, right, max_disparity=16)
    np.testing.assert_array_equal(plain.disparity, sgm.disparity)  # the layers do not change the output
    net = MatchResult(np.full(left.shape[:2], 7.0, np.float32), np.full(left.shape[:2], 0.5, np.float32))
    feats, cand = fusion_features(left, right, net, sgm, 16)
    assert feats.shape == (len(FEATURE_NAMES), 64, 128) and feats.dtype == np.float32
    assert np.isfinite(feats).all() and np.abs(feats).max() <= 2.0
    assert np.isfinite(cand.net).all() and np.isfinite(cand.sgm).all()
    i = FEATURE_NAMES.index("agreement_scene")
    assert feats[i].min() == feats[i].max() > 0.9  # SGM and this "network" agree on a fronto-parallel scene


def _synthetic_scenes(n: int = 4) -> list[FusionScene]:
    """Scenes where the network is right on the left half and SGM on the right half, and a feature says
    which half a pixel is in: a model that learns anything learns to pick by it."""
    rng = np.random.default_rng(1)
    out = []
    for i in range(n):
        h, w = 64, 64
        gt = rng.uniform(5, 40, size=(h, w)).astype(np.float32)
        left_half = np.zeros((h, w), bool)
        left_half[:, : w // 2] = True
        net = np.where(left_half, gt, gt + 6).astype(np.float32)
        sgm = np.where(left_half, gt - 6, gt).astype(np.float32)
        feats = rng.normal(0, 0.1, size=(len(FEATURE_NAMES), h, w)).astype(np.float32)
        feats[0] = left_half
        out.append(FusionScene(feats, net, sgm, gt, f"s{i}", "synthetic"))
    return out


def test_training_learns_the_selection_and_saves(tmp_path):
    scenes = _synthetic_scenes()
    model = train_fusion(scenes, FusionTrainConfig(steps=60, batch=2, crop=32, lr=1e-2), log=lambda m: None)
    s = scenes[0]
    with torch.inference_mode():
        select, residual, conf = model(torch.from_numpy(s.features)[None])
    take_net = select[0, 0].numpy() > 0
    assert take_net[:, :28].mean() > 0.9 and take_net[:, 36:].mean() < 0.1
    path = save_fusion_weights(model, tmp_path / "f.safetensors", {"trained_on": ["synthetic"]})
    again, meta = load_fusion_model(path)
    assert meta["feature_names"] == list(FEATURE_NAMES) and meta["trained_on"] == ["synthetic"]
    for a, b in zip(model.state_dict().values(), again.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)


def test_synthetic_training_scenes_have_ground_truth_in_the_left_strip():
    """The generator's scenes (``--synthetic N``) give exact ground truth where the real training families
    have none: the strip on the left whose match leaves the right image, and occlusions."""
    from stereopipe.evaluate import iter_loaders
    from stereopipe.fusion.data import SyntheticScenes

    ds = SyntheticScenes(2, seed=3, size=(64, 160), max_disparity=48.0)
    labels = [label for label, _ in iter_loaders([ds])]
    assert labels == ["synthetic/s3_64x160_d48_r1_0", "synthetic/s3_64x160_d48_r1_1"]  # cache keys differ
    for i in range(2):
        sample = ds[i]
        gt = sample["disparity"].numpy()
        assert sample["meta"]["family"] == "synthetic" and sample["left"].shape == (3, 64, 160)
        assert np.isfinite(gt).all() and 0 <= gt.min() and gt.max() < 48
        strip = np.arange(160)[None, :] < gt  # matches that leave the right image
        assert strip.any() and (~sample["masks"]["noc"].numpy()).any()
    again = SyntheticScenes(2, seed=3, size=(64, 160), max_disparity=48.0)[1]
    np.testing.assert_array_equal(again["left"].numpy(), ds[1]["left"].numpy())  # deterministic


def test_relit_scenes_change_only_the_right_view_deterministically():
    """``--relit``: each scene again with its right view under another exposure and lighting; the left
    view and the ground truth are the scene's own, the family and name say what was done."""
    from stereopipe.evaluate import iter_loaders
    from stereopipe.fusion.data import RelitScenes, SyntheticScenes, relight, source_label

    base = SyntheticScenes(2, seed=3, size=(64, 160), max_disparity=48.0)
    relit = RelitScenes(base)
    labels = [label for label, _ in iter_loaders([relit])]
    assert labels == ["synthetic+relit/s3_64x160_d48_r1_0~relit0", "synthetic+relit/s3_64x160_d48_r1_1~relit0"]
    for i in range(2):
        a, b = base[i], relit[i]
        np.testing.assert_array_equal(a["left"].numpy(), b["left"].numpy())
        np.testing.assert_array_equal(a["disparity"].numpy(), b["disparity"].numpy())
        assert b["right"].dtype == a["right"].dtype and b["right"].shape == a["right"].shape
        diff = np.abs(b["right"].numpy().astype(np.float32) - a["right"].numpy().astype(np.float32))
        assert diff.mean() > 0.02 * (255 if a["right"].dtype == torch.uint8 else 1)
        np.testing.assert_array_equal(b["right"].numpy(), RelitScenes(base)[i]["right"].numpy())
    # --exclude family/name leaves out the scene and its relit copy (cross-validation stays clean)
    assert source_label(*labels[0].split("/")) == "synthetic/s3_64x160_d48_r1_0"
    assert source_label("kitti2012", "000003_10") == "kitti2012/000003_10"
    img = np.full((20, 30, 3), 128, np.uint8)
    out = relight(img, np.random.default_rng(0))
    assert out.dtype == np.uint8 and out.shape == img.shape and not np.array_equal(out, img)


def test_the_cache_is_remade_when_the_matchers_change(tmp_path):
    """A cached scene remembers the SGM parameters and network weights it was made with: training with
    other ones computes it again instead of reading features of the old candidates."""
    from stereopipe.fusion.data import SyntheticScenes, cached_scenes, matchers_fingerprint
    from stereopipe.fusion.matcher import default_candidate_matchers

    ds = SyntheticScenes(1, seed=5, size=(48, 128), max_disparity=24.0)
    net, sgm = default_candidate_matchers()
    other = SGMMatcher(keep_layers=True, pad_border=False)
    assert matchers_fingerprint(net, sgm) != matchers_fingerprint(net, other)
    net.regression_radius = 4  # another network candidate
    before = matchers_fingerprint(net, sgm)
    net.regression_radius = None
    assert before != matchers_fingerprint(net, sgm)
    logs: list[str] = []
    first = cached_scenes([ds], net, sgm, tmp_path, log=logs.append)
    cached_scenes([ds], net, sgm, tmp_path, log=logs.append)  # same matchers: read back
    redone = cached_scenes([ds], net, other, tmp_path, log=logs.append)
    assert len(logs) == 2 and "other matchers" in logs[1], logs
    assert len(list(tmp_path.glob("*.npz"))) == 1
    assert not np.array_equal(first[0].sgm, redone[0].sgm)  # the band SGBM leaves unmatched differs


def test_a_cache_write_that_fails_leaves_no_file_behind(tmp_path, monkeypatch):
    """A scene file appears whole or not at all (written under another name, then renamed), so that a
    second training process reading the same cache, or the next run after a crash, never loads half of one."""
    import stereopipe.fusion.data as fdata
    from stereopipe.fusion.matcher import default_candidate_matchers

    ds = fdata.SyntheticScenes(1, seed=5, size=(48, 128), max_disparity=24.0)
    net, sgm = default_candidate_matchers()
    real_savez = np.savez

    def savez_then_fail(f, **arrays):
        real_savez(f, **arrays)
        f.truncate(100)  # as if the disk filled up half-way
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fdata.np, "savez", savez_then_fail)
    with pytest.raises(OSError, match="No space"):
        fdata.cached_scenes([ds], net, sgm, tmp_path, log=lambda _: None)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(fdata.np, "savez", real_savez)
    (scene,) = fdata.cached_scenes([ds], net, sgm, tmp_path, log=lambda _: None)
    assert [p.suffix for p in tmp_path.iterdir()] == [".npz"] and scene.features.shape[0] > 0


def test_families_weigh_equally_unless_told():
    scenes = [*_synthetic_scenes(3), *(FusionScene(s.features, s.net, s.sgm, s.gt, s.name, "real")
                                       for s in _synthetic_scenes(1))]
    np.testing.assert_allclose(sampling_weights(scenes), [1 / 6, 1 / 6, 1 / 6, 1 / 2])
    np.testing.assert_allclose(sampling_weights(scenes, {"synthetic": 0.25}), [0.25 / 3 / 1.25] * 3 + [1 / 1.25])
    with pytest.raises(ValueError, match="family weights"):
        sampling_weights(scenes, {"synthetic": -1.0})
    with pytest.raises(ValueError, match="family weights"):
        sampling_weights(scenes, {"synthetic": float("nan")})


@pytest.mark.parametrize("item", ["synthetic=-1", "synthetic=nan", "synthetic=inf", "synthetic", "=2", "a=b"])
def test_fusion_training_cli_rejects_bad_family_weights(item, tmp_path, capsys):
    """A usage error (exit 2) naming the option, before any data is read (the paths do not exist)."""
    from stereopipe.fusion.train import main, parse_family_weights

    with pytest.raises(ValueError, match="--family-weight"):
        parse_family_weights([item])
    with pytest.raises(SystemExit) as exc:
        main(["--data", str(tmp_path / "none"), "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "f"),
              "--family-weight", item])
    assert exc.value.code == 2 and "error: --family-weight: expected FAMILY=W" in capsys.readouterr().err
    assert parse_family_weights(["synthetic=0.3", "kitti2012=0"]) == {"synthetic": 0.3, "kitti2012": 0.0}


def test_fusion_training_cli_rejects_a_bad_synthetic_size(tmp_path, capsys):
    from stereopipe.fusion.train import main

    common = ["--data", str(tmp_path / "none"), "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "f")]
    for size in ("big", "8x8", "1x2x3"):
        with pytest.raises(SystemExit) as exc:
            main([*common, "--synthetic-size", size])
        assert exc.value.code == 2 and "error: --synthetic-size: " in capsys.readouterr().err
    for shape in (["--dilations", "1", "0"], ["--width", "0"]):
        with pytest.raises(SystemExit) as exc:
            main([*common, *shape])
        assert exc.value.code == 2 and "error: --width and --dilations: positive" in capsys.readouterr().err
    for radius in ("-1", "four", "2.5"):
        with pytest.raises(SystemExit) as exc:
            main([*common, "--network-regression-radius", radius])
        assert exc.value.code == 2 and "error: --network-regression-radius: " in capsys.readouterr().err


def test_bad_fusion_weights_give_clear_errors(tmp_path):
    with pytest.raises(MatcherError, match="no such file"):
        read_fusion_metadata(tmp_path / "missing.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(MatcherError, match="not a readable safetensors"):
        read_fusion_metadata(junk)
    model = FusionModel(FusionModelConfig(in_channels=len(FEATURE_NAMES)))
    path = save_fusion_weights(model, tmp_path / "f.safetensors", {})
    import json

    from safetensors.torch import load_file, save_file

    meta = read_fusion_metadata(path)
    meta["feature_names"] = ["other"]
    save_file(load_file(str(path)), str(path), metadata={"stereopipe": json.dumps(meta)})
    with pytest.raises(MatcherError, match="other features"):
        load_fusion_model(path)


@pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped fusion weights")
def test_fusion_method_runs_and_reports(tmp_path):
    left, right = texture_pair(96, 160)
    matcher, reason = select_matcher(DisparityConfig(method="fusion"))
    result = matcher.match(left, right, max_disparity=32)
    assert result.info["method"] == "fusion" and result.disparity.shape == (96, 160)
    assert np.isfinite(result.disparity).mean() > 0.9
    c = result.confidence[np.isfinite(result.disparity)]
    assert c.min() >= 0 and c.max() <= 1
    f = result.info["fusion"]
    shares = f["network_fraction"] + f["sgm_fraction"] + f.get("coarse_sgm_fraction", 0.0)
    assert shares == pytest.approx(result.info["valid_fraction"])
    assert f["gate"] == ("coarse_sgm_fraction" in f)  # the shipped file's gate takes SGM at half resolution
    assert set(result.info["timings"]) == {"sgm_s", "cfpnet_s", "features_s", "model_s", "refine_s",
                                           *(["coarse_sgm_s"] if f["gate"] else [])}
    assert f["refine"] == DEFAULT_FUSION_REFINE
    inner = result.disparity[10:-10, 40:-10]
    assert np.median(np.abs(inner - 7.0)) < 0.5
    assert not any("trained on SGM with other settings" in w for w in result.info["warnings"])
    # SGM options other than those the model was trained on: the run says its record does not apply
    other, _ = select_matcher(DisparityConfig(method="fusion", sgm=SGMParams(lr_check=True)))
    warned = other.match(left, right, max_disparity=32).info["warnings"]
    assert any("lr_check=True, trained with False" in w and "record does not apply" in w for w in warned), warned


@pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped fusion weights")
def test_a_record_older_than_an_sgm_option_counts_as_its_former_behaviour(tmp_path):
    """A fusion file whose ``sgm_params`` predate ``photometric`` was trained on raw-input SGM: run with
    today's default (auto) it warns that its record does not apply; with photometric="raw" it does not."""
    import json

    from safetensors.torch import load_file, save_file

    from stereopipe.fusion.matcher import LearnedFusionMatcher, default_candidate_matchers

    path = tmp_path / "old.safetensors"
    path.write_bytes(SHIPPED.read_bytes())
    meta = read_fusion_metadata(path)
    meta["sgm_params"] = {k: v for k, v in meta["sgm_params"].items() if k != "photometric"}
    save_file(load_file(str(path)), str(path), metadata={"stereopipe": json.dumps(meta)})
    left, right = texture_pair(96, 160)
    net, _ = default_candidate_matchers()
    for sgm, warns in ((SGMMatcher(), True), (SGMMatcher(photometric="raw"), False)):
        info = LearnedFusionMatcher(net, sgm, weights=path).match(left, right, max_disparity=32).info
        said = [w for w in info["warnings"] if "record does not apply" in w]
        assert bool(said) == warns, info["warnings"]
        if warns:
            assert "photometric='auto', trained with 'raw'" in said[0]


@pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped fusion weights")
def test_the_fusion_runs_its_network_with_the_window_it_was_trained_on(tmp_path):
    """The network's soft-argmin window is the fusion model's (metadata ``network_regression_radius``;
    all bins for a model without it), whatever the network weights' own default."""
    import json

    from safetensors.torch import load_file, save_file

    from stereopipe.fusion.matcher import LearnedFusionMatcher, default_candidate_matchers

    meta = read_fusion_metadata(SHIPPED)
    for radius, expected in ((None, None), ("full", None), (3, 3)):
        path = tmp_path / f"r{radius}.safetensors"
        m = {k: v for k, v in meta.items() if k != "network_regression_radius"}
        if radius is not None:
            m["network_regression_radius"] = radius
        save_file(load_file(str(SHIPPED)), str(path), metadata={"stereopipe": json.dumps(m)})
        net, sgm = default_candidate_matchers()
        net.regression_radius = 7  # as a weights file could ask
        LearnedFusionMatcher(net, sgm, weights=path)
        assert net.regression_radius == expected
    # a window the user asked for is overridden too, and the run says so
    from stereopipe.matchers.cfpnet import CFPNetMatcher

    asked = CFPNetMatcher(None, dtype="auto", regression_radius=2)
    fused = LearnedFusionMatcher(asked, SGMMatcher(), weights=tmp_path / "r3.safetensors")
    left, right = texture_pair(96, 160)
    warned = fused.match(left, right, max_disparity=32).info["warnings"]
    assert asked.regression_radius == 3
    assert any("asked as +-2 bins" in w and "trained on +-3 bins" in w for w in warned), warned
    quiet = LearnedFusionMatcher(CFPNetMatcher(None, dtype="auto"), SGMMatcher(), weights=tmp_path / "r3.safetensors")
    assert quiet._window_warning is None  # the weights' own default: nothing was asked
    shipped_net, sgm = default_candidate_matchers()
    LearnedFusionMatcher(shipped_net, sgm)
    from stereopipe.matchers.cfpnet import parse_regression_radius

    assert shipped_net.regression_radius == parse_regression_radius(meta.get("network_regression_radius"))


@pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped fusion weights")
def test_auto_picks_fusion_from_its_record():
    from cfpnet.hub import resolve_weights
    from stereopipe.hashing import tensors_sha256

    meta = read_fusion_metadata(SHIPPED)
    v = meta["validation"]
    beats = v["fusion_mean"] < min(v["sgm_mean"], v["cfpnet_mean"])
    # made with the shipped network's tensors (the file's metadata may have changed since: its record, its
    # soft-argmin window, which the fusion overrides with the one it was trained on)
    assert meta["network_tensors_sha256"] == tensors_sha256(resolve_weights(None))
    _, reason = select_matcher("auto")
    assert reason.startswith("fusion:") == beats, reason
    if beats:
        assert f"{100 * v['fusion_mean']:.2f} %" in reason and f"{100 * v['sgm_mean']:.2f} %" in reason


@pytest.mark.skipif(not (DATA / "middlebury2003" / "teddy").is_dir() or not (DATA / "middlebury2001").is_dir(),
                    reason="../shared/data/middlebury2001 or middlebury2003 absent")
@pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped fusion weights")
def test_fusion_beats_sgm_on_held_out_real_scenes():
    """Middlebury 2001 and 2003 (5 scenes never trained on): the fused maps have clearly fewer bad pixels
    than SGM's (the shipped model with its refinement: 0.73x their mean bad-2, 0.87x before it; teddy
    alone 0.83x)."""
    from cfpnet.data.detect import open_datasets
    from stereopipe.evaluate import evaluate

    datasets, _ = open_datasets([DATA / "middlebury2001", DATA / "middlebury2003"])
    fusion = evaluate(select_matcher(DisparityConfig(method="fusion"))[0], datasets, error_maps=False)
    sgm = evaluate(select_matcher("sgm")[0], datasets, error_maps=False)
    assert fusion.mean["bad-2_all"] < 0.9 * sgm.mean["bad-2_all"]
    assert fusion.mean["bad-1_all"] < sgm.mean["bad-1_all"]
    # the fusion's confidence ranks its errors better than SGM's ranks SGM's
    assert fusion.mean["sparsification_ause"] < sgm.mean["sparsification_ause"]


@pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped fusion weights")
def test_the_fusion_record_follows_the_network_tensors_not_its_metadata(tmp_path):
    """Re-recording the network's validation (ship_weights.py record) rewrites the file and its SHA-256;
    the fusion record still applies (same tensors, any key layout). Other tensors do not."""
    from cfpnet.checkpoint import load_checkpoint, save_checkpoint
    from cfpnet.hub import resolve_weights
    from stereopipe.matchers.select import fusion_evidence

    shipped = resolve_weights(None)
    record, _ = fusion_evidence(DisparityConfig(), shipped)
    assert record is not None
    model, config, meta = load_checkpoint(shipped)
    relabelled = save_checkpoint(tmp_path / "relabelled", model, config, {**meta, "note": "re-recorded"},
                                 dtype=torch.float16)
    record, why = fusion_evidence(DisparityConfig(), relabelled)
    assert record is not None, why
    with torch.no_grad():
        next(model.parameters()).add_(1.0)
    other = save_checkpoint(tmp_path / "other", model, config, meta, dtype=torch.float16)
    record, why = fusion_evidence(DisparityConfig(), other)
    assert record is None and "validated with other network weights" in why


@pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped fusion weights")
def test_compare_takes_its_primary_output_by_autos_evidence(monkeypatch):
    _, auto_reason = select_matcher("auto")
    from stereopipe.matchers import cfpnet as cfpnet_matcher

    loads = []
    init = cfpnet_matcher.CFPNetMatcher.__init__
    monkeypatch.setattr(cfpnet_matcher.CFPNetMatcher, "__init__",
                        lambda self, *a, **k: (loads.append(1), init(self, *a, **k))[1])
    matcher, reason = select_matcher("compare")
    expected = auto_reason.split(":", 1)[0]
    assert f"primary output {expected}" in reason
    left, right = texture_pair(96, 160)
    result = matcher.match(left, right, max_disparity=32)
    comparison = result.info["comparison"]
    assert result.info["method"] == comparison["primary"] == expected
    assert len(loads) == 1  # the network auto loaded for its decision is the comparison's (loaded once)
    assert set(matcher.last.results) >= {"cfpnet", "sgm"}
    if expected == "fusion":  # fused from the two results the comparison already holds
        fused = matcher.last.results["fusion"]
        np.testing.assert_array_equal(result.disparity, fused.disparity)
        np.testing.assert_array_equal(fused.layers["network"], matcher.last.results["cfpnet"].disparity)


def test_merged_members_average_and_the_fused_form_computes_the_same(tmp_path):
    from stereopipe.fusion.model import FusedEnsemble
    from stereopipe.fusion.weights import merge_fusion_weights

    torch.manual_seed(0)
    cfg = FusionModelConfig(in_channels=len(FEATURE_NAMES))
    paths = []
    for i in range(3):
        paths.append(save_fusion_weights(FusionModel(cfg), tmp_path / f"m{i}.safetensors", {
            "trained_on": [f"s{i}"], "seed": i, "steps": 10, "network_weights": "n.safetensors",
            "network_sha256": "ab" * 32}))
    merged = merge_fusion_weights(paths, tmp_path / "merged.safetensors")
    model, meta = load_fusion_model(merged)
    assert model.config.members == 3 and meta["trained_on"] == ["s0", "s1", "s2"]
    # what auto checks carries over, and each member's recipe is kept
    assert meta["network_sha256"] == "ab" * 32 and meta["network_weights"] == "n.safetensors"
    assert [m["seed"] for m in meta["members"]] == [0, 1, 2]
    other = save_fusion_weights(FusionModel(cfg), tmp_path / "other.safetensors", {"network_sha256": "cd" * 32})
    with pytest.raises(MatcherError, match="different network weights"):
        merge_fusion_weights([paths[0], other], tmp_path / "bad.safetensors")
    assert not (tmp_path / "bad.safetensors").exists()
    # the same network run with another soft-argmin window is another candidate: refused too
    windowed = save_fusion_weights(FusionModel(cfg), tmp_path / "win.safetensors", {
        "network_sha256": "ab" * 32, "network_regression_radius": 4})
    with pytest.raises(MatcherError, match="radius 4"):
        merge_fusion_weights([paths[0], windowed], tmp_path / "bad.safetensors")
    both = merge_fusion_weights([windowed, windowed], tmp_path / "win2.safetensors")
    assert load_fusion_model(both)[1]["network_regression_radius"] == 4
    x = torch.randn(1, len(FEATURE_NAMES), 40, 56)
    singles = [load_fusion_model(p)[0] for p in paths]
    with torch.inference_mode():
        raw = [torch.cat([s(x)[0], torch.atanh(s(x)[1] / cfg.max_residual), s(x)[2]], 1) for s in singles]
        mean = torch.stack(raw).mean(0)
        out = model(x)
        torch.testing.assert_close(out[0], mean[:, 0:1], atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(out[2], mean[:, 2:3], atol=1e-5, rtol=1e-4)
        for a, b in zip(out, FusedEnsemble.from_model(model)(x), strict=True):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


def test_unusable_fusion_weights_the_user_named_are_an_error(tmp_path):
    """A fusion file named with --fusion-weights that cannot be read is an input error for every method
    that would use it (no silent SGM fallback); missing shipped weights stay a fallback (test_select)."""
    junk = tmp_path / "fusion.safetensors"
    junk.write_bytes(b"not a model")
    for method, fallback in (("fusion", None), ("fusion", True), ("auto", None), ("compare", None)):
        with pytest.raises(MatcherError, match="--fusion-weights: .*not a readable safetensors"):
            select_matcher(DisparityConfig(method=method, fallback=fallback, fusion_weights=str(junk)))
    with pytest.raises(MatcherError, match="--fusion-weights: .*no such file"):
        select_matcher(DisparityConfig(method="fusion", fallback=False, fusion_weights=str(tmp_path / "none")))


@pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped fusion weights")
def test_a_vertical_rig_fuses_as_its_transposed_pair():
    """Disparity along y: the fused map is the horizontal pair's, transposed (matchers and features
    all run along the baseline)."""
    import copy

    from tests.test_sgm import _geometry

    left, right = texture_pair(64, 128)
    g_h = _geometry(1000.0, 0.1, (128, 64))
    g_v = copy.copy(g_h)
    g_v.vertical = True
    top, bottom = (np.ascontiguousarray(x.transpose(1, 0, 2)) for x in (left, right))
    plain, _ = select_matcher(DisparityConfig(method="fusion", fallback=False, fusion_refine="none"))
    horizontal = plain.match(left, right, g_h, max_disparity=16)
    vertical = plain.match(top, bottom, g_v, max_disparity=16)
    np.testing.assert_allclose(vertical.disparity, horizontal.disparity.T, atol=1e-4, equal_nan=True)
    np.testing.assert_allclose(vertical.confidence, horizontal.confidence.T, atol=1e-4)
    # the refinement (isotropic, but OpenCV's weighted median breaks ties and picks its 256 value levels
    # in scan order) gives the same map up to those levels
    refined, _ = select_matcher(DisparityConfig(method="fusion", fallback=False))
    horizontal = refined.match(left, right, g_h, max_disparity=16)
    vertical = refined.match(top, bottom, g_v, max_disparity=16)
    assert np.array_equal(np.isnan(vertical.disparity), np.isnan(horizontal.disparity.T))
    diff = np.abs(vertical.disparity - horizontal.disparity.T)[np.isfinite(vertical.disparity)]
    assert np.mean(diff <= 0.25) > 0.97 and np.median(diff) < 0.1, (np.mean(diff <= 0.25), np.median(diff))

"""CFPNetMatcher: shapes, NaN handling, confidence, memory policy, weights and the no-weights error."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import cfpnet
import cfpnet.hub
from cfpnet.checkpoint import CheckpointError, save_checkpoint
from cfpnet.config import CFPNetConfig
from cfpnet.model.regression import peak_confidence
from stereopipe.errors import InputError, MatcherError
from stereopipe.frame import StereoFrame
from stereopipe.geometry import RectifiedGeometry
from stereopipe.matchers.cfpnet import CFPNetMatcher, valid_disparity_mask
from stereopipe.matchers.stage import DisparityStage

TINY = CFPNetConfig(max_disparity=32, width=0.25, blocks=(1, 2, 1))


@pytest.fixture(scope="module")
def model() -> torch.nn.Module:
    torch.manual_seed(0)
    m = cfpnet.build(TINY).eval()
    with torch.no_grad():  # spread the (untrained) output so that it is not a constant map
        m.aggregation.path_a.classif[2].bias.normal_(0, 0.5)
    return m


def texture_pair(h: int = 37, w: int = 61, shift: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    wide = rng.integers(0, 256, size=(h, w + shift, 3), dtype=np.uint8)
    return np.ascontiguousarray(wide[:, :w]), np.ascontiguousarray(wide[:, shift:])  # x_r = x_l - shift


def geometry(w: int, h: int, roi=None, vertical: bool = False) -> RectifiedGeometry:
    P1 = np.array([[100.0, 0, w / 2, 0], [0, 100.0, h / 2, 0], [0, 0, 1, 0]])
    P2 = P1.copy()
    P2[1 if vertical else 0, 3] = -100.0 * 0.1
    return RectifiedGeometry(np.eye(3), np.eye(3), P1, P2, np.eye(4), (w, h), roi or (0, 0, w, h),
                             (0, 0, w, h), vertical=vertical, passthrough=roi is None)


def normalised(img: np.ndarray) -> torch.Tensor:
    t = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255.0
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    return (t - mean) / std


def test_odd_size_shapes_nan_and_confidence(model):
    left, right = texture_pair()
    res = CFPNetMatcher(model=model).match(left, right)
    d, c = res.disparity, res.confidence
    assert d.shape == (37, 61) and d.dtype == np.float32
    assert c.shape == (37, 61) and c.dtype == np.float32
    assert np.all((c >= 0) & (c <= 1))
    cols = np.arange(61)[None, :].repeat(37, 0)
    # default: pixels matching left of the right image keep the estimate, with confidence 0
    assert np.isfinite(d).all()
    outside = cols - d < 0
    assert outside[:, 0].all()  # column 0 matches inside only where d == 0 exactly (soft-argmin: never)
    assert np.all(c[outside] == 0) and (c[~outside] > 0).any()
    assert res.info["outside_right"] == "keep"
    dropped = CFPNetMatcher(model=model, outside_right="drop").match(left, right)
    invalid = ~np.isfinite(dropped.disparity)
    np.testing.assert_array_equal(invalid, outside)  # "drop": exactly those are NaN
    np.testing.assert_array_equal(dropped.disparity[~invalid], d[~invalid])
    assert np.all(dropped.confidence[invalid] == 0)
    assert 0 < np.isfinite(dropped.disparity).mean() < 1
    assert res.info["method"] == "cfpnet" and res.info["time_s"] > 0
    assert set(res.info["timings"]) == {"preprocess_s", "network_s", "postprocess_s", "subpixel_s"}
    assert "peak mass" in res.info["confidence"]


def test_disparity_is_the_network_output_and_normalisation_is_imagenet(model):
    left, right = texture_pair()
    res = CFPNetMatcher(model=model, outside_right="drop").match(left, right)
    with torch.no_grad():
        expected = model(normalised(left), normalised(right))[0].numpy()
    valid = np.isfinite(res.disparity)
    np.testing.assert_allclose(res.disparity[valid], expected[valid], atol=1e-4)
    # invalid pixels are exactly those outside [0, D) or matching outside the right image
    np.testing.assert_array_equal(valid, valid_disparity_mask(expected, 32))


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_matcher_runs_the_model_forward(model, dtype):
    # one inference path: the matcher's disparity and confidence are model(l, r, return_confidence=True,
    # confidence_radius=r) on the valid pixels, bit for bit
    left, right = texture_pair()
    res = CFPNetMatcher(model=model, confidence_radius=3, dtype=dtype).match(left, right)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == "bfloat16"):
        disp, conf = model(normalised(left), normalised(right), return_confidence=True, confidence_radius=3)
    disp, conf = disp[0].numpy(), conf[0].numpy()
    valid = np.isfinite(res.disparity)
    assert valid.mean() > 0.5
    np.testing.assert_array_equal(res.disparity[valid], disp[valid])
    matchable = res.confidence > 0
    assert matchable.mean() > 0.5
    np.testing.assert_array_equal(res.confidence[matchable], conf[matchable])
    assert "+-3 px" in res.info["confidence"]


def test_grayscale_is_replicated_and_bad_input_raises(model):
    left, right = texture_pair()
    gl, gr = left[..., 0], right[..., 0]
    m = CFPNetMatcher(model=model)
    a = m.match(gl, gr).disparity
    b = m.match(np.repeat(gl[..., None], 3, 2), np.repeat(gr[..., None], 3, 2)).disparity
    np.testing.assert_array_equal(a, b)
    with pytest.raises(InputError, match="uint8"):
        m.match(left.astype(np.float32), right)
    with pytest.raises(InputError, match="differ in size"):
        m.match(left, right[:, :-1])


def test_max_disparity_bound_and_range_warning(model):
    left, right = texture_pair()
    m = CFPNetMatcher(model=model)
    full = m.match(left, right).disparity
    cut = m.match(left, right, max_disparity=12).disparity
    with np.errstate(invalid="ignore"):
        assert np.all(~np.isfinite(cut) | (cut < 12))
        np.testing.assert_array_equal(np.isfinite(cut), np.isfinite(full) & (full < 12))
    # beyond the network's 32 px: matched at half size so that the whole 64 px range is searched
    res = CFPNetMatcher(model=model, range_downscale=True).match(left, right, max_disparity=64)
    assert res.info["scale_factor"] == 2.0 and res.info["max_disparity"] == 64
    assert any("exceeds the network's range" in w and "down-scaled by 2.00" in w for w in res.info["warnings"])
    assert res.disparity.shape == left.shape[:2]
    fixed = m.match(left, right, max_disparity=64)  # default: full size, with a warning
    assert fixed.info["scale_factor"] == 1.0
    assert any("larger disparities cannot be found" in w for w in fixed.info["warnings"])


def test_roi_and_vertical_geometry(model):
    left, right = texture_pair()
    m = CFPNetMatcher(model=model)
    res = m.match(left, right, geometry(61, 37, roi=(10, 5, 40, 20)))
    outside = np.ones((37, 61), bool)
    outside[5:25, 10:50] = False
    assert np.all(np.isnan(res.disparity[outside]))
    # vertical rig: same as matching the transposed images, transposed back
    lt, rt = np.ascontiguousarray(left.transpose(1, 0, 2)), np.ascontiguousarray(right.transpose(1, 0, 2))
    vert = m.match(lt, rt, geometry(37, 61, vertical=True)).disparity
    np.testing.assert_array_equal(vert, m.match(left, right).disparity.T)


def test_peak_confidence_on_known_distributions():
    d = 16
    one_hot = torch.zeros(1, d, 1, 3)
    one_hot[0, 5, 0, 0] = 1.0  # sharp peak inside
    one_hot[0, :, 0, 1] = 1.0 / d  # flat
    one_hot[0, 0, 0, 2], one_hot[0, 10, 0, 2] = 0.6, 0.4  # bimodal, peak at the border
    c = peak_confidence(one_hot, radius=2)[0, 0]
    assert c[0].item() == pytest.approx(1.0)
    assert c[1].item() == pytest.approx(3 / d)  # flat: argmax is bin 0, window 0..2 holds 3 bins
    assert c[2].item() == pytest.approx(0.6)


def test_auto_dtype_is_bfloat16_where_the_cpu_computes_in_it(model):
    """The pipeline's default precision (``DisparityConfig.dtype="auto"``): bf16 on CPUs with native bf16
    (measured as accurate on the held-out scenes: benchmarks/bf16_decision.py), float32 elsewhere."""
    from stereopipe.config import DisparityConfig
    from stereopipe.matchers.cfpnet import default_dtype

    native = torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()
    assert default_dtype(torch.device("cpu")) == (torch.bfloat16 if native else torch.float32)
    assert CFPNetMatcher(model=model, dtype="auto").dtype == default_dtype(torch.device("cpu"))
    assert DisparityConfig().dtype == "auto" and CFPNetMatcher(model=model).dtype == torch.float32


def test_bfloat16_agrees_with_float32(model):
    left, right = texture_pair()
    a = CFPNetMatcher(model=model).match(left, right).disparity
    result = CFPNetMatcher(model=model, dtype="bfloat16").match(left, right)
    b = result.disparity
    both = np.isfinite(a) & np.isfinite(b)
    assert both.mean() > 0.5
    assert np.median(np.abs(a[both] - b[both])) < 0.5
    # on a CPU without native bf16 (AVX2 only) it still runs (oneDNN's fused op is skipped there), and says
    # that it is emulated
    from cfpnet.precision import cpu_has_native_bf16

    emulated = [w for w in result.info["warnings"] if "emulated" in w]
    assert bool(emulated) == (not cpu_has_native_bf16())


def test_memory_refuse_and_downscale(model):
    left, right = texture_pair(h=64, w=96)
    est = cfpnet.estimate_memory(TINY, 64, 96)
    with pytest.raises(MatcherError, match="memory estimate"):
        CFPNetMatcher(model=model, memory_limit_bytes=est // 2, on_memory="refuse").match(left, right)
    half = cfpnet.estimate_memory(TINY, 32, 48)  # what a down-scale by 2 needs
    m = CFPNetMatcher(model=model, memory_limit_bytes=int(half * 1.01), on_memory="downscale")
    res = m.match(left, right)
    assert res.disparity.shape == (64, 96) and res.confidence.shape == (64, 96)
    assert 1.5 < res.info["scale_factor"] < 2.5
    assert res.info["memory_estimate_bytes"] <= half * 1.01
    assert np.isfinite(res.disparity).mean() > 0.3
    assert any("down-scaled" in w for w in res.info["warnings"])
    with pytest.raises(MatcherError, match="even a down-scale"):
        CFPNetMatcher(model=model, memory_limit_bytes=1000, max_downscale=2).match(left, right)


def test_no_weights_says_how_to_get_them(tmp_path, monkeypatch):
    monkeypatch.setenv("CFPNET_WEIGHTS_DIR", str(tmp_path))
    with pytest.raises(MatcherError) as err:
        CFPNetMatcher()
    msg = str(err.value)
    assert "no trained CFP-Net weights" in msg and "stereopipe train" in msg and "--weights FILE" in msg
    with pytest.raises(MatcherError, match="weights file not found"):
        CFPNetMatcher(weights=str(tmp_path / "missing.safetensors"))
    with pytest.raises(CheckpointError, match="stereopipe train"):
        cfpnet.hub.load("default")


def test_weights_file_and_shipped_name_load(tmp_path, monkeypatch, model):
    path = save_checkpoint(tmp_path / "mine", model, metadata={"iterations": 5})
    left, right = texture_pair()
    expected = CFPNetMatcher(model=model).match(left, right).disparity
    m = CFPNetMatcher(weights=str(path))
    assert m.metadata["iterations"] == 5 and m.weights == str(path)
    np.testing.assert_array_equal(m.match(left, right).disparity, expected)
    monkeypatch.setenv("CFPNET_WEIGHTS_DIR", str(tmp_path))
    assert CFPNetMatcher(weights="mine").metadata["iterations"] == 5
    assert cfpnet.hub.available_weights() == {"mine": path}
    assert cfpnet.hub.load("mine").metadata["iterations"] == 5


def test_unavailable_device_is_a_matcher_error(model):
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    with pytest.raises(MatcherError, match="CUDA is not available"):
        CFPNetMatcher(model=model, device="cuda")
    with pytest.raises(MatcherError, match="dtype"):
        CFPNetMatcher(model=model, dtype="int8")


def test_in_a_disparity_stage(model):
    left, right = texture_pair()
    frame = DisparityStage(CFPNetMatcher(model=model))(StereoFrame(left=left, right=right))
    assert frame.disparity.shape == (37, 61) and frame.info["disparity"]["method"] == "cfpnet"


class ConstantNet(torch.nn.Module):
    """Predicts disparity 5 px everywhere at whatever resolution it is given (to check the rescaling)."""

    def __init__(self, config: CFPNetConfig) -> None:
        super().__init__()
        self.config = config

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return torch.full(left.shape[:1] + left.shape[2:], 5.0)


def test_downscaled_disparity_is_scaled_back_to_full_resolution_pixels():
    left, right = texture_pair(h=64, w=96)
    net = ConstantNet(TINY)
    half = cfpnet.estimate_memory(TINY, 32, 48)
    res = CFPNetMatcher(model=net, memory_limit_bytes=int(half * 1.01)).match(left, right)
    f = res.info["scale_factor"]
    small_w = round(96 / f)
    assert np.isfinite(res.disparity).all()
    np.testing.assert_allclose(res.disparity, 5.0 * 96 / small_w, rtol=1e-5)
    assert any("no probability volume" in w for w in res.info["warnings"])
    matchable = np.arange(96)[None, :] - res.disparity >= 0
    assert matchable[:, 20:].all()
    assert np.all(res.confidence[matchable] == 1.0) and np.all(res.confidence[~matchable] == 0.0)


def test_an_authors_tar_checkpoint_loads_as_weights(tmp_path):
    torch.manual_seed(0)
    paper = cfpnet.build(CFPNetConfig())
    state = {f"module.{k}": v for k, v in paper.state_dict().items() if not k.endswith("num_batches_tracked")}
    torch.save({"epoch": 910, "state_dict": state, "train_loss": 0.5}, tmp_path / "checkpoint_910.tar")
    m = CFPNetMatcher(weights=str(tmp_path / "checkpoint_910.tar"))
    assert m.config == CFPNetConfig() and m.metadata["epoch"] == 910
    assert all(torch.equal(a, b) for a, b in zip(m.model.state_dict().values(), paper.state_dict().values(),
                                                  strict=True))


def test_regression_radius_from_the_weights_metadata_or_the_argument(tmp_path, model):
    left, right = texture_pair()
    plain = save_checkpoint(tmp_path / "plain", model, metadata={})
    tagged = save_checkpoint(tmp_path / "tagged", model, metadata={"regression_radius": 4})
    assert CFPNetMatcher(plain).regression_radius is None
    assert CFPNetMatcher(tagged).regression_radius == 4
    assert CFPNetMatcher(tagged, regression_radius="full").regression_radius is None
    assert CFPNetMatcher(plain, regression_radius=2).regression_radius == 2
    full = CFPNetMatcher(model=model).match(left, right)
    win = CFPNetMatcher(model=model, regression_radius=4).match(left, right)
    assert full.info["regression_radius"] is None and win.info["regression_radius"] == 4
    with torch.inference_mode():
        ref = model(normalised(left), normalised(right), regression_radius=4)[0].numpy()
    ok = np.isfinite(win.disparity)
    np.testing.assert_allclose(win.disparity[ok], ref[ok], atol=1e-4)
    assert np.nanmax(np.abs(win.disparity - full.disparity)) > 0.01
    both = (win.confidence > 0) & (full.confidence > 0)  # 0 where a match leaves the right image
    assert both.mean() > 0.5
    np.testing.assert_allclose(win.confidence[both], full.confidence[both], atol=1e-5)  # the same peak mass
    for bad in (-1, 2.5, "four", True):
        with pytest.raises(MatcherError, match="regression_radius"):
            CFPNetMatcher(model=model, regression_radius=bad)


def test_the_disparity_config_passes_the_regression_radius_and_checks_it():
    from stereopipe.config import CFPNetParams
    from stereopipe.errors import ConfigError
    from stereopipe.matchers import make_matcher

    assert make_matcher("cfpnet").regression_radius == cfpnet.load("default").metadata.get("regression_radius")
    assert make_matcher("cfpnet", regression_radius="full").regression_radius is None
    assert make_matcher("cfpnet", regression_radius=6).regression_radius == 6
    assert CFPNetParams.from_dict({"regression_radius": 3}).regression_radius == 3
    for bad in (-1, "all", 2.0, True):
        with pytest.raises(ConfigError, match="regression_radius"):
            CFPNetParams.from_dict({"regression_radius": bad})

"""CFP-Net model: configuration, parameter counts, shapes, fast path == reference, regression, loss."""

from __future__ import annotations

import math

import pytest
import torch

import cfpnet
import cfpnet.model.fast as fast
import cfpnet.model.winograd as winograd
from cfpnet import CFPNetConfig, build, count_parameters, disparity_loss, valid_mask
from cfpnet.errors import CFPNetError
from cfpnet.model.cost_volume import concat_volume, concat_volume_loop
from cfpnet.model.regression import disparity_regression

pytestmark = pytest.mark.usefixtures("one_thread")


def tiny(max_disparity: int = 32, **kw) -> cfpnet.CFPNet:
    cfg = dict(max_disparity=max_disparity, width=0.25, blocks=(1, 1, 1),
               dilations=((8, 1), (4, 1), (2, 2), (1, 1)), pool_sizes=(16, 8, 4, 2))
    cfg.update(kw)
    torch.manual_seed(0)
    return build(cfg)


def randomise_bn(model: torch.nn.Module, sharpen: float = 1.0) -> torch.nn.Module:
    """Random BN statistics and affine parameters (so that folding is really exercised)."""
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, torch.nn.modules.batchnorm._BatchNorm):
                n = mod.num_features
                mod.running_mean.copy_(torch.rand(n, generator=g) - 0.5)
                mod.running_var.copy_(torch.rand(n, generator=g) + 0.5)
                mod.weight.copy_(torch.rand(n, generator=g) + 0.5)
                mod.bias.copy_(torch.rand(n, generator=g) - 0.5)
        if model.config.upsampling == "deconv":
            model.aggregation.upsample.to_full[1].weight.mul_(sharpen)
    return model


# -- configuration and parameter counts -------------------------------------------------------------

def test_paper_parameter_counts() -> None:
    model = cfpnet.cfpnet_paper()
    fe = count_parameters(model.feature_extraction)
    assert count_parameters(model) == 4_532_738
    assert fe == 2_196_256
    assert count_parameters(model) - fe == 2_336_482
    assert count_parameters(build(keep_unused=True)) == 4_688_514  # the authors' count incl. deconv6_*


@pytest.mark.parametrize("pyramid,expected", [("spp", 4_328_386), ("aspp", 4_496_578)])
def test_ablation_parameter_counts(pyramid: str, expected: int) -> None:
    # the authors' removal (branch and level fusion dropped) + their unused 155,776 gives 4.48M / 4.65M
    model = build(pyramid=pyramid)
    assert count_parameters(model) == expected
    assert count_parameters(model) + 155_776 == pytest.approx({"spp": 4.48e6, "aspp": 4.65e6}[pyramid], rel=2e-3)


def test_width_multiplier_scales_parameters() -> None:
    half = count_parameters(build(width=0.5))
    assert 0.2 * 4_532_738 < half < 0.3 * 4_532_738


def test_named_parts_and_state_dict_layout() -> None:
    model = cfpnet.cfpnet_paper()
    fe, agg = model.feature_extraction, model.aggregation
    assert [n for n, _ in model.named_children()] == ["feature_extraction", "aggregation"]
    assert [n for n, _ in fe.named_children()] == ["backbone", "pyramid", "head"]
    assert [n for n, _ in agg.named_children()] == ["encoder", "path_a", "path_b", "fusion", "upsample"]
    assert isinstance(fe.pyramid.levels, torch.nn.ModuleList) and len(fe.pyramid.levels) == 4
    assert agg.path_a.up4[0].kernel_size == (3, 3, 3) and agg.path_b.up4[0].kernel_size == (5, 5, 5)
    keys = set(model.state_dict())
    for k in ["feature_extraction.backbone.stem.0.0.weight",
              "feature_extraction.backbone.stage1.blocks.0.downsample.0.weight",
              "feature_extraction.backbone.stage2.blocks.7.conv2.1.running_var",
              "feature_extraction.backbone.stage3.shortcut.0.0.weight",
              "feature_extraction.backbone.skip.0.1.weight", "feature_extraction.pyramid.levels.2.dilated.2.0.weight",
              "feature_extraction.pyramid.levels.0.pooled.1.0.weight", "feature_extraction.pyramid.fuse.2.weight",
              "feature_extraction.head.0.0.weight", "aggregation.encoder.stem.0.0.weight",
              "aggregation.encoder.refine.2.1.bias", "aggregation.path_a.lateral.0.0.weight",
              "aggregation.path_b.up16.0.weight", "aggregation.path_a.up4.1.running_mean",
              "aggregation.path_a.classif.2.bias", "aggregation.path_b.classif.0.0.weight",
              "aggregation.fusion.0.1.weight", "aggregation.upsample.to_half.0.weight",
              "aggregation.upsample.to_full.1.weight"]:
        assert k in keys, k
    assert not any(".unused." in k for k in keys)
    assert "feature_extraction.backbone.stage2.blocks.8.conv1.0.0.weight" not in keys  # 8 blocks in stage 2
    assert model.state_dict()["feature_extraction.head.0.0.weight"].shape[1] == 352
    assert any(".unused." in k for k in build(keep_unused=True).state_dict())
    trilinear = build(upsampling="trilinear", pyramid="spp").state_dict()
    assert "aggregation.upsample.classify.weight" in trilinear and not any(".dilated." in k for k in trilinear)


@pytest.mark.parametrize("cfg", [
    CFPNetConfig(), CFPNetConfig(pyramid="spp", upsampling="trilinear"), CFPNetConfig(pyramid="aspp", keep_unused=True),
    cfpnet.slim_config(), CFPNetConfig(width=0.3, blocks=(1, 5, 2), dilations=((2, 1),), pool_sizes=(4,)),
])
def test_parameter_count_from_the_config_alone(cfg: CFPNetConfig) -> None:
    from cfpnet.model.size import feature_parameters, parameter_count

    model = build(cfg)
    assert parameter_count(cfg) == count_parameters(model)
    assert feature_parameters(cfg) == count_parameters(model.feature_extraction)


def test_config_roundtrip_and_errors() -> None:
    cfg = CFPNetConfig(max_disparity=96, pyramid="spp", width=0.5)
    assert CFPNetConfig.from_dict(cfg.to_dict()) == cfg
    assert build(cfg.to_dict()).config == cfg
    with pytest.raises(CFPNetError, match="max_disparity"):
        CFPNetConfig(max_disparity=30)
    with pytest.raises(CFPNetError, match="pyramid"):
        CFPNetConfig(pyramid="fpn")
    with pytest.raises(CFPNetError, match="unknown"):
        CFPNetConfig.from_dict({"maxdisp": 192})
    with pytest.raises(CFPNetError, match="unknown"):
        CFPNetConfig.from_dict({1: 2, "a": 3})
    for field, value in [("width", "1.0"), ("width", float("nan")), ("width", True), ("width", 9.0),
                         ("max_disparity", -4), ("max_disparity", 192.0), ("max_disparity", 10**9),
                         ("blocks", "383"), ("blocks", [3, 8]), ("blocks", [3, "8", 3]), ("blocks", [3, 10**6, 3]),
                         ("dilations", [[1, 1], [2]]), ("dilations", [{"a": 1}] * 4), ("dilations", [[1, 1.5]] * 4),
                         ("pool_sizes", [0, 1, 2, 3]), ("pool_sizes", [[[[]]]] * 4), ("pool_sizes", list(range(1, 40))),
                         ("pyramid", ["cfsp"]), ("upsampling", None), ("keep_unused", "yes")]:
        with pytest.raises(CFPNetError, match=f"CFPNetConfig.{field}"):
            CFPNetConfig.from_dict({field: value})
    with pytest.raises(CFPNetError, match="B x 3 x H x W"):
        tiny()(torch.zeros(1, 1, 32, 32), torch.zeros(1, 1, 32, 32))


# -- shapes, dtypes, equivalence --------------------------------------------------------------------

@pytest.mark.parametrize("size", [(37, 61), (100, 333)])
@pytest.mark.parametrize("training", [False, True])
def test_shapes_and_dtypes_odd_sizes(size: tuple[int, int], training: bool) -> None:
    model = tiny().train(training)
    left, right = torch.randn(2, 3, *size), torch.randn(2, 3, *size)
    with torch.set_grad_enabled(training):
        disp, conf = model(left, right, return_confidence=True)
    assert disp.shape == conf.shape == (2, *size)
    assert disp.dtype == conf.dtype == torch.float32
    assert torch.isfinite(disp).all() and disp.min() >= 0 and disp.max() <= 31
    assert conf.min() >= 1 / 32 - 1e-6 and conf.max() <= 1 + 1e-6


def test_batch_one_training_on_small_maps() -> None:
    # 32x32, D=32: 1x1 pooled maps and a 1x1x1 volume at 1/32; plain BN would raise in training
    model = tiny().train()
    disp = model(torch.randn(1, 3, 32, 32), torch.randn(1, 3, 32, 32))
    disp.mean().backward()
    assert disp.shape == (1, 32, 32)


@pytest.mark.parametrize("kind", ["deconv3d", "conv3d", "conv2d"])
def test_bf16_weight_gradients_on_tiny_maps_are_finite_and_match_float32(kind: str) -> None:
    """Under CPU bf16 autocast, torch 2.13's oneDNN weight gradient is NaN in most draws on CPUs with
    avx512_bf16 for maps smaller than the kernel (a 5x5x5 stride-2 transposed conv on a 2-deep volume,
    a 5x5x5 stride-2 conv on a 3-deep one, a 3x3 stride-2 conv on a 1-wide map); the project's convbn
    blocks convolve those in float32. (On other CPUs this checks the same numbers, trivially finite.)"""
    from cfpnet.model.blocks import convbn, convbn_3d, deconvbn_3d

    torch.manual_seed(0)
    block, shape = {"deconv3d": (deconvbn_3d(16, 8, 5), (2, 16, 2, 4, 6)),
                    "conv3d": (convbn_3d(16, 8, 5, stride=2), (2, 16, 3, 4, 6)),
                    "conv2d": (convbn(16, 8, 3, stride=2), (2, 16, 8, 1))}[kind]
    conv = block[0]
    for _ in range(6):
        x = torch.randn(shape)
        g = torch.randn_like(conv(x)) * 1e-3
        conv.weight.grad = None
        with torch.autocast("cpu", dtype=torch.bfloat16):
            y = conv(x)
        assert y.dtype == torch.bfloat16
        y.float().backward(g)
        got = conv.weight.grad.clone()
        conv.weight.grad = None
        conv(x).backward(g)
        assert torch.isfinite(got).all()
        assert float((got - conv.weight.grad).norm()) <= 1e-2 * float(conv.weight.grad.norm())  # bf16 output


@pytest.mark.parametrize("max_disparity", [32, 36])
@pytest.mark.parametrize("force_phases", [False, True])
@pytest.mark.parametrize("force_winograd", [False, True])
def test_fast_path_equals_reference(max_disparity: int, force_phases: bool, force_winograd: bool,
                                    monkeypatch) -> None:
    if force_phases:  # run the sub-pixel phase convolutions even on these small maps
        monkeypatch.setattr(fast, "_SMALL", 0)
    if force_winograd:  # every stride-1 3x3x3 convolution by Winograd along D, small blocks of rows
        monkeypatch.setattr(winograd, "_MIN_CHANNELS", 0)
        monkeypatch.setattr(winograd, "_MIN_SLICE", 0)
        monkeypatch.setattr(winograd, "_BLOCK_VOXELS", 50)
    calls = []

    def counted(*args, **kw):
        calls.append(1)
        return winograd.conv3d_winograd_d(*args, **kw)

    monkeypatch.setattr(fast, "conv3d_winograd_d", counted)
    model = randomise_bn(tiny(max_disparity), sharpen=30.0).eval()
    left, right = torch.randn(1, 3, 45, 77), torch.randn(1, 3, 45, 77)
    with torch.inference_mode():
        ref = model.forward_reference(left, right)
        disp, conf = model(left, right, return_confidence=True)
        model.fast = False
        disp0, conf0 = model(left, right, return_confidence=True)
    assert (disp - ref).abs().max() < 1e-3
    assert (disp0 - ref).abs().max() < 1e-3
    assert (conf - conf0).abs().max() < 1e-4
    assert ref.std() > 0.5  # a non-trivial output
    assert bool(calls) == force_winograd  # tiny maps: the direct convolutions unless forced


def spread_trilinear(model: cfpnet.CFPNet) -> cfpnet.CFPNet:
    """With trilinear upsampling, spread and sharpen the untrained output (random biases before the
    fusion, a large 1x1x1 classifier) so that the disparity is not a near-constant map."""
    if model.config.upsampling == "trilinear":
        g = torch.Generator().manual_seed(3)
        agg = model.aggregation
        with torch.no_grad():
            agg.path_a.classif[2].bias.copy_(torch.randn(agg.path_a.classif[2].bias.shape, generator=g) * 0.5)
            agg.upsample.classify.weight.mul_(300.0)
    return model


def _check_fast_against_plain(model: cfpnet.CFPNet, size: tuple[int, int]) -> None:
    """Fast path == the authors' naive execution (disparity) and == the plain modules (disparity and
    peak-mass confidence at radius 0 and 2), on one random pair."""
    g = torch.Generator().manual_seed(2)
    left, right = torch.randn(1, 3, *size, generator=g), torch.randn(1, 3, *size, generator=g)
    model.eval()
    with torch.inference_mode():
        ref = model.forward_reference(left, right)
        fast_out = {r: model(left, right, return_confidence=True, confidence_radius=r) for r in (0, 2)}
        model.fast = False
        plain_out = {r: model(left, right, return_confidence=True, confidence_radius=r) for r in (0, 2)}
        model.fast = True
    assert ref.std() > 0.5  # a non-trivial output
    for r in (0, 2):
        (disp, conf), (disp0, conf0) = fast_out[r], plain_out[r]
        assert disp.shape == conf.shape == ref.shape
        assert (disp - ref).abs().max() < 1e-3
        assert (disp0 - ref).abs().max() < 1e-3
        err = (conf - conf0).abs()
        # the window sits on the argmax: a near tie may move it on a few pixels, nowhere else may it differ
        assert (err > 1e-4).float().mean() < 0.005, (r, err.max())
        assert conf.min() >= 0 and conf.max() <= 1 + 1e-6
    assert (fast_out[2][1] >= fast_out[0][1] - 1e-6).float().mean() > 0.995  # a wider window holds more mass


@pytest.mark.parametrize("upsampling", ["deconv", "trilinear"])
@pytest.mark.parametrize("pyramid", ["cfsp", "spp", "aspp"])
def test_fast_path_every_pyramid_and_upsampling(pyramid: str, upsampling: str) -> None:
    model = spread_trilinear(randomise_bn(tiny(32, pyramid=pyramid, upsampling=upsampling), sharpen=30.0))
    _check_fast_against_plain(model, (45, 77))


def test_fast_path_shipped_slim_configuration() -> None:
    torch.manual_seed(0)
    model = spread_trilinear(randomise_bn(cfpnet.cfpnet_slim()))  # the shipped weights' configuration, D = 96
    _check_fast_against_plain(model, (64, 128))


@pytest.mark.parametrize("upsampling", ["deconv", "trilinear"])
def test_fast_path_without_onednn(upsampling: str, monkeypatch) -> None:
    # the route of a torch without oneDNN's fused conv op (and of other devices): plain F.conv3d/conv2d
    monkeypatch.setattr(fast, "_CONV_RELU", None)
    monkeypatch.setattr(fast, "_SMALL", 0)  # and the sub-pixel phase convolutions
    model = spread_trilinear(randomise_bn(tiny(32, upsampling=upsampling), sharpen=30.0))
    _check_fast_against_plain(model, (45, 77))


def test_negative_confidence_radius_is_refused() -> None:
    with pytest.raises(CFPNetError, match="confidence_radius"):
        tiny()(torch.zeros(1, 3, 32, 32), torch.zeros(1, 3, 32, 32), confidence_radius=-1)


@pytest.mark.parametrize("kernel", [3, 5])
def test_sub_pixel_transposed_conv_is_exact(kernel: int) -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(6, 16, 6, 16, 10, generator=g)  # 6*16*6*16 > _SMALL: the phase path
    w = torch.randn(16, 8, kernel, kernel, kernel, generator=g)
    b = torch.randn(8, generator=g)
    ref = torch.nn.functional.conv_transpose3d(x, w, b, stride=2, padding=kernel // 2, output_padding=1)
    out = fast.conv_transpose3d_s2(x, w, b, kernel // 2, groups_in_batch=3)
    assert out.shape == (2, 24, 12, 32, 20)
    assert torch.allclose(out, torch.cat(list(ref.split(2)), dim=1), atol=1e-4)


@pytest.mark.parametrize("shape,block_rows", [((2, 5, 9, 13, 7), 4), ((1, 3, 1, 1, 1), None), ((1, 4, 2, 5, 6), 2),
                                              ((1, 6, 8, 7, 9), 3), ((2, 3, 5, 4, 33), 1), ((1, 2, 13, 11, 5), None)])
@pytest.mark.parametrize("relu", [False, True])
def test_winograd_depth_conv_is_exact(shape: tuple[int, ...], block_rows: int | None, relu: bool) -> None:
    # D not a multiple of 4 (a partial last tile), D < 4, single rows/columns, blocks of rows with a
    # partial last block, batch 2; float64 so that only the algebra is tested
    g = torch.Generator().manual_seed(0)
    x = torch.randn(*shape, generator=g, dtype=torch.float64)
    w = torch.randn(4, shape[1], 3, 3, 3, generator=g, dtype=torch.float64)
    b = torch.randn(4, generator=g, dtype=torch.float64) if relu else None
    ref = torch.nn.functional.conv3d(x, w, b, padding=1)
    ref = ref.relu() if relu else ref
    out = winograd.conv3d_winograd_d(x, w, b, relu=relu, block_rows=block_rows)
    assert out.shape == ref.shape and out.is_contiguous(memory_format=torch.channels_last_3d)
    assert torch.allclose(out, ref, rtol=0, atol=1e-11)


def test_winograd_depth_conv_into_channel_slice() -> None:
    # the result written into channels 3:7 of a concatenation buffer, the other channels untouched
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 5, 6, 9, 11, generator=g, dtype=torch.float64)
    w = torch.randn(4, 5, 3, 3, 3, generator=g, dtype=torch.float64)
    b = torch.randn(4, generator=g, dtype=torch.float64)
    buf = torch.full((2, 6, 9, 11, 10), 7.0, dtype=torch.float64)
    out = winograd.conv3d_winograd_d(x, w, b, relu=True, block_rows=4, out=buf[..., 3:7])
    ref = torch.nn.functional.conv3d(x, w, b, padding=1).relu()
    assert torch.allclose(out, ref, rtol=0, atol=1e-11)
    assert torch.allclose(buf[..., 3:7].permute(0, 4, 1, 2, 3), ref, rtol=0, atol=1e-11)
    assert (buf[..., :3] == 7).all() and (buf[..., 7:] == 7).all()


def test_winograd_depth_conv_float32_rounding() -> None:
    # the real layer shapes' channel counts, float32: rounding stays at a few 1e-6 of the output scale
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1, 128, 7, 12, 40, generator=g).contiguous(memory_format=torch.channels_last_3d)
    w = torch.randn(64, 128, 3, 3, 3, generator=g) * 0.05
    b = torch.randn(64, generator=g)
    ref = torch.nn.functional.conv3d(x.double(), w.double(), b.double(), padding=1).relu()
    out = winograd.conv3d_winograd_d(x, w, b, relu=True)
    assert (out.double() - ref).abs().max() < 2e-5 * ref.abs().max()


def test_cost_volume_matches_loop() -> None:
    left, right = torch.randn(2, 5, 7, 13), torch.randn(2, 5, 7, 13)
    vol = concat_volume(left, right, 9)
    assert vol.shape == (2, 10, 9, 7, 13)
    assert torch.equal(vol, concat_volume_loop(left, right, 9))


def test_eval_is_deterministic() -> None:
    model = randomise_bn(tiny()).eval()
    left, right = torch.randn(1, 3, 40, 64), torch.randn(1, 3, 40, 64)
    with torch.inference_mode():
        assert torch.equal(model(left, right), model(left, right))


def test_bf16_autocast_agrees_with_fp32() -> None:
    model = randomise_bn(tiny(), sharpen=10.0).eval()
    left, right = torch.randn(1, 3, 64, 96), torch.randn(1, 3, 64, 96)
    with torch.inference_mode():
        d32 = model(left, right)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            d16, c16 = model(left, right, return_confidence=True)
    assert d16.dtype == c16.dtype == torch.float32
    err = (d16 - d32).abs()
    assert d32.std() > 1.0
    assert err.median() < 0.1 and err.mean() < 0.25, (err.median(), err.mean())


# -- regression and loss ----------------------------------------------------------------------------

def test_soft_argmin_known_distribution() -> None:
    d = torch.arange(48, dtype=torch.float64)
    p = torch.exp(-0.5 * ((d - 17.3) / 2.0) ** 2)
    p = p / p.sum()
    expected = float((p * d).sum())
    cost = torch.log(p).float().view(1, 48, 1, 1).expand(2, 48, 3, 4)  # softmax(log p) = p
    disp, conf = disparity_regression(cost, return_confidence=True)
    assert disp.shape == (2, 3, 4)
    assert torch.allclose(disp, torch.full_like(disp, expected), atol=1e-4)
    assert math.isclose(expected, 17.3, abs_tol=1e-3)
    assert torch.allclose(conf, torch.full_like(conf, float(p.max())), atol=1e-6)
    # softmax over +cost: a high cost is the likely disparity
    peaked = torch.zeros(1, 48, 1, 1)
    peaked[0, 9] = 50.0
    assert torch.allclose(disparity_regression(peaked), torch.tensor(9.0), atol=1e-4)


def test_windowed_soft_argmin_ignores_the_other_mode() -> None:
    # a bimodal distribution: a sharp peak at 30.4 and a broad one around 8; the full expectation lies
    # between them, the windowed one on the main peak (renormalised inside +-R bins of the argmax)
    d = torch.arange(64, dtype=torch.float64)
    p = 0.7 * torch.exp(-0.5 * ((d - 30.4) / 1.0) ** 2) + 0.3 * torch.exp(-0.5 * ((d - 8.0) / 4.0) ** 2)
    p = p / p.sum()
    cost = torch.log(p).float().view(1, 64, 1, 1).expand(1, 64, 2, 3).contiguous()
    full = disparity_regression(cost)
    win = (d[26:35] * p[26:35]).sum() / p[26:35].sum()  # argmax 30, radius 4
    for inplace in (False, True):
        c = cost.clone()
        disp, conf = disparity_regression(c, return_confidence=True, confidence_radius=2, inplace=inplace,
                                          regression_radius=4)
        assert torch.allclose(disp, torch.full_like(disp, float(win)), atol=1e-4)
        assert torch.allclose(conf, torch.full_like(conf, float(p[28:33].sum())), atol=1e-5)
        assert inplace or torch.equal(c, cost)  # the caller's tensor is left alone unless in place
    assert abs(float(win) - 30.4) < 0.05 and float(full.mean()) < 25.0
    assert torch.allclose(disparity_regression(cost, regression_radius=63), full, atol=1e-4)  # window >= D
    # radius 0: the argmax itself
    assert torch.equal(disparity_regression(cost, regression_radius=0), torch.full((1, 2, 3), 30.0))
    with pytest.raises(ValueError, match="regression_radius"):
        disparity_regression(cost, regression_radius=-1)


@pytest.mark.parametrize("upsampling", ["deconv", "trilinear"])
def test_fast_path_windowed_regression_equals_plain(upsampling: str, monkeypatch) -> None:
    monkeypatch.setattr(fast, "_SMALL", 0)  # the phase layout's regression on these small maps too
    model = spread_trilinear(randomise_bn(tiny(32, upsampling=upsampling), sharpen=30.0)).eval()
    g = torch.Generator().manual_seed(4)
    left, right = torch.randn(1, 3, 45, 77, generator=g), torch.randn(1, 3, 45, 77, generator=g)
    with torch.inference_mode():
        full = model(left, right)
        disp, conf = model(left, right, return_confidence=True, confidence_radius=2, regression_radius=4)
        model.fast = False
        disp0, conf0 = model(left, right, return_confidence=True, confidence_radius=2, regression_radius=4)
        _, conf_full = model(left, right, return_confidence=True, confidence_radius=2)
    err = (disp - disp0).abs()
    assert (err > 1e-3).float().mean() < 0.005, err.max()  # an argmax near-tie may move a few pixels
    assert ((conf - conf0).abs() > 1e-4).float().mean() < 0.005
    assert ((conf0 - conf_full).abs() > 1e-4).float().mean() < 0.005  # the confidence does not change
    assert (disp - full).abs().max() > 0.1  # the window changes the output
    with pytest.raises(CFPNetError, match="regression_radius"):
        model(left, right, regression_radius=-2)


def test_loss_masks_and_weight() -> None:
    pred = torch.tensor([[[1.0, 2.0, 50.0, 7.0]]], requires_grad=True)
    gt = torch.tensor([[[1.5, 0.0, 300.0, 4.0]]])
    sl1 = [0.5 * 0.5 ** 2, 2.0 - 0.5, 250 - 0.5, 3.0 - 0.5]
    below = disparity_loss(pred, gt, "below_max", max_disparity=192)
    assert below.item() == pytest.approx(2.5 * (sl1[0] + sl1[1] + sl1[3]) / 3)
    positive = disparity_loss(pred, gt, "positive")
    assert positive.item() == pytest.approx(2.5 * (sl1[0] + sl1[2] + sl1[3]) / 3)
    given = torch.tensor([[[True, False, False, False]]])
    assert disparity_loss(pred, gt, given).item() == pytest.approx(2.5 * sl1[0])
    assert valid_mask(gt, "positive_below_max", 192).tolist() == [[[True, False, False, True]]]
    empty = disparity_loss(pred, gt, torch.zeros_like(given))
    empty.backward()
    assert empty.item() == 0.0 and pred.grad is not None
    with pytest.raises(CFPNetError):
        disparity_loss(pred, gt, "below_max")

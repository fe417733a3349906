"""The fast training path (:mod:`cfpnet.model.fast_train`) computes the plain modules' function:
same loss, same gradients, same BatchNorm running statistics (float tolerance), on tiny configs."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F

from cfpnet import build, disparity_loss
from cfpnet.errors import CFPNetError
from cfpnet.model.fast_train import batch_norm_train, interp_matrix, upsampled_soft_argmin, upsampled_soft_argmin_ce
from cfpnet.model.regression import disparity_regression

pytestmark = pytest.mark.usefixtures("one_thread")


def _tiny(**kw) -> torch.nn.Module:
    torch.manual_seed(0)
    cfg = dict(max_disparity=32, width=0.25, blocks=(1, 1, 1), dilations=((8, 1), (4, 1), (2, 2), (1, 1)),
               pool_sizes=(16, 8, 4, 2))
    cfg.update(kw)
    return build(cfg)


def _step(model: torch.nn.Module, fast: bool, left, right, gt, amp: bool = False):
    """Loss, gradients and BN buffers after one forward/backward of ``model`` in training mode."""
    model.train()
    model.fast_training = fast
    model.zero_grad(set_to_none=True)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
        pred = model(left, right)
    loss = disparity_loss(pred.float(), gt, "below_max", max_disparity=model.config.max_disparity)
    loss.backward()
    grads = {n: p.grad.detach().clone() for n, p in model.named_parameters()}
    buffers = {n: b.detach().clone() for n, b in model.named_buffers()}
    return float(loss.detach()), grads, buffers


def _pair(h: int = 64, w: int = 96, max_d: int = 32, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    left = torch.randn(2, 3, h, w, generator=g)
    right = torch.roll(left, -3, dims=-1) + 0.1 * torch.randn(2, 3, h, w, generator=g)
    gt = torch.rand(2, h, w, generator=g) * (max_d + 4)  # some pixels beyond the range: masked out
    return left, right, gt


@pytest.mark.parametrize("kw", [
    {"upsampling": "trilinear"},
    {"upsampling": "deconv"},
    {"upsampling": "trilinear", "max_disparity": 40},  # volume of 64, soft-argmin over the first 40
])
def test_fast_training_path_matches_plain_modules(kw) -> None:
    model = _tiny(**kw)
    left, right, gt = _pair(max_d=model.config.max_disparity)
    state = copy.deepcopy(model.state_dict())
    loss_p, grads_p, bufs_p = _step(model, False, left, right, gt)
    model.load_state_dict(state)
    loss_f, grads_f, bufs_f = _step(model, True, left, right, gt)
    assert loss_f == pytest.approx(loss_p, rel=1e-5)
    # float32 rounding (another summation order of the BN statistics) moves every gradient by ~2e-4 of
    # its norm; a wrong term would move it by O(1). (A gradient that is zero in exact arithmetic, e.g.
    # the bias of a BN feeding the softmax, is compared against the overall gradient scale.)
    scale = max(float(g.norm()) for g in grads_p.values())
    for name, g in grads_p.items():
        err = float((grads_f[name] - g).norm())
        assert err <= 2e-3 * float(g.norm()) + 1e-6 * scale, (name, err, float(g.norm()))
    for name, b in bufs_p.items():
        torch.testing.assert_close(bufs_f[name], b, rtol=1e-4, atol=1e-6, msg=name)


def _rel(a: dict, b: dict) -> float:
    num = sum(float(((a[k] - g) ** 2).sum()) for k, g in b.items()) ** 0.5
    return num / sum(float((g**2).sum()) for g in b.values()) ** 0.5


def test_fast_training_path_under_bf16_autocast_is_as_close_to_float32() -> None:
    """Under bf16 autocast both paths round differently (another op order and layout: on this tiny network
    even the plain modules' gradients move by ~20 % between NCHW and channels-last inputs); the fast path's
    loss and gradients are as close to the float32 ones as the plain path's are."""
    model = _tiny(upsampling="trilinear")
    left, right, gt = _pair()
    state = copy.deepcopy(model.state_dict())
    loss_ref, grads_ref, _ = _step(model, False, left, right, gt)
    model.load_state_dict(state)
    loss_p, grads_p, _ = _step(model, False, left, right, gt, amp=True)
    model.load_state_dict(state)
    loss_f, grads_f, _ = _step(model, True, left, right, gt, amp=True)
    assert loss_f == pytest.approx(loss_p, rel=1e-3)
    assert abs(loss_f - loss_ref) <= 2 * abs(loss_p - loss_ref) + 1e-3 * abs(loss_ref)
    assert _rel(grads_f, grads_ref) <= 1.5 * _rel(grads_p, grads_ref) + 0.02


def test_eval_mode_and_fast_training_off_use_plain_modules() -> None:
    model = _tiny()
    left, right, _ = _pair()
    model.eval()
    with torch.no_grad():
        a = model(left, right)
    model.fast_training = False
    with torch.no_grad():
        b = model(left, right)
    torch.testing.assert_close(a, b)


@pytest.mark.parametrize("n_out,n_in", [(96, 24), (256, 64), (40, 8), (7, 3), (5, 5)])
def test_interp_matrix_is_torch_linear_interpolation(n_out: int, n_in: int) -> None:
    x = torch.randn(2, 3, n_in)
    ref = F.interpolate(x, size=n_out, mode="linear", align_corners=False)
    torch.testing.assert_close(x @ interp_matrix(n_out, n_in).t(), ref, rtol=1e-5, atol=1e-6)


def test_upsampled_soft_argmin_value_and_gradient() -> None:
    torch.manual_seed(1)
    low = torch.randn(2, 1, 8, 16, 20, dtype=torch.float64).float().requires_grad_()
    size, max_d = (32, 64, 80), 28
    ref = disparity_regression(F.interpolate(low, size=size, mode="trilinear", align_corners=False)[:, 0, :max_d])
    out = upsampled_soft_argmin(low, size, max_d)
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-4)
    g = torch.randn_like(ref)
    (ga,) = torch.autograd.grad(ref, low, g)
    (gb,) = torch.autograd.grad(out, low, g)
    torch.testing.assert_close(gb, ga, rtol=1e-4, atol=1e-5)


def test_upsampled_soft_argmin_ce_is_autograd_cross_entropy_against_a_laplacian() -> None:
    """The distribution loss's written-out backward equals autograd through the plain resize, log-softmax
    and a Laplacian target; pixels without ground truth (NaN) give 0 and no gradient."""
    torch.manual_seed(2)
    low = torch.randn(2, 1, 8, 6, 7, dtype=torch.float64).float().requires_grad_()
    size, max_d, scale = (32, 24, 28), 30, 1.5
    target = torch.rand(2, 24, 28) * (max_d - 1)
    target[0, :3] = float("nan")
    disp, ce = upsampled_soft_argmin_ce(low, size, max_d, target, scale)
    logits = F.interpolate(low, size=size, mode="trilinear", align_corners=False)[:, 0, :max_d]
    logp = torch.log_softmax(logits, dim=1)
    bins = torch.arange(max_d, dtype=torch.float32).view(1, -1, 1, 1)
    has = torch.isfinite(target)
    q = torch.softmax(-(bins - torch.where(has, target, 0.0)[:, None]).abs() / scale, dim=1)
    ce_ref = torch.where(has, -(q * logp).sum(dim=1), 0.0)
    disp_ref = (logp.exp() * bins).sum(dim=1)
    torch.testing.assert_close(disp, disp_ref, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(ce, ce_ref, rtol=1e-5, atol=1e-5)
    assert float(ce.detach()[0, :3].abs().max()) == 0.0 and float(ce.detach()[1].min()) > 0.0
    gd, gc = torch.randn_like(disp), torch.randn_like(ce)
    (ga,) = torch.autograd.grad((disp_ref * gd + ce_ref * gc).sum(), low)
    (gb,) = torch.autograd.grad((disp * gd + ce * gc).sum(), low)
    torch.testing.assert_close(gb, ga, rtol=1e-4, atol=1e-5)
    # the cross-entropy is lowest for a sharp mode at the target
    sharp = torch.zeros(1, 1, 8, 6, 7)
    sharp[:, :, 2] = 30.0  # the 1/4-resolution bin 2: about disparity 2 * 4 + 1.5 at full resolution
    _, ce_near = upsampled_soft_argmin_ce(sharp, size, max_d, torch.full((1, 24, 28), 9.5), scale)
    _, ce_far = upsampled_soft_argmin_ce(sharp, size, max_d, torch.full((1, 24, 28), 25.0), scale)
    assert float(ce_near.mean()) < float(ce_far.mean()) - 5.0


def test_network_forward_with_a_target_returns_the_cross_entropy() -> None:
    model = _tiny(upsampling="trilinear")
    left, right, gt = _pair(h=60, w=90)  # padded to 64 x 96 inside: the target is padded alike
    model.train()
    gt[:, :5] = float("nan")
    disp, ce = model(left, right, target=gt, target_scale=1.0)
    assert disp.shape == ce.shape == gt.shape
    assert float(ce.detach()[:, :5].abs().max()) == 0.0 and bool((ce.detach()[:, 5:] > 0).all())
    torch.testing.assert_close(disp, model(left, right))  # the same disparity as without a target
    (ce.mean() + disp.mean()).backward()
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)
    model.eval()
    with pytest.raises(CFPNetError, match="fast training path"):
        model(left, right, target=gt)
    model.train()
    with pytest.raises(CFPNetError, match="does not match"):
        model(left, right, target=gt[:, :10])


def test_batch_norm_train_matches_module_and_running_stats() -> None:
    torch.manual_seed(2)
    bn_a = torch.nn.BatchNorm3d(6).train()
    with torch.no_grad():
        bn_a.weight.uniform_(0.5, 1.5)
        bn_a.bias.uniform_(-1, 1)
    bn_b = copy.deepcopy(bn_a)
    x = (torch.randn(2, 6, 4, 8, 10) * 3 + 1).contiguous(memory_format=torch.channels_last_3d)
    xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
    ya, yb = bn_a(xa), batch_norm_train(xb, bn_b)
    torch.testing.assert_close(yb, ya, rtol=1e-5, atol=1e-5)
    g = torch.randn_like(ya)
    ya.backward(g)
    yb.backward(g)
    torch.testing.assert_close(xb.grad, xa.grad, rtol=1e-4, atol=1e-5)
    for name in ("running_mean", "running_var", "num_batches_tracked"):
        torch.testing.assert_close(getattr(bn_b, name), getattr(bn_a, name), msg=name)

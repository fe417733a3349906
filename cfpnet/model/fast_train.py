"""Fast training path: exact rewrites of the plain modules that also hold under autograd.

The plain modules and this path compute the same function of the same parameters (equal up to float
rounding); :class:`cfpnet.model.network.CFPNet` runs this path in training mode when
``model.fast_training`` is true (the default) and the plain modules otherwise.

1. **Separable resize + soft-argmin as one autograd function** (:func:`upsampled_soft_argmin`). The
   trilinear resize of the B x 1 x D4 x H4 x W4 logits to (D, H, W) with ``align_corners=False`` is a
   product of three fixed interpolation matrices, one per axis (:func:`interp_matrix`); it runs as three
   float32 matrix products. The softmax over D and the expectation follow on the same buffer, and the
   backward pass is written out: ``dL/dc_d = g * p_d * (d - disp)``, then the three transposed matrix
   products back to 1/4 resolution. The D interpolation, softmax and expectation run on blocks of
   :data:`CHUNK` pixels that stay in cache, and the backward pass recomputes the probabilities per block:
   no D x H x W tensor is ever held (the plain path keeps two for autograd).
   (The plain path runs ``upsample_trilinear3d`` forward and backward, a softmax, its backward, and two
   D x H x W products: about a quarter of a step on the CPU.)
2. **BatchNorm in training on the physical M x C view** (:func:`batch_norm_train`): a B x C x D x H x W
   map in channels-last layout is an M x C matrix (M = B*D*H*W); ``F.batch_norm`` on that matrix is the
   same computation (same statistics, same running-statistics update: ``n = M`` for the unbiased
   variance) but runs torch's fast 2-D kernel, forward and backward. torch's 5-D CPU kernel is several
   times slower on bfloat16 channels-last maps when the incoming gradient has the other layout, which
   is what autograd hands it after the transposed convolutions and concatenations.
3. **Channels-last 3-D throughout** the aggregation (the cost volume is built in that layout), so that
   the oneDNN convolutions and their backward passes see no layout reorders.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from cfpnet.model.blocks import SafeBatchNorm3d, _single_value_per_channel

_CL3D = torch.channels_last_3d


def interp_matrix(n_out: int, n_in: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """n_out x n_in float32 matrix of 1-D linear interpolation with ``align_corners=False`` (torch's
    ``F.interpolate(..., size=n_out)`` convention: source ``max((i + 0.5) * n_in / n_out - 0.5, 0)``).
    Built per call (a few microseconds; nothing cached, so ``torch.compile`` traces it plainly)."""
    i = torch.arange(n_out, dtype=torch.float64)
    src = ((i + 0.5) * (n_in / n_out) - 0.5).clamp(min=0.0)
    i0 = src.floor().long().clamp(max=n_in - 1)
    i1 = (i0 + 1).clamp(max=n_in - 1)
    lam = src - i0.double()
    m = torch.zeros(n_out, n_in, dtype=torch.float64)
    m[torch.arange(n_out), i0] += 1.0 - lam
    m[torch.arange(n_out), i1] += lam
    return m.float().to(device)


#: columns (pixels) of the full-resolution volume handled at once: a D x CHUNK float32 block (1.5 MB at
#: D = 96) stays in cache through the matrix product, the softmax and the expectation
CHUNK = 4096
#: run the 2-D feature extractor on channels-last images (under CPU bf16 autocast)
CHANNELS_LAST_2D = True


def _resize_hw(low: torch.Tensor, uh: torch.Tensor, uw: torch.Tensor) -> torch.Tensor:
    """B x D4 x H4 x W4 -> B x D4 x (H*W): the W and H interpolations (the D one is done per chunk)."""
    b, d4 = low.shape[:2]
    t = torch.matmul(uh, torch.matmul(low, uw.t()))  # B x D4 x H x W
    return t.reshape(b, d4, -1)


def _chunk_softmax(ud: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Probabilities of one chunk: softmax over D of ``ud @ t`` (B x D4 x n -> B x D x n)."""
    return torch.softmax(torch.matmul(ud, t), dim=1)


class _UpsampledSoftArgmin(torch.autograd.Function):
    @staticmethod
    def forward(ctx, low: torch.Tensor, ud: torch.Tensor, uh: torch.Tensor,  # type: ignore[override]
                uw: torch.Tensor) -> torch.Tensor:
        b, _, _, _ = low.shape
        h, w = uh.shape[0], uw.shape[0]
        t = _resize_hw(low, uh, uw)
        values = torch.arange(ud.shape[0], device=low.device, dtype=low.dtype).view(1, 1, -1)
        disp = torch.cat([torch.matmul(values, _chunk_softmax(ud, t[:, :, i: i + CHUNK]))
                          for i in range(0, h * w, CHUNK)], dim=2)  # B x 1 x HW
        ctx.save_for_backward(t, disp, ud, uh, uw)
        return disp.view(b, h, w)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        t, disp, ud, uh, uw = ctx.saved_tensors
        b, d4, n = t.shape
        h, w = uh.shape[0], uw.shape[0]
        values = torch.arange(ud.shape[0], device=t.device, dtype=t.dtype).view(1, -1, 1)
        g = grad.float().reshape(b, 1, n)
        parts = []
        for i in range(0, n, CHUNK):  # probabilities recomputed per chunk (nothing D x H x W kept)
            p = _chunk_softmax(ud, t[:, :, i: i + CHUNK])
            # d disp / d c_k = p_k (k - disp)
            gc = p * (values - disp[:, :, i: i + CHUNK]) * g[:, :, i: i + CHUNK]
            parts.append(torch.matmul(ud.t(), gc))  # B x D4 x n_chunk
        gt = torch.cat(parts, dim=2).view(b, d4, h, w)
        return torch.matmul(torch.matmul(uh.t(), gt), uw), None, None, None


def _resize_operands(low: torch.Tensor, size: tuple[int, int, int], max_disparity: int
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The B x D4 x H4 x W4 float32 logits (a B x 1 x ... input squeezed) and the D (first ``max_disparity``
    rows), H and W interpolation matrices of the resize to ``size`` = (D, H, W)."""
    if low.dim() == 5:
        low = low[:, 0]
    low = low.float().contiguous()
    dev = low.device
    return (low, interp_matrix(size[0], low.shape[1], dev)[:max_disparity], interp_matrix(size[1], low.shape[2], dev),
            interp_matrix(size[2], low.shape[3], dev))


def _laplace_target(values: torch.Tensor, target: torch.Tensor, scale: float) -> torch.Tensor:
    """B x D x n target distribution ``q_d ~ exp(-|d - target| / scale)`` over the bins ``values``
    (1 x D x 1) for the B x 1 x n ground-truth disparities ``target`` (px, finite)."""
    return torch.softmax((values - target).abs_().div_(-scale), dim=1)


class _UpsampledSoftArgminCE(torch.autograd.Function):
    """:class:`_UpsampledSoftArgmin` plus the per-pixel cross-entropy of the same softmax against a
    Laplacian target around the ground truth (``-sum_d q_d log p_d``; 0 where there is none). Backward:
    ``dL/dc_d = g_disp p_d (d - disp) + g_ce (p_d - q_d)``, per block, nothing D x H x W kept."""

    @staticmethod
    def forward(ctx, low: torch.Tensor, ud: torch.Tensor, uh: torch.Tensor,  # type: ignore[override]
                uw: torch.Tensor, target: torch.Tensor, scale: float) -> tuple[torch.Tensor, torch.Tensor]:
        b = low.shape[0]
        h, w = uh.shape[0], uw.shape[0]
        t = _resize_hw(low, uh, uw)
        values = torch.arange(ud.shape[0], device=low.device, dtype=low.dtype).view(1, -1, 1)
        tgt = target.reshape(b, 1, h * w).float()
        has = torch.isfinite(tgt)
        tgt0 = torch.where(has, tgt, 0.0)
        disps, ces = [], []
        for i in range(0, h * w, CHUNK):
            logits = torch.matmul(ud, t[:, :, i: i + CHUNK])
            lse = torch.logsumexp(logits, dim=1, keepdim=True)
            p = torch.exp(logits - lse)
            disps.append(torch.matmul(values.view(1, 1, -1), p))
            q = _laplace_target(values, tgt0[:, :, i: i + CHUNK], scale)
            ce = lse - (q * logits).sum(dim=1, keepdim=True)
            ces.append(torch.where(has[:, :, i: i + CHUNK], ce, 0.0))
        disp, ce = torch.cat(disps, dim=2), torch.cat(ces, dim=2)
        ctx.save_for_backward(t, disp, ud, uh, uw, tgt0, has)
        ctx.scale = scale
        return disp.view(b, h, w), ce.view(b, h, w)

    @staticmethod
    def backward(ctx, grad_disp: torch.Tensor, grad_ce: torch.Tensor):  # type: ignore[override]
        t, disp, ud, uh, uw, tgt0, has = ctx.saved_tensors
        b, d4, n = t.shape
        h, w = uh.shape[0], uw.shape[0]
        values = torch.arange(ud.shape[0], device=t.device, dtype=t.dtype).view(1, -1, 1)
        gd = (torch.zeros_like(disp) if grad_disp is None else grad_disp.float().reshape(b, 1, n))
        gce = (torch.zeros_like(disp) if grad_ce is None else grad_ce.float().reshape(b, 1, n)) * has
        parts = []
        for i in range(0, n, CHUNK):
            s = slice(i, i + CHUNK)
            p = _chunk_softmax(ud, t[:, :, s])
            q = _laplace_target(values, tgt0[:, :, s], ctx.scale)
            gc = p * (values - disp[:, :, s]) * gd[:, :, s] + (p - q) * gce[:, :, s]
            parts.append(torch.matmul(ud.t(), gc))
        gt = torch.cat(parts, dim=2).view(b, d4, h, w)
        return torch.matmul(torch.matmul(uh.t(), gt), uw), None, None, None, None, None


def upsampled_soft_argmin_ce(low: torch.Tensor, size: tuple[int, int, int], max_disparity: int,
                             target: torch.Tensor, scale: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`upsampled_soft_argmin` and, from the same softmax, the per-pixel cross-entropy against a
    Laplacian distribution of ``scale`` bins around ``target`` (B x H x W ground truth, px; NaN where
    there is none, which gives 0). Returns (B x H x W disparity px, B x H x W cross-entropy, nats)."""
    low, ud, uh, uw = _resize_operands(low, size, max_disparity)
    with torch.autocast(device_type=low.device.type, enabled=False):
        return _UpsampledSoftArgminCE.apply(low, ud, uh, uw, target, float(scale))


def upsampled_soft_argmin(low: torch.Tensor, size: tuple[int, int, int], max_disparity: int) -> torch.Tensor:
    """Soft-argmin of the trilinearly resized logits, computed separably in float32.

    Args:
        low: B x 1 x D4 x H4 x W4 (or B x D4 x H4 x W4) logits at 1/4 resolution.
        size: (D, H, W) of the resize (``D`` = the volume's disparities, a multiple of 32).
        max_disparity: only the first ``max_disparity`` resized slices enter the softmax.

    Returns:
        B x H x W disparity in pixels (float32): equal, up to float rounding, to
        ``disparity_regression(F.interpolate(low, size, mode="trilinear")[:, 0, :max_disparity])``.
    """
    low, ud, uh, uw = _resize_operands(low, size, max_disparity)
    with torch.autocast(device_type=low.device.type, enabled=False):
        return _UpsampledSoftArgmin.apply(low, ud, uh, uw)


def batch_norm_train(x: torch.Tensor, bn: nn.modules.batchnorm._BatchNorm) -> torch.Tensor:
    """``bn(x)`` in training mode for a B x C x D x H x W map, computed on its channels-last M x C view.

    Same function and the same running-statistics update as ``nn.BatchNorm3d`` in training (float
    rounding apart); the output is channels-last. Falls back to ``bn(x)`` where that module would not
    use batch statistics (eval, no running stats, a single value per channel).
    """
    if (not bn.training or not bn.track_running_stats or bn.weight is None
            or (isinstance(bn, SafeBatchNorm3d) and _single_value_per_channel(x)) or x.dim() != 5):
        return bn(x)
    b, c, d, h, w = x.shape
    x2 = x.contiguous(memory_format=_CL3D).permute(0, 2, 3, 4, 1).reshape(-1, c)  # M x C, no copy if CL
    bn.num_batches_tracked.add_(1)
    mom = bn.momentum if bn.momentum is not None else 1.0 / float(bn.num_batches_tracked)
    y2 = F.batch_norm(x2, bn.running_mean, bn.running_var, bn.weight, bn.bias, True, mom, bn.eps)
    return y2.view(b, d, h, w, c).permute(0, 4, 1, 2, 3)


def _run(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Apply a ``Sequential`` of Conv3d / ConvTranspose3d / BN3d / ReLU (nested ones too) with the
    training rewrites: BN through :func:`batch_norm_train`, activations kept channels-last."""
    if isinstance(module, nn.Sequential):
        for m in module:
            x = _run(m, x)
        return x
    if isinstance(module, nn.modules.batchnorm._BatchNorm):
        return batch_norm_train(x, module)
    if isinstance(module, nn.ReLU):
        return torch.relu_(x) if module.inplace else torch.relu(x)
    return module(x)


def _cat(tensors: list[torch.Tensor]) -> torch.Tensor:
    """``torch.cat(tensors, dim=1)`` of 5-D maps, the result channels-last (one copy)."""
    phys = [t.permute(0, 2, 3, 4, 1) for t in tensors]
    return torch.cat(phys, dim=4).permute(0, 4, 1, 2, 3)


def _path(path: nn.Module, costs: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """:meth:`cfpnet.model.aggregation.DecoderPath.forward` with the training rewrites."""
    cost1, cost2, cost3, cost4 = costs
    s1 = _run(path.lateral, cost1)
    s2 = _run(path.up4, cost2)
    s3 = _run(path.up4, _run(path.up8, cost3))
    s4 = _run(path.up4, _run(path.up8, _run(path.up16, cost4)))
    return _run(path.classif, _cat([s1, s2, s3, s4]))


def _cpu_bf16_autocast(x: torch.Tensor) -> bool:
    return (x.device.type == "cpu" and torch.is_autocast_enabled("cpu")
            and torch.get_autocast_dtype("cpu") == torch.bfloat16)


def fast_train_disparity(model: nn.Module, left: torch.Tensor, right: torch.Tensor,
                         target: torch.Tensor | None = None, target_scale: float = 1.0):
    """The training forward of :class:`cfpnet.model.network.CFPNet` on padded inputs.

    Args:
        model: the CFPNet (its named sub-modules and parameters are used as they are).
        left, right: B x 3 x H x W, H and W multiples of 32.
        target: B x H x W ground-truth disparity (px, NaN where none) for the distribution loss, or None.
        target_scale: the Laplacian target's scale (bins) around ``target``.

    Returns:
        B x H x W float32 disparity (pixels); differentiable in every parameter, equal up to float
        rounding to the plain modules' ``disparity_regression(aggregation(concat_volume(...)))``. With
        ``target``: (disparity, B x H x W cross-entropy of the softmax against the target, nats; 0 where
        ``target`` is NaN), trilinear upsampling only (:func:`upsampled_soft_argmin_ce`).
    """
    from cfpnet.model.cost_volume import concat_volume
    from cfpnet.model.regression import disparity_regression

    cfg = model.config
    if CHANNELS_LAST_2D and _cpu_bf16_autocast(left):
        # the 2-D extractor in channels-last too (oneDNN's fast layout; same function). Only under CPU bf16
        # autocast, where it is measured (~5 % of a step) and tested: torch 2.13's float32 channels-last
        # backward crashed (SIGSEGV) on the narrowest test networks (width 0.25).
        left, right = (x.contiguous(memory_format=torch.channels_last) for x in (left, right))
    fl, fr = model.features(left, right)
    dv = cfg.volume_disparities
    size = (dv, int(left.shape[-2]), int(left.shape[-1]))
    vol = concat_volume(fl, fr, dv // 4)  # channels-last
    agg = model.aggregation
    enc = agg.encoder
    cost0 = _run(enc.stem, vol)
    cost1 = _run(enc.refine, cost0) + cost0
    cost2 = _run(enc.down8, cost1)
    cost3 = _run(enc.down16, cost2)
    costs = (cost1, cost2, cost3, _run(enc.down32, cost3))
    fused = _run(agg.fusion, _cat([_path(agg.path_a, costs), _path(agg.path_b, costs)]))
    up = agg.upsample
    if up.mode == "trilinear":
        if target is not None:
            return upsampled_soft_argmin_ce(up.classify(fused), size, cfg.max_disparity, target, target_scale)
        return upsampled_soft_argmin(up.classify(fused), size, cfg.max_disparity)
    if target is not None:
        raise ValueError("fast_train_disparity: a cross-entropy target needs trilinear upsampling")
    cost = _run(up.to_full, _run(up.to_half, fused)).float()
    if tuple(cost.shape[-3:]) != size:
        cost = F.interpolate(cost, size=size, mode="trilinear", align_corners=False)
    return disparity_regression(cost.squeeze(1)[:, : cfg.max_disparity])

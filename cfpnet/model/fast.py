"""Fast inference path (eval mode): the same function with the same weights, reformulated.

Every step is an exact algebraic rewrite of the plain modules (equal up to float rounding):

1. **BN folding.** In eval a BatchNorm is a per-channel affine map ``a*x + b``; it is folded into the
   preceding 3D convolution / transposed convolution (weights scaled by ``a``, bias ``b``). The folded
   weights are recomputed from the live parameters at every call (milliseconds), so nothing is cached.
   The path runs only with autograd off (it writes in place); with autograd on, eval mode runs the
   plain modules.
2. **Transposed convolutions as sub-pixel convolutions.** A stride-2 ``ConvTranspose3d`` (output
   padding 1, output size 2n) splits into 8 output phases (one per parity of D, H, W); phase ``r`` is an
   ordinary correlation of the input with the taps ``k`` where ``r + padding - k`` is even. The 8
   results are interleaved. Same MACs as the transposed convolution, but run by the fast conv kernels
   (CPU ``conv_transpose3d`` is 5-20x slower per MAC). Each path's ``up4`` is applied once to its three
   inputs stacked along the batch.
3. **to_half + to_full composed.** Nothing non-linear sits between the two transposed convbn of the
   ``deconv`` upsampling (``aggregation.upsample.to_half``, ``.to_full``), so the
   whole 1/4 -> full-resolution upsampling is one linear map: a stride-4 transposed convolution with
   kernel 7 (``W[2*k1 + k2] = sum_c w1[k1] w2[k2]``), computed as one 2x2x2 correlation at 1/4
   resolution with 64 output channels (the 4x4x4 phases). to_half's BN bias enters through an extra
   all-ones input channel whose kernel is ``b1 * u x u x u`` with ``u = (0, 1, 1)``, which reproduces the
   constant bias on every 1/2-resolution position, boundaries included. The 32-channel 1/2-resolution
   volume (16 channel equivalents of the 1/4 volume) is never materialised.
4. **Soft-argmin on the phase layout.** The softmax over D and the expectation are reductions over the
   (phase, slice) axes of the 64-channel output, so the full-resolution cost volume is never shuffled;
   only the B x H x W disparity is. The trilinear resize to (D, H, W) of the authors' code is the
   identity at these sizes and is skipped.
5. Activations in ``channels_last`` / ``channels_last_3d`` (oneDNN convolutions without layout
   reorders), the cost volume built directly in that layout, the concatenations before ``classif``
   as buffers written in place, conv+bias+ReLU as one oneDNN call on CPU
   (``torch.ops.mkldnn._convolution_pointwise``, falling back to conv + in-place ReLU elsewhere),
   intermediates freed early; the regression runs in float32 under any autocast.
6. The 2D extractor runs with every BN folded (:func:`fast_features`), channels-last.
7. **Winograd F(4, 3) along D** for the stride-1 3x3x3 convolutions, 1/4 down to 1/32 resolution
   (CPU, float32; :mod:`cfpnet.model.winograd`): per tile of 4 output slices, 6 transformed input
   slices (one 6x6 matrix product over the slices), 6 ordinary 2-D 3x3 convolutions with the kernels
   ``G w`` (oneDNN, as fast per MAC as the 3-D kernel), and a 4x6 product back; 13.5 taps per output
   voxel instead of 27. Blocks of ~10k output voxels (rows of H with a halo row each side) keep the
   transformed data in cache. Same function up to float rounding (~1e-5 relative in float32; the
   disparity moves by < 1e-4 px). bfloat16 / float16 (autocast), other devices and tiny maps keep the
   direct convolutions.
8. The remaining direct 3D convolutions (the deconv phases, the strided encoder convolutions, the
   small maps) call oneDNN directly on CPU (:func:`_conv3d`): for some shapes torch's dispatcher picks
   its native ``slow_conv3d`` kernel instead (4-5x slower for those shapes).
9. **Confidence on the same layout.** The peak-mass confidence (probability within +-r bins of the
   argmax, :func:`cfpnet.model.regression.peak_confidence`) is gathered from the exponentiated phase
   logits of step 4, so the matcher's confidence costs no second pass. With ``trilinear`` upsampling
   the full-resolution cost is turned into probabilities in place (one volume, not three).

Where the time goes and what each step gained is measured by ``benchmarks/bench_cfpnet.py`` (``--profile``
for per-op tables); the numbers are in ``benchmarks/README.md``.
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import nn

from cfpnet.model.cost_volume import concat_volume
from cfpnet.model.regression import disparity_regression
from cfpnet.model.winograd import conv3d_winograd_d, winograd_applies

_CL3D = torch.channels_last_3d
# below this N*C*D*H, torch runs batch-1 3x3x3 convolutions on CPU with its slow native kernel, and
# conv_transpose3d is the quicker way (same function)
_SMALL = 20480


def _bn_affine(bn: nn.modules.batchnorm._BatchNorm) -> tuple[torch.Tensor, torch.Tensor]:
    """Eval-mode BN as ``(scale, shift)`` per channel."""
    scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
    return scale, bn.bias - bn.running_mean * scale


def _fold_conv(seq: nn.Sequential) -> tuple[torch.Tensor, torch.Tensor]:
    """``Sequential(Conv3d, BN3d)`` -> folded (weight Cout x Cin x k x k x k, bias Cout)."""
    conv, bn = seq[0], seq[1]
    scale, shift = _bn_affine(bn)
    return conv.weight * scale.view(-1, 1, 1, 1, 1), shift


def _pointwise_op():
    """oneDNN's fused conv+ReLU (CPU only; the op inductor uses), or None where torch lacks it."""
    try:
        return torch.ops.mkldnn._convolution_pointwise
    except (AttributeError, RuntimeError):
        return None


_CONV_RELU = _pointwise_op()


def _fused(dtype: torch.dtype) -> bool:
    """Whether oneDNN's fused op runs in ``dtype`` on this CPU: float32 always; bfloat16 needs AVX512
    (BW/VL/DQ) or AVX-NE-CONVERT and raises on AVX2-only CPUs (then the plain ``F.conv`` runs instead:
    emulated bf16, slow, but correct)."""
    if _CONV_RELU is None or dtype not in (torch.float32, torch.bfloat16):
        return False
    return dtype == torch.float32 or _fused_bf16_runs()


@functools.cache
def _fused_bf16_runs() -> bool:
    """The fused op tried once in bfloat16 on a tiny input."""
    x, w = torch.zeros(1, 4, 4, 4, dtype=torch.bfloat16), torch.zeros(4, 4, 3, 3, dtype=torch.bfloat16)
    try:
        _CONV_RELU(x, w, None, [1, 1], [1, 1], [1, 1], 1, "relu", [], "")
    except RuntimeError:
        return False
    return True


def _conv3d(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None, stride: int = 1,
            padding: tuple[int, int, int] = (0, 0, 0), relu: bool = False) -> torch.Tensor:
    """``F.conv3d`` (+ReLU, fused) run by oneDNN on CPU whatever the shape (torch's own choice sends some
    shapes, e.g. the (2, 1, 1) deconv phases and 1/16-resolution maps, to its native kernel, 4-5x slower)."""
    if x.device.type == "cpu" and w.dtype == x.dtype and _fused(x.dtype):
        return _CONV_RELU(x, w, b, list(padding), [stride] * 3, [1] * 3, 1, "relu" if relu else "none", [], "")
    y = F.conv3d(x, w, b, stride=stride, padding=padding)
    return F.relu_(y) if relu else y


def _conv(x: torch.Tensor, wb: tuple[torch.Tensor, torch.Tensor | None], stride: int = 1,
          relu: bool = False, out: torch.Tensor | None = None) -> torch.Tensor:
    """3D conv (+ReLU), padding k // 2. ``out``: physical B x D x H x W x Cout destination (e.g. a
    channel slice of a concatenation buffer), whose logical view is then returned."""
    w, b = wb
    k = w.shape[-1]
    w = w.to(x.dtype)
    b = None if b is None else b.to(x.dtype)
    if stride == 1 and winograd_applies(x, w):
        return conv3d_winograd_d(x, w, b, relu, out=out)
    if out is not None:
        out.copy_(_phys(_conv(x, (w, b), stride, relu)))
        return _logical(out)
    return _conv3d(x, w, b, stride, (k // 2,) * 3, relu)


def _phase_taps(kernel: int, padding: int, r: int) -> tuple[list[int], int, int]:
    """Taps of a stride-2 transposed conv for output parity ``r`` along one axis.

    Output ``2m + r`` receives ``w[k] * x[m + e]`` with ``e = (r + padding - k) / 2``. Returns the taps
    ordered by increasing ``e`` and the (left, right) zero padding a correlation needs."""
    ks = [k for k in range(kernel) if (r + padding - k) % 2 == 0]
    es = [(r + padding - k) // 2 for k in ks]
    order = sorted(range(len(ks)), key=lambda j: es[j])
    return [ks[j] for j in order], -min(es), max(es)


def _phys(x: torch.Tensor) -> torch.Tensor:
    """Logical B x C x D x H x W -> its physical channels-last view B x D x H x W x C (no copy if
    ``x`` is channels-last contiguous)."""
    return x.permute(0, 2, 3, 4, 1)


def _logical(x: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`_phys`: B x D x H x W x C -> logical B x C x D x H x W (channels-last strides)."""
    return x.permute(0, 4, 1, 2, 3)


def cat_channels(tensors: list[torch.Tensor]) -> torch.Tensor:
    """``torch.cat(tensors, dim=1)`` for channels-last 5D tensors, as one contiguous copy."""
    return _logical(torch.cat([_phys(t) for t in tensors], dim=4))


def conv_transpose3d_s2(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None,
                        padding: int, groups_in_batch: int = 1, out: torch.Tensor | None = None,
                        out_offset: int = 0) -> torch.Tensor:
    """Exact ``conv_transpose3d(x, weight, bias, stride=2, padding, output_padding=1)`` by 8 phase
    correlations. x: B x Cin x D x H x W, weight: Cin x Cout x k x k x k -> B x Cout x 2D x 2H x 2W
    (channels-last). With ``groups_in_batch = G`` the batch of ``x`` holds G stacked inputs
    (G*B' x Cin x ...) whose results are returned side by side along channels: B' x G*Cout x ...
    ``out`` (physical B' x 2D x 2H x 2W x Ctot, e.g. a concatenation buffer) receives the result in
    channels ``out_offset : out_offset + G*Cout``; the phases are written there one by one, so only
    one phase is held at a time. Returns the logical (channels-last) view of the written channels.
    """
    kernel = weight.shape[-1]
    g = groups_in_batch
    bsz = x.shape[0] // g
    n_d, n_h, n_w = x.shape[-3:]
    c = weight.shape[1]
    if out is None:
        out = x.new_empty(bsz, 2 * n_d, 2 * n_h, 2 * n_w, g * c)
    target = out[..., out_offset: out_offset + g * c]
    b = None if bias is None else bias.to(x.dtype)
    if x.shape[0] * x.shape[1] * x.shape[2] * x.shape[3] <= _SMALL:
        # tiny maps: torch's own transposed conv is quick there (the phase convs would hit slow paths)
        y = F.conv_transpose3d(x, weight.to(x.dtype), b, stride=2, padding=padding, output_padding=1)
        y = _phys(y).reshape(g, bsz, 2 * n_d, 2 * n_h, 2 * n_w, c).permute(1, 2, 3, 4, 0, 5)
        target.view(bsz, 2 * n_d, 2 * n_h, 2 * n_w, g, c).copy_(y)
        return _logical(target)
    # flipped kernel: the taps of a phase (k descending by 2) become an ascending stride-2 slice
    wf = weight.transpose(0, 1).flip(2, 3, 4).to(x.dtype)  # Cout x Cin x k x k x k
    taps = [_phase_taps(kernel, padding, r) for r in (0, 1)]
    xc = x.contiguous(memory_format=_CL3D)
    # [B, D, rd, H, rh, W, rw, G, C] view of the output channels
    grid = target.view(bsz, n_d, 2, n_h, 2, n_w, 2, g, c)
    for rd in (0, 1):
        for rh in (0, 1):
            for rw in (0, 1):
                sl, pads, offs = [], [], []
                for ks, left, right in (taps[rd], taps[rh], taps[rw]):
                    first = kernel - 1 - ks[0]
                    sl.append(slice(first, first + 2 * (len(ks) - 1) + 1, 2))
                    # symmetric padding max(left, right), then drop the extra leading outputs
                    pads.append(max(left, right))
                    offs.append(max(left, right) - left)
                w = wf[:, :, sl[0], sl[1], sl[2]]
                y = _conv3d(xc, w, b, padding=tuple(pads))
                y = y[:, :, offs[0]: offs[0] + n_d, offs[1]: offs[1] + n_h, offs[2]: offs[2] + n_w]
                # physical G*B' x D x H x W x C -> B' x D x H x W x G x C
                y = _phys(y).reshape(g, bsz, n_d, n_h, n_w, c).permute(1, 2, 3, 4, 0, 5)
                grid[:, :, rd, :, rh, :, rw].copy_(y)
                del y
    return _logical(target)


def _deconv_bn(x: torch.Tensor, seq: nn.Sequential, groups_in_batch: int = 1,
               out: torch.Tensor | None = None, out_offset: int = 0) -> torch.Tensor:
    """``Sequential(ConvTranspose3d stride 2, BN3d)`` applied exactly via :func:`conv_transpose3d_s2`."""
    deconv, bn = seq[0], seq[1]
    scale, shift = _bn_affine(bn)
    return conv_transpose3d_s2(x, deconv.weight * scale.view(1, -1, 1, 1, 1), shift, deconv.padding[0],
                               groups_in_batch, out, out_offset)


def composed_upsampling_weight(upsample: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """``to_full(to_half(.))`` of a "deconv" :class:`~cfpnet.model.aggregation.CostUpsampling` (two
    transposed convbn) as one 2x2x2 correlation at 1/4 resolution.

    Returns (weight 64 x (C+1) x 2 x 2 x 2, bias 64): input = [fused (C channels), ones], zero-padded by
    one at the end of D, H, W; output channel ``16*r_d + 4*r_h + r_w`` is full-resolution voxel
    ``(4*m_d + r_d, 4*m_h + r_h, 4*m_w + r_w)`` for input voxel m.
    """
    t1, bn1 = upsample.to_half[0], upsample.to_half[1]
    t2, bn2 = upsample.to_full[0], upsample.to_full[1]
    a1, b1 = _bn_affine(bn1)
    a2, b2 = _bn_affine(bn2)
    w1 = t1.weight * a1.view(1, -1, 1, 1, 1)                  # C x C x 3^3
    u = torch.tensor([0.0, 1.0, 1.0], dtype=w1.dtype, device=w1.device)
    ones_k = b1.view(1, -1, 1, 1, 1) * (u.view(3, 1, 1) * u.view(1, 3, 1) * u.view(1, 1, 3))
    w1 = torch.cat([w1, ones_k], dim=0)                        # (C+1) x C x 3^3
    w2 = t2.weight[:, 0] * a2                                  # C x 3^3
    # composite transposed kernel of stride 4: W[t] with t = 2*k1 + k2 along each axis (t in 0..6)
    comp = w1.new_zeros(w1.shape[0], 7, 7, 7)
    for k1 in range(3):
        for j1 in range(3):
            for l1 in range(3):
                # sum over the middle channels c: w1[i, c, k1, j1, l1] * w2[c, :, :, :]
                contrib = torch.einsum("ic,cxyz->ixyz", w1[:, :, k1, j1, l1], w2)
                comp[:, 2 * k1: 2 * k1 + 3, 2 * j1: 2 * j1 + 3, 2 * l1: 2 * l1 + 3] += contrib
    # output 4m + r = 4i - 3 + t: r = 0 uses (i=m, t=3); r >= 1 uses (i=m, t=r+3) and (i=m+1, t=r-1).
    sel = w1.new_zeros(4, 2, 7)  # [r, tap e (i = m + e), t] selection matrix
    sel[0, 0, 3] = 1.0
    for r in range(1, 4):
        sel[r, 0, r + 3] = 1.0
        sel[r, 1, r - 1] = 1.0
    weight = torch.einsum("adx,bey,cfz,ixyz->abcidef", sel, sel, sel, comp)
    weight = weight.reshape(64, w1.shape[0], 2, 2, 2)
    return weight, b2.expand(64)


def _upsample_phases(upsample: nn.Module, fused: torch.Tensor, slices: int) -> torch.Tensor:
    """fused B x C x D4 x H4 x W4 -> phase logits B x 64 x slices x H4 x W4 (float32)."""
    weight, bias = composed_upsampling_weight(upsample)
    ones = torch.ones_like(fused[:, :1])
    x = torch.cat([fused, ones], dim=1)
    x = F.pad(x, (0, 1, 0, 1, 0, 1))[:, :, : slices + 1].contiguous(memory_format=_CL3D)
    return F.conv3d(x, weight.to(x.dtype), bias.to(x.dtype))


def _phase_regression(logits: torch.Tensor, return_confidence: bool, confidence_radius: int = 0,
                      regression_radius: int | None = None):
    """B x 64 x S x H4 x W4 phase logits -> B x 4H4 x 4W4 soft-argmin over d = 4*s + r_d in 0..4S-1.

    Works on the channels-last layout (physically B x S x H4 x W4 x r_d x (r_h, r_w)): the maxima are
    taken over S then r_d, and the two sums over S (``sum_s e`` and ``sum_s s*e``) are one small GEMM.
    The confidence is :func:`~cfpnet.model.regression.peak_confidence` (mass within
    +-``confidence_radius`` bins of the argmax), gathered from the same layout. With
    ``regression_radius`` the expectation is over that window around the argmax only, gathered so too.
    """
    with torch.autocast(device_type=logits.device.type, enabled=False):
        b, _, s, h4, w4 = logits.shape
        x = logits.float().permute(0, 2, 3, 4, 1).contiguous()      # B x S x H4 x W4 x 64
        top_s, arg_s = x.max(dim=1)                                 # B x H4 x W4 x 64
        peak, arg_r = top_s.view(b, h4, w4, 4, 16).max(dim=3)       # B x H4 x W4 x 16
        x = x.view(b, s, h4, w4, 4, 16)
        x -= peak.view(b, 1, h4, w4, 1, 16)
        e = x.exp_().view(b, s, h4 * w4 * 64)
        weights = torch.stack([torch.ones(s, device=e.device), torch.arange(s, device=e.device,
                                                                             dtype=torch.float32)])
        sums = torch.matmul(weights, e).view(b, 2, h4, w4, 4, 16)   # [sum_s e, sum_s s*e]
        mass = window = None
        if return_confidence or regression_radius is not None:
            arg_s = arg_s.view(b, h4, w4, 4, 16).gather(3, arg_r.unsqueeze(3)).squeeze(3)
        if return_confidence:
            mass = _phase_window_mass(e, 4 * arg_s + arg_r, confidence_radius).view(b, h4, w4, 16)
        if regression_radius is not None:
            window = _phase_window_moments(e, 4 * arg_s + arg_r, regression_radius)
        del x, e
        r = torch.arange(4, device=sums.device, dtype=torch.float32).view(1, 1, 1, 4, 1)
        denom = sums[:, 0].sum(dim=3)                                # B x H4 x W4 x 16
        if window is not None:
            disp = (window[1] / window[0]).view(b, h4, w4, 16)
        else:
            disp = (4.0 * sums[:, 1] + r * sums[:, 0]).sum(dim=3) / denom

        def unshuffle(t: torch.Tensor) -> torch.Tensor:
            return t.view(b, h4, w4, 4, 4).permute(0, 1, 3, 2, 4).reshape(b, 4 * h4, 4 * w4)

        if return_confidence:
            return unshuffle(disp), unshuffle((mass / denom).clamp(0.0, 1.0))
        return unshuffle(disp)


def _phase_window_mass(e: torch.Tensor, peak: torch.Tensor, radius: int) -> torch.Tensor:
    """Sum of ``e`` (B x S x (H4*W4*64), physically B x S x H4 x W4 x r_d x 16) over the disparities
    ``peak - radius .. peak + radius`` inside 0..4S-1; ``peak``: B x H4 x W4 x 16 disparity index.
    Returns B x (H4*W4) x 16."""
    return _phase_window_moments(e, peak, radius, first=False)[0]


def _phase_window_moments(e: torch.Tensor, peak: torch.Tensor, radius: int,
                          first: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
    """:func:`_phase_window_mass` and, with ``first``, the sum of ``d * e`` over the same window
    (B x (H4*W4) x 16 each; None for the second without ``first``)."""
    b, s = e.shape[:2]
    n = e.shape[2] // 64  # H4 * W4
    flat = e.reshape(-1)
    lane = torch.arange(16, device=e.device).view(1, 1, 16)
    pos = torch.arange(n, device=e.device).view(1, n, 1)
    batch = torch.arange(b, device=e.device).view(b, 1, 1)
    base = (batch * s * n + pos) * 64 + lane                         # B x (H4*W4) x 16
    peak = peak.reshape(b, n, 16)
    mass = torch.zeros(peak.shape, dtype=e.dtype, device=e.device)
    moment = torch.zeros_like(mass) if first else None
    for offset in range(-radius, radius + 1):
        d = peak + offset
        inside = (d >= 0) & (d < 4 * s)
        d = d.clamp(0, 4 * s - 1)
        w = flat.take(base + (d // 4) * (n * 64) + (d % 4) * 16) * inside
        mass += w
        if moment is not None:
            moment += w * d
    return mass, moment


def _fold2d(seq: nn.Sequential) -> tuple[torch.Tensor, torch.Tensor, nn.Conv2d]:
    """``Sequential(Conv2d, BN2d)`` -> folded (weight, bias, conv for stride/padding/dilation)."""
    conv, bn = seq[0], seq[1]
    scale, shift = _bn_affine(bn)
    return conv.weight * scale.view(-1, 1, 1, 1), shift, conv


def _conv2d(x: torch.Tensor, seq: nn.Sequential, relu: bool = False) -> torch.Tensor:
    w, b, conv = _fold2d(seq)
    w, b = w.to(x.dtype), b.to(x.dtype)
    if relu and x.device.type == "cpu" and _fused(x.dtype):
        return _CONV_RELU(x, w, b, list(conv.padding), list(conv.stride), list(conv.dilation), 1, "relu", [], "")
    y = F.conv2d(x, w, b, conv.stride, conv.padding, conv.dilation)
    return F.relu_(y) if relu else y


def _block(x: torch.Tensor, blk: nn.Module) -> torch.Tensor:
    out = _conv2d(_conv2d(x, blk.conv1[0], relu=True), blk.conv2)
    out += x if blk.downsample is None else _conv2d(x, blk.downsample)
    return out


def _stage(x: torch.Tensor, stage: nn.Sequential) -> torch.Tensor:
    for blk in stage:
        x = _block(x, blk)
    return x


def _residual_stage(x: torch.Tensor, stage: nn.Module) -> torch.Tensor:
    """:class:`~cfpnet.model.features.ResidualStage` with folded BN: blocks(x) + shortcut(x)."""
    out = _stage(x, stage.blocks)
    out += _conv2d(x, stage.shortcut[0], relu=True)
    return out


def fast_features(fe: nn.Module, img: torch.Tensor) -> torch.Tensor:
    """:class:`~cfpnet.model.features.FeatureExtraction` forward with every BN folded into its conv.

    img: B x 3 x H x W (channels-last is fastest) -> B x C x H/4 x W/4."""
    from cfpnet.model.pyramid import upsample_bilinear

    lfe = fe.backbone
    x0 = _conv2d(img, lfe.stem[0], relu=True)
    s1 = _residual_stage(x0, lfe.stage1)
    del x0
    s2 = _residual_stage(s1, lfe.stage2)
    s3 = _residual_stage(s2, lfe.stage3)
    f1 = _conv2d(s1, lfe.skip[0], relu=True)
    del s1
    p = upsample_bilinear(s3, (int(s2.shape[-2]), int(s2.shape[-1])))
    del s3
    size = (int(p.shape[-2]), int(p.shape[-1]))
    fuse = fe.pyramid.fuse
    levels = []
    for level in fe.pyramid.levels:
        parts = []
        if level.dilated is not None:
            br = level.dilated
            parts.append(_conv2d(_conv2d(p, br[0], relu=True), br[2], relu=True))
        if level.pooled is not None:
            br = level.pooled
            parts.append(upsample_bilinear(_conv2d(br[0](p), br[1], relu=True), size))
        if fuse is not None:
            y = _conv2d(torch.cat(parts, dim=1), fuse[0], relu=True)
            levels.append(F.conv2d(y, fuse[2].weight.to(y.dtype)))
        else:
            levels.append(parts[0])
    head = fe.head
    y = _conv2d(torch.cat([f1, s2, p, *levels], dim=1), head[0], relu=True)
    return F.conv2d(y, head[2].weight.to(y.dtype))


def fast_fuse(agg: nn.Module, left: torch.Tensor, right: torch.Tensor, disparities: int) -> torch.Tensor:
    """Features (B x C x H4 x W4, twice) -> cost volume of ``disparities`` (D/4) slices -> the
    :class:`~cfpnet.model.aggregation.CostAggregation` encoder, both paths and the fusion, with folded
    BN and sub-pixel deconvs -> fused B x C' x D4 x H4 x W4 (channels-last).

    The volume is built here so that it can be freed right after the encoder's stem; the concatenation
    in front of each path's ``classif`` is a preallocated buffer that ``lateral`` and the three ``up4``
    outputs are written into."""
    enc = agg.encoder
    vol = concat_volume(left, right, disparities)
    cost0 = _conv(vol, _fold_conv(enc.stem[0]), relu=True)
    del vol
    cost1 = _conv(_conv(cost0, _fold_conv(enc.refine[0]), relu=True), _fold_conv(enc.refine[2]))
    cost1 += cost0
    del cost0
    cost2 = _conv(_conv(cost1, _fold_conv(enc.down8[0]), 2, relu=True), _fold_conv(enc.down8[2]))
    cost3 = _conv(_conv(cost2, _fold_conv(enc.down16[0]), 2, relu=True), _fold_conv(enc.down16[2]))
    cost4 = _conv(_conv(cost3, _fold_conv(enc.down32[0]), 2, relu=True), _fold_conv(enc.down32[2]))
    outs = []
    for path in (agg.path_a, agg.path_b):
        # [up8(cost3), up8(up16(cost4))] in one call
        t34 = _deconv_bn(torch.cat([cost3, _deconv_bn(cost4, path.up16)], dim=0), path.up8, 2)
        c_t = t34.shape[1] // 2
        t34 = torch.cat([cost2, t34[:, :c_t], t34[:, c_t:]], dim=0).contiguous(memory_format=_CL3D)
        wb1 = _fold_conv(path.lateral[0])
        c1 = wb1[0].shape[0]
        buf = cost1.new_empty(cost1.shape[0], *cost1.shape[2:], c1 + 3 * c_t)  # physical concat buffer
        _conv(cost1, wb1, relu=True, out=buf[..., :c1])  # s1 written in place
        _deconv_bn(t34, path.up4, groups_in_batch=3, out=buf, out_offset=c1)  # [s2, s3, s4]
        del t34
        classif = path.classif
        hidden = _conv(_logical(buf), _fold_conv(classif[0]), relu=True)
        del buf
        outs.append(_conv(hidden, (classif[2].weight, classif[2].bias)))
        del hidden
    del cost1, cost2, cost3, cost4
    fused = cat_channels(outs)
    del outs
    return _conv(fused, _fold_conv(agg.fusion[0]), relu=True)


def fast_forward(model: nn.Module, left: torch.Tensor, right: torch.Tensor, return_confidence: bool = False,
                 confidence_radius: int = 0, regression_radius: int | None = None):
    """Padded inputs (B x 3 x H x W, H and W multiples of 32) -> B x H x W disparity (pixels) and, with
    ``return_confidence``, the peak-mass confidence within +-``confidence_radius`` bins (eval mode);
    ``regression_radius``: the soft-argmin over that window around the argmax only (None: all bins)."""
    cfg = model.config
    imgs = torch.cat([left, right], dim=0).contiguous(memory_format=torch.channels_last)
    feats = fast_features(model.feature_extraction, imgs)  # channels-last, BN folded
    del imgs
    agg = model.aggregation
    fused = fast_fuse(agg, feats[: left.shape[0]], feats[left.shape[0]:], cfg.volume_disparities // 4)
    del feats
    if agg.upsample.mode != "deconv":
        size = (cfg.volume_disparities, int(left.shape[-2]), int(left.shape[-1]))
        cost = agg.upsample(fused, size)
        del fused
        if cost.shape[1] != cfg.max_disparity:
            cost = cost[:, : cfg.max_disparity].contiguous()
        return disparity_regression(cost, return_confidence, confidence_radius, inplace=True,
                                    regression_radius=regression_radius)
    logits = _upsample_phases(agg.upsample, fused, cfg.max_disparity // 4)
    del fused
    return _phase_regression(logits, return_confidence, confidence_radius, regression_radius)

"""3x3x3 convolution (stride 1, padding 1) with Winograd's minimal filtering F(4, 3) along depth.

A 3-tap correlation along D computes 4 consecutive outputs ``y[4t + j] = sum_k g[k] x[4t + j + k - 1]``
from 6 inputs with 6 multiplications instead of 12 (Winograd / Toom-Cook, interpolation points
0, 1, -1, 2, -2 and infinity):

    y = A^T [ (G g) * (B^T d) ],   d = (x[4t - 1], ..., x[4t + 4])

Here every "multiplication" is a 2-D 3x3 convolution over (H, W) of a Cin-channel slice with a
Cout x Cin x 3 x 3 kernel, so the 3x3x3 convolution becomes, per tile of 4 output slices:

1. input transform: the 6 component slices ``V = B^T d`` (one small matrix product over the slices),
2. 6 ordinary 2-D convolutions, component ``i`` with kernel ``sum_k G[i, k] w[:, :, k]``,
3. output transform: the 4 output slices ``A^T M`` (one small matrix product), then the ReLU.

Per output voxel that is 13.5 kernel taps instead of 27 (2x fewer MACs); the transforms are matrix
products over 6 slices, linear in the data size. The bias rides on component 1, whose column of
``A^T`` is all ones. Exact algebra: the result equals ``conv3d`` up to float rounding (the transform
coefficients, at most 8, cost a few bits: ~1e-5 relative in float32). The depth axis is outermost in
the channels-last layout, so a tile's input slices are one contiguous block (no copies); missing
slices at the two ends (the zero padding, and a last partial tile) are simply left out of the input
product, and only the valid output slices are written.

Only worth it where the 2-D convolutions run fast per MAC (oneDNN on CPU, float32, many channels);
:func:`winograd_applies` says when the fast path uses it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# F(4, 3) with points 0, 1, -1, 2, -2, inf: B^T (6 x 6), G (6 x 3), A^T (4 x 6)
_BT = ((4.0, 0.0, -5.0, 0.0, 1.0, 0.0),
       (0.0, -4.0, -4.0, 1.0, 1.0, 0.0),
       (0.0, 4.0, -4.0, -1.0, 1.0, 0.0),
       (0.0, -2.0, -1.0, 2.0, 1.0, 0.0),
       (0.0, 2.0, -1.0, -2.0, 1.0, 0.0),
       (0.0, 4.0, 0.0, -5.0, 0.0, 1.0))
_G = ((1 / 4, 0.0, 0.0),
      (-1 / 6, -1 / 6, -1 / 6),
      (-1 / 6, 1 / 6, -1 / 6),
      (1 / 24, 1 / 12, 1 / 6),
      (1 / 24, -1 / 12, 1 / 6),
      (0.0, 0.0, 1.0))
_AT = ((1.0, 1.0, 1.0, 1.0, 1.0, 0.0),
       (0.0, 1.0, -1.0, 2.0, -2.0, 0.0),
       (0.0, 1.0, 1.0, 4.0, 4.0, 0.0),
       (0.0, 1.0, -1.0, 8.0, -8.0, 1.0))
_M = 4          # outputs per tile
_N = _M + 2     # inputs (= components) per tile
_BIAS_COMPONENT = 1  # its column of A^T is all ones
# output voxels per block of rows (the block's transformed input, ~6 x 10k x Cin floats, stays in cache)
_BLOCK_VOXELS = 10000
# use it only for convolutions at least this big (Cin * Cout, and H * W; D >= 4): smaller ones are not faster
_MIN_CHANNELS = 32 * 32
_MIN_SLICE = 256


def winograd_applies(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether :func:`conv3d_winograd_d` is the faster way for this (CPU, float32, big) convolution."""
    return (x.device.type == "cpu" and x.dtype == torch.float32 and weight.dtype == torch.float32
            and tuple(weight.shape[2:]) == (3, 3, 3) and weight.shape[0] * weight.shape[1] >= _MIN_CHANNELS
            and x.shape[2] >= _M and x.shape[3] * x.shape[4] >= _MIN_SLICE)


def winograd_weights(weight: torch.Tensor) -> torch.Tensor:
    """Cout x Cin x 3 x 3 x 3 -> the 6 component kernels ``G w`` along D: 6 x Cout x Cin x 3 x 3."""
    g = torch.tensor(_G, dtype=weight.dtype, device=weight.device)
    return torch.einsum("ik,ockyx->iocyx", g, weight).contiguous()


def conv3d_winograd_d(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None,
                      relu: bool = False, block_rows: int | None = None,
                      out: torch.Tensor | None = None) -> torch.Tensor:
    """``conv3d(x, weight, bias, stride=1, padding=1)`` (then ReLU if ``relu``) via F(4, 3) along D.

    x: B x Cin x D x H x W (any layout; channels-last 3d avoids a copy), weight: Cout x Cin x 3 x 3 x 3
    -> B x Cout x D x H x W, channels-last 3d. Any D, H, W >= 1. ``out`` (physical B x D x H x W x Cout,
    e.g. a channel slice of a concatenation buffer) receives the result, block by block while it is
    in cache; the logical view of it is returned.

    Works tile by tile (4 output slices) and, inside a tile, by blocks of ``block_rows`` rows of H
    (default: about ``_BLOCK_VOXELS`` output voxels per block) so that the transformed input and the
    component outputs of a block stay in cache; a block's input transform covers its two halo rows
    (zero rows at the image border), the 2-D convolutions then need no padding along H."""
    bsz, cin, n_d, n_h, n_w = x.shape
    cout = weight.shape[0]
    xp = x.contiguous(memory_format=torch.channels_last_3d).permute(0, 2, 3, 4, 1)  # B x D x H x W x Cin
    gw = winograd_weights(weight.to(x.dtype))
    bt = torch.tensor(_BT, dtype=x.dtype, device=x.device)
    at = torch.tensor(_AT, dtype=x.dtype, device=x.device)
    b = None if bias is None else bias.to(x.dtype)
    if out is None:
        out = x.new_empty(bsz, n_d, n_h, n_w, cout)
    # a strided destination (not one matrix per tile block) gets each block through a staging buffer
    direct = out.is_contiguous()
    rows = block_rows if block_rows is not None else max(1, round(_BLOCK_VOXELS / n_w))
    rows = min(rows, n_h)
    v = x.new_empty(_N, rows + 2, n_w, cin)   # a block's 6 transformed slices, with the halo rows
    m_store = x.new_empty(_N * rows * n_w * cout)  # its 6 component outputs (reused: no fresh pages)
    stage = None if direct else x.new_empty(_M * rows * n_w * cout)
    for bi in range(bsz):
        for first_out in range(0, n_d, _M):
            first = first_out - 1                      # input slice of the tile's first tap
            lo, hi = max(first, 0), min(first + _N, n_d)
            bt_t = bt[:, lo - first: hi - first]       # taps outside the volume are zero: left out
            valid = min(_M, n_d - first_out)
            for r0 in range(0, n_h, rows):
                nr = min(rows, n_h - r0)
                lo_r, hi_r = max(r0 - 1, 0), min(r0 + nr + 1, n_h)
                top = lo_r - (r0 - 1)                  # 1 where the halo row above is the zero padding
                if top:
                    v[:, 0].zero_()
                if r0 + nr == n_h:
                    v[:, nr + 1].zero_()
                src = xp[bi, lo:hi, lo_r:hi_r].reshape(hi - lo, -1)
                torch.mm(bt_t, src, out=v[:, top: top + hi_r - lo_r].view(_N, -1))
                comps = [F.conv2d(v[i, : nr + 2].unsqueeze(0).permute(0, 3, 1, 2), gw[i],
                                  b if i == _BIAS_COMPONENT else None, padding=(0, 1)) for i in range(_N)]
                m = m_store[: _N * nr * n_w * cout].view(_N, 1, nr, n_w, cout)
                torch.stack([c.permute(0, 2, 3, 1) for c in comps], out=m)
                m = m.view(_N, -1)                     # 6 x (nr W Cout)
                del comps
                dst = out[bi, first_out: first_out + valid, r0: r0 + nr]
                res = dst if direct else stage[: valid * nr * n_w * cout].view(valid, nr, n_w, cout)
                torch.mm(at[:valid], m, out=res.view(valid, -1))
                if relu:
                    res.relu_()
                if not direct:
                    dst.copy_(res)
    return out.permute(0, 4, 1, 2, 3)

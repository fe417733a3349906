"""Inference memory estimate, so a caller can refuse or down-scale before running the network.

The 3D part dominates: every tensor there is a multiple of the 1/4-resolution volume
``V4 = (Dv/4) * (H/4) * (W/4)`` voxels (H, W padded to multiples of 32, Dv = max disparity rounded up
to 32). The estimate counts the tensors alive at the two peaks of the fast eval path
(:mod:`cfpnet.model.fast`), in "channel equivalents" of V4:

* second ``classif`` block: its 4c-channel input buffer, the 2c hidden map, cost1 (c) and the first
  path's output (c), plus the coarser levels (about c/4): ``8.25 c`` (c = channels of the 32-wide layers);
* soft-argmin: the 64 phase logits (float32) and their 33-channel input: ``64 + 2c + 2``;
* feature extraction (both views, full resolution) about ``6 * c1 * H * W`` values.

``path="reference"`` estimates the naive/authors' execution instead (the 32-channel volume at 1/2
resolution after deconv1 and its BN: ``16 c``, or the four full-resolution volumes of the end: 256).
The result is the memory the forward adds on top of the loaded model (weights included), in bytes;
``benchmarks/bench_cfpnet.py`` prints it beside the measured peak and ``tests/test_cfpnet_memory``
checks it against a measured peak within a factor of 2.
"""

from __future__ import annotations

import torch

from cfpnet.config import CFPNetConfig
from cfpnet.errors import CFPNetError


def _pad32(n: int) -> int:
    return -(-int(n) // 32) * 32


def estimate_memory(
    config: CFPNetConfig | dict,
    height: int,
    width: int,
    batch: int = 1,
    dtype: torch.dtype = torch.float32,
    path: str = "fast",
) -> int:
    """Bytes a ``batch x 3 x height x width`` inference forward needs (eval mode, no autograd).

    ``dtype``: torch.float32, or torch.bfloat16 / torch.float16 for autocast (activations in 2 bytes,
    the soft-argmin in float32). ``path``: "fast" (``model.eval()(l, r)``) or "reference"
    (``model.forward_reference``).
    """
    cfg = CFPNetConfig.from_dict(config) if isinstance(config, dict) else config
    if height < 1 or width < 1 or batch < 1:
        raise CFPNetError(f"estimate_memory: expected positive height/width/batch, got {height}x{width}x{batch}")
    if path not in ("fast", "reference"):
        raise CFPNetError(f"estimate_memory: path expected 'fast' or 'reference', got {path!r}")
    act = 2 if dtype in (torch.bfloat16, torch.float16) else 4
    h, w = _pad32(height), _pad32(width)
    d4 = cfg.volume_disparities // 4
    v4 = batch * d4 * (h // 4) * (w // 4)
    c = cfg.channels(32)
    c1 = cfg.channels(32)
    if path == "fast":
        classif = 8.25 * c * v4 * act
        regression = 64 * v4 * 4 + (2 * c + 2) * v4 * act + (64 * v4 * act if act != 4 else 0)
        peak3d = max(classif, regression)
    else:
        upsample = (16 * c + c) * v4 * 4
        ending = 256 * v4 * 4
        peak3d = max(upsample, ending, 8.25 * c * v4 * 4 + 2 * c * v4 * 4)
    features = 6 * c1 * 2 * batch * h * w * act
    weights = 4 * _parameter_count_estimate(cfg) * 2  # weights + folded copies
    return int(max(peak3d, features) + weights)


def _parameter_count_estimate(cfg: CFPNetConfig) -> int:
    # parameters scale with width**2 (4.53M at width 1); exactness is not needed here
    return int(4.6e6 * float(cfg.width) ** 2) + 1

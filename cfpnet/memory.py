"""Inference memory estimate, so a caller can refuse or down-scale before running the network.

The 3D part dominates: its tensors are multiples of the 1/4-resolution volume
``V4 = (Dv/4) * (H/4) * (W/4)`` voxels (H, W padded to multiples of 32, Dv = max disparity rounded up
to 32). The estimate adds what is resident at the peak of the fast eval path (:mod:`cfpnet.model.fast`):

* the larger of the two 3D peaks, in "channel equivalents" of V4 (c = channels of the 32-wide layers):
  the second ``classif`` block (its 4c-channel input buffer, the 2c hidden map, cost1 and the first
  path's output, plus the coarser levels: ``8.25 c``), and the soft-argmin: with ``deconv``
  upsampling the 64 phase logits (float32) and their (c + 1)-channel input twice, with ``trilinear``
  the full-resolution float32 cost volume (64 channel equivalents, turned into probabilities in place)
  and the fused map (c);
* the 2-D feature extraction's memory, which the allocator still holds while the 3D part runs:
  ``FEATURE_BYTES_PER_PIXEL_CHANNEL`` bytes per padded pixel and first-stage channel (both views);
* the weights and their BN-folded copies, and a fixed ``RUNTIME_BYTES`` of allocator and oneDNN
  scratch space.

The two fitted constants come from the measured peaks of every builder configuration (paper, spp,
aspp, slim, both upsamplings) at 192x624 and 384x1248; ``benchmarks/bench_memory_estimate.py`` prints
estimate, measured peak and error, and ``tests/test_cfpnet_model_memory.py`` checks them.
``path="reference"`` estimates the naive/authors' execution instead (the 32-channel volume at 1/2
resolution after the first transposed convbn, ``upsample.to_half``: ``16 c``, or the four full-resolution
volumes of the end: 256).
The result is the memory the forward adds on top of the loaded model, in bytes.
"""

from __future__ import annotations

import torch

from cfpnet.config import CFPNetConfig
from cfpnet.errors import CFPNetError
from cfpnet.model.size import parameter_count

#: resident bytes of the 2-D feature extraction per padded pixel and first-stage channel (fitted)
FEATURE_BYTES_PER_PIXEL_CHANNEL = 13.0
#: allocator and oneDNN scratch space resident at the peak (fitted)
RUNTIME_BYTES = 32 * 2**20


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
    if path == "fast":
        classif = 8.25 * c * v4 * act
        if cfg.upsampling == "deconv":
            regression = 64 * v4 * 4 + (2 * c + 2) * v4 * act + (64 * v4 * act if act != 4 else 0)
        else:
            regression = 64 * v4 * 4 + c * v4 * act
        peak3d = max(classif, regression)
    else:
        upsample = (16 * c + c) * v4 * 4
        ending = 256 * v4 * 4
        peak3d = max(upsample, ending, 8.25 * c * v4 * 4 + 2 * c * v4 * 4)
    features = FEATURE_BYTES_PER_PIXEL_CHANNEL * cfg.channels(32) * batch * h * w * act / 4
    weights = 4 * parameter_count(cfg) * 2  # weights + folded copies
    return int(peak3d + features + weights + RUNTIME_BYTES)


"""Which reduced precision a CPU computes natively (bfloat16 is emulated, and many times slower, elsewhere)."""

from __future__ import annotations

import functools

import torch


@functools.cache
def cpu_has_native_bf16() -> bool:
    """True where oneDNN reports native bfloat16 arithmetic on this CPU (AVX512-BF16 or AMX).

    On other CPUs (AVX2-only ones such as many AMD EPYC and older Intel parts) bfloat16 convolutions are
    emulated: a 3-D convolution of the cost volume took minutes instead of a fraction of a second on a
    2-core AVX2 EPYC, so callers choose float32 there.
    """
    if not torch.backends.mkldnn.is_available():
        return False
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


__all__ = ["cpu_has_native_bf16"]

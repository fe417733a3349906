"""Searching fewer disparities than the weights were trained for.

A CFP-Net's parameters do not depend on the depth of its cost volume (the 3-D convolutions slide along
the disparity axis), so weights trained with ``max_disparity = D`` can run with a shallower volume when
the scene's range is known to be smaller: the cost volume, the 3-D aggregation and the soft-argmin then
cover only ``0 .. bins - 1`` (about ``bins / D`` of the 3-D cost and memory), and no probability mass
goes to disparities the scene cannot have. The reverse (more bins than trained) is not offered: a
network puts mass on bins it never learned (MODEL_CARD.md, Limitations).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator

import torch

#: the network's internal volume is built in steps of 32 disparities (``CFPNetConfig.volume_disparities``)
BIN_STEP = 32


def search_bins(requested: int | float, trained: int) -> int:
    """Disparity bins to search for a range of ``requested`` disparities (0 .. requested - 1, px at the
    network's input scale): ``requested`` rounded up to a multiple of :data:`BIN_STEP`, at least one
    step and at most the ``trained`` bins."""
    if not math.isfinite(requested) or requested <= 0:
        return int(trained)
    return int(min(trained, max(BIN_STEP, math.ceil(requested / BIN_STEP) * BIN_STEP)))


def narrowed_config(config: object, bins: int) -> object:
    """``config`` with ``max_disparity = bins`` when that is below its own, else ``config`` itself."""
    if bins >= config.max_disparity:
        return config
    return dataclasses.replace(config, max_disparity=int(bins))


@contextlib.contextmanager
def narrowed_search(model: torch.nn.Module, bins: int) -> Iterator[object]:
    """Within the block, ``model.config.max_disparity`` is ``bins`` (when below the trained value), so
    the model's forward builds and regresses a volume of that depth; the config is restored after.
    Yields the config in effect. It changes ``model`` for the block: one model must not run under two
    such blocks at once (in two threads)."""
    config = model.config
    narrowed = narrowed_config(config, bins)
    if narrowed is config:
        yield config
        return
    model.config = narrowed
    try:
        yield narrowed
    finally:
        model.config = config

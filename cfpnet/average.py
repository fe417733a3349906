"""Average the weights of several checkpoints of one network (checkpoint averaging).

    python -m cfpnet.average OUT.safetensors CKPT.safetensors CKPT.safetensors [...]

Every floating-point tensor of OUT (the parameters and the batch-norm running statistics) is the
mean of the inputs' tensors, computed in float64 and stored in float32; integer tensors
(``num_batches_tracked``) are the last input's. The inputs must share one network config (the same
tensors); OUT takes it, and the last input's metadata with ``averaged_from`` (each input's path and
step) added, so ``iterations`` is the last input's. The shipped weights are the mean of two checkpoints
of one run (before and after its learning-rate decay), which measured better than either on the held-out
means (MODEL_CARD.md, "192 disparities"). Checkpoints of different runs are not refused, but their mean
is a different network, not an average of two good ones, unless they share a start and stay close.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from pathlib import Path

import torch

from cfpnet.checkpoint import load_checkpoint, save_checkpoint
from cfpnet.errors import CheckpointError


def average_checkpoints(paths: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str]) -> Path:
    """Write the mean of the checkpoints ``paths`` (at least two, one config) to ``out``; return its path."""
    if len(paths) < 2:
        raise CheckpointError(f"averaging needs at least two checkpoints, got {len(paths)}")
    loaded = [load_checkpoint(p) for p in paths]  # (model, config, metadata) each
    first, config, _ = loaded[0]
    for p, (_, cfg, _) in zip(paths[1:], loaded[1:], strict=True):
        if cfg != config:
            raise CheckpointError(f"{p}: its network config differs from {paths[0]}'s; "
                                  "only checkpoints of one network can be averaged")
    states = [m.state_dict() for m, _, _ in loaded]
    sources = [{"path": str(p), "iterations": m.get("iterations")} for p, (_, _, m) in zip(paths, loaded, strict=True)]
    mean = {}
    for key, ref in states[0].items():
        if ref.is_floating_point():
            mean[key] = (sum(s[key].double() for s in states) / len(states)).float()
        else:
            mean[key] = states[-1][key].clone()
    first.load_state_dict(mean)
    meta = {k: v for k, v in loaded[-1][2].items() if k not in ("validation", "metrics")}
    meta["averaged_from"] = sources
    return save_checkpoint(out, first, config, meta, dtype=torch.float32)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m cfpnet.average",
                                 description="Average the weights of checkpoints of one network.")
    ap.add_argument("out", type=Path, help="the averaged checkpoint (.safetensors; a .json sidecar too)")
    ap.add_argument("checkpoints", type=Path, nargs="+", help="two or more checkpoints of one network config")
    args = ap.parse_args(argv)
    try:
        path = average_checkpoints(args.checkpoints, args.out)
    except CheckpointError as exc:
        raise SystemExit(f"cfpnet.average: {exc}") from None
    print(f"wrote {path}: the mean of {len(args.checkpoints)} checkpoints")


if __name__ == "__main__":
    main()

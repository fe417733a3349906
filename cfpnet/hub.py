"""Named weights shipped with the package: ``cfpnet.load("default")``.

Shipped weights are checkpoints written by :func:`cfpnet.checkpoint.save_checkpoint` and placed in
the package folder ``cfpnet/weights/`` as ``NAME.safetensors`` (+ ``NAME.json`` sidecar, the model
card's numbers in its ``metadata``). This module only finds and loads them; it never downloads.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from cfpnet.checkpoint import load_authors_checkpoint, load_checkpoint, read_checkpoint_metadata
from cfpnet.errors import CheckpointError

DEFAULT_WEIGHTS = "default"
#: File suffixes read as the authors' checkpoint layout (``torch.save`` of ``{'epoch', 'state_dict', ...}``).
AUTHORS_SUFFIXES = (".tar", ".pth", ".pt", ".ckpt")
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

HOW_TO_GET_WEIGHTS = (
    "No pretrained CFP-Net weights are published (the authors' weights do not survive), so the network "
    "needs weights trained by you: train them with `stereopipe train CONFIG.yaml` (example configs in "
    "configs/) and pass the resulting checkpoint with `--weights FILE` (RUN/final.safetensors, written by "
    "cfpnet.checkpoint.save_checkpoint), or, for an authors'-layout .tar checkpoint you have, load it with "
    "cfpnet.checkpoint.load_authors_checkpoint; or use `--method sgm`, which needs no weights."
)


class NoWeightsError(CheckpointError):
    """No trained weights of the requested name are available in this installation."""


def weights_dir() -> Path:
    """The folder searched for named weights (``$CFPNET_WEIGHTS_DIR`` overrides the package folder)."""
    env = os.environ.get("CFPNET_WEIGHTS_DIR")
    return Path(env) if env else WEIGHTS_DIR


def available_weights() -> dict[str, Path]:
    """Names of the weights available here, mapped to their ``.safetensors`` files."""
    folder = weights_dir()
    if not folder.is_dir():
        return {}
    return {p.name.removesuffix(".safetensors"): p for p in sorted(folder.glob("*.safetensors"))}


def weights_path(name: str = DEFAULT_WEIGHTS) -> Path:
    """The file of the named weights; :class:`NoWeightsError` (with how to get them) if absent."""
    found = available_weights()
    if name in found:
        return found[name]
    have = ", ".join(sorted(found)) or "none"
    raise NoWeightsError(
        f"no trained CFP-Net weights named {name!r} in {weights_dir()} (available: {have}). "
        f"{HOW_TO_GET_WEIGHTS}")


def resolve_weights(weights: str | os.PathLike[str] | None = None) -> Path:
    """A checkpoint file from a path, a shipped name, or None (= the default shipped weights).

    A string that names an existing file is a path; otherwise it is a shipped name.
    """
    if weights is None:
        return weights_path(DEFAULT_WEIGHTS)
    p = Path(weights)
    if p.is_file():
        if p.suffix.lower() not in (".safetensors", *AUTHORS_SUFFIXES):
            raise CheckpointError(f"{p}: not a CFP-Net checkpoint (expected a .safetensors file written by "
                                  f"`stereopipe train`, or an authors' {'/'.join(AUTHORS_SUFFIXES)} file)")
        return p
    if p.suffix or os.sep in str(weights):
        raise NoWeightsError(f"weights file not found: {p}. {HOW_TO_GET_WEIGHTS}")
    return weights_path(str(weights))


def weights_metadata(weights: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """The metadata (training data, metrics, validation record, ...) of a checkpoint, no tensors read
    (``{}`` for an authors'-layout file, which carries none)."""
    path = resolve_weights(weights)
    if path.suffix in AUTHORS_SUFFIXES:
        return {}
    return read_checkpoint_metadata(path)


def load(
    weights: str | os.PathLike[str] | None = DEFAULT_WEIGHTS, map_location: str | torch.device = "cpu"
) -> torch.nn.Module:
    """The network with trained weights, in eval mode; ``model.config`` and ``model.metadata`` set.

    Args:
        weights: a shipped name (``"default"``) or a checkpoint path: ``.safetensors`` written by
            :func:`cfpnet.checkpoint.save_checkpoint`, or an authors'-layout ``.tar``/``.pth`` file
            (loaded into the paper's network, max disparity 192).
        map_location: device to put the model on.

    Raises:
        NoWeightsError: nothing of that name is available (the message says how to get weights).
        CheckpointError: the file is unreadable or does not fit its configuration.
    """
    path = resolve_weights(weights)
    if path.suffix in AUTHORS_SUFFIXES:  # the authors' torch.save layout: the paper's network, D = 192
        model, config, metadata = load_authors_checkpoint(path, map_location=map_location)
    else:
        model, config, metadata = load_checkpoint(path, map_location=map_location)
    model.config = config
    model.metadata = metadata
    return model

"""Fusion weights on disk: a safetensors file whose header carries the model config and metadata.

The metadata (JSON under the header key ``stereopipe``) holds ``config`` (:class:`FusionModelConfig`),
``feature_names`` (the channels the model was trained on, checked at load), ``trained_on`` and
``validation``: a :class:`~stereopipe.matchers.validation_record.ValidationRecord`-shaped record of
the fusion output against SGM on held-out scenes, which ``--method auto`` reads.

The shipped file is ``stereopipe/fusion/weights/fusion.safetensors``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from stereopipe.errors import MatcherError

SHIPPED = Path(__file__).with_name("weights") / "fusion.safetensors"
_KEY = "stereopipe"


def read_fusion_metadata(path: str | os.PathLike[str] = SHIPPED) -> dict[str, Any]:
    """The metadata dict of a fusion weights file (header only; no tensor is read).

    Raises:
        MatcherError: missing, unreadable or not a fusion weights file.
    """
    from safetensors import SafetensorError, safe_open

    p = Path(path)
    if not p.is_file():
        raise MatcherError(f"fusion weights {p}: no such file")
    try:
        with safe_open(str(p), framework="pt") as f:
            meta = f.metadata() or {}
    except (SafetensorError, OSError, ValueError) as exc:
        raise MatcherError(f"fusion weights {p}: not a readable safetensors file ({exc})") from exc
    if _KEY not in meta:
        raise MatcherError(f"fusion weights {p}: no '{_KEY}' metadata in the header (not a fusion model)")
    try:
        return json.loads(meta[_KEY])
    except json.JSONDecodeError as exc:
        raise MatcherError(f"fusion weights {p}: corrupt metadata ({exc})") from exc


def save_fusion_weights(model: Any, path: str | os.PathLike[str], metadata: dict[str, Any]) -> Path:
    """Write ``model`` (a :class:`~stereopipe.fusion.model.FusionModel`) and ``metadata`` atomically."""
    from safetensors.torch import save_file

    from stereopipe.export.atomic import atomic_path
    from stereopipe.fusion.features import feature_names

    meta = {**metadata, "config": model.config.to_dict(),
            "feature_names": list(feature_names(model.config.candidates))}
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p) as tmp:
        save_file(state, str(tmp), metadata={_KEY: json.dumps(meta)})
    return p


def update_fusion_metadata(path: str | os.PathLike[str], **fields: Any) -> None:
    """Rewrite a fusion weights file with ``fields`` merged into its metadata (e.g. ``validation``)."""
    model, meta = load_fusion_model(path)
    meta.update(fields)
    for k in ("config", "feature_names"):
        meta.pop(k, None)
    save_fusion_weights(model, path, meta)


def load_fusion_model(path: str | os.PathLike[str] = SHIPPED) -> tuple[Any, dict[str, Any]]:
    """``(model, metadata)`` from a fusion weights file, in eval mode on the CPU.

    Raises:
        MatcherError: unreadable file, or features other than this version's.
    """
    from safetensors.torch import load_file

    from stereopipe.fusion.features import feature_names
    from stereopipe.fusion.model import FusionModel, FusionModelConfig

    meta = read_fusion_metadata(path)
    try:
        config = FusionModelConfig.from_dict(meta["config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise MatcherError(f"fusion weights {path}: unreadable model config ({exc})") from exc
    if tuple(meta.get("feature_names", ())) != feature_names(config.candidates):
        raise MatcherError(f"fusion weights {path}: trained on other features than this version computes; "
                           "retrain them (python -m stereopipe.fusion.train)")
    try:
        model = FusionModel(config)
        state = load_file(str(path))
        if not any(k.startswith("members.") for k in state):  # a file from before members existed
            state = {f"members.0.{k}": v for k, v in state.items()}
        model.load_state_dict(state)
    except (KeyError, TypeError, RuntimeError) as exc:
        raise MatcherError(f"fusion weights {path}: tensors do not match the config ({exc})") from exc
    return model.eval(), meta


def merge_fusion_weights(paths: list[str | os.PathLike[str]], out: str | os.PathLike[str]) -> Path:
    """One file whose model averages the members of the models at ``paths`` (``FusionModel.ensemble``);
    its ``trained_on`` is the union of theirs, ``members_from`` names the files, ``members`` keeps each
    one's seed, steps, weighting and command, and the network they were trained on (``network_weights``,
    ``network_sha256``, ``network_tensors_sha256``, which ``auto`` checks, and the soft-argmin window it
    ran with, ``network_regression_radius``) carries over.

    Raises:
        MatcherError: the models were trained on the outputs of different network weights.
    """
    from stereopipe.fusion.model import FusionModel

    loaded = [load_fusion_model(p) for p in paths]
    shapes = {json.dumps({**m.config.to_dict(), "members": 1}, sort_keys=True) for m, _ in loaded}
    if len(shapes) > 1:
        raise MatcherError("--merge: the models differ in shape (features, width, depth or candidates); "
                           "merge models of one shape")
    networks = {(meta.get("network_tensors_sha256") or meta.get("network_sha256"),
                 str(meta.get("network_regression_radius", "full"))) for _, meta in loaded}
    if len(networks) > 1:
        raise MatcherError("--merge: the models were trained with different network weights "
                           f"({', '.join(sorted(f'{str(n)[:12]} radius {r}' for n, r in networks))}); "
                           "retrain them on one")
    model = FusionModel.ensemble([m.float() for m, _ in loaded])
    trained = sorted(set().union(*(set(meta.get("trained_on", [])) for _, meta in loaded)))
    meta: dict[str, Any] = {"trained_on": trained, "members_from": [str(p) for p in paths],
                            "members": [{k: m[k] for k in ("seed", "steps", "select_weighting", "command") if k in m}
                                        for _, m in loaded]}
    for key in ("network_weights", "network_sha256", "network_tensors_sha256", "sgm_params",
                "network_regression_radius"):
        if key in loaded[0][1]:
            meta[key] = loaded[0][1][key]
    return save_fusion_weights(model, out, meta)

"""Fusion weights on disk: a safetensors file whose header carries the model config and metadata.

The metadata (JSON under the header key ``stereopipe``) holds ``config`` (:class:`FusionModelConfig`),
``feature_names`` (the channels the model was trained on, checked at load), ``trained_on`` and
``validation``: a :class:`~stereopipe.matchers.validation_record.ValidationRecord`-shaped record of
the fusion output against SGM on held-out scenes, which ``--method auto`` reads.

A file may also hold a **gate** (metadata ``gate``, tensors under ``gate.``): a second model of the same
shape over the features with the third candidate (:func:`~stereopipe.fusion.features.feature_names`
``(3)``) that, where the main model takes SGM, chooses between SGM and SGM at half resolution
(:mod:`stereopipe.fusion.coarse`) and gives the residual and confidence there. A gate trained on its own
is a file of its own (metadata ``role: gate``) until ``--merge ... --gate`` puts it into a fusion file.

The shipped file is ``stereopipe/fusion/weights/fusion.safetensors``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from stereopipe.errors import MatcherError

SHIPPED = Path(__file__).with_name("weights") / "fusion.safetensors"
_KEY = "stereopipe"
#: prefix of the gate's tensors in a fusion file that holds one
GATE_PREFIX = "gate."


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


def save_fusion_weights(model: Any, path: str | os.PathLike[str], metadata: dict[str, Any],
                        features: Sequence[str] | None = None, gate: tuple[Any, dict[str, Any]] | None = None) -> Path:
    """Write ``model`` (a :class:`~stereopipe.fusion.model.FusionModel`) and ``metadata`` atomically.

    ``features``: the channels it reads (default :data:`~stereopipe.fusion.features.FEATURE_NAMES`; a
    gate file's are ``feature_names(3)``). ``gate``: ``(gate model, its metadata)`` to store with it.
    """
    from safetensors.torch import save_file

    from stereopipe.export.atomic import atomic_path
    from stereopipe.fusion.features import FEATURE_NAMES, feature_names

    meta = {**metadata, "config": model.config.to_dict(), "feature_names": list(features or FEATURE_NAMES)}
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    if gate is not None:
        gate_model, gate_meta = gate
        meta["gate"] = {**{k: v for k, v in gate_meta.items() if k not in ("config", "feature_names", "role")},
                        "config": gate_model.config.to_dict(), "feature_names": list(feature_names(3))}
        state.update({GATE_PREFIX + k: v.detach().contiguous().cpu() for k, v in gate_model.state_dict().items()})
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p) as tmp:
        save_file(state, str(tmp), metadata={_KEY: json.dumps(meta)})
    return p


def update_fusion_metadata(path: str | os.PathLike[str], **fields: Any) -> None:
    """Rewrite a fusion weights file with ``fields`` merged into its metadata (e.g. ``validation``)."""
    from stereopipe.fusion.features import feature_names

    features = feature_names(3) if read_fusion_metadata(path).get("role") == "gate" else None
    model, gate, meta = load_fusion_file(path, features=features)
    meta.update(fields)
    gate_meta = meta.pop("gate", None)
    for k in ("config", "feature_names"):
        meta.pop(k, None)
    save_fusion_weights(model, path, meta, features=features,
                        gate=None if gate is None else (gate, gate_meta or {}))


def load_fusion_file(path: str | os.PathLike[str] = SHIPPED,
                     features: Sequence[str] | None = None) -> tuple[Any, Any | None, dict[str, Any]]:
    """``(model, gate or None, metadata)`` of a fusion weights file, read once, in eval mode on the CPU.
    ``features``: the channels the model must read (default
    :data:`~stereopipe.fusion.features.FEATURE_NAMES`; ``feature_names(3)`` for a gate file).

    Raises:
        MatcherError: unreadable file, or features other than this version's.
    """
    from safetensors.torch import load_file

    from stereopipe.fusion.features import FEATURE_NAMES, feature_names

    meta = read_fusion_metadata(path)
    tensors = load_file(str(path))
    state = {k: v for k, v in tensors.items() if not k.startswith(GATE_PREFIX)}
    model = _model_from(meta, state, tuple(features or FEATURE_NAMES), path)
    gate = None
    if isinstance(meta.get("gate"), dict):
        gate_state = {k[len(GATE_PREFIX):]: v for k, v in tensors.items() if k.startswith(GATE_PREFIX)}
        gate = _model_from(meta["gate"], gate_state, feature_names(3), f"{path} (its gate)")
    return model, gate, meta


def load_fusion_model(path: str | os.PathLike[str] = SHIPPED,
                      features: Sequence[str] | None = None) -> tuple[Any, dict[str, Any]]:
    """``(model, metadata)`` from a fusion weights file (its main model; :func:`load_fusion_gate` reads
    its gate, :func:`load_fusion_file` both), in eval mode on the CPU. ``features`` as for
    :func:`load_fusion_file`.

    Raises:
        MatcherError: unreadable file, or features other than this version's.
    """
    model, _, meta = load_fusion_file(path, features)
    return model, meta


def load_fusion_gate(path: str | os.PathLike[str] = SHIPPED) -> Any | None:
    """The gate a fusion weights file holds (module docstring), in eval mode on the CPU; None if none.

    Raises:
        MatcherError: unreadable file, or a model or gate on other features than this version's.
    """
    if not isinstance(read_fusion_metadata(path).get("gate"), dict):
        return None
    return load_fusion_file(path)[1]


def _model_from(meta: dict[str, Any], state: dict[str, Any], features: tuple[str, ...], label: Any) -> Any:
    from stereopipe.fusion.model import FusionModel, FusionModelConfig

    if tuple(meta.get("feature_names", ())) != features:
        raise MatcherError(f"fusion weights {label}: trained on other features than this version computes; "
                           "retrain them (python -m stereopipe.fusion.train)")
    try:
        model = FusionModel(FusionModelConfig.from_dict(meta["config"]))
        if not any(k.startswith("members.") for k in state):  # a file from before members existed
            state = {f"members.0.{k}": v for k, v in state.items()}
        model.load_state_dict(state)
    except (KeyError, TypeError, RuntimeError) as exc:
        raise MatcherError(f"fusion weights {label}: tensors do not match the config ({exc})") from exc
    return model.eval()


def merge_fusion_weights(paths: list[str | os.PathLike[str]], out: str | os.PathLike[str],
                         gates: list[str | os.PathLike[str]] | None = None) -> Path:
    """One file whose model averages the members of the models at ``paths`` (``FusionModel.ensemble``);
    its ``trained_on`` is the union of theirs, ``members_from`` names the files, ``members`` keeps each
    one's seed, steps, weighting and command, and the network they were trained on (``network_weights``,
    ``network_sha256``, ``network_tensors_sha256``, which ``auto`` checks, and the soft-argmin window it
    ran with, ``network_regression_radius``) carries over.

    ``gates``: gate files (``fusion.train --gate-of``) trained for that model, merged the same way and
    stored with it; without them the gate a single input file holds is kept.

    Raises:
        MatcherError: the models were trained on the outputs of different network weights or differ
            in shape, or a gate was trained for another model.
    """
    from stereopipe.fusion.features import feature_names
    from stereopipe.hashing import tensors_sha256

    files = [load_fusion_file(p) for p in paths]
    loaded = [(m, meta) for m, _, meta in files]
    networks = {(meta.get("network_tensors_sha256") or meta.get("network_sha256"),
                 str(meta.get("network_regression_radius", "full"))) for _, meta in loaded}
    if len(networks) > 1:
        raise MatcherError("--merge: the models were trained with different network weights "
                           f"({', '.join(sorted(f'{str(n)[:12]} radius {r}' for n, r in networks))}); "
                           "retrain them on one")
    model = _ensemble([m for m, _ in loaded], "--merge")
    trained = sorted(set().union(*(set(meta.get("trained_on", [])) for _, meta in loaded)))
    meta: dict[str, Any] = {"trained_on": trained, "members_from": _members_from(paths, [m for _, m in loaded]),
                            "members": _members(m for _, m in loaded)}
    for key in ("network_weights", "network_sha256", "network_tensors_sha256", "sgm_params",
                "network_regression_radius"):
        if key in loaded[0][1]:
            meta[key] = loaded[0][1][key]
    for key in ("command", "training_families", "cloud_min_confidence"):  # kept where all agree
        values = [m.get(key) for _, m in loaded]
        if values[0] is not None and all(v == values[0] for v in values):
            meta[key] = values[0]
    gate = None
    if gates:
        bases = [tensors_sha256(p, skip_prefix=GATE_PREFIX) for p in paths]
        got = [load_fusion_model(g, features=feature_names(3)) for g in gates]
        for g, (_, gm) in zip(gates, got, strict=True):
            if gm.get("role") != "gate" or gm.get("base_tensors_sha256") not in bases:
                raise MatcherError(f"--gate {g}: not a gate trained for these models (fusion.train --gate-of)")
        gate = (_ensemble([m for m, _ in got], "--gate"),
                {"members_from": _members_from(gates, [m for _, m in got]), "members": _members(m for _, m in got)})
    elif len(paths) == 1 and files[0][1] is not None:  # the gate the one input file holds stays
        gate = (files[0][1], files[0][2]["gate"])
    return save_fusion_weights(model, out, meta, gate=gate)


def _ensemble(models: list[Any], option: str) -> Any:
    """``FusionModel.ensemble`` of ``models`` in float32; MatcherError naming ``option`` if they differ in shape."""
    from stereopipe.fusion.model import FusionModel

    try:
        return FusionModel.ensemble([m.float() for m in models])
    except ValueError as exc:
        raise MatcherError(f"{option}: {exc}") from exc


def _members(metas: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """What a merged file keeps of each member's metadata (seed, steps, weighting, command); an input
    that is itself a merge contributes its members, so re-merging a shipped file keeps its record."""
    out: list[dict[str, Any]] = []
    for meta in metas:
        if "members" in meta:
            out.extend(meta["members"])
        else:
            out.append({k: meta[k] for k in ("seed", "steps", "select_weighting", "command") if k in meta})
    return out


def _members_from(paths: Iterable[str | os.PathLike[str]], metas: list[dict[str, Any]]) -> list[str]:
    """The files the members came from: a merged input names its own ``members_from``."""
    out: list[str] = []
    for path, meta in zip(paths, metas, strict=True):
        out.extend(meta.get("members_from") or [str(path)])
    return out

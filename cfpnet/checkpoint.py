"""Checkpoints that explain themselves: safetensors weights + JSON config and metadata.

A checkpoint ``NAME.safetensors`` holds the model's state dict and, in the safetensors header
(``__metadata__``, string values only), three entries:

- ``format``: ``"cfpnet-checkpoint/1"``;
- ``config``: the :class:`CFPNetConfig` as JSON (``config.to_dict()``);
- ``metadata``: JSON with what the weights are: ``training_data`` (list of dataset/scene names),
  ``iterations``, ``metrics``, ``validation`` (see :func:`validation_record`), ``normalisation``
  (input mean/std, RGB in [0, 1]), ``versions`` (torch, python, cfpnet format), ``created`` (UTC),
  ``parameters`` and ``storage_dtype``.

A sidecar ``NAME.json`` with the same content is written next to it for people to read; the header
is what the loader trusts. ``dtype=torch.float16`` stores floating tensors in half precision for
shipping (a few MB); loading casts them back to the model's dtype.

Training resume (optimizer, scheduler, RNG state) is a separate file written by
:func:`save_training_state` and read back with ``torch.load(weights_only=True)``.

The authors' checkpoints (``{'epoch', 'state_dict', 'train_loss'}``, keys prefixed ``module.``)
load with :func:`load_authors_checkpoint`. State dicts in a foreign layout (the authors', or the
project's own flat layout from before the network was built from named parts, as in the first shipped
weights) are renamed when loaded (:mod:`cfpnet.model.names`); saving always writes the current layout.

A checkpoint is untrusted input. Before anything is allocated, :func:`load_checkpoint` validates every
field of the header's config (:meth:`CFPNetConfig.validate`), computes the network's size from the config
by arithmetic and refuses more than :data:`MAX_PARAMETERS`, and checks the names, shapes and dtypes of
the file's tensors (from the safetensors header, no data read) against the network the config
describes. Every failure is a :class:`CheckpointError` naming the file and the field.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import random
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from cfpnet.atomic import atomic_write_path
from cfpnet.config import CFPNetConfig
from cfpnet.errors import CFPNetError, CheckpointError
from cfpnet.model.names import KEY_MAPS, detect_layout
from cfpnet.model.size import parameter_count
from cfpnet.normalise import IMAGENET_NORMALISATION

CHECKPOINT_FORMAT = "cfpnet-checkpoint/1"
TRAINING_STATE_FORMAT = "cfpnet-training-state/1"
_MAX_LISTED = 12
#: The largest network a checkpoint may describe (2 GB of float32 weights; the paper's network has 4.5 M
#: parameters, width 8 about 290 M). A larger one is refused before anything is allocated.
MAX_PARAMETERS = 500_000_000

ModelFactory = Callable[[Any], torch.nn.Module]


# --------------------------------------------------------------------------------------------- helpers


def checkpoint_paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """``(NAME.safetensors, NAME.json)`` for a path given with or without the suffix."""
    p = Path(path)
    if p.suffix in (".safetensors", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".safetensors"), p.with_name(p.name + ".json")


def _config_to_dict(config: Any) -> dict[str, Any]:
    if config is None:
        return {}
    if isinstance(config, Mapping):
        return dict(config)
    if hasattr(config, "to_dict"):
        return dict(config.to_dict())
    raise CheckpointError(f"config of type {type(config).__name__} has no to_dict(); cannot store it")


def _config_from_dict(data: Mapping[str, Any], source: str = "checkpoint") -> CFPNetConfig:
    """A validated :class:`cfpnet.config.CFPNetConfig` from a header's config dict; any bad field is a
    :class:`CheckpointError` naming ``source`` and the field."""
    try:
        return CFPNetConfig.from_dict(dict(data))
    except (CFPNetError, TypeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{source}: header field 'config' is not a valid CFPNetConfig: {exc}") from None


def check_network_size(config: CFPNetConfig, source: str = "checkpoint",
                       limit: int = MAX_PARAMETERS) -> int:
    """The parameter count of ``CFPNet(config)``, computed without building it; :class:`CheckpointError`
    naming ``source`` and the size-driving fields if it is above ``limit``."""
    n = parameter_count(config)
    if n > limit:
        raise CheckpointError(
            f"{source}: header field 'config' describes a network of {n / 1e6:,.0f} M parameters "
            f"({4 * n / 1e9:,.1f} GB of float32 weights), above the limit of {limit / 1e6:,.0f} M "
            f"(cfpnet.checkpoint.MAX_PARAMETERS): width {config.width:g}, blocks {list(config.blocks)}, "
            f"{len(config.pool_sizes)} pyramid levels; nothing was allocated")
    return n


def _default_factory(config: Any) -> torch.nn.Module:
    from cfpnet.builder import build

    return build(config)


def _model_config(model: torch.nn.Module) -> Any:
    return getattr(model, "config", None)


def unwrap_model(model: torch.nn.Module) -> torch.nn.Module:
    """The plain module inside DataParallel/DistributedDataParallel (``.module``) or ``torch.compile``
    (``._orig_mod``) wrappers, so that stored keys never carry ``module.`` / ``_orig_mod.`` prefixes."""
    while True:
        if isinstance(model, (torch.nn.DataParallel, torch.nn.parallel.DistributedDataParallel)):
            model = model.module
        elif hasattr(model, "_orig_mod") and isinstance(model._orig_mod, torch.nn.Module):
            model = model._orig_mod
        else:
            return model


def _versions() -> dict[str, str]:
    return {
        "torch": torch.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "checkpoint_format": CHECKPOINT_FORMAT,
    }


def _describe_configs(ckpt_cfg: Mapping[str, Any], model_cfg: Mapping[str, Any]) -> str:
    diff = sorted(k for k in set(ckpt_cfg) | set(model_cfg) if ckpt_cfg.get(k) != model_cfg.get(k))
    lines = [f"  checkpoint config: {json.dumps(dict(ckpt_cfg), sort_keys=True, default=str)}",
             f"  model config:      {json.dumps(dict(model_cfg), sort_keys=True, default=str)}"]
    if diff:
        lines.append("  differing fields: " + ", ".join(
            f"{k} (checkpoint {ckpt_cfg.get(k)!r}, model {model_cfg.get(k)!r})" for k in diff))
    return "\n".join(lines)


def _listed(keys: list[str]) -> str:
    shown = ", ".join(keys[:_MAX_LISTED])
    return shown + (f", ... ({len(keys) - _MAX_LISTED} more)" if len(keys) > _MAX_LISTED else "")


def _report_mismatch(
    expected: Mapping[str, tuple[int, ...]],
    got: Mapping[str, tuple[int, ...]],
    *,
    source: str,
    checkpoint_config: Mapping[str, Any] | None,
    model_config: Any,
    ignore_missing: Callable[[str], bool] = lambda k: False,
) -> None:
    """Raise :class:`CheckpointError` unless ``got`` has exactly the ``expected`` names and shapes."""
    missing = sorted(k for k in expected if k not in got and not ignore_missing(k))
    unexpected = sorted(k for k in got if k not in expected)
    misshaped = sorted(f"{k} (checkpoint {got[k]}, model {expected[k]})"
                       for k in expected if k in got and got[k] != expected[k])
    if not (missing or unexpected or misshaped):
        return
    parts = [f"{source} does not fit this model configuration:"]
    if missing:
        parts.append(f"  {len(missing)} missing keys: {_listed(missing)}")
    if unexpected:
        parts.append(f"  {len(unexpected)} unexpected keys: {_listed(unexpected)}")
    if misshaped:
        parts.append(f"  {len(misshaped)} mis-shaped keys: {_listed(misshaped)}")
    if checkpoint_config is not None:
        parts.append(_describe_configs(checkpoint_config, _config_to_dict(model_config)))
    parts.append("  build the model with the checkpoint's own config (load_checkpoint does this by default)")
    raise CheckpointError("\n".join(parts))


def check_state_dict(
    model: torch.nn.Module,
    state: Mapping[str, torch.Tensor],
    *,
    source: str = "checkpoint",
    checkpoint_config: Mapping[str, Any] | None = None,
) -> None:
    """Raise :class:`CheckpointError` unless ``state`` has exactly the model's keys and shapes.

    The message lists missing, unexpected and mis-shaped keys and, when given, both configurations.
    """
    _report_mismatch({k: tuple(v.shape) for k, v in model.state_dict().items()},
                     {k: tuple(v.shape) for k, v in state.items()}, source=source,
                     checkpoint_config=checkpoint_config, model_config=_model_config(model))


def to_current_layout(
    state: Mapping[str, Any],
    model_keys: Iterable[str],
    *,
    key_map: Callable[[str], str] | None = None,
    layout: str | None = None,
) -> tuple[dict[str, Any], str]:
    """``(state renamed to the current module tree, the layout it was in)``.

    The layout ("current", "previous" or "authors") is detected from the names unless given
    (:func:`cfpnet.model.names.detect_layout`) and each name translated by that layout's mapping function
    (or ``key_map``; for the authors' layout it gets the name without the ``module.`` prefix). From the
    authors' layout the two modules their code builds but never uses are dropped unless the model has
    them (``keep_unused``). Values are passed through (tensors, shapes...).
    """
    layout = layout or detect_layout(state)
    rename = key_map or KEY_MAPS[layout]
    keep_unused = any(".unused." in k for k in model_keys)
    out: dict[str, Any] = {}
    for key, value in state.items():
        if layout == "authors":
            key = str(key).removeprefix("module.")
            if not keep_unused and key.startswith(AUTHORS_UNUSED_PREFIXES):
                continue
        name = rename(key)
        if name in out:
            raise CheckpointError(f"state dict in the {layout} layout: two tensors are named {name!r} "
                                  f"once renamed (one of them is {key!r})")
        out[name] = value
    return out, layout


# ------------------------------------------------------------------------------------- save / load


def validation_record(
    scenes: list[str],
    metric: str,
    cfpnet: Mapping[str, float],
    sgm: Mapping[str, float],
    *,
    lower_is_better: bool = True,
    command: str = "",
    **extra: Any,
) -> dict[str, Any]:
    """The ``metadata["validation"]`` entry that ``--method auto`` reads.

    Args:
        scenes: names of the held-out validation scenes.
        metric: the deciding metric's name, e.g. ``"bad2_all"`` (bad-2 with invalid counted as bad).
        cfpnet, sgm: per-scene values of that metric for these weights and for SGM, same scenes.
        lower_is_better: direction of the metric.
        command: the ``stereopipe eval`` command that produced the numbers.
        extra: anything else to keep (e.g. full tables of other metrics).
    """
    missing = [s for s in scenes if s not in cfpnet or s not in sgm]
    if missing:
        raise CheckpointError(f"validation record: no value for scenes {missing} (need both cfpnet and sgm)")
    return {
        "scenes": list(scenes),
        "metric": metric,
        "lower_is_better": bool(lower_is_better),
        "cfpnet": {s: float(cfpnet[s]) for s in scenes},
        "sgm": {s: float(sgm[s]) for s in scenes},
        "cfpnet_mean": float(np.mean([cfpnet[s] for s in scenes])) if scenes else float("nan"),
        "sgm_mean": float(np.mean([sgm[s] for s in scenes])) if scenes else float("nan"),
        "command": command,
        **extra,
    }


def save_checkpoint(
    path: str | os.PathLike[str],
    model: torch.nn.Module,
    config: Any = None,
    metadata: Mapping[str, Any] | None = None,
    optimizer_state: Mapping[str, Any] | None = None,
    *,
    dtype: torch.dtype | None = None,
    sidecar: bool = True,
) -> Path:
    """Write ``model``'s weights with config and metadata; return the ``.safetensors`` path.

    Args:
        path: ``NAME`` or ``NAME.safetensors``; ``NAME.json`` is the sidecar.
        model: the network (its ``state_dict()`` is stored).
        config: its configuration (anything with ``to_dict()``, or a dict); default ``model.config``.
        metadata: training data, iterations, metrics, validation record, ... (JSON-serialisable).
            ``normalisation``, ``versions``, ``created``, ``parameters`` and ``storage_dtype`` are
            filled in when absent.
        optimizer_state: if given, also written with :func:`save_training_state` to ``NAME.train.pt``
            (convenience; training code should call :func:`save_training_state` itself).
        dtype: storage dtype of floating tensors, e.g. ``torch.float16`` for shipping; default keep.
        sidecar: also write the human-readable ``NAME.json``.
    """
    st_path, json_path = checkpoint_paths(path)
    model = unwrap_model(model)
    cfg = _config_to_dict(config if config is not None else _model_config(model))
    meta: dict[str, Any] = dict(metadata or {})
    state = {k: v.detach().to("cpu").contiguous().clone() for k, v in model.state_dict().items()}
    if dtype is not None:
        if not dtype.is_floating_point:
            raise CheckpointError(f"storage dtype must be floating point, got {dtype}")
        state = {k: v.to(dtype) if v.is_floating_point() else v for k, v in state.items()}
    meta.setdefault("normalisation", IMAGENET_NORMALISATION)
    meta.setdefault("versions", _versions())
    meta.setdefault("created", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    meta.setdefault("parameters", int(sum(p.numel() for p in model.parameters())))
    meta["storage_dtype"] = str(dtype or next((v.dtype for v in state.values() if v.is_floating_point()),
                                             torch.float32)).replace("torch.", "")
    try:
        header = {"format": CHECKPOINT_FORMAT, "config": json.dumps(cfg), "metadata": json.dumps(meta)}
    except TypeError as exc:
        raise CheckpointError(f"checkpoint metadata for {st_path} is not JSON-serialisable: {exc}") from exc
    with atomic_write_path(st_path) as tmp:
        save_file(state, str(tmp), metadata=header)
    if sidecar:
        with atomic_write_path(json_path) as tmp:
            tmp.write_text(json.dumps({"format": CHECKPOINT_FORMAT, "weights": st_path.name, "config": cfg,
                                       "metadata": meta}, indent=2, sort_keys=True) + "\n")
    if optimizer_state is not None:
        save_training_state(st_path.with_name(st_path.name.removesuffix(".safetensors") + ".train.pt"),
                            optimizer=optimizer_state)
    return st_path


def read_checkpoint_header(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(config_dict, metadata)`` of a checkpoint, without reading its tensors."""
    st_path, _ = checkpoint_paths(path)
    if not st_path.is_file():
        raise CheckpointError(f"checkpoint file not found: {st_path}")
    try:
        with safe_open(str(st_path), framework="pt") as f:
            header = f.metadata() or {}
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"{st_path} is not a readable safetensors file: {exc}") from exc
    if header.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{st_path}: header field 'format' is {header.get('format')!r}, expected {CHECKPOINT_FORMAT!r} "
            "(not saved by cfpnet.checkpoint.save_checkpoint; for the authors' .tar checkpoints use "
            "load_authors_checkpoint)")
    parsed = []
    for name in ("config", "metadata"):
        try:
            value = json.loads(header.get(name, "{}"))
        except (json.JSONDecodeError, RecursionError) as exc:
            raise CheckpointError(f"{st_path}: header field {name!r} is not valid JSON: {exc}") from None
        if not isinstance(value, dict):
            raise CheckpointError(
                f"{st_path}: header field {name!r}: expected a JSON object, got {type(value).__name__}")
        parsed.append(value)
    return parsed[0], parsed[1]


def read_checkpoint_metadata(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The metadata of a checkpoint (no tensors read)."""
    return read_checkpoint_header(path)[1]


_FLOAT_DTYPES = {"F16", "BF16", "F32", "F64"}


def read_tensor_specs(path: str | os.PathLike[str]) -> dict[str, tuple[tuple[int, ...], str]]:
    """``{name: (shape, safetensors dtype)}`` of a checkpoint's tensors, from its header (no data read)."""
    st_path, _ = checkpoint_paths(path)
    try:
        with safe_open(str(st_path), framework="pt", device="cpu") as f:
            specs = {}
            for k in f.keys():
                sl = f.get_slice(k)
                specs[k] = (tuple(int(d) for d in sl.get_shape()), str(sl.get_dtype()))
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"{st_path}: cannot read the tensor header: {exc}") from exc
    return specs


def _expected_specs(factory: ModelFactory, cfg: Any, source: str) -> dict[str, tuple[tuple[int, ...], bool]]:
    """``{name: (shape, is floating)}`` of the model ``factory(cfg)`` would build, built on the meta
    device (no memory)."""
    try:
        with torch.device("meta"):
            model = factory(cfg)
    except (CFPNetError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{source}: cannot build a model from its config: {exc}") from None
    return {k: (tuple(v.shape), v.is_floating_point()) for k, v in model.state_dict().items()}


def check_tensor_specs(
    specs: Mapping[str, tuple[tuple[int, ...], str]],
    expected: Mapping[str, tuple[tuple[int, ...], bool]],
    *,
    source: str,
    checkpoint_config: Mapping[str, Any] | None = None,
    model_config: Any = None,
) -> str:
    """Check a file's tensor names, shapes and dtypes (:func:`read_tensor_specs`) against the model's
    (``{name: (shape, is floating)}``) before any tensor is read; return the file's layout."""
    renamed, layout = to_current_layout(specs, expected)
    _report_mismatch({k: v[0] for k, v in expected.items()}, {k: v[0] for k, v in renamed.items()},
                     source=source, checkpoint_config=checkpoint_config, model_config=model_config,
                     ignore_missing=lambda k: layout == "authors" and k.endswith("num_batches_tracked"))
    wrong = sorted(f"{k} ({renamed[k][1]})" for k, (_, floating) in expected.items()
                   if k in renamed and (renamed[k][1] in _FLOAT_DTYPES) != floating)
    if wrong:
        raise CheckpointError(f"{source}: {len(wrong)} tensors have a dtype of the wrong kind (floating "
                              f"where an integer is expected or the reverse): {_listed(wrong)}")
    return layout


def _read_state(st_path: Path, map_location: str | torch.device) -> dict[str, torch.Tensor]:
    try:
        with safe_open(str(st_path), framework="pt", device="cpu") as f:
            state = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"{st_path}: cannot read tensors: {exc}") from exc
    return {k: v.to(map_location) for k, v in state.items()}


def load_state_into(
    model: torch.nn.Module,
    state: Mapping[str, torch.Tensor],
    *,
    source: str = "checkpoint",
    checkpoint_config: Mapping[str, Any] | None = None,
) -> None:
    """Copy ``state`` into ``model`` after :func:`check_state_dict`; dtypes are cast to the model's.

    A state dict in a foreign layout (the project's previous flat one, the authors') is renamed first
    (:func:`to_current_layout`); from the authors' layout missing BatchNorm counters are filled with 0.
    """
    ours = model.state_dict()
    state, layout = to_current_layout(state, ours)
    if layout == "authors":
        _fill_bn_counters(state, ours)
    check_state_dict(model, state, source=source, checkpoint_config=checkpoint_config)
    model.load_state_dict(state, strict=True)


def load_weights_into(model: torch.nn.Module, path: str | os.PathLike[str], *, source: str = "checkpoint") -> None:
    """Copy the tensors of the checkpoint at ``path`` (with or without its suffix) into an existing
    ``model``, checked against the checkpoint's config as :func:`load_state_into` does.

    Raises:
        CheckpointError: unreadable file, or tensors that do not fit ``model``.
    """
    st_path, _ = checkpoint_paths(path)
    cfg_dict, _ = read_checkpoint_header(st_path)
    load_state_into(model, _read_state(st_path, "cpu"), source=f"{source} {st_path}", checkpoint_config=cfg_dict)


def load_checkpoint(
    path: str | os.PathLike[str],
    map_location: str | torch.device = "cpu",
    *,
    config: Any = None,
    model_factory: ModelFactory | None = None,
) -> tuple[torch.nn.Module, Any, dict[str, Any]]:
    """``(model, config, metadata)`` from a checkpoint written by :func:`save_checkpoint`.

    The model is built from the checkpoint's own config (or from ``config`` when given: then a
    mismatch raises :class:`CheckpointError` listing keys and both configs), on ``map_location``,
    in eval mode, float32. Before anything is allocated the config is validated, the network's size
    computed (at most :data:`MAX_PARAMETERS`) and the file's tensor shapes checked against it.

    Args:
        model_factory: builds the model from the config; default :func:`cfpnet.builder.build`.
    """
    st_path, _ = checkpoint_paths(path)
    source = f"checkpoint {st_path}"
    cfg_dict, meta = read_checkpoint_header(st_path)
    cfg = config if config is not None else _config_from_dict(cfg_dict, source)
    if isinstance(cfg, CFPNetConfig):
        check_network_size(cfg, source)
    factory = model_factory or _default_factory
    check_tensor_specs(read_tensor_specs(st_path), _expected_specs(factory, cfg, source), source=source,
                       checkpoint_config=cfg_dict, model_config=cfg)
    try:
        model = factory(cfg)
    except (CFPNetError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{source}: cannot build a model from its config: {exc}") from None
    state = _read_state(st_path, "cpu")
    load_state_into(model, state, source=source, checkpoint_config=cfg_dict)
    model.to(map_location).float().eval()
    return model, cfg, meta


# ---------------------------------------------------------------------------------- training state


def _rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {"name": np_state[0], "keys": torch.from_numpy(np_state[1].astype(np.int64)),
                  "pos": int(np_state[2]), "has_gauss": int(np_state[3]),
                  "cached_gaussian": float(np_state[4])},
        "python": random.getstate(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: Mapping[str, Any]) -> None:
    # generator states must be CPU byte tensors whatever map_location the file was loaded with
    torch.set_rng_state(state["torch"].cpu())
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].cpu().numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    if "cuda" in state and torch.cuda.is_available():
        cuda_states = [t.cpu() for t in state["cuda"]]
        if len(cuda_states) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda_states)
        else:  # a different GPU count: restore what matches
            for i, t in enumerate(cuda_states[: torch.cuda.device_count()]):
                torch.cuda.set_rng_state(t, i)


def _state_dict_of(obj: Any) -> Any:
    return obj.state_dict() if hasattr(obj, "state_dict") else obj


def save_training_state(
    path: str | os.PathLike[str],
    *,
    model: torch.nn.Module | None = None,
    optimizer: Any = None,
    scheduler: Any = None,
    step: int | None = None,
    rng: bool = True,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write what a bit-exact resume needs (``torch.save`` of plain containers and tensors).

    Args:
        path: output file (conventionally ``NAME.train.pt``).
        model, optimizer, scheduler: objects with ``state_dict()`` (or state dicts already); a wrapped
            model (DDP, ``torch.compile``) is unwrapped.
        step: the iteration count reached.
        rng: store torch (CPU and CUDA), numpy-global and python ``random`` generator states.
        extra: other picklable-by-``weights_only`` values (numbers, strings, lists, dicts, tensors).
    """
    path = Path(path)
    payload: dict[str, Any] = {"format": TRAINING_STATE_FORMAT, "step": step, "extra": dict(extra or {})}
    if model is not None:
        payload["model"] = _state_dict_of(unwrap_model(model) if isinstance(model, torch.nn.Module) else model)
    if optimizer is not None:
        payload["optimizer"] = _state_dict_of(optimizer)
    if scheduler is not None:
        payload["scheduler"] = _state_dict_of(scheduler)
    if rng:
        payload["rng"] = _rng_state()
    with atomic_write_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_training_state(
    path: str | os.PathLike[str],
    *,
    model: torch.nn.Module | None = None,
    optimizer: Any = None,
    scheduler: Any = None,
    restore_rng: bool = True,
    map_location: str | torch.device = "cpu",
) -> dict[str, Any]:
    """Restore a :func:`save_training_state` file into the given objects; return the raw payload.

    Loaded with ``torch.load(weights_only=True)``; the model's state is checked like a checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"training state file not found: {path}")
    if path.stat().st_size == 0:  # torch.load says only "EOFError" with no text
        raise CheckpointError(f"{path} is empty (0 bytes), not a training-state file; resume from another "
                              "checkpoint")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file; its texts advise weights_only=False
        raise CheckpointError(f"{path} is not a readable training-state file (corrupt, or not written by "
                              f"stereopipe train; torch.load raised {type(exc).__name__})") from exc
    if not isinstance(payload, dict) or payload.get("format") != TRAINING_STATE_FORMAT:
        raise CheckpointError(f"{path}: field 'format' is not {TRAINING_STATE_FORMAT!r}")
    for name, obj in (("model", model), ("optimizer", optimizer), ("scheduler", scheduler)):
        if obj is None:
            continue
        if name not in payload:
            raise CheckpointError(f"{path} holds no '{name}' state but one was asked to be restored")
        if name == "model":
            load_state_into(obj, payload["model"], source=f"training state {path}")
        else:
            obj.load_state_dict(payload[name])
    if restore_rng and "rng" in payload:
        _set_rng_state(payload["rng"])
    return payload


# ---------------------------------------------------------------------------------- authors' layout


AUTHORS_UNUSED_PREFIXES = ("deconv6_1.", "deconv6_2.")


def convert_authors_state_dict(
    state: Mapping[str, torch.Tensor],
    model: torch.nn.Module,
    *,
    key_map: Callable[[str], str] | None = None,
) -> dict[str, torch.Tensor]:
    """Translate the authors' state dict into ``model``'s key names.

    Strips the DataParallel ``module.`` prefix, renames (:func:`cfpnet.model.names.from_authors_key`, or
    ``key_map`` applied to the name without the prefix), drops the unused ``deconv6_1``/``deconv6_2``
    (kept when ``model`` has them: ``CFPNetConfig(keep_unused=True)``), and fills BatchNorm
    ``num_batches_tracked`` buffers that old checkpoints lack (with 0; they only matter for
    momentum=None BatchNorm).
    :func:`load_state_into` then raises :class:`CheckpointError` if the result does not fit ``model``.
    """
    for key, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(
                f"authors' checkpoint: entry {key!r} is a {type(value).__name__}, not a tensor")
    ours = model.state_dict()
    out, _ = to_current_layout(state, ours, key_map=key_map, layout="authors")
    _fill_bn_counters(out, ours)
    return out


def _fill_bn_counters(state: dict[str, torch.Tensor], ours: Mapping[str, torch.Tensor]) -> None:
    """Add the BatchNorm ``num_batches_tracked`` counters old checkpoints lack (0), in place."""
    for k, v in ours.items():
        if k.endswith("num_batches_tracked") and k not in state:
            state[k] = torch.zeros_like(v)


def load_authors_checkpoint(
    source: str | os.PathLike[str] | Mapping[str, Any],
    config: Any = None,
    map_location: str | torch.device = "cpu",
    *,
    model_factory: ModelFactory | None = None,
    key_map: Callable[[str], str] | None = None,
) -> tuple[torch.nn.Module, Any, dict[str, Any]]:
    """``(model, config, metadata)`` from a checkpoint in the authors' layout.

    Args:
        source: a ``torch.save`` file of ``{'epoch', 'state_dict', 'train_loss'}`` (read with
            ``weights_only=True``), that dict itself, or a bare state dict.
        config: the configuration it was trained with; default the paper's network
            (``CFPNetConfig()``, max disparity 192).
    """
    if isinstance(source, Mapping):
        blob: Mapping[str, Any] = source
        where = "authors' checkpoint"
    else:
        p = Path(source)
        where = f"authors' checkpoint {p}"
        if not p.is_file():
            raise CheckpointError(f"checkpoint file not found: {p}")
        try:
            blob = torch.load(p, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise CheckpointError(
                f"{p}: cannot read as a torch checkpoint with weights_only=True ({exc}); expected "
                "{'epoch', 'state_dict', 'train_loss'} as the authors' code saves it") from exc
    state = blob.get("state_dict", blob)
    if not isinstance(state, Mapping) or not state:
        raise CheckpointError(f"{where}: no 'state_dict' entry holding tensors")
    if config is None:
        config = CFPNetConfig()
    model = (model_factory or _default_factory)(config)
    converted = convert_authors_state_dict(state, model, key_map=key_map)
    try:
        load_state_into(model, converted, source=where)
    except CheckpointError as exc:
        raise CheckpointError(
            f"{exc}\n  model config: {json.dumps(_config_to_dict(config), sort_keys=True)}\n  the authors' "
            "checkpoints store no configuration: pass the config it was trained with (the paper's network "
            "is CFPNetConfig(), max_disparity 192)") from None
    model.to(map_location).float().eval()
    meta: dict[str, Any] = {
        "source": "authors' checkpoint layout",
        "epoch": _plain(blob.get("epoch")),
        "train_loss": _plain(blob.get("train_loss")),
        "normalisation": IMAGENET_NORMALISATION,
    }
    return model, config, meta


def _plain(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.item() if value.numel() == 1 else value.tolist()
    return value

"""The trainer: a seeded, resumable, DDP-aware training loop for CFP-Net.

One optimizer step = ``accumulate`` micro-batches of ``batch_size`` crops per process. Inputs are
ImageNet-normalised RGB (the model's convention); the loss is :func:`cfpnet.loss.disparity_loss`
on pixels with ground truth ``0 <= d < max_disparity``. A step whose gradient is not finite (bf16 or
float32; fp16's GradScaler skips its own) leaves the weights and BN statistics as they were and is
logged; ``MAX_NONFINITE_STEPS`` of them in a row stop the run with a :class:`CFPNetError`.

Run directory (``out_dir``)::

    config.yaml                       the resolved training config
    train.csv, val.csv, tb/           logs (cfpnet.train.logging)
    checkpoints/step_0000100.safetensors (+ .json sidecar, + .train.pt training state)
    checkpoints/latest.txt            name of the newest checkpoint
    final.safetensors (+ .json)       the weights at the end of training

Resuming from ``checkpoints/step_N`` restores weights, optimizer, scheduler, GradScaler and the
torch/numpy/python RNG states; the data stream is a function of the step (``cfpnet.train.mix``),
so the resumed run computes the same losses step for step as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import random
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cfpnet.checkpoint import (
    checkpoint_paths,
    load_training_state,
    load_weights_into,
    read_checkpoint_header,
    save_checkpoint,
    save_training_state,
)
from cfpnet.errors import CFPNetError, CheckpointError
from cfpnet.metrics import METRIC_KEYS
from cfpnet.normalise import normalise
from cfpnet.precision import cpu_has_native_bf16
from cfpnet.train import distributed as dist_utils
from cfpnet.train.config import TrainConfig, TrainConfigError
from cfpnet.train.logging import TrainLogger
from cfpnet.train.mix import (
    MixedStream,
    Source,
    StepBatchSampler,
    build_source,
    collate,
    default_augment,
    open_dataset,
    synthetic_generator,
    to_training_tensors,
)
from cfpnet.train.schedule import LRFactor, build_optimizer, build_scheduler

ModelFactory = Callable[[dict[str, Any]], torch.nn.Module]
LossFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
#: Metrics reported by validation (keys of :func:`cfpnet.metrics.compute_metrics`).
VAL_KEYS = METRIC_KEYS


# ----------------------------------------------------------------------------------------- helpers


def seed_everything(seed: int) -> None:
    """Seed python ``random``, numpy's global generator and torch (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise TrainConfigError("train.device: 'cuda' requested but no CUDA device is available")
    return torch.device(name)


def resolve_amp(mode: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype for ``train.amp`` on ``device`` (None = fp32).

    ``auto``: fp16 (with a GradScaler) on CUDA; on a CPU bf16 where it is native (AVX512-BF16/AMX:
    faster than fp32, see ``benchmarks/README.md``), fp32 elsewhere (emulated bf16 is many times slower:
    :func:`cfpnet.precision.cpu_has_native_bf16`).
    """
    if mode == "none":
        return None
    if mode == "auto":
        if device.type == "cuda":
            return torch.float16
        return torch.bfloat16 if cpu_has_native_bf16() else None
    if mode == "fp16" and device.type != "cuda":
        raise TrainConfigError(f"train.amp: fp16 needs CUDA (device is {device.type}); use bf16 or none")
    if mode == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise TrainConfigError("train.amp: this CUDA device does not support bf16; use fp16 or none")
    return torch.float16 if mode == "fp16" else torch.bfloat16


def default_model_factory(model_cfg: dict[str, Any]) -> torch.nn.Module:
    """:func:`cfpnet.builder.build` from the config's ``model`` section."""
    from cfpnet.builder import build

    return build(dict(model_cfg))


def init_from_weights(model: torch.nn.Module, weights: str, source: str) -> None:
    """Copy the tensors of ``weights`` (a checkpoint path or shipped name) into ``model``; a checkpoint of
    another shape, or none at all, is a :class:`TrainConfigError` naming the config field."""
    from cfpnet.hub import resolve_weights

    try:
        load_weights_into(model, resolve_weights(weights), source="init_weights")
    except CFPNetError as exc:
        raise TrainConfigError(f"{source}: field 'init_weights': {exc}") from None


def default_loss(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """:func:`cfpnet.loss.disparity_loss` (2.5 x SmoothL1, mean over ``mask``) in float32."""
    from cfpnet.loss import disparity_loss

    return disparity_loss(pred.float(), gt, mask)


def model_max_disparity(model: torch.nn.Module, model_cfg: dict[str, Any]) -> int:
    cfg = getattr(model, "config", None)
    value = getattr(cfg, "max_disparity", None) or model_cfg.get("max_disparity") or 192
    return int(value)


def resolve_checkpoint(path: str | os.PathLike[str]) -> Path:
    """A checkpoint ``.safetensors`` from a path to one (with or without suffix) or to a run directory
    (its ``checkpoints/latest.txt``). Its ``.train.pt`` must exist next to it."""
    p = Path(path)
    if p.is_dir():
        ck = p / "checkpoints" if (p / "checkpoints").is_dir() else p
        latest = ck / "latest.txt"
        if not latest.is_file():
            raise CheckpointError(f"{p}: no checkpoints/latest.txt: not a run directory with checkpoints")
        p = ck / latest.read_text().strip()
    st, _ = checkpoint_paths(p)
    if not st.is_file():
        raise CheckpointError(f"resume: checkpoint not found: {st}")
    state = training_state_path(st)
    if not state.is_file():
        raise CheckpointError(
            f"resume: {st} has no training state {state.name} next to it (weights-only "
            "checkpoints cannot resume a run; start a new run instead)"
        )
    return st


def training_state_path(checkpoint: Path) -> Path:
    """``NAME.train.pt`` next to ``NAME.safetensors``."""
    st, _ = checkpoint_paths(checkpoint)
    return st.with_name(st.name.removesuffix(".safetensors") + ".train.pt")


def run_dir_of(checkpoint: Path) -> Path:
    """The run directory a checkpoint belongs to (the parent of ``checkpoints/``)."""
    parent = Path(checkpoint).resolve().parent
    return parent.parent if parent.name == "checkpoints" else parent


#: optimizer steps in a row with a non-finite gradient after which training stops as diverged
MAX_NONFINITE_STEPS = 10


def _gradients_finite(model: torch.nn.Module) -> bool:
    """Whether every parameter gradient is finite (one reduction per gradient, one sync)."""
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    if not grads:
        return True
    return bool(torch.stack([torch.isfinite(g).all() for g in grads]).all())


def _writable_dir(path: Path, what: str) -> None:
    """Create ``path`` (and its parents), or raise :class:`TrainConfigError` saying why it cannot be."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise TrainConfigError(f"{what}: {path} exists and is not a folder") from None
    except OSError as exc:
        raise TrainConfigError(f"{what}: cannot create {path} ({exc.strerror or exc})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise TrainConfigError(f"{what}: {path} is not writable")


@dataclass
class TrainResult:
    """What a run did: per-step losses (this process's mean over its micro-batches), validations,
    the last step reached, checkpoints written (rank 0) and the run directory."""

    losses: dict[int, float] = field(default_factory=dict)
    validations: dict[int, dict[str, float]] = field(default_factory=dict)
    step: int = 0
    checkpoints: list[Path] = field(default_factory=list)
    out_dir: Path | None = None
    seconds: float = 0.0


# ------------------------------------------------------------------------------------- validation


class Validator:
    """A fixed held-out set: synthetic pairs from a seed range apart from training, plus real pairs.

    Each pair is evaluated at its full size (the network pads to multiples of 32) on the pixels
    with ground truth in ``[0, max_disparity)``; the reported metrics are the means over pairs.
    """

    def __init__(self, pairs: list[tuple[str, dict[str, torch.Tensor]]], max_disparity: int) -> None:
        self.pairs = pairs
        self.max_disparity = max_disparity

    @classmethod
    def from_config(
        cls,
        cfg: TrainConfig,
        max_disparity: int,
        synthetic: Callable[[tuple[int, int], dict[str, Any]], Callable[[int], dict]] | None = None,
    ) -> Validator:
        v = cfg.validation
        pairs: list[tuple[str, dict[str, torch.Tensor]]] = []
        if v.synthetic is not None:
            opts = {"max_disparity": float(v.max_disparity or max_disparity), **v.synthetic.options}
            gen = (synthetic or synthetic_generator)(v.synthetic.size, opts)
            for i in range(v.synthetic.count):
                # seeds of the validation set: a separate stream keyed by (seed, "val", i)
                seed = int(np.random.default_rng([v.synthetic.seed, 0x7A1, i]).integers(2**62))
                pairs.append((f"synthetic/{i}", to_training_tensors(gen(seed))))
        for src in v.datasets:
            ds = open_dataset(str(src.path), src.family, src.options)
            n = len(ds) if v.max_pairs is None else min(len(ds), v.max_pairs)
            for j in range(n):
                sample = ds[j]
                name = sample.get("meta", {}).get("name", str(j)) if isinstance(sample, dict) else str(j)
                pairs.append((f"{src.family or src.path}/{name}", to_training_tensors(sample)))
        return cls(pairs, int(v.max_disparity or max_disparity))

    @torch.no_grad()
    def evaluate(self, model: torch.nn.Module, device: torch.device) -> dict[str, float]:
        """Mean metrics over the pairs (model in eval mode, fp32); restores the model's mode."""
        from cfpnet.metrics import compute_metrics

        was_training = model.training
        model.eval()
        per_pair: list[dict[str, float]] = []
        try:
            for _name, p in self.pairs:
                pred = model(normalise(p["left"][None].to(device)), normalise(p["right"][None].to(device)))
                gt = p["disparity"][None].to(device)
                mask = p["valid"][None].to(device) & (gt >= 0) & (gt < self.max_disparity)
                per_pair.append(compute_metrics(pred.float(), gt, mask))
        finally:
            model.train(was_training)
        return {k: float(np.nanmean([m[k] for m in per_pair])) for k in VAL_KEYS} if per_pair else {}


# ---------------------------------------------------------------------------------------- trainer


class Trainer:
    """Train a model from a :class:`TrainConfig`.

    Args:
        cfg: the checked config.
        out_dir: run directory (default ``cfg.out_dir``).
        resume: a checkpoint (or run directory) to continue from.
        model_factory: ``model_cfg dict -> nn.Module`` (default :func:`cfpnet.builder.build`).
        loss_fn: ``(pred, gt, mask) -> scalar`` (default :func:`cfpnet.loss.disparity_loss`).
        sources: override the data sources of ``cfg.data.sources`` (tests, custom data); weights
            still come from the config when lengths match, else equal weights.
        validator: override the validation set.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        out_dir: str | os.PathLike[str] | None = None,
        *,
        resume: str | os.PathLike[str] | None = None,
        model_factory: ModelFactory | None = None,
        loss_fn: LossFn | None = None,
        sources: list[Source] | None = None,
        validator: Validator | None = None,
    ) -> None:
        self.cfg = cfg
        t = cfg.train
        if t.threads:
            torch.set_num_threads(t.threads)
        if t.deterministic:
            torch.use_deterministic_algorithms(True)
        base_device = resolve_device(t.device)
        self.dist = dist_utils.init_from_env(base_device)
        self.device = dist_utils.device_for(self.dist, base_device)
        self.amp_dtype = resolve_amp(t.amp, self.device)
        self.resume_from = resolve_checkpoint(resume) if resume is not None else None
        if out_dir is None and self.resume_from is not None:
            out_dir = run_dir_of(self.resume_from)
        self.out_dir = Path(out_dir if out_dir is not None else cfg.out_dir)
        self.loss_fn = loss_fn or default_loss

        seed_everything(cfg.seed)
        try:
            model = (model_factory or default_model_factory)(dict(cfg.model))
        except CFPNetError as exc:  # a bad model section: say which file and section
            raise TrainConfigError(f"{cfg.source}: field 'model': {exc}") from exc
        self.model_config = getattr(model, "config", None)
        self.max_disparity = model_max_disparity(model, cfg.model)
        if cfg.init_weights is not None and self.resume_from is None:  # a resume restores its own tensors
            init_from_weights(model, cfg.init_weights, cfg.source)
        self.raw_model = model.to(self.device)
        if hasattr(self.raw_model, "fast_training"):
            self.raw_model.fast_training = bool(t.fast)
        self.model = dist_utils.wrap_model(self.raw_model, self.dist, self.device, t.sync_bn)
        if t.compile:
            self.model = torch.compile(self.model)
        self.optimizer = build_optimizer(self.raw_model.parameters(), cfg.optimizer)
        self.scheduler = build_scheduler(self.optimizer, cfg.schedule, cfg.optimizer.lr, t.max_steps)
        use_scaler = self.amp_dtype == torch.float16
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=use_scaler)
        self.step = 0
        #: optimizer steps skipped for a non-finite gradient: in all, and in a row up to now
        self.nonfinite_steps = 0
        self.nonfinite_in_a_row = 0

        if sources is None:
            defaults = {"max_disparity": float(self.max_disparity)}
            sources = [build_source(s, tuple(cfg.data.crop), defaults) for s in cfg.data.sources]
            weights = [s.weight for s in cfg.data.sources]
        else:
            weights = (
                [s.weight for s in cfg.data.sources]
                if len(cfg.data.sources) == len(sources)
                else [1.0] * len(sources)
            )
        self.source_names = [getattr(s, "name", type(s).__name__) for s in sources]
        self.stream = MixedStream(
            sources, weights, cfg.data.crop, cfg.seed, default_augment(cfg.data.augment)
        )
        self.validator = validator
        if (
            self.validator is None
            and self.dist.is_main
            and (cfg.validation.synthetic or cfg.validation.datasets)
        ):
            self.validator = Validator.from_config(cfg, self.max_disparity)
        self.last_val: dict[str, float] = {}
        self._fitted = False  # max_steps was fitted to train.time_budget_s (may then grow again)

        if self.resume_from is not None:
            self._restore(self.resume_from)

    # -- checkpoints -------------------------------------------------------------------------------
    def _restore(self, st: Path) -> None:
        _, meta = read_checkpoint_header(st)
        self._check_resumable(st, meta.get("training_config") or {})
        load_weights_into(self.raw_model, st)
        # restores the torch / numpy / python RNG states too (last step of __init__: nothing draws after)
        payload = load_training_state(
            training_state_path(st), optimizer=self.optimizer, restore_rng=True, map_location=self.device
        )
        sched_state = dict(payload["scheduler"])
        self.scheduler.load_state_dict(sched_state)
        extra = payload.get("extra", {})
        if extra.get("scaler"):
            self.scaler.load_state_dict(extra["scaler"])
        world = int(extra.get("world_size", 1))
        if world != self.dist.world_size:
            self._log(
                f"note: resuming a run of {world} processes with {self.dist.world_size}: the data order "
                "continues per step but differs from the uninterrupted run"
            )
        self.step = int(payload["step"])
        self.last_val = dict(meta.get("metrics", {}) or {})

    def _check_resumable(self, st: Path, trained: dict[str, Any]) -> None:
        """The optimizer and schedule must be the checkpoint's: its restored state carries their settings
        (a new learning rate would be logged but not used; another schedule fails inside torch)."""
        import json

        now = json.loads(json.dumps(self.cfg.to_dict(), default=str))  # the checkpoint's JSON form (lists)
        for section in ("optimizer", "schedule"):
            was, want = trained.get(section), now.get(section)
            if was is None or was == want:
                continue
            changed = sorted(k for k in {*was, *want} if was.get(k) != want.get(k))
            detail = ", ".join(f"{k}: {was.get(k)!r} -> {want.get(k)!r}" for k in changed)
            raise TrainConfigError(
                f"{st}: cannot resume with another {section} ({detail}); resume with the run's own "
                "settings (its config.yaml)")

    def _scheduler_state(self) -> dict[str, Any]:
        state = self.scheduler.state_dict()
        if "lr_lambdas" in state:  # the schedule is rebuilt from the config; keep only its position
            state["lr_lambdas"] = [None] * len(state["lr_lambdas"])
        return state

    def save(self, final: bool = False) -> Path | None:
        """Write ``checkpoints/step_N`` (weights + training state) on rank 0; return its path."""
        if not self.dist.is_main:
            return None
        ck_dir = self.out_dir / "checkpoints"
        name = f"step_{self.step:07d}"
        meta = {
            "training_data": self.source_names,
            "iterations": self.step,
            "metrics": self.last_val,
            "training_config": self.cfg.to_dict(),
            "world_size": self.dist.world_size,
        }
        st = save_checkpoint(ck_dir / name, self.raw_model, self.model_config, meta)
        save_training_state(
            training_state_path(st),
            optimizer=self.optimizer,
            scheduler=self._scheduler_state(),
            step=self.step,
            extra={
                "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else {},
                "world_size": self.dist.world_size,
                "seed": self.cfg.seed,
            },
        )
        (ck_dir / "latest.txt").write_text(name + "\n")
        self._prune(ck_dir, keep=name)
        if final:
            save_checkpoint(self.out_dir / "final", self.raw_model, self.model_config, meta)
        if self.cfg.train.export_dir:
            self._export(Path(self.cfg.train.export_dir), meta)
        return st

    def _export(self, export_dir: Path, meta: dict[str, Any]) -> None:
        """float16 weights without training state, and the logs, into ``export_dir`` (latest two kept)."""
        export_dir.mkdir(parents=True, exist_ok=True)
        save_checkpoint(export_dir / f"weights_step_{self.step:07d}", self.raw_model, self.model_config,
                        meta, dtype=torch.float16, sidecar=False)
        for old in sorted(export_dir.glob("weights_step_*.safetensors"))[:-2]:
            old.unlink()
        for log in ("train.csv", "val.csv"):
            if (self.out_dir / log).is_file():
                shutil.copyfile(self.out_dir / log, export_dir / log)

    def _prune(self, ck_dir: Path, keep: str) -> None:
        n = self.cfg.train.keep_checkpoints
        if not n:
            return
        names = sorted(p.name.removesuffix(".safetensors") for p in ck_dir.glob("step_*.safetensors"))
        for old in [x for x in names if x != keep][: max(0, len(names) - n)]:
            for suffix in (".safetensors", ".json", ".train.pt"):
                (ck_dir / (old + suffix)).unlink(missing_ok=True)

    # -- loop ----------------------------------------------------------------------------------------
    def _log(self, text: str) -> None:
        if self.dist.is_main:
            print(text, flush=True)

    def _batches(self) -> Iterator[dict[str, torch.Tensor]]:
        d, t = self.cfg.data, self.cfg.train
        sampler = StepBatchSampler(
            d.batch_size, self.step, t.accumulate, self.dist.rank, self.dist.world_size
        )
        loader = torch.utils.data.DataLoader(
            self.stream,
            batch_sampler=sampler,
            num_workers=d.num_workers,
            collate_fn=collate,
            generator=torch.Generator(),  # keep the global torch RNG untouched by the loader
            pin_memory=self.device.type == "cuda",
            persistent_workers=False,
        )
        return iter(loader)

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        if self.amp_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.amp_dtype)

    def train_step(self, batches: Iterator[dict[str, torch.Tensor]]) -> float:
        """One optimizer step over ``accumulate`` micro-batches; returns this process's mean loss."""
        t = self.cfg.train
        self.optimizer.zero_grad(set_to_none=True)
        # BN running statistics (a few KB): put back should the step's gradient be non-finite
        buffers = [b.detach().clone() for b in self.raw_model.buffers()]
        total = 0.0
        for m in range(t.accumulate):
            batch = next(batches)
            left = normalise(batch["left"].to(self.device, non_blocking=True))
            right = normalise(batch["right"].to(self.device, non_blocking=True))
            gt = batch["disparity"].to(self.device)
            mask = batch["valid"].to(self.device) & (gt >= 0) & (gt < self.max_disparity)
            sync = (
                self.dist.enabled
                and m < t.accumulate - 1
                and isinstance(self.model, torch.nn.parallel.DistributedDataParallel)
            )
            lc = self.cfg.loss
            with self.model.no_sync() if sync else contextlib.nullcontext():  # type: ignore[operator]
                with self._autocast():
                    if lc.ce_weight > 0:  # the distribution loss: cross-entropy against the masked truth
                        target = torch.where(mask, gt, torch.full_like(gt, float("nan")))
                        pred, ce = self.model(left, right, target=target, target_scale=lc.ce_scale)
                    else:
                        pred, ce = self.model(left, right), None
                loss = self.loss_fn(pred.float(), torch.nan_to_num(gt, nan=0.0), mask)
                if ce is not None:
                    loss = loss + lc.ce_weight * ce.float().sum() / mask.sum().clamp(min=1)
                loss = loss / t.accumulate
                self.scaler.scale(loss).backward()
            total += float(loss.detach())
        if self.cfg.optimizer.grad_clip:
            self.scaler.unscale_(self.optimizer)
            torch.nn.utils.clip_grad_norm_(self.raw_model.parameters(), self.cfg.optimizer.grad_clip)
        if self.scaler.is_enabled() or _gradients_finite(self.raw_model):  # fp16's scaler skips its own
            self.scaler.step(self.optimizer)
            self.scaler.update()
            self.nonfinite_in_a_row = 0
        else:  # the weights (and BN statistics) stay as they were; the schedule and the data stream go on
            with torch.no_grad():
                for buf, saved in zip(self.raw_model.buffers(), buffers, strict=True):
                    buf.copy_(saved)
            self.nonfinite_in_a_row += 1
            self.nonfinite_steps += 1
            if self.nonfinite_in_a_row >= MAX_NONFINITE_STEPS:
                raise CFPNetError(
                    f"training diverged: {self.nonfinite_in_a_row} steps in a row up to step {self.step + 1} had "
                    "non-finite gradients (skipped, the weights are those of the last good step); lower the "
                    "learning rate, set optimizer.grad_clip, or check the data")
            self._log(f"step {self.step + 1}: non-finite gradient (loss {total:.4g}); optimizer step skipped")
        self.scheduler.step()
        self.step += 1
        return total

    def _fit_to_budget(self, start: float, t0: float, steps: int, stop_at: int | None) -> int:
        """Set ``train.max_steps`` (and the lr schedule) to the steps that fit the time budget at the speed
        of the ``steps`` steps measured since ``t0``; returns the new end step (at most ``stop_at``)."""
        t = self.cfg.train
        now = time.perf_counter()
        per_step = (now - t0) / steps
        left = t.time_budget_s - (now - start) - t.reserve_s
        fit = self.step + max(0, int(left / per_step))
        if fit > t.max_steps and not self._fitted:  # the configured steps fit: keep them
            return t.max_steps if stop_at is None else min(stop_at, t.max_steps)
        self._fitted = True
        self._log(f"time budget {t.time_budget_s:g} s at {per_step:.3f} s/step: max_steps {t.max_steps} -> {fit}")
        t.max_steps = fit
        lambdas = getattr(self.scheduler, "lr_lambdas", None)
        if lambdas and isinstance(lambdas[0], LRFactor):
            lambdas[0] = dataclasses.replace(lambdas[0], max_steps=fit)
        return fit if stop_at is None else min(stop_at, fit)

    def validate(self) -> dict[str, float]:
        """Validation metrics on rank 0 (other ranks wait); also logged as ``last_val``."""
        metrics: dict[str, float] = {}
        if self.dist.is_main and self.validator is not None:
            metrics = self.validator.evaluate(self.raw_model, self.device)
            self.last_val = metrics
        dist_utils.barrier(self.dist)
        return metrics

    def train(self, stop_at: int | None = None) -> TrainResult:
        """Train from the current step to ``train.max_steps`` (or to ``stop_at``, keeping the schedule
        of ``max_steps``: a run can be done in chunks). Validates every ``validation.every`` steps and at
        the end, checkpoints every ``train.checkpoint_every`` steps and at the end."""
        cfg, t = self.cfg, self.cfg.train
        end = min(t.max_steps, stop_at) if stop_at is not None else t.max_steps
        result = TrainResult(step=self.step, out_dir=self.out_dir)
        if self.dist.is_main:
            _writable_dir(self.out_dir, "the run directory (--out / out_dir)")
            if t.export_dir:  # before any step: it was found unusable only at the first checkpoint
                _writable_dir(Path(t.export_dir), "train.export_dir")
            (self.out_dir / "config.yaml").write_text(cfg.to_yaml())
        logger = TrainLogger(
            self.out_dir,
            t.max_steps,
            self.step,
            resumed=self.resume_from is not None,
            tensorboard=t.tensorboard,
            progress=t.progress,
            active=self.dist.is_main,
        )
        per_step = cfg.data.batch_size * t.accumulate * self.dist.world_size
        batches = self._batches()
        self.model.train()
        start = time.perf_counter()
        last_save, first_step, plan_t0 = start, self.step, None
        window_t, window_n, window_loss = time.perf_counter(), 0, 0.0
        try:
            if self.step == 0 and cfg.validation.at_start and end > 0:
                metrics = self.validate()
                if metrics:
                    result.validations[0] = metrics
                    logger.log_val(0, metrics)
            while self.step < end:
                if t.time_budget_s is not None and time.perf_counter() - start >= t.time_budget_s:
                    self._log(f"time budget of {t.time_budget_s:g} s spent at step {self.step}: stopping")
                    end = self.step
                    break
                loss = self.train_step(batches)
                result.losses[self.step] = loss
                window_n += 1
                window_loss += loss
                now = time.perf_counter()
                rate = per_step * window_n / max(now - window_t, 1e-9)
                lr = float(self.optimizer.param_groups[0]["lr"])
                logger.step(self.step, loss, lr, rate)
                if self.step % t.log_every == 0 or self.step == end:
                    mean = dist_utils.all_reduce_mean(torch.tensor(window_loss / window_n), self.dist)
                    logger.log_train(
                        {
                            "step": self.step,
                            "loss": float(mean),
                            "lr": lr,
                            "samples_per_s": rate,
                            "elapsed_s": now - start,
                        }
                    )
                    window_t, window_n, window_loss = now, 0, 0.0
                every = cfg.validation.every
                if (every and self.step % every == 0) or self.step == t.max_steps:
                    metrics = self.validate()
                    if metrics:
                        result.validations[self.step] = metrics
                        logger.log_val(self.step, metrics)
                if t.time_budget_s is not None:  # fit the run (and its schedule) to the time budget
                    done = self.step - first_step
                    if done == 2:
                        plan_t0 = time.perf_counter()  # the first steps (allocator, autotuning) excluded
                    elif plan_t0 is not None and done in (2 + t.plan_steps, 2 + 10 * t.plan_steps):
                        end = self._fit_to_budget(start, plan_t0, done - 2, stop_at)  # early, refined
                ck, ck_s = t.checkpoint_every, t.checkpoint_every_s
                timed = ck_s is not None and time.perf_counter() - last_save >= ck_s
                if (ck and self.step % ck == 0) or self.step == end or timed:
                    last_save = time.perf_counter()
                    dist_utils.sync_buffers(self.model, self.dist)  # all ranks = the saved state
                    path = self.save(final=self.step == t.max_steps)
                    if path is not None:
                        result.checkpoints.append(path)
                    dist_utils.barrier(self.dist)
        finally:
            logger.close()
        if t.time_budget_s is not None and self.step > first_step and self.step < t.max_steps:
            path = self.save(final=True)  # stopped by the budget: the weights reached so far
            if path is not None:
                result.checkpoints.append(path)
        result.step = self.step
        result.seconds = time.perf_counter() - start
        if self.dist.is_main:
            summary = {"step": self.step, "seconds": result.seconds, "last_validation": self.last_val}
            text = json.dumps(_strict_json(summary), indent=2, allow_nan=False)  # NaN is not JSON: null
            (self.out_dir / "summary.json").write_text(text + "\n")
        return result


def run_training(
    cfg: TrainConfig,
    out_dir: str | os.PathLike[str] | None = None,
    *,
    resume: str | os.PathLike[str] | None = None,
    max_steps: int | None = None,
    stop_at: int | None = None,
    **trainer_kwargs: Any,
) -> TrainResult:
    """Build a :class:`Trainer` (joining the torchrun process group if there is one), train, clean up.

    Args:
        max_steps: override ``train.max_steps`` (the schedule's length).
        stop_at: end this invocation after that step (the schedule still spans ``max_steps``).
    """
    if max_steps is not None:
        if max_steps < 1:
            raise TrainConfigError(f"--max-steps: expected a positive integer, got {max_steps}")
        cfg.train.max_steps = int(max_steps)
        if cfg.schedule.warmup_steps >= max_steps:  # a short trial run of a long config
            print(f"note: --max-steps {max_steps}: warm-up shortened from {cfg.schedule.warmup_steps} to "
                  f"{max_steps - 1} steps", flush=True)
            cfg.schedule.warmup_steps = max_steps - 1
        from cfpnet.train.config import validate

        validate(cfg)
    trainer = Trainer(cfg, out_dir, resume=resume, **trainer_kwargs)
    try:
        return trainer.train(stop_at=stop_at)
    finally:
        dist_utils.cleanup(trainer.dist)


def _strict_json(value: Any) -> Any:
    """``value`` with every non-finite float as None (a diverged run's validation holds NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict_json(v) for v in value]
    return value

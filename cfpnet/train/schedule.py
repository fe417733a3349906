"""Optimizers and learning-rate schedules built from the training config.

Every schedule is a pure function of the optimizer step (``lr_at(step)``), wrapped in a
``LambdaLR`` whose state (``last_epoch``) is all a resume needs; ``onecycle`` is torch's
``OneCycleLR``. Steps count optimizer updates (after gradient accumulation).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import torch

from cfpnet.train.config import OptimizerConfig, ScheduleConfig


def build_optimizer(params: Iterable[torch.nn.Parameter], cfg: OptimizerConfig) -> torch.optim.Optimizer:
    """Adam or AdamW with the config's peak lr, betas, eps and weight decay.

    For Adam, ``weight_decay`` is the classic L2 term added to the gradient; for AdamW it is decoupled.
    """
    cls = torch.optim.AdamW if cfg.name == "adamw" else torch.optim.Adam
    return cls(params, lr=cfg.lr, betas=tuple(cfg.betas), eps=cfg.eps, weight_decay=cfg.weight_decay)


@dataclass
class LRFactor:
    """Multiplier of the peak lr at an optimizer step (picklable, so ``LambdaLR.state_dict`` keeps it).

    ``name`` is ``constant``, ``step`` or ``cosine``; ``min_factor`` is ``min_lr / lr``.
    """

    name: str
    max_steps: int
    warmup_steps: int = 0
    min_factor: float = 0.0
    decay_start: int | None = None
    step_size: int = 1000
    gamma: float = 0.5

    def __call__(self, step: int) -> float:
        if self.warmup_steps and step < self.warmup_steps:
            return (step + 1) / (self.warmup_steps + 1)
        if self.name == "constant":
            return 1.0
        if self.name == "step":
            return self.gamma ** ((step - self.warmup_steps) // self.step_size)
        start = max(self.warmup_steps, self.decay_start or 0)
        if step < start:
            return 1.0
        span = max(1, self.max_steps - start)
        t = min(1.0, (step - start) / span)
        return self.min_factor + (1.0 - self.min_factor) * 0.5 * (1.0 + math.cos(math.pi * t))


def build_scheduler(
    optimizer: torch.optim.Optimizer, cfg: ScheduleConfig, peak_lr: float, max_steps: int
) -> torch.optim.lr_scheduler.LRScheduler:
    """The config's schedule over ``max_steps`` optimizer steps (call ``.step()`` after each update)."""
    if cfg.name == "onecycle":
        return torch.optim.lr_scheduler.OneCycleLR(
            optimizer,
            max_lr=peak_lr,
            total_steps=max_steps,
            pct_start=cfg.pct_start,
            div_factor=cfg.div_factor,
            final_div_factor=cfg.final_div_factor,
            cycle_momentum=False,
        )
    factor = LRFactor(
        cfg.name, max_steps, cfg.warmup_steps, cfg.min_lr / peak_lr, cfg.decay_start, cfg.step_size, cfg.gamma
    )
    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)

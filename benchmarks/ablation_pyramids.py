"""Pyramid ablation (the paper's Table 2): train ``cfsp``, ``spp`` and ``aspp`` under one budget.

    .venv/bin/python benchmarks/ablation_pyramids.py --quick     # ~2-4 min on 2 shared CPU cores
    .venv/bin/python benchmarks/ablation_pyramids.py             # 600 steps each (an hour or more)
    .venv/bin/python benchmarks/ablation_pyramids.py --steps 2000 --width 0.5 --crop 256 320 \
        --max-disparity 96

Each variant is trained from the same seed on the same synthetic stream (the same crops in the same
order: the stream is a function of the seed and the step), with the same optimizer, schedule and
number of steps, then evaluated on one fixed held-out set of synthetic pairs (seeds apart from
training). Printed, in one table from this one run: bad-1, bad-3, bad-5 (% of pixels with ground
truth below the max disparity, invalid predictions counted as bad; this network predicts everywhere),
EPE, parameters (at this width, and at the paper's full size), training time (wall clock, so a busy machine
inflates it) and forward time of one validation pair (interleaved across the variants).

The paper's Table 2 (SPP 4.22M, ASPP 4.36M parameters) cannot be reproduced from the authors' released
files; here ``spp`` / ``aspp`` drop the dilated / pooling branch of every level
(and the then needless level fusion), keeping everything else, as cfpnet.config documents.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from cfpnet.builder import build  # noqa: E402
from cfpnet.metrics import bad_pixel_rate, compute_metrics  # noqa: E402
from cfpnet.model import count_parameters  # noqa: E402
from cfpnet.train.config import config_from_dict  # noqa: E402
from cfpnet.train.loop import Trainer, Validator, normalise  # noqa: E402

PYRAMIDS = ("cfsp", "spp", "aspp")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--quick", action="store_true", help="tiny budget: 40 steps, width 0.125, 64x96 crops, D32"
    )
    p.add_argument(
        "--steps", type=int, default=None, help="optimizer steps per variant (default 600, quick 40)"
    )
    p.add_argument("--width", type=float, default=None, help="channel multiplier (default 0.25, quick 0.125)")
    p.add_argument(
        "--crop",
        type=int,
        nargs=2,
        default=None,
        metavar=("H", "W"),
        help="training crop (default 128 160, quick 64 96)",
    )
    p.add_argument(
        "--max-disparity", type=int, default=None, help="network max disparity (default 48, quick 32)"
    )
    p.add_argument("--batch-size", type=int, default=2)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument(
        "--val-pairs", type=int, default=None, help="held-out synthetic pairs (default 8, quick 4)"
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--threads", type=int, default=1, help="torch threads (1 is steadier on a shared CPU)")
    p.add_argument(
        "--out", type=Path, default=Path("runs/ablation_pyramids"), help="run directories + results.json"
    )
    p.add_argument("--pyramids", nargs="+", default=list(PYRAMIDS), choices=PYRAMIDS)
    a = p.parse_args(argv)
    q = a.quick
    a.steps = a.steps or (40 if q else 600)
    a.width = a.width or (0.125 if q else 0.25)
    a.crop = a.crop or ([64, 96] if q else [128, 160])
    a.max_disparity = a.max_disparity or (32 if q else 48)
    a.val_pairs = a.val_pairs or (4 if q else 8)
    return a


def model_section(a: argparse.Namespace, pyramid: str) -> dict:
    """The network: CFP-Net structure at ``width``, pyramid scaled to a small crop (as the CPU config)."""
    return {
        "pyramid": pyramid,
        "width": a.width,
        "max_disparity": a.max_disparity,
        "blocks": [1, 2, 1] if a.quick else [2, 4, 2],
        "dilations": [[16, 1], [8, 1], [4, 2], [2, 1]],
        "pool_sizes": [32, 16, 8, 4],
    }


def train_config(a: argparse.Namespace, pyramid: str) -> dict:
    return {
        "seed": a.seed,
        "out_dir": str(a.out / pyramid),
        "model": model_section(a, pyramid),
        "data": {
            "crop": list(a.crop),
            "batch_size": a.batch_size,
            "num_workers": 0,
            "sources": [{"type": "synthetic", "weight": 1.0}],
            "augment": {},
        },
        "validation": {"every": 0, "at_start": False, "synthetic": None},
        "optimizer": {"name": "adamw", "lr": a.lr, "weight_decay": 1e-4},
        "schedule": {"name": "cosine", "warmup_steps": max(1, a.steps // 20), "min_lr": a.lr / 10},
        "train": {
            "max_steps": a.steps,
            "amp": "auto",
            "checkpoint_every": 0,
            "log_every": max(1, a.steps // 10),
            "threads": a.threads,
            "tensorboard": False,
            "progress": sys.stderr.isatty(),
        },
    }


@torch.no_grad()
def evaluate(model: torch.nn.Module, val: Validator) -> dict[str, float]:
    """Means over the pairs of bad-1/3/5 (%) and EPE (px)."""
    model.eval()
    rows = []
    for _name, p in val.pairs:
        left, right = normalise(p["left"][None]), normalise(p["right"][None])
        pred = model(left, right)
        gt = p["disparity"][None]
        mask = p["valid"][None] & (gt >= 0) & (gt < val.max_disparity)
        m = compute_metrics(pred, gt, mask)
        rows.append(
            {
                "bad-1": 100 * m["bad-1"],
                "bad-3": 100 * m["bad-3"],
                "bad-5": 100 * bad_pixel_rate(pred, gt, 5.0, mask),
                "epe": m["epe"],
            }
        )
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


@torch.no_grad()
def forward_times(models: dict[str, torch.nn.Module], val: Validator, rounds: int = 3) -> dict[str, float]:
    """Forward time (ms) of one validation pair per model: the minimum over ``rounds`` round-robin passes
    (one warm-up pass first), so that a busy machine slows every variant alike."""
    _name, p = val.pairs[0]
    left, right = normalise(p["left"][None]), normalise(p["right"][None])
    best = {k: float("inf") for k in models}
    for r in range(rounds + 1):
        for k, m in models.items():
            m.eval()
            t0 = time.perf_counter()
            m(left, right)
            if r:
                best[k] = min(best[k], 1000 * (time.perf_counter() - t0))
    return best


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    torch.set_num_threads(a.threads)
    val_cfg = config_from_dict(
        {
            **train_config(a, "cfsp"),
            "validation": {"synthetic": {"count": a.val_pairs, "size": list(a.crop), "seed": 1_000_003}},
        }
    )
    val = Validator.from_config(val_cfg, a.max_disparity)
    print(
        f"budget: {a.steps} steps x batch {a.batch_size} of {a.crop[0]}x{a.crop[1]} synthetic crops, "
        f"width {a.width}, D {a.max_disparity}, AdamW lr {a.lr} cosine, seed {a.seed}; "
        f"validation: {len(val.pairs)} held-out synthetic pairs; torch threads {a.threads}",
        flush=True,
    )
    results: dict[str, dict] = {}
    models: dict[str, torch.nn.Module] = {}
    for pyramid in a.pyramids:
        cfg = config_from_dict(train_config(a, pyramid))
        trainer = Trainer(cfg)
        t0 = time.perf_counter()
        res = trainer.train()
        train_s = time.perf_counter() - t0
        metrics = evaluate(trainer.raw_model, val)
        full = count_parameters(build({"pyramid": pyramid}))
        results[pyramid] = {
            **metrics,
            "train_s": train_s,
            "parameters": count_parameters(trainer.raw_model),
            "parameters_paper_size": full,
            "final_loss": res.losses[max(res.losses)],
        }
        models[pyramid] = trainer.raw_model
        print(f"  {pyramid}: trained in {train_s:.0f} s, {metrics}", flush=True)
    for name, ms in forward_times(models, val).items():  # interleaved, so that load affects all alike
        results[name]["forward_ms"] = ms
    header = (
        f"{'pyramid':8s} {'bad-1 %':>8s} {'bad-3 %':>8s} {'bad-5 %':>8s} {'EPE px':>7s} {'params':>9s} "
        f"{'params@paper':>12s} {'train s':>8s} {'fwd ms':>7s}"
    )
    print("\n" + header)
    print("-" * len(header))
    for name, r in results.items():
        print(
            f"{name:8s} {r['bad-1']:8.2f} {r['bad-3']:8.2f} {r['bad-5']:8.2f} {r['epe']:7.3f} "
            f"{r['parameters']:9,d} {r['parameters_paper_size']:12,d} "
            f"{r['train_s']:8.1f} {r['forward_ms']:7.1f}"
        )
    print(
        "\n(fwd ms: fastest of 3 interleaved forwards of one validation pair, fp32, batch 1; params@paper: the same "
        "pyramid in the full-width paper network. One seed: differences of a few points are within "
        "run-to-run noise.)"
    )
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "results.json").write_text(
        json.dumps(
            {
                "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()},
                "results": results,
            },
            indent=2,
        )
        + "\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

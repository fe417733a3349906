"""Training throughput: the baseline training step against the fast one, in the same run.

Run (the recipe of the shipped weights: slim network, 256x320 crops, batch 2, bf16, 96 disparities)::

    .venv/bin/python benchmarks/bench_train_step.py configs/train/default_weights.yaml --rounds 4 --block 5
    .venv/bin/python benchmarks/bench_train_step.py configs/train/default_weights.yaml --profile

Two trainers are built from the config with the same seed (same initial weights, same data stream):

- **baseline**: today's recipe as it ran: the plain modules (``train.fast: false``), eager,
  ``data.num_workers: 0`` (the scenes are generated between steps);
- **new**: ``train.fast: true`` (:mod:`cfpnet.model.fast_train`), ``train.compile: true``
  (``torch.compile``), ``data.num_workers: 1`` (the next batch is generated while this step computes).

They step in alternating blocks of ``--block`` optimizer steps, ``--rounds`` times (so the shared
machine's load hits both alike), each block timed as a whole, data included. Printed: the median
seconds per step of each, their ratio, steps per hour, and steps per hour of a one-hour run with the
new trainer's compile time (its first step) counted. The first losses of both trainers are printed
side by side: the same function of the same weights and data, they agree to bf16 rounding.
``--max-disparity 192``: the same at the paper's range; ``--only new`` times one trainer alone and
prints its peak memory (RSS of the process). ``--profile``: the top operators (``torch.profiler``,
self CPU time) of one step of each.
"""

from __future__ import annotations

import argparse
import copy
import resource
import statistics
import time
from typing import Any

import torch

from cfpnet.train.config import TrainConfig, load_config
from cfpnet.train.loop import Trainer, Validator


def make_trainer(cfg: TrainConfig, fast: bool, compiled: bool, workers: int) -> tuple[Trainer, Any]:
    """A trainer of ``cfg`` with the given fast path / compile / loader workers, and its batch iterator."""
    c = copy.deepcopy(cfg)
    c.train.fast, c.train.compile, c.data.num_workers = fast, compiled, workers
    c.train.progress = c.train.tensorboard = False
    trainer = Trainer(c, "/tmp/bench_train_step", validator=Validator([], 96))
    trainer.model.train()
    return trainer, trainer._batches()


def timed_steps(trainer: Trainer, batches: Any, n: int) -> tuple[float, list[float]]:
    """Wall seconds of ``n`` optimizer steps (data included) and their losses."""
    t0 = time.perf_counter()
    losses = [trainer.train_step(batches) for _ in range(n)]
    return time.perf_counter() - t0, losses


def profile_step(trainer: Trainer, batches: Any, rows: int) -> str:
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        trainer.train_step(batches)
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


#: network options for a CPU run (model sections; data and loop from the config): the shipped slim
#: network, the paper's blocks at half width, the paper's network (pools clamped to 256x320 crops).
SLIM = {"width": 0.5, "blocks": [2, 4, 2], "dilations": [[16, 1], [8, 1], [4, 2], [2, 1]],
        "pool_sizes": [32, 16, 8, 4], "upsampling": "trilinear"}
NETWORKS: dict[str, dict[str, Any]] = {
    "slim96": {**SLIM, "max_disparity": 96},
    "slim192": {**SLIM, "max_disparity": 192},
    "half192": {**SLIM, "blocks": [3, 8, 3], "upsampling": "deconv", "max_disparity": 192},
    "paper192": {"max_disparity": 192},
}


def compare_networks(cfg: TrainConfig, names: list[str], rounds: int, block: int, compiled: bool,
                     workers: int) -> None:
    """Seconds per new-path step of each network of ``names``, in alternating blocks (same data)."""
    runs = {}
    for name in names:
        c = copy.deepcopy(cfg)
        c.model = dict(NETWORKS[name])
        for src in c.data.sources:
            if src.type == "synthetic":
                src.options["max_disparity"] = float(c.model["max_disparity"])
        trainer, it = make_trainer(c, fast=True, compiled=compiled, workers=workers)
        first, _ = timed_steps(trainer, it, 1)
        params = sum(p.numel() for p in trainer.raw_model.parameters())
        print(f"{name}: {params:,} parameters, first step {first:.1f} s", flush=True)
        runs[name] = (trainer, it, [])
    for r in range(rounds):
        for trainer, it, times in runs.values():
            t, _ = timed_steps(trainer, it, block)
            times.append(t / block)
        print(f"round {r}: " + ", ".join(f"{n} {v[2][-1]:.2f} s/step" for n, v in runs.items()), flush=True)
    ref = statistics.median(runs[names[0]][2])
    for name, (_, _, times) in runs.items():
        m = statistics.median(times)
        print(f"{name}: median {m:.2f} s/step = {3600 / m:.0f} steps/h ({m / ref:.2f}x the time of {names[0]})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default="configs/train/default_weights.yaml")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--block", type=int, default=5, help="optimizer steps per timed block")
    ap.add_argument("--no-compile", action="store_true", help="the new trainer without torch.compile")
    ap.add_argument("--workers", type=int, default=1, help="loader workers of the new trainer")
    ap.add_argument("--profile", action="store_true", help="print the top ops of one step of each")
    ap.add_argument("--rows", type=int, default=20)
    ap.add_argument("--max-disparity", type=int, default=None,
                    help="override model.max_disparity (and the synthetic scenes' range)")
    ap.add_argument("--only", choices=("baseline", "new"), default=None,
                    help="time one trainer alone (for its peak memory, printed at the end)")
    ap.add_argument("--networks", nargs="+", choices=sorted(NETWORKS), default=None,
                    help="instead: time the new step of these networks, alternating blocks")
    args = ap.parse_args()

    cfg = load_config(args.config)
    if args.max_disparity:
        cfg.model["max_disparity"] = args.max_disparity
        for src in cfg.data.sources:
            if src.type == "synthetic":
                src.options["max_disparity"] = float(args.max_disparity)
    threads = cfg.train.threads
    if args.networks:
        compare_networks(cfg, args.networks, args.rounds, args.block, not args.no_compile, args.workers)
        return
    if args.only:
        fast = args.only == "new"
        trainer, it = make_trainer(cfg, fast=fast, compiled=fast and not args.no_compile,
                                   workers=args.workers if fast else 0)
        t_first, _ = timed_steps(trainer, it, 1)
        t, _ = timed_steps(trainer, it, args.block * args.rounds)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        print(f"{args.only} at max_disparity {cfg.model.get('max_disparity')}: first step {t_first:.1f} s, "
              f"then {t / (args.block * args.rounds):.2f} s/step; peak RSS of this process {peak:.2f} GiB")
        return
    base, base_it = make_trainer(cfg, fast=False, compiled=False, workers=0)
    new, new_it = make_trainer(cfg, fast=True, compiled=not args.no_compile, workers=args.workers)
    print(f"{args.config}: crop {cfg.data.crop}, batch {cfg.data.batch_size}, amp {cfg.train.amp}, "
          f"model {dict(cfg.model)}, torch threads {threads or torch.get_num_threads()}")

    t_first_base, l_base = timed_steps(base, base_it, 1)
    t_first_new, l_new = timed_steps(new, new_it, 1)  # includes torch.compile
    print(f"first step: baseline {t_first_base:.1f} s, new {t_first_new:.1f} s (compile included)")
    b_losses, n_losses = list(l_base), list(l_new)
    per_base, per_new = [], []
    for r in range(args.rounds):
        tb, lb = timed_steps(base, base_it, args.block)
        tn, ln = timed_steps(new, new_it, args.block)
        b_losses += lb
        n_losses += ln
        per_base.append(tb / args.block)
        per_new.append(tn / args.block)
        print(f"round {r}: baseline {per_base[-1]:.2f} s/step, new {per_new[-1]:.2f} s/step, "
              f"ratio {per_base[-1] / per_new[-1]:.2f}", flush=True)
    mb, mn = statistics.median(per_base), statistics.median(per_new)
    compile_s = max(0.0, t_first_new - mn)
    print("losses of the first steps (baseline | new):")
    for i, (a, b) in enumerate(zip(b_losses[:4], n_losses[:4], strict=True)):
        print(f"  step {i + 1}: {a:.4f} | {b:.4f}")
    print(f"median: baseline {mb:.2f} s/step = {3600 / mb:.0f} steps/h; new {mn:.2f} s/step = "
          f"{3600 / mn:.0f} steps/h; ratio {mb / mn:.2f}x")
    print(f"one-hour run with the compile time ({compile_s:.0f} s) counted: {(3600 - compile_s) / mn:.0f} "
          f"steps/h, ratio {(3600 - compile_s) / mn / (3600 / mb):.2f}x")
    if args.profile:
        print("\n== baseline step ==\n" + profile_step(base, base_it, args.rows))
        print("\n== new step ==\n" + profile_step(new, new_it, args.rows))


if __name__ == "__main__":
    main()

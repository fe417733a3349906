"""Ablation: the planar synthetic generator against the realistic one, at a fixed small budget.

Both arms train the recipe of ``configs/train/default_weights.yaml`` (slim network, 256x320 crops, batch 2,
96 disparities, bf16, AdamW) for the same number of steps with a short cosine decay, on synthetic data
only (``style: planar`` vs ``style: realistic``: the only difference), for two seeds each, and are then
scored by the trainer's validation on held-out real scenes (Middlebury 2001, 2003 and 2014 quarter
size: never trained on). Results go to ``runs/ablation/<arm>_s<seed>/`` (``val.csv``, ``summary.json``)
and a table to ``runs/ablation/table.md``.

    .venv/bin/python training/ablation_realistic.py --steps 400 --seeds 1           # one stream
    .venv/bin/python training/ablation_realistic.py --steps 400 --seeds 2           # a second, in parallel
    .venv/bin/python training/ablation_realistic.py --table                         # the table of what ran
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import yaml

BASE = Path(__file__).resolve().parents[1] / "configs" / "train" / "default_weights.yaml"
OUT = Path("runs/ablation")
ARMS = ("planar", "realistic")
HELD_OUT = [
    {"type": "dataset", "path": "../shared/data/middlebury2001", "family": "middlebury2001"},
    {"type": "dataset", "path": "../shared/data/middlebury2003", "family": "middlebury2003"},
    {"type": "dataset", "path": "../shared/data/middlebury2014_q", "family": "middlebury2014"},
]


def arm_config(style: str, seed: int, steps: int) -> dict[str, Any]:
    """The default recipe, synthetic data of ``style`` only, ``steps`` steps (cosine decay over the
    last 40 %), validation on the held-out scenes at the end only."""
    cfg = yaml.safe_load(BASE.read_text())
    cfg["seed"] = seed
    cfg["out_dir"] = str(OUT / f"{style}_s{seed}")
    synth = dict(cfg["data"]["sources"][0])
    synth["options"] = {**synth.get("options", {}), "style": style}
    cfg["data"]["sources"] = [synth]
    cfg["validation"] = {"every": 0, "at_start": False, "synthetic": None, "datasets": HELD_OUT}
    cfg["schedule"] = {"name": "cosine", "warmup_steps": min(50, steps // 8),
                       "decay_start": int(steps * 0.6), "min_lr": 1.0e-4}
    cfg["train"].update({"max_steps": steps, "checkpoint_every": 0, "keep_checkpoints": 1,
                         "progress": False, "tensorboard": False, "threads": 1,
                         "fast": True, "compile": True})
    return cfg


def run_arm(style: str, seed: int, steps: int) -> dict[str, float]:
    from cfpnet.train.config import config_from_dict
    from cfpnet.train.loop import run_training

    cfg = config_from_dict(arm_config(style, seed, steps), source=f"ablation {style} seed {seed}")
    result = run_training(cfg)
    metrics = result.validations.get(result.step, {})
    print(f"{style} seed {seed}: {json.dumps(metrics)} ({result.seconds:.0f} s)", flush=True)
    return metrics


def table() -> str:
    """Markdown table of every finished arm under ``runs/ablation``."""
    rows = ["| generator | seed | steps | EPE (px) | bad-1 % | bad-2 % | bad-3 % | seconds |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for style in ARMS:
        for d in sorted(OUT.glob(f"{style}_s*")):
            summary = d / "summary.json"
            if not summary.is_file():
                continue
            s = json.loads(summary.read_text())
            m = s.get("last_validation", {})
            rows.append(f"| {style} | {d.name.split('_s')[-1]} | {s['step']} | {m.get('epe', float('nan')):.2f} | "
                        f"{100 * m.get('bad-1', float('nan')):.1f} | {100 * m.get('bad-2', float('nan')):.1f} | "
                        f"{100 * m.get('bad-3', float('nan')):.1f} | {s['seconds']:.0f} |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    ap.add_argument("--table", action="store_true", help="only print the table of finished arms")
    args = ap.parse_args()
    if not args.table:
        for seed in args.seeds:
            for style in args.arms:
                run_arm(style, seed, args.steps)
    text = table()
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "table.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()

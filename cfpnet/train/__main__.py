"""``python -m cfpnet.train CONFIG.yaml [--resume CKPT] [--out DIR] [--max-steps N] [--stop-at STEP]
[--time-budget-s S] [--export-dir DIR]``.

Works the same under ``torchrun --nproc-per-node N -m cfpnet.train CONFIG.yaml`` (DDP).
"""

from __future__ import annotations

import argparse
import sys

from cfpnet.errors import CFPNetError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m cfpnet.train", description="Train CFP-Net from a YAML config."
    )
    parser.add_argument("config", help="training config (YAML, see cfpnet.train.config)")
    parser.add_argument(
        "--resume", default=None, help="checkpoint (.safetensors) or run directory to continue"
    )
    parser.add_argument("--out", default=None, help="run directory (default: the config's out_dir)")
    parser.add_argument("--max-steps", type=int, default=None, help="override train.max_steps")
    parser.add_argument(
        "--stop-at",
        type=int,
        default=None,
        help="stop after this step, keeping the schedule of max_steps (resume later)",
    )
    parser.add_argument("--time-budget-s", type=float, default=None,
                        help="override train.time_budget_s (wall-clock seconds; the schedule is fitted to it)")
    parser.add_argument("--export-dir", default=None,
                        help="override train.export_dir (float16 weights and logs with each checkpoint)")
    args = parser.parse_args(argv)
    from cfpnet.train.config import load_config
    from cfpnet.train.loop import run_training

    try:
        cfg = load_config(args.config)
        if args.time_budget_s is not None:
            cfg.train.time_budget_s = args.time_budget_s
        if args.export_dir is not None:
            cfg.train.export_dir = args.export_dir
        result = run_training(
            cfg, args.out, resume=args.resume, max_steps=args.max_steps, stop_at=args.stop_at
        )
    except (CFPNetError, FileNotFoundError) as exc:
        print(f"cfpnet.train: error: {exc}", file=sys.stderr)
        return 1
    if result.out_dir is not None:
        print(f"trained to step {result.step} in {result.seconds:.1f} s; run directory {result.out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

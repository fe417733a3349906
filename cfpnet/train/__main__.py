"""``python -m cfpnet.train CONFIG.yaml [--resume CKPT] [--out DIR] [--max-steps N] [--stop-at STEP]``.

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
    args = parser.parse_args(argv)
    from cfpnet.train.config import load_config
    from cfpnet.train.loop import run_training

    try:
        cfg = load_config(args.config)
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

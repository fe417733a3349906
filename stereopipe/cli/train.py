"""``stereopipe train CONFIG.yaml``: train CFP-Net (a thin shell over :mod:`cfpnet.train`)."""

from __future__ import annotations

from pathlib import Path

import click


@click.command()
@click.argument("config_path", metavar="CONFIG.yaml", type=click.Path(path_type=Path))
@click.option(
    "--resume",
    "resume",
    type=click.Path(path_type=Path),
    default=None,
    help="Checkpoint (.safetensors with its .train.pt) or run directory to continue bit-exactly.",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(path_type=Path),
    default=None,
    help="Run directory (default: the config's out_dir, or the resumed run's directory).",
)
@click.option("--max-steps", type=click.IntRange(min=1), default=None, help="Override train.max_steps.")
@click.option(
    "--stop-at",
    type=click.IntRange(min=1),
    default=None,
    help="Stop after this step, keeping the schedule of max_steps (continue later with --resume).",
)
def train(
    config_path: Path, resume: Path | None, out_dir: Path | None, max_steps: int | None, stop_at: int | None
) -> None:
    """Train CFP-Net as CONFIG.yaml describes (data mix, optimizer, schedule, checkpoints, logs).

    Multi-GPU / multi-machine: `torchrun --nproc-per-node N -m cfpnet.train CONFIG.yaml`.
    """
    from cfpnet.train.config import load_config
    from cfpnet.train.loop import run_training

    cfg = load_config(config_path)
    result = run_training(cfg, out_dir, resume=resume, max_steps=max_steps, stop_at=stop_at)
    click.echo(f"trained to step {result.step} in {result.seconds:.1f} s; run directory {result.out_dir}")

"""DistributedDataParallel on CPU: 2 processes, gloo backend, process group from env variables.

After a few steps both ranks must hold identical weights (and differ from the initial ones), each
rank must have trained on different samples, and only rank 0 may write checkpoints and logs.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from cfpnet.train.config import config_from_dict

STEPS = 3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ddp_worker(rank: int, world: int, port: int, tmp: str) -> None:
    from test_train_loop import PlaneSource, small_config

    from cfpnet.train import distributed as dist_utils
    from cfpnet.train.loop import Trainer

    os.environ.update(
        {
            "RANK": str(rank),
            "WORLD_SIZE": str(world),
            "LOCAL_RANK": str(rank),
            "MASTER_ADDR": "127.0.0.1",
            "MASTER_PORT": str(port),
        }
    )
    torch.set_num_threads(1)
    cfg = small_config(Path(tmp), max_steps=STEPS, checkpoint_every=2, amp="none")
    trainer = Trainer(config_from_dict(cfg), sources=[PlaneSource()])
    initial = {k: v.detach().clone() for k, v in trainer.raw_model.state_dict().items()}
    result = trainer.train()
    torch.save(
        {
            "losses": result.losses,
            "checkpoints": [str(p) for p in result.checkpoints],
            "initial": initial,
            "final": trainer.raw_model.state_dict(),
            "is_ddp": isinstance(trainer.model, torch.nn.parallel.DistributedDataParallel),
            "world": trainer.dist.world_size,
        },
        Path(tmp) / f"rank{rank}.pt",
    )
    dist_utils.cleanup(trainer.dist)


@pytest.mark.slow
def test_ddp_two_gloo_processes_agree(tmp_path: Path) -> None:
    for var in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        assert var not in os.environ, f"{var} is set in the test environment"
    mp.spawn(_ddp_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert r0["is_ddp"] and r1["is_ddp"] and r0["world"] == r1["world"] == 2
    assert sorted(r0["losses"]) == sorted(r1["losses"]) == [1, 2, 3]
    assert r0["losses"] != r1["losses"]  # each rank saw its own samples
    for k in r0["final"]:
        assert torch.equal(r0["final"][k], r1["final"][k]), k
    moved = [
        k
        for k in r0["final"]
        if r0["final"][k].is_floating_point() and not torch.equal(r0["final"][k], r0["initial"][k])
    ]
    assert len(moved) > len(r0["final"]) // 2
    # only rank 0 wrote checkpoints (steps 2 and 3) and logs
    assert r1["checkpoints"] == [] and [Path(p).name for p in r0["checkpoints"]] == [
        "step_0000002.safetensors",
        "step_0000003.safetensors",
    ]
    ck = tmp_path / "run" / "checkpoints"
    assert sorted(p.name for p in ck.iterdir()) == sorted(
        [f"step_000000{s}{ext}" for s in (2, 3) for ext in (".safetensors", ".json", ".train.pt")]
        + ["latest.txt"]
    )
    from cfpnet.checkpoint import load_checkpoint

    model, _, meta = load_checkpoint(ck / "step_0000003.safetensors")
    assert meta["world_size"] == 2 and meta["iterations"] == 3
    saved = model.state_dict()
    assert all(torch.equal(saved[k], r0["final"][k]) for k in saved)

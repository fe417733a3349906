"""torchrun / DistributedDataParallel helpers.

Under ``torchrun`` (or any launcher that sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``,
``MASTER_ADDR``, ``MASTER_PORT``) :func:`init_from_env` joins the process group: NCCL when CUDA is
used, gloo otherwise. Without those variables everything runs as a single process (rank 0 of 1).

Multi-machine: run ``torchrun --nnodes N --node-rank R --master-addr HOST --master-port P
--nproc-per-node G -m cfpnet.train CONFIG.yaml`` on every machine.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

import torch
import torch.distributed as dist

from cfpnet.checkpoint import unwrap_model
from cfpnet.errors import CFPNetError


@dataclass(frozen=True)
class DistInfo:
    """Where this process stands: global ``rank`` of ``world_size``, ``local_rank`` on its machine."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that logs, validates and writes checkpoints."""
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def env_info() -> DistInfo:
    """The ranks the launcher put in the environment (rank 0 of 1 when there are none)."""
    try:
        rank = int(os.environ.get("RANK", "0"))
        world = int(os.environ.get("WORLD_SIZE", "1"))
        local = int(os.environ.get("LOCAL_RANK", str(rank)))
    except ValueError as exc:
        raise CFPNetError(
            f"distributed environment: RANK/WORLD_SIZE/LOCAL_RANK must be integers ({exc})"
        ) from exc
    if world < 1 or not 0 <= rank < world:
        raise CFPNetError(
            f"distributed environment: expected 0 <= RANK < WORLD_SIZE, got RANK={rank} WORLD_SIZE={world}"
        )
    return DistInfo(rank, world, local)


def init_from_env(device: torch.device, backend: str | None = None) -> DistInfo:
    """Join the process group described by the environment (no-op for a single process).

    Args:
        device: the training device; ``cuda`` selects NCCL and ``cuda:LOCAL_RANK``, else gloo.
        backend: force a backend (``gloo`` / ``nccl``).
    """
    info = env_info()
    if not info.enabled:
        return info
    for var in ("MASTER_ADDR", "MASTER_PORT"):
        if var not in os.environ:
            raise CFPNetError(
                f"distributed environment: WORLD_SIZE={info.world_size} but {var} is not set "
                "(launch with torchrun)"
            )
    if not dist.is_initialized():
        chosen = backend or ("nccl" if device.type == "cuda" else "gloo")
        if chosen == "nccl":
            torch.cuda.set_device(info.local_rank)
        dist.init_process_group(
            backend=chosen, init_method="env://", rank=info.rank, world_size=info.world_size
        )
    return info


def device_for(info: DistInfo, device: torch.device) -> torch.device:
    """``cuda:LOCAL_RANK`` for CUDA under DDP, else ``device`` itself."""
    if device.type == "cuda" and info.enabled:
        return torch.device("cuda", info.local_rank)
    return device


def barrier(info: DistInfo) -> None:
    if info.enabled and dist.is_initialized():
        dist.barrier()


def all_reduce_mean(value: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Mean of a tensor over all ranks (returned unchanged for one process)."""
    if not (info.enabled and dist.is_initialized()):
        return value
    out = value.detach().clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / info.world_size


def cleanup(info: DistInfo) -> None:
    """Leave the process group if this module's :func:`init_from_env` joined one."""
    if info.enabled and dist.is_initialized():
        dist.destroy_process_group()


def wrap_model(
    model: torch.nn.Module, info: DistInfo, device: torch.device, sync_bn: bool = False
) -> torch.nn.Module:
    """``DistributedDataParallel(model)`` under DDP (after an optional SyncBatchNorm conversion on CUDA)."""
    if not info.enabled:
        return model
    if sync_bn and device.type == "cuda":
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    elif sync_bn:
        warnings.warn(
            f"train.sync_bn: SyncBatchNorm needs CUDA; keeping per-process BatchNorm on {device.type}",
            stacklevel=2,
        )
    ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)


def sync_buffers(model: torch.nn.Module, info: DistInfo) -> None:
    """Copy rank 0's buffers (BatchNorm running statistics) to every rank.

    DDP broadcasts them at the start of each forward, so after the last step each rank holds the
    statistics updated by its own last batch; this makes the ranks' states identical again.
    """
    if not (info.enabled and dist.is_initialized()):
        return
    for buf in unwrap_model(model).buffers():
        dist.broadcast(buf, src=0)


"""Where a training process sits in a torchrun job, and the few collective calls the trainer makes.

A single process is a job of one (``DistEnv()``); every helper here is then a no-op, so the trainer
has one code path for one process and for DistributedDataParallel (NCCL on GPUs, gloo on CPUs).
"""
from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass
from typing import Any, Optional

import torch

from ..devices import default_device, resolve_device

__all__ = ["DistEnv", "dist_env", "training_device", "init_process_group", "all_reduce_sum", "barrier"]


@dataclass(frozen=True)
class DistEnv:
    """Where this process sits in a torchrun job (or a single process)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    try:
        return int(value) if value not in (None, "") else default
    except ValueError:
        raise ValueError(f"environment variable {name}: expected an integer, got {value!r}") from None


def dist_env() -> DistEnv:
    """Rank and world size from torchrun's environment variables (single process when absent)."""
    world = _env_int("WORLD_SIZE", 1)
    return DistEnv(
        rank=_env_int("RANK", 0),
        world_size=world,
        local_rank=_env_int("LOCAL_RANK", 0),
        local_world_size=_env_int("LOCAL_WORLD_SIZE", world),
    )


def training_device(requested: Optional[str], env: DistEnv) -> torch.device:
    """``--device`` or the default (CUDA when available), checked; under DDP each rank takes its local GPU."""
    device = resolve_device(requested or default_device(), "--device")
    if device.type == "cuda":
        if env.distributed and device.index is None:
            device = torch.device("cuda", env.local_rank)
        torch.cuda.set_device(device)
    return device


def init_process_group(env: DistEnv, device: torch.device) -> None:
    import torch.distributed as dist

    if not env.distributed or dist.is_initialized():
        return
    backend = "nccl" if device.type == "cuda" else "gloo"
    kwargs: dict[str, Any] = {"backend": backend, "timeout": _dt.timedelta(minutes=30)}
    if device.type == "cuda":
        kwargs["device_id"] = device
    dist.init_process_group(**kwargs)


def all_reduce_sum(values: list[float], env: DistEnv, device: torch.device) -> list[float]:
    if not env.distributed:
        return values
    import torch.distributed as dist

    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return t.tolist()


def barrier(env: DistEnv) -> None:
    """Wait for every rank (nothing to wait for in a single process)."""
    if env.distributed:
        import torch.distributed as dist

        dist.barrier()

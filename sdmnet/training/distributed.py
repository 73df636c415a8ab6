"""Training under ``torchrun``: the process group, this process's device, and the DistributedDataParallel wrap.

With ``WORLD_SIZE`` above 1 every process joins one group (gloo on CPU, NCCL on CUDA), trains on its own batches
and lets DistributedDataParallel average the gradients; rank 0 alone validates and writes. A single process
needs none of it: :func:`setup_distributed` then returns a world of one and :func:`wrap_model` the model itself.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch

from sdmnet.nn.device import resolve_device
from sdmnet.nn.precision import exact_float32


@dataclass
class DistInfo:
    """Process group facts: world size, this process's rank and local rank."""

    world_size: int = 1
    rank: int = 0
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        """Whether this process writes the run's files (rank 0)."""
        return self.rank == 0


def setup_distributed(device: str) -> DistInfo:
    """Join the torchrun process group when WORLD_SIZE > 1 (gloo on CPU, NCCL on CUDA)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    return DistInfo(world, dist.get_rank(), int(os.environ.get("LOCAL_RANK", "0")))


def process_device(device: str, info: DistInfo) -> torch.device:
    """The device of this process: ``device`` (``cuda:LOCAL_RANK`` under torchrun with CUDA), IEEE float32 set."""
    dev = resolve_device(device)
    if dev.type == "cuda" and info.world_size > 1:
        dev = torch.device(f"cuda:{info.local_rank}")
        torch.cuda.set_device(dev)
    exact_float32(dev)
    return dev


def wrap_model(model: torch.nn.Module, device: torch.device, info: DistInfo) -> torch.nn.Module:
    """``model`` in DistributedDataParallel when the world has more than one process, else ``model`` itself."""
    if info.world_size <= 1:
        return model
    from torch.nn.parallel import DistributedDataParallel

    ids = [device.index] if device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=ids)

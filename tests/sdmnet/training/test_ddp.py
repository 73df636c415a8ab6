"""DistributedDataParallel on two CPU processes (gloo): the step equals the average of the per-rank gradients."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from sdm_synthetic import write_dataset
from tiny_model import tiny_config

from sdmnet.training.train import Trainer


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def ddp_worker(rank: int, world: int, port: int, data: str, out: str) -> None:
    import torch.distributed as dist

    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank), LOCAL_RANK=str(rank)
    )
    torch.set_num_threads(1)
    trainer = Trainer(tiny_config(iterations=1), data, out, progress=False)
    trainer.train()
    grads = {name: p.grad for name, p in trainer.model.named_parameters()}  # what DDP's all-reduce left
    torch.save({"weights": trainer.model.state_dict(), "grads": grads}, Path(out) / f"rank{rank}.pt")
    dist.barrier()
    dist.destroy_process_group()


@pytest.mark.slow
def test_two_gloo_processes_average_their_gradients(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "data", n=3, height=40, width=80)  # 32x64 crops: the batches differ
    out = tmp_path / "ddp"
    mp.spawn(ddp_worker, args=(2, free_port(), str(data), str(out)), nprocs=2, join=True)
    rank0, rank1 = (torch.load(out / f"rank{r}.pt") for r in (0, 1))
    assert (out / "ckpt.pt").exists() and not (out / "ckpt.pt.tmp").exists()

    # Reference without DDP: the same initial weights and the gradient of each rank's batch, averaged by hand.
    ref = Trainer(tiny_config(iterations=1), data, tmp_path / "ref", progress=False)
    ref.net.train()
    grads = []
    for rank in (0, 1):
        ref.optimizer.zero_grad()
        ref.process_batch(ref.get_batch(0, rank=rank))["total"].backward()
        grads.append([p.grad.clone() for p in ref.model.parameters()])
    names = [name for name, _ in ref.model.named_parameters()]
    flat = lambda tensors: torch.cat([t.flatten() for t in tensors])  # noqa: E731
    average = flat((g0 + g1) / 2 for g0, g1 in zip(*grads, strict=True))
    ddp = flat(rank0["grads"][name] for name in names)
    # equal up to float reordering (1 vs 2 threads), and far from either rank's own gradient
    assert torch.linalg.norm(ddp - average) < 1e-4 * torch.linalg.norm(average)
    assert torch.linalg.norm(ddp - flat(grads[0])) > 0.05 * torch.linalg.norm(average)
    assert torch.equal(ddp, flat(rank1["grads"][name] for name in names))
    for name in names:
        assert torch.equal(rank0["weights"][name], rank1["weights"][name])  # every process holds one model

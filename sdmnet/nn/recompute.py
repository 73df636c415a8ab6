"""Activation checkpointing: keep only the tensors between stages and recompute each stage in the backward pass.

:func:`checkpointed` (used by the feature extractor and the 3D aggregation when ``recompute=True``) keeps a
stage's inputs during the forward pass and recomputes its activations in the backward pass: the same loss and
gradients for about one more forward pass, and far less memory. Batch normalisation runs again when a stage is
recomputed; its running statistics are restored afterwards, so they too match a run without checkpointing.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint


@contextlib.contextmanager
def kept_batch_norm_stats(module: nn.Module) -> Iterator[None]:
    """Restore the running statistics of every batch norm in ``module`` when the block exits (even early)."""
    norms = [m for m in module.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.track_running_stats]
    saved = [[b.clone() for b in (m.running_mean, m.running_var, m.num_batches_tracked)] for m in norms]
    try:
        yield
    finally:
        with torch.no_grad():
            for m, values in zip(norms, saved, strict=True):
                for buffer, value in zip((m.running_mean, m.running_var, m.num_batches_tracked), values, strict=True):
                    buffer.copy_(value)


def checkpointed(fn: Callable[..., torch.Tensor], module: nn.Module | None, *args: torch.Tensor) -> torch.Tensor:
    """``fn(*args)`` under non-reentrant activation checkpointing; plain ``fn(*args)`` when grad is off.

    Args:
        fn: the stage; it must not depend on anything but ``args`` and the weights of ``module``.
        module: the modules ``fn`` runs, whose batch-norm running statistics the recomputation must not update
            (None: ``fn`` runs no batch norm).
        args: the stage's input tensors (kept alive until the backward pass; everything inside is recomputed).

    Returns:
        What ``fn`` returns (a tensor or a tuple of tensors).
    """
    if not torch.is_grad_enabled():
        return fn(*args)
    calls = 0

    def run(*inner: torch.Tensor):
        nonlocal calls
        calls += 1
        if calls == 1 or module is None:
            return fn(*inner)
        with kept_batch_norm_stats(module):  # the backward pass's recomputation: same output, no second update
            return fn(*inner)

    return checkpoint(run, *args, use_reentrant=False)

"""An exponential moving average of the weights, the network that validation and inference use when switched on.

Averaging the iterates of a stochastic optimiser (Polyak and Juditsky, SIAM J. Control Optim. 1992) smooths out
the last steps' noise; its exponential form is what mean-teacher training (Tarvainen and Valpola, NeurIPS 2017)
and most detection and stereo code bases keep beside the trained weights. At batch 1 every step of SDMNet sees one
crop of one pair, so the weights at the last iteration carry that crop's pull; the average carries the last
``1 / (1 - decay)`` steps' mean.

The decay ramps up as ``min(decay, (1 + n) / (10 + n))`` after ``n`` updates (the warm-up of TensorFlow's
``ExponentialMovingAverage`` with ``num_updates``), so the first updates are not dominated by the random start.
Buffers (batch-norm running statistics) are copied, not averaged. With ``batch_norm = "batch"`` they are not used.
"""

from __future__ import annotations

import copy
from typing import Any

import torch


def ema_decay_at(updates: int, decay: float) -> float:
    """The decay of the update after ``updates`` earlier ones: ``min(decay, (1 + updates) / (10 + updates))``."""
    return min(decay, (1.0 + updates) / (10.0 + updates))


class WeightAverage:
    """``e <- d e + (1 - d) w`` over the model's parameters after every optimiser step, ``d`` = :func:`ema_decay_at`.

    Args:
        model: the trained network (not its DDP wrapper); the average starts as a copy of its weights.
        decay: the decay the warm-up ramps up to, in (0, 1).
    """

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"weight-average decay {decay}: allowed (0, 1)")
        self.decay = float(decay)
        self.updates = 0
        self.model = copy.deepcopy(model)
        self.model.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """Move the average towards ``model``'s current weights by one step."""
        d = ema_decay_at(self.updates, self.decay)
        for mine, theirs in zip(self.model.parameters(), model.parameters(), strict=True):
            mine.lerp_(theirs.detach(), 1.0 - d)
        for mine, theirs in zip(self.model.buffers(), model.buffers(), strict=True):
            mine.copy_(theirs)
        self.updates += 1

    def state_dict(self) -> dict[str, Any]:
        """The number of updates and the averaged weights (a model state dict), for the checkpoint's ``ema``."""
        return {"updates": self.updates, "decay": self.decay, "weights": self.model.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` gave."""
        self.updates = int(state["updates"])
        self.model.load_state_dict(state["weights"])


__all__ = ["WeightAverage", "ema_decay_at"]

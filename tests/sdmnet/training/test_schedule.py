"""The optimiser of section 5.1: Adam with the config's betas and a one-step learning-rate drop at lr_drop_at."""

from __future__ import annotations

import types

import pytest
import torch

from sdmnet.config import RunConfig, TrainConfig
from sdmnet.training.train import Trainer


def built(**train) -> types.SimpleNamespace:
    """An object with just what Trainer.build_optimizer reads (config, model), after the method ran on it."""
    torch.manual_seed(0)
    trainer = types.SimpleNamespace(config=RunConfig(train=TrainConfig(**train)), model=torch.nn.Linear(1, 1))
    Trainer.build_optimizer(trainer)
    return trainer


def lrs_of(trainer: types.SimpleNamespace, iterations: int) -> list[float]:
    """The learning rate of each iteration, stepped as Trainer.step does (optimizer, then scheduler)."""
    out = []
    for _ in range(iterations):
        out.append(trainer.optimizer.param_groups[0]["lr"])
        trainer.optimizer.step()
        trainer.scheduler.step()
    return out


def test_lr_drops_from_1e3_to_1e4_at_lr_drop_at() -> None:
    """Iterations 0..2 run at 1e-3, iterations 3..5 at 1e-4 (lr_drop_at = 3)."""
    lrs = lrs_of(built(iterations=6, lr_drop_at=3), 6)
    assert lrs == pytest.approx([1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4], rel=1e-12)


def test_lr_drop_follows_the_config() -> None:
    """Other rates and drop point: 2e-3 for iterations 0, 1 and 5e-4 from iteration 2 on; the config's betas."""
    trainer = built(iterations=5, lr=2e-3, lr_after_drop=5e-4, lr_drop_at=2, beta1=0.8, beta2=0.99)
    assert trainer.optimizer.param_groups[0]["betas"] == (0.8, 0.99)
    assert lrs_of(trainer, 5) == pytest.approx([2e-3, 2e-3, 5e-4, 5e-4, 5e-4], rel=1e-12)


def test_lr_drop_at_zero_starts_at_the_lower_rate() -> None:
    """lr_drop_at = 0: every iteration runs at lr_after_drop."""
    assert lrs_of(built(iterations=3, lr_drop_at=0), 3) == pytest.approx([1e-4] * 3, rel=1e-12)


def test_adam_moves_a_weight_by_the_current_lr_under_a_constant_gradient() -> None:
    """With a constant gradient Adam's bias-corrected step is lr * g / (|g| + eps): 1e-3 thrice, then 1e-4."""
    trainer = built(iterations=6, lr_drop_at=3)
    weight = trainer.model.weight
    steps = []
    for _ in range(6):
        before = weight.item()
        trainer.optimizer.zero_grad()
        (2.5 * weight.sum()).backward()  # dL/dw = 2.5 every iteration
        trainer.optimizer.step()
        trainer.scheduler.step()
        steps.append(before - weight.item())
    assert steps == pytest.approx([1e-3] * 3 + [1e-4] * 3, rel=1e-5)


def test_schedule_resumes_across_the_drop() -> None:
    """A fresh optimizer loaded with the state after 2 iterations continues 1e-3, then 1e-4 from iteration 3."""
    first = built(iterations=6, lr_drop_at=3)
    lrs_of(first, 2)
    second = built(iterations=6, lr_drop_at=3)
    second.optimizer.load_state_dict(first.optimizer.state_dict())
    second.scheduler.load_state_dict(first.scheduler.state_dict())
    assert lrs_of(second, 4) == pytest.approx([1e-3, 1e-4, 1e-4, 1e-4], rel=1e-12)

"""The weight average: its warm-up by hand, its update against the trained weights step by step, a bit-for-bit
resume, and inference on the averaged weights."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from sdm_synthetic import shifted_pair, write_dataset
from tiny_model import tiny_config

from phantom.common.config import ConfigError
from sdmnet.config import TrainConfig
from sdmnet.evaluation.inference import load_predictor
from sdmnet.nn.checkpoint import read_checkpoint, write_checkpoint
from sdmnet.training.averaging import ema_decay_at
from sdmnet.training.train import Trainer


def test_decay_warm_up_by_hand() -> None:
    assert ema_decay_at(0, 0.99) == pytest.approx(1 / 10)
    assert ema_decay_at(2, 0.99) == pytest.approx(3 / 12)
    assert ema_decay_at(90, 0.99) == pytest.approx(91 / 100)
    assert ema_decay_at(10_000, 0.99) == 0.99
    assert ema_decay_at(5, 0.5) == pytest.approx(6 / 15)  # still ramping: 0.4 < 0.5
    assert ema_decay_at(8, 0.5) == 0.5  # 9 / 18 reaches the cap


def test_out_of_range_decay_is_one_line() -> None:
    with pytest.raises(ConfigError) as bad:
        TrainConfig(ema_decay=1.0)
    assert "ema_decay" in str(bad.value) and "\n" not in str(bad.value)


def test_average_follows_the_trained_weights_step_by_step(tmp_path: Path) -> None:
    """e_0 = w_0, e_k = d_(k-1) e_(k-1) + (1 - d_(k-1)) w_k, d_n = min(0.5, (1 + n) / (10 + n)), in float64."""
    data = write_dataset(tmp_path / "data", n=2, height=32, width=64)
    trainer = Trainer(tiny_config(iterations=3, ema_decay=0.5), data, tmp_path / "run", progress=False)
    weights = lambda: {k: v.detach().double().clone() for k, v in trainer.model.named_parameters()}  # noqa: E731
    expected = weights()
    for n in range(3):
        trainer.step()
        d = min(0.5, (1 + n) / (10 + n))
        expected = {k: d * expected[k] + (1 - d) * w for k, w in weights().items()}
    averaged = dict(trainer.average.model.named_parameters())
    moved = 0.0
    for key, value in expected.items():
        assert torch.allclose(averaged[key].double(), value, atol=1e-6, rtol=1e-5), key
        moved = max(moved, float((value - dict(trainer.model.named_parameters())[key].detach().double()).abs().max()))
    assert moved > 1e-4  # the average is not the last weights


@pytest.mark.slow
def test_resume_restores_the_average_bit_for_bit(tmp_path: Path, monkeypatch) -> None:
    data = write_dataset(tmp_path / "data", n=2, height=32, width=64)
    config = tiny_config(iterations=4, checkpoint_every=2, ema_decay=0.9)
    clean = Trainer(config, data, tmp_path / "clean", progress=False)
    clean.train()
    first = Trainer(config, data, tmp_path / "cut", progress=False)
    first.train(stop_at=2)
    resumed = Trainer(config, data, tmp_path / "cut", resume=True, progress=False)
    assert resumed.average.updates == 2
    resumed.train()
    for key, value in clean.average.model.state_dict().items():
        assert torch.equal(value, resumed.average.model.state_dict()[key]), key
    assert read_checkpoint(tmp_path / "cut" / "ckpt.pt")["ema"]["updates"] == 4


def test_inference_runs_the_average(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "data", n=2, height=32, width=64)
    Trainer(tiny_config(iterations=3, ema_decay=0.5, lr=1e-2), data, tmp_path / "run", progress=False).train()
    ckpt = read_checkpoint(tmp_path / "run" / "ckpt.pt")
    # The same checkpoint with the averaged weights as its only weights, and with the trained ones only.
    as_average = {k: v for k, v in ckpt.items() if k != "ema"} | {"model": ckpt["ema"]["weights"]}
    as_trained = {k: v for k, v in ckpt.items() if k != "ema"}
    write_checkpoint(as_average, tmp_path / "average.pt")
    write_checkpoint(as_trained, tmp_path / "trained.pt")
    left, right, _ = shifted_pair(32, 64, d0=6.0, slope=0.0, seed=1)
    run = load_predictor(tmp_path / "run" / "ckpt.pt", precision="float32")
    assert run.config["weights"] == "average"
    predicted = run(left, right)
    np.testing.assert_array_equal(predicted, load_predictor(tmp_path / "average.pt", precision="float32")(left, right))
    trained = load_predictor(tmp_path / "trained.pt", precision="float32")
    assert trained.config["weights"] == "trained"
    assert np.abs(trained(left, right) - predicted).max() > 1e-4

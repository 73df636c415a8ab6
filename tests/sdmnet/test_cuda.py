"""On a CUDA GPU, SDMNet computes what it computes on the CPU, to float32 rounding (skipped without CUDA).

The CPU path runs oneDNN's fused convolutions and its channels-last layout; the GPU path runs cuDNN with TF32 off
(:func:`sdmnet.nn.precision.exact_float32`). The same checkpoint, pair and crops must give the same first training
loss and the same disparities on both. The bench's CUDA path runs at a tiny shape.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from sdm_synthetic import shifted_pair, write_dataset
from tiny_model import tiny_config

from sdmnet.cli import main
from sdmnet.evaluation.inference import load_predictor
from sdmnet.training.train import Trainer

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


def first_losses(run: Path) -> dict[str, float]:
    """The loss terms logged for iteration 0: the initial weights on the first crop, before any update."""
    first = json.loads((run / "log.jsonl").read_text().splitlines()[0])
    assert first["iteration"] == 0
    return {key: first[key] for key in ("appearance", "smoothness", "consistency", "total")}


def test_a_training_step_and_inference_agree_between_the_cpu_and_the_gpu(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "data", n=2, height=32, width=64)
    config = tiny_config(iterations=1, curve_every=1)  # float32, no perceptual term
    losses = {}
    for device in ("cpu", "cuda"):
        Trainer(config, data, tmp_path / device, device=device, progress=False).train()
        losses[device] = first_losses(tmp_path / device)
    for key, value in losses["cpu"].items():
        assert losses["cuda"][key] == pytest.approx(value, rel=1e-4, abs=1e-7), key
    assert not torch.backends.cudnn.allow_tf32  # the GPU run turned TF32 off

    left, right, _ = shifted_pair(32, 64, 7.0, 0.05, seed=5)
    ckpt = tmp_path / "cpu" / "ckpt.pt"
    on_cpu = load_predictor(ckpt, device="cpu")(left, right)
    on_gpu = load_predictor(ckpt, device="cuda")(left, right)
    assert on_gpu.shape == on_cpu.shape and np.isfinite(on_gpu).all()
    assert np.abs(on_gpu - on_cpu).max() < 1e-3  # px; the window is [0, 16) px


def test_the_bench_times_and_measures_both_networks_on_the_gpu(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "bench.json"
    args = ["bench", "--presets", "cpu", "--shape", "32x64", "--steps", "2", "--perceptual", "random"]
    assert main([*args, "--precision", "float32", "--device", "cuda", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "TF32 off" in printed and "synchronised" in printed  # the facts a GPU timing rests on
    assert torch.cuda.get_device_name(0) in printed
    rows = json.loads(out.read_text())["rows"]
    assert [row["mode"] for row in rows] == ["train", "infer"]
    for row in rows:
        assert row["device"] == "cuda" and row["memory_heap"] == "cuda allocated"
        assert row["device_name"] == torch.cuda.get_device_name(0)
        for net in ("sdmnet", "psmnet"):
            assert row[net]["peak_mb"] >= row[net]["step_mb"] > 0 and min(row[net]["seconds_all"]) > 0

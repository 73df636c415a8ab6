"""``sdmnet eval/predict --checkpoint`` with a tiny SDMNet checkpoint, and a checkpoint of another config."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from stereo_fixtures import write_ours_dataset

from render.formats import load_sample, read_pfm
from sdmnet.cli import main

TINY_MODEL = {
    "max_disp": 16,
    "min_disp": 0,
    "feature_channels": 8,
    "feature_blocks": (1, 1, 1, 1),
    "aggregation": "basic",
    "volume_channels": 8,
    "basic_blocks": 1,
}


def write_checkpoint(path: Path, stored_model: dict, weights_model: dict) -> None:
    """A checkpoint in the trainer's format whose weights come from ``weights_model`` (seeded init)."""
    import torch

    from sdmnet.config import ModelConfig, RunConfig, to_dict
    from sdmnet.model import SDMNet
    from sdmnet.train import CHECKPOINT_FORMAT

    torch.manual_seed(0)
    model = SDMNet(ModelConfig(**weights_model))
    config = to_dict(RunConfig(model=ModelConfig(**stored_model)))
    torch.save({"format": CHECKPOINT_FORMAT, "iteration": 0, "model": model.state_dict(), "config": config}, path)


def error_lines(capsys: pytest.CaptureFixture) -> list[str]:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.replace("\r", "\n").splitlines() if line.startswith("sdmnet: error")]


def test_checkpoint_eval_passes_images_unchanged(tmp_path: Path, one_thread: None) -> None:
    from sdmnet.inference import load_predictor

    write_ours_dataset(tmp_path / "data", (0, 0, 1))
    write_checkpoint(tmp_path / "ckpt.pt", TINY_MODEL, TINY_MODEL)
    assert (
        main(["eval", "--data", str(tmp_path / "data"), "--checkpoint", str(tmp_path), "--out", str(tmp_path / "e")])
        == 0
    )
    doc = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert doc["method_config"]["model"]["feature_channels"] == 8
    sample = load_sample(tmp_path / "data" / "test" / "00000")
    direct = load_predictor(tmp_path / "ckpt.pt")(sample.im0, sample.im1, sample.calib)
    written = read_pfm(tmp_path / "e" / "samples" / "00000" / "disp0.pfm")
    np.testing.assert_allclose(written, direct, atol=1e-5)
    err = np.abs(direct - sample.disp0)[np.isfinite(sample.disp0)]
    assert doc["mean"]["masks"]["all"]["mae_px"] == pytest.approx(float(err.mean()), rel=1e-5)


def test_checkpoint_of_another_config_one_line(tmp_path: Path, capsys: pytest.CaptureFixture, one_thread: None) -> None:
    write_ours_dataset(tmp_path / "data", (0, 0, 1))
    write_checkpoint(tmp_path / "ckpt.pt", {**TINY_MODEL, "feature_channels": 16}, TINY_MODEL)
    args = ["--checkpoint", str(tmp_path / "ckpt.pt"), "--out", str(tmp_path / "o")]
    assert main(["eval", "--data", str(tmp_path / "data"), *args]) == 2
    lines = error_lines(capsys)
    assert len(lines) == 1 and "do not fit" in lines[0]
    sample = tmp_path / "data" / "test" / "00000"
    assert main(["predict", "--input", str(sample), *args]) == 2
    assert len(error_lines(capsys)) == 1

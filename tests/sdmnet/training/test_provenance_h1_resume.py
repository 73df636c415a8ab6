"""Training records its pairs (``training_pairs``, ``validation_pairs``, ``dataset_hash``) and a resume refuses
other pairs; a checkpoint that predates the records is refused on resume and scored as "unknown"."""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from sdm_synthetic import shifted_pair, write_dataset, write_sample
from stereo_fixtures import write_ours_dataset
from tiny_model import tiny_config

from render.formats import read_png, write_png
from sdmnet.cli import main
from sdmnet.config import RunConfig
from sdmnet.nn.checkpoint import CheckpointError, read_checkpoint
from sdmnet.provenance import pair_hash
from sdmnet.training.records import dataset_hash
from sdmnet.training.train import Trainer

KEYS = ("training_pairs", "validation_pairs", "dataset_hash")


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def record(folder: Path, split: str) -> dict[str, str]:
    return {"name": folder.name, "split": split, "sha256": pair_hash(folder / "im0.png", folder / "im1.png")}


def test_config_and_every_checkpoint_record_the_pairs_used(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "data", n=3, height=32, width=64)  # train/ only: one pair held out
    left, right, disp = shifted_pair(32, 64, 9.0, 0.05, seed=40)
    write_sample(tmp_path / "val" / "00005", left, right, disp)
    held = Trainer(tiny_config(iterations=1, val_every=1), data, tmp_path / "held", progress=False)
    held.train()
    config = json.loads((tmp_path / "held" / "config.json").read_text())
    val_names = [ref.name for ref in held.split.val]
    assert len(val_names) == 1 and config["validation"]["pairs"] == val_names
    # What was used: the held-out pair validates and is not among the training pairs.
    assert config["training_pairs"] == [
        record(data / "train" / name, "train") for name in ("00000", "00001", "00002") if name not in val_names
    ]
    assert config["validation_pairs"] == [record(data / "train" / val_names[0], "train")]
    assert config["dataset_hash"] is None  # no manifest
    for name in ("ckpt.pt", "best.pt"):
        ckpt = read_checkpoint(tmp_path / "held" / name)
        assert {key: ckpt[key] for key in KEYS} == {key: config[key] for key in KEYS}, name

    # --val DIR (a folder without splits): its pairs are the validation pairs, split "" (read whole).
    trainer = Trainer(tiny_config(iterations=1), data, tmp_path / "other", progress=False, val_dir=tmp_path / "val")
    assert trainer.provenance["validation_pairs"] == [record(tmp_path / "val" / "00005", "")]
    assert len(trainer.provenance["training_pairs"]) == 3

    # A folder without split folders is read whole: the training pairs' split is "".
    flat = tmp_path / "flat"
    shutil.copytree(data / "train", flat)
    whole = Trainer(tiny_config(iterations=1, val_fraction=0.0), flat, tmp_path / "whole", progress=False)
    assert whole.provenance["training_pairs"] == [record(flat / n, "") for n in ("00000", "00001", "00002")]


def test_dataset_hash_comes_from_the_manifest(tmp_path: Path) -> None:
    write_ours_dataset(tmp_path / "d", (1, 0, 0))
    assert dataset_hash(tmp_path / "d") is None  # a manifest without samples
    files = {"im0.png": "a" * 64, "im1.png": "b" * 64}
    manifest = {
        "samples": [
            {"path": "train/00000", "status": "done", "files": files},
            {"path": "train/00001", "status": "pending", "files": {"im0.png": "c" * 64}},  # not finished: left out
        ]
    }
    (tmp_path / "d" / "manifest.json").write_text(json.dumps(manifest))
    lines = f"train/00000/im0.png {'a' * 64}\ntrain/00000/im1.png {'b' * 64}"
    assert dataset_hash(tmp_path / "d") == hashlib.sha256(lines.encode()).hexdigest()
    (tmp_path / "d" / "manifest.json").write_text(json.dumps({**manifest, "dataset_hash": "f" * 64}))
    assert dataset_hash(tmp_path / "d") == "f" * 64  # the manifest's own, where it records one
    run = Trainer(tiny_config(iterations=1), tmp_path / "d", tmp_path / "run", progress=False)
    assert run.provenance["dataset_hash"] == "f" * 64


def half_trained(tmp_path: Path, split: str, seed: int) -> tuple[Path, RunConfig]:
    """Two train pairs and one pair in ``split``; a 2-iteration run stopped after its first (``tmp_path/run``)."""
    data = write_dataset(tmp_path / "data", n=2, height=32, width=64)
    left, right, disp = shifted_pair(32, 64, 9.0, 0.05, seed=seed)
    write_sample(data / split / "00000", left, right, disp)
    config = tiny_config(iterations=2)
    Trainer(config, data, tmp_path / "run", progress=False).train(stop_at=1)
    return data, config


def test_a_resume_with_other_pairs_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data, config = half_trained(tmp_path, "val", seed=41)
    ckpt = tmp_path / "run" / "ckpt.pt"
    before = {p: p.read_bytes() for p in (tmp_path / "run").iterdir()}

    def refused() -> str:
        with pytest.raises(CheckpointError) as caught:
            Trainer(config, data, tmp_path / "run", resume=True, progress=False)
        assert {p: p.read_bytes() for p in (tmp_path / "run").iterdir()} == before  # nothing written
        message = str(caught.value)
        assert "\n" not in message and str(ckpt) in message, message
        return message

    # One pixel of one view changed.
    image = data / "train" / "00001" / "im1.png"
    original = image.read_bytes()
    pixels = read_png(image)
    pixels[3, 5] ^= 1
    write_png(image, pixels)
    message = refused()
    assert "training pair 00001 (split train) changed" in message, message
    image.write_bytes(original)
    # A pair added, then one removed.
    shutil.copytree(data / "train" / "00001", data / "train" / "00002")
    write_png(data / "train" / "00002" / "im0.png", read_png(data / "val" / "00000" / "im0.png"))
    assert "training pair 00002 (split train) was added" in refused()
    shutil.rmtree(data / "train" / "00002")
    moved = tmp_path / "00001"
    shutil.move(data / "train" / "00001", moved)
    assert "training pair 00001 (split train) was removed" in refused()
    # The validation pair changed.
    shutil.move(moved, data / "train" / "00001")
    val_image = data / "val" / "00000" / "im0.png"
    kept = val_image.read_bytes()
    write_png(val_image, read_png(data / "train" / "00000" / "im0.png"))
    assert "validation pair 00000 (split val) changed" in refused()
    val_image.write_bytes(kept)

    # Renamed in place, the same content in the same order: the same training, so the resume goes on.
    shutil.move(data / "train" / "00001", data / "train" / "00009")
    resumed = Trainer(config, data, tmp_path / "run", resume=True, progress=False)
    assert resumed.iteration == 1

    # Through the command line: one line, exit 2.
    image = data / "train" / "00009" / "im0.png"
    pixels = read_png(image)
    pixels[0, 0] ^= 1
    write_png(image, pixels)
    preset = tmp_path / "tiny.toml"
    preset.write_text(
        "[model]\nmax_disp = 16\nfeature_channels = 8\nfeature_blocks = [1, 1, 1, 1]\naggregation = 'basic'\n"
        "basic_blocks = 1\nvolume_channels = 4\n[loss]\nperceptual = 'off'\n"
        "[train]\niterations = 2\ncrop_height = 32\ncrop_width = 64\nlog_every = 1\ncurve_every = 2\n"
    )
    args = ["train", "--data", str(data), "--preset", str(preset), "--workers", "0"]
    assert main([*args, "--out", str(tmp_path / "cli")]) == 0
    pixels[0, 0] ^= 1
    write_png(image, pixels)
    assert main([*args, "--out", str(tmp_path / "cli"), "--resume"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("sdmnet: error")]
    assert len(err) == 1 and "training pair 00009 (split train) changed" in err[0], err


def test_a_checkpoint_before_pair_records_is_refused_on_resume_and_scored_as_unknown(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    data, config = half_trained(tmp_path, "test", seed=42)
    ckpt_path = tmp_path / "run" / "ckpt.pt"
    ckpt = torch.load(ckpt_path, weights_only=False)
    for key in KEYS:
        del ckpt[key]
    torch.save(ckpt, ckpt_path)
    with pytest.raises(CheckpointError) as caught:
        Trainer(config, data, tmp_path / "run", resume=True, progress=False)
    assert str(ckpt_path) in str(caught.value) and "predates pair records" in str(caught.value)

    # Scoring it cannot tell what it trained on: "unknown", no refusal on a held-out split.
    out = tmp_path / "eval"
    assert main(["eval", "--data", str(data), "--checkpoint", str(ckpt_path), "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["seen_in_training"] is None and doc["seen_pairs"] is None and doc["held_out"] is True
    assert doc["method_config"]["trained_on"] == {"pairs": None, "dataset_hash": None}
    assert "Seen in training: unknown" in (out / "summary.md").read_text()
    cmp = tmp_path / "cmp"
    assert main(["compare", "--data", str(data), "--runs", str(ckpt_path), "--out", str(cmp)]) == 0
    assert json.loads((cmp / "comparison.json").read_text())["methods"]["run"]["seen_in_training"] is None
    table = (cmp / "comparison.md").read_text()
    assert "| unknown |" in table and "unknown: the checkpoint predates pair records" in table
    assert np.isfinite(doc["mean"]["masks"]["all"]["mae_px"])

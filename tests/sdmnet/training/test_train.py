"""Training: a tiny model learns a known disparity, resume is bit for bit, bad input is one line, no label leaks."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from sdm_synthetic import shifted_pair, write_dataset, write_sample
from tiny_model import tiny_config

from phantom.common.config import ConfigError, UserError
from render.formats import FormatError, read_png
from sdmnet.cli import main
from sdmnet.config import with_overrides
from sdmnet.data.loader import BatchPlan
from sdmnet.data.memory import StereoPairs
from sdmnet.data.readers import ReaderError
from sdmnet.evaluation.inference import load_predictor
from sdmnet.training.train import Trainer, TrainingDivergedError


@pytest.mark.slow
def test_tiny_model_overfits_a_pair_with_a_known_disparity(tmp_path: Path) -> None:
    left, right, disp = shifted_pair(32, 64, d0=11.0, slope=0.05, seed=3)  # d in [11, 12.6] px
    write_sample(tmp_path / "data" / "train" / "00000", left, right, disp)
    trainer = Trainer(
        tiny_config(iterations=40, lr=3e-3, log_every=20, curve_every=40),
        tmp_path / "data",
        tmp_path / "run",
        progress=False,
    )

    def error() -> float:
        trainer.model.eval()
        with torch.no_grad():
            pred = trainer.model(
                torch.from_numpy(left[None, None]).float(), torch.from_numpy(right[None, None]).float()
            )
        return float(np.abs(pred[0, 0].numpy() - disp)[:, 16:].mean())  # region the loss constrains

    before = error()
    trainer.train()
    after = error()
    assert before > 2.0
    assert after < 0.5 * before and after < 1.2, (before, after)
    losses = [r["total"] for r in trainer.records]
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])


@pytest.mark.slow
def test_resume_after_a_kill_reproduces_the_uninterrupted_run(tmp_path: Path, monkeypatch) -> None:
    data = write_dataset(tmp_path / "data", n=2, height=32, width=64)
    config = tiny_config(iterations=4, checkpoint_every=2)
    clean = Trainer(config, data, tmp_path / "clean", progress=False)
    clean.train()

    original_step = Trainer.step

    def dying_step(self: Trainer) -> dict:
        if self.iteration == 3:
            raise KeyboardInterrupt  # killed during iteration 3, after the checkpoint at 2
        return original_step(self)

    monkeypatch.setattr(Trainer, "step", dying_step)
    with pytest.raises(KeyboardInterrupt):
        Trainer(config, data, tmp_path / "killed", progress=False).train()
    monkeypatch.setattr(Trainer, "step", original_step)
    resumed = Trainer(config, data, tmp_path / "killed", resume=True, progress=False)
    assert resumed.iteration == 2
    resumed.train()
    for key, value in clean.model.state_dict().items():
        assert torch.equal(value, resumed.model.state_dict()[key]), key
    states = zip(
        clean.optimizer.state_dict()["state"].values(), resumed.optimizer.state_dict()["state"].values(), strict=True
    )
    for a, b in states:
        assert torch.equal(a["exp_avg"], b["exp_avg"]) and torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])
    strip = lambda rs: [{k: v for k, v in r.items() if k != "time_s"} for r in rs]  # noqa: E731
    logged = [json.loads(line) for line in (tmp_path / "killed" / "log.jsonl").read_text().splitlines()]
    assert strip(logged) == strip(clean.records)
    with pytest.raises(UserError) as exists:
        Trainer(config, data, tmp_path / "clean", progress=False)
    assert str(tmp_path / "clean" / "ckpt.pt") in str(exists.value) and "--resume" in str(exists.value)
    other = tiny_config(iterations=6, seed=5, log_every=3)  # bookkeeping keys may change, the seed may not
    with pytest.raises(UserError) as mismatch:
        Trainer(other, data, tmp_path / "clean", resume=True, progress=False)
    # the key that differs, then the value asked for and the stored one
    assert re.search(r"\btrain\.seed\b\D*\b5\b\D+\b0\b", str(mismatch.value)), mismatch.value
    # activation checkpointing only trades memory for time, so a run may resume with it switched
    lighter = with_overrides(tiny_config(iterations=6), model={"recompute": "all"})
    assert Trainer(lighter, data, tmp_path / "clean", resume=True, progress=False).iteration == 4


def test_training_reads_only_the_images(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "data", n=1, height=32, width=64)
    sample = data / "train" / "00000"
    (sample / "disp0.pfm").write_bytes(b"corrupt label: reading it would fail")
    pairs = StereoPairs(data)
    batch = pairs.batch(0, BatchPlan(seed=0, batch_size=2, crop=(16, 40)))
    assert set(batch) == {"left", "right"} and batch["left"].shape == (2, 1, 16, 40)
    # the crop is the same window of both views, taken from the images on disk
    full = read_png(sample / "im0.png").astype(np.float32) / 65535
    crop = batch["left"][0, 0].numpy()
    match = [(y, x) for y in range(17) for x in range(25) if np.array_equal(full[y : y + 16, x : x + 40], crop)]
    assert len(match) == 1
    y, x = match[0]
    right = read_png(sample / "im1.png").astype(np.float32) / 65535
    assert np.array_equal(batch["right"][0, 0].numpy(), right[y : y + 16, x : x + 40])
    trainer = Trainer(tiny_config(iterations=1), data, tmp_path / "run", progress=False)
    trainer.train()  # with the corrupt label beside the images: one iteration with a finite loss, a checkpoint
    assert [r["iteration"] for r in trainer.records] == [0] and np.isfinite(trainer.records[0]["total"])
    assert (tmp_path / "run" / "ckpt.pt").is_file()


def test_nan_loss_stops_with_iteration_and_term(tmp_path: Path, monkeypatch) -> None:
    data = write_dataset(tmp_path / "data", n=1, height=32, width=64)
    trainer = Trainer(tiny_config(iterations=3), data, tmp_path / "run", progress=False)
    original = trainer.loss.forward

    def poisoned(*args):
        terms = original(*args)
        if trainer.iteration == 1:
            terms["smoothness"] = terms["smoothness"] * float("nan")
        return terms

    monkeypatch.setattr(trainer.loss, "forward", poisoned)
    with pytest.raises(TrainingDivergedError) as diverged:
        trainer.train()
    message = str(diverged.value)
    assert re.search(r"\biteration 1\b", message) and "'smoothness'" in message and "nan" in message, message


def test_dataset_without_images_and_bad_preset_are_one_line(tmp_path: Path, capsys) -> None:
    data = write_dataset(tmp_path / "data", n=1, height=32, width=64)
    (data / "train" / "00000" / "im1.png").unlink()
    with pytest.raises(FormatError, match="im0 has no partner im1"):
        StereoPairs(data)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReaderError, match="no known stereo layout"):
        StereoPairs(tmp_path / "empty")
    code = main(["train", "--data", str(data), "--preset", "nope", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "preset" in err and "'nope'" in err
    code = main(["train", "--data", str(data), "--preset", "cpu", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and all(name in err for name in ("00000", "im0", "im1"))
    write_dataset(tmp_path / "narrow", n=1, height=32, width=16)
    with pytest.raises(ConfigError) as narrow:
        Trainer(tiny_config(), tmp_path / "narrow", tmp_path / "run2", progress=False)
    # the crop width (the 16 px images) against the margin min_disp + max_disp = 0 + 16 px, and the key to change
    assert re.findall(r"\d+ px", str(narrow.value)) == ["16 px", "16 px"] and "max_disp" in str(narrow.value)


@pytest.mark.slow
def test_cli_train_writes_checkpoint_logs_curve_and_the_predictor_loads_it(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "data", n=2, height=32, width=64)
    preset = tmp_path / "tiny.toml"
    preset.write_text(
        "[model]\nmax_disp = 16\nfeature_channels = 8\nfeature_blocks = [1, 1, 1, 1]\naggregation = 'basic'\n"
        "basic_blocks = 1\nvolume_channels = 4\n[loss]\nperceptual = 'imagenet'\n"
        "[train]\niterations = 3\ncrop_height = 32\ncrop_width = 64\nlog_every = 1\ncurve_every = 1\n"
    )
    run = tmp_path / "run"
    args = ["train", "--data", str(data), "--preset", str(preset), "--out", str(run), "--no-region"]
    assert main([*args, "--perceptual", "random"]) == 0
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in log] == [0, 1, 2]
    assert {"appearance", "smoothness", "consistency", "perceptual", "total", "lr"} <= set(log[0])
    assert log[0]["perceptual"] > 0 and log[0]["lr"] == 1e-3
    assert read_png(run / "loss_curve.png").shape[2] == 3
    stored = json.loads((run / "config.json").read_text())
    assert stored["perceptual"].startswith("random VGG16") and stored["config"]["loss"]["region"] is False
    predictor = load_predictor(run / "ckpt.pt")
    assert predictor.config["model"]["max_disp"] == 16 and predictor.config["iteration"] == 3
    left, right, _ = shifted_pair(21, 37, 5.0, 0.0, seed=1)
    disp = predictor(left.astype(np.float32), right.astype(np.float32))
    assert disp.shape == (21, 37) and disp.dtype == np.float32
    assert main([*args, "--resume", "--iterations", "4", "--perceptual", "random"]) == 0
    assert len((run / "log.jsonl").read_text().splitlines()) == 4


def test_cli_recompute_overrides_the_preset_and_is_recorded(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "data", n=1, height=32, width=64)
    preset = tmp_path / "tiny.toml"
    model = {"max_disp": 16, "feature_channels": 8, "feature_blocks": [1, 1, 1, 1], "volume_channels": 4}
    lines = ["[model]", *(f"{key} = {json.dumps(value)}" for key, value in model.items()), 'recompute = "off"']
    lines += ["[loss]", 'perceptual = "off"', "[train]", "iterations = 1", "crop_height = 32", "crop_width = 64"]
    preset.write_text("\n".join(lines) + "\n")
    base = ["train", "--data", str(data), "--preset", str(preset), "--workers", "0"]
    assert main([*base, "--out", str(tmp_path / "plain")]) == 0
    assert main([*base, "--out", str(tmp_path / "lighter"), "--recompute", "all"]) == 0
    recorded = {run: json.loads((tmp_path / run / "config.json").read_text()) for run in ("plain", "lighter")}
    assert [recorded[run]["config"]["model"]["recompute"] for run in ("plain", "lighter")] == ["off", "all"]
    # checkpointing changes time and memory, not the step: the first iteration's loss agrees to float rounding
    first = {run: json.loads((tmp_path / run / "log.jsonl").read_text().splitlines()[0]) for run in recorded}
    assert first["lighter"]["total"] == pytest.approx(first["plain"]["total"], rel=1e-5)


def test_validation_crop_is_its_own_and_leaves_the_training_crops_alone(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "data", n=6, height=48, width=64)
    bands = Trainer(tiny_config(crop_height=16, val_fraction=0.34), data, tmp_path / "a", progress=False)
    whole = Trainer(
        tiny_config(crop_height=16, val_fraction=0.34, val_crop_height=48), data, tmp_path / "b", progress=False
    )
    assert bands.val_pairs and [p.name for p in bands.val_pairs] == [p.name for p in whole.val_pairs]
    assert {p.left.shape for p in bands.val_pairs} == {(16, 64)}  # 0: the training crop, centred
    assert {p.left.shape for p in whole.val_pairs} == {(48, 64)}  # the whole 48-row image
    # The centred 16-row band is rows 16-31 of the whole image.
    np.testing.assert_array_equal(bands.val_pairs[0].left, whole.val_pairs[0].left[16:32])
    assert bands.crop == whole.crop == (16, 64)
    for k in range(3):
        assert torch.equal(bands.get_batch(k)["left"], whole.get_batch(k)["left"])
    whole.write_config()
    written = json.loads((tmp_path / "b" / "config.json").read_text())
    assert (written["crop"], written["val_crop"]) == ([16, 64], [48, 64])


def test_the_loss_takes_its_scale_margin_and_window_from_a_window_that_starts_above_zero(tmp_path: Path) -> None:
    """A window [8, 24] px (``min_disp = 8``, D = 16): the smoothness, consistency and proxy terms divide the
    disparities by the window's top, 24 px (not by D = 16), the region margin is 8 + 16 = 24 columns, and the
    proxy matcher searches 8-24 px."""
    import dataclasses

    data = write_dataset(tmp_path / "data", n=1)
    config = tiny_config()
    config = dataclasses.replace(config, model=dataclasses.replace(config.model, min_disp=8, max_disp=16))
    trainer = Trainer(config, data, tmp_path / "run", progress=False)
    assert trainer.loss.disp_scale == 24.0
    assert trainer.loss.margin_px == 24
    assert trainer.loss.window == (8.0, 24.0)

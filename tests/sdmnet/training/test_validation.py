"""Validation while training: figures in the log, best.pt holds the lowest validation loss, resume keeps it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from sdm_synthetic import shifted_pair, write_dataset, write_sample
from tiny_model import tiny_config

from render.formats import write_png
from sdmnet.data.pairs import find_pairs
from sdmnet.nn.checkpoint import read_checkpoint
from sdmnet.training.train import Trainer
from sdmnet.training.validation import split_validation, validate


def dataset_with_val(root: Path) -> Path:
    write_dataset(root, n=2, height=32, width=64)
    for k in range(2):
        left, right, disp = shifted_pair(32, 64, 7.0 + k, 0.05, seed=50 + k)
        write_sample(root / "val" / f"{k:05d}", left, right, disp)
    return root


def config(**train):
    return tiny_config(**{"iterations": 6, "val_every": 1, "checkpoint_every": 2, "lr": 2e-2, **train})


@pytest.mark.slow
def test_best_checkpoint_is_the_lowest_validation_loss(tmp_path: Path) -> None:
    data = dataset_with_val(tmp_path / "data")
    trainer = Trainer(config(), data, tmp_path / "run", progress=False)
    assert trainer.split.source.startswith("the val split") and len(trainer.data) == 2  # nothing held out
    trainer.train()
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    val = [r["val_total"] for r in log]
    assert len(val) == 6 and all(r["val_mae_px"] > 0 for r in log)  # the val samples have labels
    best = read_checkpoint(tmp_path / "run" / "best.pt")
    at = int(np.argmin(val))
    assert best["iteration"] == at + 1 and best["best"]["val_total"] == min(val)
    # The weights in best.pt give that loss again, computed afresh.
    trainer.model.load_state_dict(best["model"])
    again = validate(trainer.val_pairs, trainer.forward_terms, trainer.model, trainer.device)
    assert again["val_total"] == pytest.approx(min(val), rel=1e-6)
    # And the MAE is the mean |d - label| over the labelled pixels, by hand from the predictions.
    errors = []
    with torch.no_grad():
        trainer.model.eval()
        for pair in trainer.val_pairs:
            disp = trainer.model(torch.from_numpy(pair.left)[None, None], torch.from_numpy(pair.right)[None, None])
            errors.append(np.abs(disp[0, 0].numpy() - pair.disp))
    assert again["val_mae_px"] == pytest.approx(float(np.concatenate([e.ravel() for e in errors]).mean()), rel=1e-5)
    last = read_checkpoint(tmp_path / "run" / "ckpt.pt")
    if at != 5:  # the best is not the last: the two files hold different weights
        assert any(not torch.equal(v, last["model"][k]) for k, v in best["model"].items())


@pytest.mark.slow
def test_resume_keeps_the_best_so_far(tmp_path: Path, monkeypatch) -> None:
    data = dataset_with_val(tmp_path / "data")
    clean = Trainer(config(), data, tmp_path / "clean", progress=False)
    clean.train()
    original_step = Trainer.step

    def dying_step(self: Trainer) -> dict:
        if self.iteration == 5:
            raise KeyboardInterrupt  # after the checkpoint at 4
        return original_step(self)

    monkeypatch.setattr(Trainer, "step", dying_step)
    with pytest.raises(KeyboardInterrupt):
        Trainer(config(), data, tmp_path / "killed", progress=False).train()
    monkeypatch.setattr(Trainer, "step", original_step)
    resumed = Trainer(config(), data, tmp_path / "killed", resume=True, progress=False)
    assert resumed.iteration == 4 and resumed.best == read_checkpoint(tmp_path / "killed" / "ckpt.pt")["best"]
    resumed.train()
    want, got = (read_checkpoint(tmp_path / name / "best.pt") for name in ("clean", "killed"))
    assert got["iteration"] == want["iteration"] and got["best"] == want["best"]
    for key, value in want["model"].items():
        assert torch.equal(value, got["model"][key]), key


def test_held_out_pairs_are_seeded_and_left_out_of_training(tmp_path: Path) -> None:
    found = find_pairs(write_dataset(tmp_path / "data", n=12, height=32, width=64))
    kw = {"data": tmp_path / "data", "val_dir": None, "fraction": 0.25, "max_pairs": 2}
    a, b = split_validation(found, seed=1, **kw), split_validation(found, seed=1, **kw)
    assert [p.name for p in a.val] == [p.name for p in b.val] and len(a.val) == 2  # min(2, 0.25 * 12)
    assert not {p.name for p in a.val} & {p.name for p in a.train} and len(a.train) == 10
    assert [p.name for p in split_validation(found, seed=2, **kw).val] != [p.name for p in a.val]
    none = split_validation(found, seed=1, **{**kw, "fraction": 0.0})
    assert none.val == [] and len(none.train) == 12
    given = split_validation(found, seed=1, **{**kw, "val_dir": tmp_path / "data" / "train"})
    assert len(given.val) == 2 and len(given.train) == 12  # a --val folder, thinned evenly
    assert [p.name for p in given.val] == ["00000", "00011"]


def test_left_and_right_folders_hold_out_their_own_pairs_not_the_data_folders_val_split(tmp_path: Path) -> None:
    data = dataset_with_val(tmp_path / "data")  # --data here only supplies calib.txt
    shutil.copy(data / "train" / "00000" / "calib.txt", data / "calib.txt")
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
    for k in range(4):
        left, right, _ = shifted_pair(32, 64, 5.0, 0.0, seed=70 + k)
        write_png(tmp_path / "left" / f"p{k}.png", np.round(left * 65535).astype(np.uint16))
        write_png(tmp_path / "right" / f"p{k}.png", np.round(right * 65535).astype(np.uint16))
    trainer = Trainer(config(), data, tmp_path / "run", left=tmp_path / "left", right=tmp_path / "right")
    assert trainer.split.source == "1 of 4 training pairs held out (val_fraction 0.1)"
    assert {p.name for p in trainer.split.val} | {p.name for p in trainer.split.train} == {f"p{k}" for k in range(4)}

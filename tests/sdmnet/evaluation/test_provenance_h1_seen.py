"""Scoring checks what a checkpoint trained on: ``seen_in_training`` by content, ``--allow-seen``, ``held_out``,
and what the ``s / pair`` column measures."""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from sdm_synthetic import shifted_pair, write_dataset, write_sample
from stereo_fixtures import write_middlebury
from tiny_model import tiny_config

from render.formats import read_png, write_pfm
from sdmnet import api
from sdmnet.cli import main
from sdmnet.evaluation.compare import compare
from sdmnet.evaluation.scoring import SeenError
from sdmnet.provenance import pair_hash
from sdmnet.training.train import Trainer


def error_lines(capsys: pytest.CaptureFixture) -> list[str]:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.replace("\r", "\n").splitlines() if line.startswith("sdmnet: error")]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Path]]:
    """A tiny run trained one iteration on ``data/train`` (2 pairs), validated on ``data/val`` (1 pair)."""
    root = tmp_path_factory.mktemp("seen")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    data = write_dataset(root / "data", n=2, height=32, width=64)
    left, right, disp = shifted_pair(32, 64, 7.0, 0.05, seed=60)
    write_sample(data / "val" / "00000", left, right, disp)
    Trainer(tiny_config(iterations=1), data, root / "run", progress=False).train()
    yield {"root": root, "data": data, "run": root / "run"}
    torch.set_num_threads(before)


def with_test_split(trained: dict[str, Path], tmp_path: Path) -> Path:
    """A copy of the data whose test split holds a new pair 00007 and train/00001 re-encoded as 00042."""
    data = tmp_path / "data"
    shutil.copytree(trained["data"], data)
    left, right, disp = shifted_pair(32, 64, 8.0, 0.05, seed=70)
    write_sample(data / "test" / "00007", left, right, disp)
    copy = data / "test" / "00042"
    shutil.copytree(data / "train" / "00001", copy)
    for name in ("im0.png", "im1.png"):  # other bytes (no compression), the same pixels
        cv2.imwrite(
            str(copy / name), cv2.imread(str(copy / name), cv2.IMREAD_UNCHANGED), [cv2.IMWRITE_PNG_COMPRESSION, 0]
        )
        assert (copy / name).read_bytes() != (data / "train" / "00001" / name).read_bytes()
        assert np.array_equal(read_png(copy / name), read_png(data / "train" / "00001" / name))
    return data


def test_a_checkpoint_on_its_own_training_pairs_is_refused_and_counted_with_allow_seen(
    trained: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    data, run = trained["data"], trained["run"]
    records = json.loads((run / "config.json").read_text())["training_pairs"]
    want = [
        {
            "name": name,
            "split": "train",
            "sha256": pair_hash(data / "train" / name / "im0.png", data / "train" / name / "im1.png"),
        }
        for name in ("00000", "00001")
    ]
    assert records == want
    out = tmp_path / "eval"
    args = ["eval", "--data", str(data), "--split", "train", "--checkpoint", str(run), "--out", str(out)]
    assert main(args) == 2
    lines = error_lines(capsys)
    assert len(lines) == 1, lines
    assert str(run / "ckpt.pt") in lines[0] and "2 of the 2 scored pairs" in lines[0], lines[0]
    assert "00000, 00001" in lines[0] and "--allow-seen" in lines[0], lines[0]
    assert not out.exists()  # nothing written

    assert main([*args, "--allow-seen"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["seen_in_training"] == len(records) == 2 and doc["held_out"] is True
    assert [{k: s[k] for k in ("name", "split", "sha256")} for s in doc["samples"]] == want
    assert [p["name"] for p in doc["seen_pairs"]] == ["00000", "00001"]
    assert doc["method_config"]["trained_on"]["pairs"] == 2
    assert "Seen in training: 2 of 2" in (out / "summary.md").read_text()

    # From Python: the same refusal (SeenError, one line) and the same count with allow_seen=True.
    with pytest.raises(SeenError, match="2 of the 2 scored pairs"):
        api.evaluate(data, f"ckpt:{run}", tmp_path / "api", split="train")
    assert not (tmp_path / "api").exists()
    assert api.evaluate(data, f"ckpt:{run}", tmp_path / "api", split="train", allow_seen=True)["seen_in_training"] == 2
    # The val split was never trained on: 0, and no refusal.
    assert api.evaluate(data, f"ckpt:{run}", tmp_path / "val", split="val")["seen_in_training"] == 0


def test_a_training_pair_copied_into_the_test_split_under_another_name_is_counted(
    trained: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    data = with_test_split(trained, tmp_path)
    run = trained["run"]
    out = tmp_path / "cmp"
    args = ["compare", "--data", str(data), "--split", "test", "--runs", str(run), "--sgbm", "--out", str(out)]
    assert main(args) == 2
    lines = error_lines(capsys)
    assert len(lines) == 1, lines
    assert str(run / "ckpt.pt") in lines[0] and "1 of the 2 scored pairs" in lines[0], lines[0]
    assert "00042 (trained on as train/00001)" in lines[0] and "00007" not in lines[0], lines[0]
    assert not out.exists()  # refused before SGBM tuned on val and stored its parameters there

    assert main([*args, "--allow-seen"]) == 0
    doc = json.loads((out / "comparison.json").read_text())
    copy_hash = pair_hash(data / "train" / "00001" / "im0.png", data / "train" / "00001" / "im1.png")
    new_hash = pair_hash(data / "test" / "00007" / "im0.png", data / "test" / "00007" / "im1.png")
    assert doc["samples"] == [
        {"name": "00007", "split": "test", "sha256": new_hash},
        {"name": "00042", "split": "test", "sha256": copy_hash},
    ]
    assert doc["held_out"] is True
    assert doc["methods"]["run"]["seen_in_training"] == 1 and "seen_in_training" not in doc["methods"]["sgbm"]
    table = (out / "comparison.md").read_text()
    rows = [line for line in table.split("## ")[0].splitlines() if line.startswith("| ")]  # the first table
    row = {line.split(" | ")[0]: line for line in rows}
    assert row["| run"].endswith("| 1 |") and row["| sgbm"].endswith("| - |"), table
    assert "| seen in training |" in table
    metrics = json.loads((out / "methods" / "run" / "metrics.json").read_text())
    assert metrics["seen_pairs"] == [{"name": "00042", "training_name": "00001", "training_split": "train"}]

    # The Python compare refuses the same way, before anything is tuned or written.
    with pytest.raises(SeenError, match="00042"):
        api.compare(data, {"run": f"ckpt:{run}", "sgbm": "sgbm"}, tmp_path / "api")
    assert not (tmp_path / "api").exists()


def test_a_folder_without_splits_is_refused_and_recorded_as_not_held_out(
    trained: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    write_middlebury(tmp_path / "mb", scenes=2)  # scene folders, no train/val/test
    run = trained["run"]
    out = tmp_path / "eval"
    args = ["eval", "--data", str(tmp_path / "mb"), "--checkpoint", str(run), "--out", str(out)]
    assert main(args) == 2
    lines = error_lines(capsys)
    assert len(lines) == 1, lines
    assert str(tmp_path / "mb") in lines[0] and "no split folders" in lines[0], lines[0]
    assert str(run / "ckpt.pt") in lines[0] and "--allow-seen" in lines[0], lines[0]
    assert not out.exists()
    assert main([*args, "--allow-seen"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["held_out"] is False and doc["seen_in_training"] == 0  # other pairs, but nothing held them out
    assert [s["split"] for s in doc["samples"]] == ["", ""]
    assert "not held out" in (out / "summary.md").read_text()
    # A method that trained on nothing here (SGBM, untuned: no val split) scores the folder, recorded as such.
    assert main(["eval", "--data", str(tmp_path / "mb"), "--method", "sgbm", "--out", str(tmp_path / "sgbm")]) == 0
    sgbm = json.loads((tmp_path / "sgbm" / "metrics.json").read_text())
    assert sgbm["held_out"] is False and "seen_in_training" not in sgbm


class Sleepy:
    """The fixtures' exact disparity; its first call sleeps ``first`` s (a warm-up), every other one ``then`` s."""

    def __init__(self, first: float, then: float) -> None:
        self.first, self.then, self.calls = first, then, 0
        self.name, self.config = "sleepy", {}

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: object = None) -> np.ndarray:
        time.sleep(self.first if self.calls == 0 else self.then)
        self.calls += 1
        yy = np.mgrid[0 : left.shape[0], 0 : left.shape[1]][0]
        return (6.0 + 0.05 * yy).astype(np.float32)


def test_the_timing_column_says_what_it_measures(tmp_path: Path) -> None:
    from stereo_fixtures import write_ours_dataset

    write_ours_dataset(tmp_path / "data", (0, 1, 3))
    preds = tmp_path / "preds"
    for name in ("00001", "00002", "00003"):
        write_pfm(preds / f"{name}.pfm", np.full((48, 96), 7.0, np.float32))
    (preds / "timings.json").write_text(json.dumps({"00001": 0.5, "00002": 1.5, "00003": 2.5}))
    from sdmnet.evaluation.prediction_folder import PredictionFolder

    docs = compare(tmp_path / "data", "test", [Sleepy(0.4, 0.01), PredictionFolder(preds)], tmp_path / "cmp")
    saved = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert saved["methods"]["sleepy"]["timing"] == "in-process, warm, both views"
    assert saved["methods"]["preds"]["timing"] == f"reported by {preds / 'timings.json'}"
    # In-process: the first pair's call is the warm-up, scored but not timed; the mean is over the others.
    seconds = [s["seconds"] for s in docs["sleepy"]["samples"]]
    assert seconds[0] is None and all(0.02 <= s < 0.3 for s in seconds[1:]), seconds
    assert docs["sleepy"]["mean"]["seconds"] == pytest.approx(np.mean(seconds[1:]))
    # Reported: the folder's figures, every pair, as written.
    assert [s["seconds"] for s in docs["preds"]["samples"]] == [0.5, 1.5, 2.5]
    assert docs["preds"]["mean"]["seconds"] == pytest.approx(1.5)
    table = (tmp_path / "cmp" / "comparison.md").read_text()
    assert f"s / pair: sleepy: in-process, warm, both views; preds: reported by {preds / 'timings.json'}." in table, (
        table
    )
    assert "the first pair's call being the warm-up and not timed" in table and "Reported: the folder's own" in table

    # A callable run on the left view only says so.
    def exact(left: np.ndarray, right: np.ndarray, calib: object) -> np.ndarray:
        return (6.0 + 0.05 * np.mgrid[0 : left.shape[0], 0 : left.shape[1]][0]).astype(np.float32)

    doc = api.evaluate(tmp_path / "data", exact, tmp_path / "left", right_view=False)
    assert doc["method_config"]["timing"] == "in-process, warm, left view only"
    (preds / "timings.json").unlink()
    assert api.evaluate(tmp_path / "data", preds, tmp_path / "q")["method_config"]["timing"] == "none (no timing file)"

"""A real stereo pair no one here made: Middlebury's Motorcycle (scikit-image ships it) from a plain left/right folder.

The pair is reduced 4x (area average; the label averaged over 4 x 4 blocks that are all labelled, divided by 4)
so that its disparities, 1.8 to 15 px, fit a tiny network's 16 px window, and cut into four overlapping crops.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from render.formats import read_pfm, write_pfm, write_png
from sdmnet.cli import main

SCALE = 4
CROP = (64, 128)


def write_motorcycle_crops(root: Path) -> dict[str, np.ndarray]:
    """``root/left``, ``root/right`` (8-bit colour PNG) and ``root/disp`` (PFM, px): four crops; their labels."""
    from skimage.data import stereo_motorcycle

    left, right, disp = stereo_motorcycle()
    h, w = (s // SCALE * SCALE for s in disp.shape)
    small = [cv2.resize(im[:h, :w], (w // SCALE, h // SCALE), interpolation=cv2.INTER_AREA) for im in (left, right)]
    blocks = disp[:h, :w].reshape(h // SCALE, SCALE, w // SCALE, SCALE)
    labelled = np.isfinite(blocks).all(axis=(1, 3))
    label = np.where(labelled, np.where(np.isfinite(blocks), blocks, 0).mean(axis=(1, 3)) / SCALE, np.inf)
    labels = {}
    ys, xs = (0, small[0].shape[0] - CROP[0]), (0, small[0].shape[1] - CROP[1])
    for name, (y, x) in zip(("tl", "tr", "bl", "br"), [(y, x) for y in ys for x in xs], strict=True):
        window = (slice(y, y + CROP[0]), slice(x, x + CROP[1]))
        write_png(root / "left" / f"{name}.png", np.ascontiguousarray(small[0][window]))
        write_png(root / "right" / f"{name}.png", np.ascontiguousarray(small[1][window]))
        labels[name] = label[window].astype(np.float32)
        write_pfm(root / "disp" / f"{name}.pfm", labels[name])
    return labels


TINY = (
    "[model]\nmax_disp = 16\nfeature_channels = 8\nfeature_blocks = [1, 1, 1, 1]\naggregation = 'basic'\n"
    "basic_blocks = 1\nvolume_channels = 8\n[loss]\nperceptual = 'off'\n"
    "[train]\niterations = 20\nlr = 3e-3\ncrop_height = 64\ncrop_width = 128\nlog_every = 10\n"
    "checkpoint_every = 10\nval_every = 10\n"
)


@pytest.mark.slow
def test_train_on_motorcycle_crops_loss_falls_and_eval_reads_the_label(tmp_path: Path) -> None:
    labels = write_motorcycle_crops(tmp_path / "moto")
    assert min(float(v[np.isfinite(v)].min()) for v in labels.values()) > 1.5
    assert max(float(v[np.isfinite(v)].max()) for v in labels.values()) < 16.0
    (tmp_path / "tiny.toml").write_text(TINY)
    run = tmp_path / "run"
    train = ["train", "--data", str(tmp_path / "moto"), "--preset", str(tmp_path / "tiny.toml"), "--workers", "0"]
    assert main([*train, "--out", str(run)]) == 0
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    total = [r["total"] for r in log]
    assert np.mean(total[-5:]) < 0.9 * np.mean(total[:5]), (total[:5], total[-5:])
    val = [r for r in log if "val_total" in r]
    assert [r["iteration"] for r in val] == [9, 19] and all(np.isfinite(r["val_mae_px"]) for r in val)
    held_out = json.loads((run / "config.json").read_text())["validation"]["pairs"]
    assert len(held_out) == 1
    out = tmp_path / "eval"
    score = ["eval", "--data", str(tmp_path / "moto"), "--checkpoint", str(run / "best.pt"), "--out", str(out)]
    assert main(score) == 2 and not out.exists()  # the folder has no splits: it trained on what it would score
    assert main([*score, "--allow-seen"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["held_out"] is False and doc["seen_in_training"] == 3  # the fourth pair validated, unseen by gradients
    assert [s["name"] for s in doc["samples"]] == ["bl", "br", "tl", "tr"] and doc["format"] == "folders"
    maes = []
    for sample in doc["samples"]:
        label = labels[sample["name"]]
        pred = read_pfm(out / sample["files"]["disp0"])
        finite = np.isfinite(label)
        assert sample["masks"]["all"]["pixels"] == int(finite.sum())
        maes.append(float(np.abs(pred[finite] - label[finite]).mean()))  # by hand, from the written prediction
        assert sample["masks"]["all"]["mae_px"] == pytest.approx(maes[-1], rel=1e-4)
    # The split's MAE is the mean over the pairs (twenty iterations teach the tiny network little: no level claimed)
    assert doc["mean"]["masks"]["all"]["mae_px"] == pytest.approx(np.mean(maes), rel=1e-4)
    # SGBM (its defaults: the folder has no val split to tune on) matches the real pair to 0.57 px against the
    # label as read; a label read at the wrong scale, flipped or from the other view would be pixels off.
    sgbm_out = tmp_path / "sgbm"
    assert main(["eval", "--data", str(tmp_path / "moto"), "--method", "sgbm", "--out", str(sgbm_out)]) == 0
    sgbm = json.loads((sgbm_out / "metrics.json").read_text())["mean"]
    assert sgbm["masks"]["all"]["mae_px"] < 1.0
    assert sgbm["masks"]["all"]["mae_px"] < 0.5 * sgbm["reference_flat"]["all"]["mae_px"]  # the flat map: 2.5 px
    # predict on the same folder: one output folder per pair (no calib: the disparity only)
    assert main(["predict", "--input", str(tmp_path / "moto"), "--checkpoint", str(run / "best.pt"),
                 "--out", str(tmp_path / "pred")]) == 0  # fmt: skip
    for name in labels:
        assert read_pfm(tmp_path / "pred" / name / "disp0.pfm").shape == CROP

"""The photometric offset of the labels on analytic pairs: exact labels give 0, labels biased by b give +b."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sdm_synthetic import shifted_pair, write_sample

from phantom.common.config import ConfigError
from sdmnet.cli import main
from sdmnet.experiments.photometric_offset import best_offset, markdown, measure_offsets, model_cost_ratio, pair_masks


def analytic_dataset(root: Path, bias_px: float = 0.0) -> Path:
    """Three pairs right(x) = left(x + d(y)) (cubic interpolation of a smooth texture), labels d - bias_px."""
    for k in range(3):
        left, right, disp = shifted_pair(40, 96, 7.3 + k, 0.04, seed=k)
        write_sample(root / "val" / f"{k:05d}", left, right, disp - bias_px)
    return root


def test_best_offset_is_the_vertex_of_a_sampled_parabola() -> None:
    """Costs (x - 0.37)^2 + 1 sampled every 0.125 px: the parabola through the three lowest gives 0.37 exactly."""
    offsets = np.arange(-1.0, 1.0001, 0.125)
    assert best_offset(offsets, (offsets - 0.37) ** 2 + 1) == pytest.approx(0.37, abs=1e-9)
    assert best_offset(offsets, offsets) == -1.0  # at the grid's end no refinement


@pytest.mark.parametrize("bias", [0.0, 0.6])
def test_labels_off_by_a_known_shift_are_found_by_both_costs(tmp_path: Path, bias: float) -> None:
    """Labels that equal the shift give offsets within 0.05 px of 0; labels 0.6 px short give +0.6 +- 0.05."""
    doc = measure_offsets(analytic_dataset(tmp_path, bias), "val", reach_px=2.0, step_px=0.125)
    assert len(doc["pairs"]) == 3
    for row in doc["pairs"]:
        assert set(row["offset_px"]["appearance"]) == {"all", "background"}  # no vessel map: no vessel row
        for cost in ("appearance", "low-pass"):
            assert row["offset_px"][cost]["all"] == pytest.approx(bias, abs=0.05)
    assert doc["summary"]["low-pass/all"]["mean_px"] == pytest.approx(bias, abs=0.05)


def test_masks_keep_pixels_whose_every_shifted_match_stays_inside() -> None:
    """With d = 5 and a reach of 2 px a pixel counts from x - 5 - 2 >= 1, i.e. x >= 8; vessels split all."""
    disp = np.full((2, 12), 5.0, np.float32)
    disp[1, 10] = np.inf
    vessel = np.zeros((2, 12), np.uint8)
    vessel[0, 9] = 3
    masks = pair_masks(disp, vessel, 2.0)
    assert masks["all"].nonzero()[1].tolist() == [8, 9, 10, 11, 8, 9, 11]
    assert masks["vessel"].sum() == 1 and masks["vessel"][0, 9]
    assert (masks["vessel"] | masks["background"]).sum() == masks["all"].sum()


def test_command_writes_the_table_json_and_figure_and_refuses_a_bad_step(tmp_path: Path, capsys) -> None:
    """The command prints the table and writes it, the document and the curves; a step above the reach is refused."""
    data = analytic_dataset(tmp_path / "data", 0.6)
    out = tmp_path / "out"
    assert main(["experiment", "photometric-offset", "--data", str(data), "--out", str(out), "--reach", "1.5"]) == 0
    printed = capsys.readouterr().out
    assert "| 00000 | - | +0.6" in printed
    doc = json.loads((out / "photometric_offset.json").read_text())
    assert doc["offsets_px"][0] == -1.5 and len(doc["pairs"]) == 3
    assert (out / "photometric_offset.md").read_text() in printed
    from render.formats import read_png

    assert read_png(out / "photometric_offset.png").shape[1] == 2 * 520
    with pytest.raises(ConfigError, match=r"--step 2.0 px is out of range; allowed: > 0 and <= --reach \(1.0 px\)"):
        measure_offsets(data, "val", reach_px=1.0, step_px=2.0)


def test_model_cost_ratio_is_one_at_the_labels_and_above_one_off_them(tmp_path: Path) -> None:
    """A 'network' that returns the labels scores 1 under both costs; one that returns labels + 1 px scores above."""
    from sdmnet.data.pairs import find_pairs

    sample = find_pairs(analytic_dataset(tmp_path), "val").pairs[0].load()
    mask = pair_masks(sample.disp, sample.vessel, 1.0)["all"]
    exact = model_cost_ratio(sample, mask, lambda left, right, calib: sample.disp, 2.0)
    assert exact == {"appearance": 1.0, "low-pass": 1.0}
    off = model_cost_ratio(sample, mask, lambda left, right, calib: sample.disp + 1.0, 2.0)
    assert off["appearance"] > 1.5 and off["low-pass"] > 1.5


def test_checkpoint_maps_are_scored_beside_the_offsets(tmp_path: Path) -> None:
    """With a trained run the table gains the two ratio columns and the summary their means, from the run's maps."""
    from tiny_model import tiny_config

    from sdmnet.evaluation.inference import load_predictor
    from sdmnet.training.train import Trainer

    data = analytic_dataset(tmp_path / "data")
    from sdm_synthetic import write_dataset

    Trainer(tiny_config(iterations=2), write_dataset(tmp_path / "train", n=1), tmp_path / "run", progress=False).train()
    doc = measure_offsets(data, "val", reach_px=1.0, step_px=0.25, checkpoint=tmp_path / "run")
    predictor = load_predictor(tmp_path / "run" / "ckpt.pt")
    from sdmnet.data.pairs import find_pairs

    first = find_pairs(data, "val").pairs[0].load()
    mask = pair_masks(first.disp, first.vessel, 1.0)["all"]
    assert doc["pairs"][0]["model_cost_ratio"] == model_cost_ratio(first, mask, predictor, 2.0)
    ratios = [row["model_cost_ratio"]["appearance"] for row in doc["pairs"]]
    assert doc["summary"]["model/appearance"]["mean_ratio"] == pytest.approx(np.mean(ratios))
    assert "model / labels, low-pass" in markdown(doc)

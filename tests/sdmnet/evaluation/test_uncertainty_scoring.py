"""Uncertainty maps through eval, compare and pool: scored against the labels, calibrated on val, written out.

The methods here are callables whose errors are drawn with a known per-pixel spread, so what the scoring must
find is known by construction: a spread map that is the true standard deviation ranks the pixels better than
chance, its conformal 95 % scale is the Gaussian 1.96, and its calibrated interval covers 95 % of the pixels.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from stereo_fixtures import write_ours_dataset
from tiny_model import TINY_MODEL

from render.formats import read_pfm, write_pfm
from sdmnet.api import compare, evaluate
from sdmnet.cli import main
from sdmnet.evaluation.methods import EvalError
from sdmnet.nn.distribution import distribution_of_scores
from sdmnet.nn.model import SDMNet

SHAPE = (48, 96)


def truth(shape: tuple[int, int]) -> np.ndarray:
    """The fixtures' true disparity ``6 + 0.05 y`` (write_ours_dataset)."""
    return (6.0 + 0.05 * np.mgrid[0 : shape[0], 0 : shape[1]][0]).astype(np.float32)


def sigma_map(shape: tuple[int, int]) -> np.ndarray:
    """A spread that grows from 0.1 px at the left edge to 1.1 px at the right."""
    return (0.1 + np.linspace(0.0, 1.0, shape[1])[None, :] * np.ones((shape[0], 1))).astype(np.float32)


def noisy(spread: str):
    """A callable: the truth plus Gaussian noise of :func:`sigma_map`, with ``spread`` ``"true"`` (that map),
    ``"flat"`` (a constant: ranks nothing) or ``"none"`` (no second return value)."""

    def predict(left: np.ndarray, right: np.ndarray, calib: object):
        seed = int(np.asarray(left * 1000, dtype=np.int64).sum()) % (2**32)
        sigma = sigma_map(left.shape)
        disp = truth(left.shape) + np.random.default_rng(seed).normal(size=left.shape).astype(np.float32) * sigma
        if spread == "none":
            return disp
        return disp, (sigma if spread == "true" else np.full(left.shape, 0.5, np.float32))

    predict.__name__ = f"noisy_{spread}"
    return predict


@pytest.fixture
def data(tmp_path: Path) -> Path:
    write_ours_dataset(tmp_path / "data", (0, 3, 3))  # val 00000-00002, test 00003-00005
    return tmp_path / "data"


def test_a_true_spread_ranks_better_than_chance_and_calibrates_to_the_gaussian_scale(
    data: Path, tmp_path: Path
) -> None:
    doc = evaluate(data, noisy("true"), tmp_path / "eval")
    confidence = doc["confidence"]
    assert confidence["primary"] == "uncertainty" and confidence["intervals_of"] == ["uncertainty"]
    assert set(confidence["measures"]) == {"uncertainty", "left-right"}
    calibration = confidence["calibration"]
    assert calibration["fitted"] and [p["name"] for p in calibration["pairs"]] == ["00000", "00001", "00002"]
    # |N(0, s^2)| / s has its 95 % quantile at 1.96: the scale fitted on 3 x 48 x 96 val pixels finds it.
    assert calibration["scales"]["uncertainty"]["0.95"] == pytest.approx(1.96, rel=0.05)
    assert calibration["scales"]["uncertainty"]["0.68"] == pytest.approx(0.994, rel=0.05)
    mean = doc["mean"]["confidence"]["uncertainty"]["all"]
    # Errors |N(0, s^2)| with s uniform on [0.1, 1.1]: the mean error is sqrt(2/pi) * 0.6 px.
    assert mean["random_auc_px"] == pytest.approx(math.sqrt(2 / math.pi) * 0.6, rel=0.05)
    assert mean["aurg_px"] > 0.1 and mean["ause_px"] < mean["aurg_px"]
    assert mean["calibrated"]["0.95"] == pytest.approx(95.0, abs=1.5)
    assert mean["nominal"]["0.95"] == pytest.approx(95.0, abs=1.5)
    assert mean["nominal"]["0.68"] == pytest.approx(68.0, abs=2.0)
    interval = doc["confidence"]["intervals"]["uncertainty"]["all"]["AURG px"]
    assert interval["lo"] > 0 and interval["n"] == 3
    # The files: calibration.json, the figures, each sample's map, and the summary's section.
    out = tmp_path / "eval"
    saved = json.loads((out / "calibration.json").read_text())
    assert saved["scales"] == calibration["scales"] and saved["method"] == "noisy_true"
    for name in ("sparsification.png", "sparsification_vessel.png", "reliability.png", "figure.png"):
        assert (out / name).stat().st_size > 1000
    stored = read_pfm(out / "samples" / "00003" / "unc0_uncertainty.pfm")
    assert np.array_equal(stored, sigma_map(SHAPE))
    summary = (out / "summary.md").read_text()
    assert "## Confidence" in summary and "calibrated on 3 val pairs (uncertainty s95 = " in summary
    assert "| noisy_true: uncertainty | " in summary


def test_each_mask_is_calibrated_on_its_own_val_pixels(data: Path, tmp_path: Path) -> None:
    """Noise of sd 1 px off the fixture's vessel stripe and 0.3 px on it, with a spread of 1 everywhere: one scale
    (1.96, fitted on all pixels) would cover nearly every vessel pixel; the vessel mask's own scale (1.96 x 0.3)
    covers 95 % of them."""
    vessel = np.zeros(SHAPE, bool)
    vessel[20:28, 30:70] = True

    def predict(left: np.ndarray, right: np.ndarray, calib: object):
        seed = int(np.asarray(left * 1000, dtype=np.int64).sum()) % (2**32)
        sd = np.where(vessel, 0.3, 1.0).astype(np.float32) if left.shape == SHAPE else 1.0
        noise = np.random.default_rng(seed).normal(size=left.shape).astype(np.float32)
        return truth(left.shape) + noise * sd, np.ones(left.shape, np.float32)

    doc = evaluate(data, predict, tmp_path / "eval")
    calibration = doc["confidence"]["calibration"]
    assert calibration["pixels"]["vessel"] == 3 * 8 * 40
    assert calibration["scales"]["uncertainty"]["0.95"] > 1.8
    assert calibration["mask_scales"]["uncertainty"]["vessel"]["0.95"] == pytest.approx(1.96 * 0.3, rel=0.1)
    vessel_figures = doc["mean"]["confidence"]["uncertainty"]["vessel"]
    assert vessel_figures["calibrated"]["0.95"] == pytest.approx(95.0, abs=3.0)
    assert vessel_figures["nominal"]["0.95"] == pytest.approx(100.0)  # 1.96 px against errors of sd 0.3 px
    assert doc["mean"]["confidence"]["uncertainty"]["all"]["calibrated"]["0.95"] == pytest.approx(95.0, abs=1.5)


def test_calibration_is_never_fitted_on_the_scored_split(data: Path, tmp_path: Path) -> None:
    doc = evaluate(data, noisy("true"), tmp_path / "eval", split="val")
    calibration = doc["confidence"]["calibration"]
    assert calibration["fitted"] is False and "the scored split is val" in calibration["why"]
    assert "calibrated" not in doc["mean"]["confidence"]["uncertainty"]["all"]
    assert not (tmp_path / "eval" / "calibration.json").exists()
    # A dataset without a val folder: nothing to fit on, said in one line; the Gaussian coverage is still there.
    write_ours_dataset(tmp_path / "no-val", (2, 0, 2))
    alone = evaluate(tmp_path / "no-val", noisy("true"), tmp_path / "alone")["confidence"]["calibration"]
    assert alone["fitted"] is False and "no val" in alone["why"]
    # A method without a map of its own still has its left-right disagreement scored, and nothing to calibrate.
    plain = evaluate(data, noisy("none"), tmp_path / "plain")
    assert list(plain["confidence"]["measures"]) == ["left-right"] and plain["confidence"]["calibration"] is None


def test_a_prediction_folder_hands_over_unc0(data: Path, tmp_path: Path) -> None:
    preds = tmp_path / "preds"
    for name in ("00003", "00004", "00005"):
        disp = truth(SHAPE) + 0.3 * np.sign(np.linspace(-1, 1, SHAPE[1]))[None, :].astype(np.float32)
        disp[:, SHAPE[1] // 2 :] += 1.0  # the right half is 1 px further off
        write_pfm(preds / name / "disp0.pfm", disp.astype(np.float32))
        unc = np.where(np.arange(SHAPE[1]) >= SHAPE[1] // 2, 2.0, 0.2)[None, :] * np.ones((SHAPE[0], 1))
        write_pfm(preds / name / "unc0.pfm", unc.astype(np.float32))
    doc = evaluate(data, preds, tmp_path / "eval")
    figures = doc["mean"]["confidence"]["uncertainty"]["all"]
    # The map ranks the two halves exactly: what it removes first is the larger error, so AUSE is that of the
    # order inside each half, where the error is constant: 0.
    assert figures["ause_px"] == pytest.approx(0.0, abs=1e-6)
    assert figures["nominal"]["0.95"] == pytest.approx(100.0)
    assert "prediction folder" in doc["confidence"]["calibration"]["why"]
    bad = tmp_path / "bad"
    write_pfm(bad / "00003" / "disp0.pfm", truth(SHAPE))
    write_pfm(bad / "00003" / "unc0.pfm", np.ones((4, 4), np.float32))
    args = ["eval", "--data", str(data), "--predictions", str(bad), "--limit", "1", "--out", str(tmp_path / "b")]
    assert main(args) == 2


def test_compare_and_pool_carry_the_confidence_figures(data: Path, tmp_path: Path) -> None:
    methods = {"true": noisy("true"), "flat": noisy("flat")}
    for k in (0, 1):
        compare(data, methods, tmp_path / f"cmp{k}")
    saved = json.loads((tmp_path / "cmp0" / "comparison.json").read_text())
    assert saved["methods"]["true"]["confidence"]["calibration"]["fitted"]
    row = saved["paired"]["confidence"]["true: uncertainty - flat: uncertainty"]["all"]
    assert row["mean"] < 0 and row["real"]  # the true spread ranks closer to the oracle than a constant one
    # A constant map ranks nothing: its AURG is 0 exactly (ties count at their mean error).
    flat = saved["methods"]["flat"]["mean"]["confidence"]["uncertainty"]["all"]
    assert flat["aurg_px"] == pytest.approx(0.0, abs=1e-12)
    table = (tmp_path / "cmp0" / "comparison.md").read_text()
    assert "### AUSE differences on the same samples" in table and "| flat: uncertainty | " in table
    assert (tmp_path / "cmp0" / "reliability.png").is_file() and saved["confidence_figures"]["reliability"]
    args = ["pool", str(tmp_path / "cmp0"), str(tmp_path / "cmp1"), "--out", str(tmp_path / "pool")]
    assert main(args) == 0
    pooled = json.loads((tmp_path / "pool" / "pooled.json").read_text())
    aurg = pooled["confidence"]["true"]["uncertainty"]["all"]["AURG px"]
    assert aurg["interval"]["seeds"] == 2 and aurg["per_seed"][0] == pytest.approx(aurg["per_seed"][1])
    assert "## Confidence, pooled" in (tmp_path / "pool" / "pooled.md").read_text()


def test_the_distribution_of_uniform_scores_has_the_uniform_spread_and_entropy() -> None:
    levels = 33  # max_disp 32: levels 0..32
    score = torch.zeros(1, 1, 32 // 4 + 1, 4, 6)
    out = distribution_of_scores(score, (16, 24), 0, 32)
    assert torch.allclose(out["mean"], torch.tensor(16.0))
    assert torch.allclose(out["std"], torch.tensor(math.sqrt((levels**2 - 1) / 12.0)))
    assert torch.allclose(out["entropy"], torch.tensor(math.log(levels)))
    # A peaked score: nearly all mass on one level, spread and entropy near 0; both paths (banded, whole) agree.
    peaked = torch.full((1, 1, 9, 4, 6), -60.0)
    peaked[:, :, 3] = 0.0  # quarter level 3 = disparity 12
    for size in ((16, 24), (15, 24)):
        out = distribution_of_scores(peaked, size, 0, 32)
        assert torch.allclose(out["mean"], torch.tensor(12.0), atol=1e-3)
        assert float(out["std"].max()) < 0.05 and float(out["entropy"].max()) < 0.05


def test_the_network_distribution_mean_is_its_disparity() -> None:
    torch.manual_seed(0)
    model = SDMNet(TINY_MODEL).eval()
    left, right = torch.rand(1, 1, 30, 50), torch.rand(1, 1, 30, 50)
    with torch.inference_mode():
        disp = model(left, right)
        out = model.distribution(left, right)
    assert out["mean"].shape == disp.shape == out["std"].shape
    assert float((out["mean"] - disp).abs().max()) < 1e-3
    assert float(out["std"].min()) >= 0.0 and float(out["entropy"].max()) <= math.log(17) + 1e-4


def test_spread_lr_is_the_spread_plus_the_two_views_disagreement() -> None:
    from sdmnet.evaluation.inference import Predictor
    from sdmnet.evaluation.stereo_confidence import left_right_difference

    torch.manual_seed(0)
    predictor = Predictor(SDMNet(TINY_MODEL), {}, torch.device("cpu"))
    rng = np.random.default_rng(5)
    left, right = (rng.random((30, 50), dtype=np.float32) for _ in range(2))
    disp, maps = predictor.predict_uncertain(left, right)
    assert list(maps) == ["spread_lr", "spread", "entropy"] == list(predictor.uncertainty_measures)
    assert float(np.abs(disp - predictor(left, right)).max()) < 1e-3
    d_right = np.fliplr(predictor(np.fliplr(right).copy(), np.fliplr(left).copy()))
    lr = left_right_difference(disp, d_right)
    finite = np.isfinite(lr)
    assert 0 < finite.mean() < 1  # the border whose match leaves the right image takes the largest disagreement
    expected = maps["spread"] + np.where(finite, lr, lr[finite].max())
    np.testing.assert_allclose(maps["spread_lr"], expected, atol=1e-3)


def test_a_callables_negative_or_nan_spread_is_one_line_and_writes_nothing(data: Path, tmp_path: Path) -> None:
    """It was scored as it was: a spread in px below 0 widens no interval and ranks pixels backwards."""
    from sdmnet.evaluation.methods import EvalError

    for value, shown in ((-0.5, "-0.5"), (float("nan"), "nan")):

        def predict(left: np.ndarray, right: np.ndarray, calib: object, value: float = value):
            spread = np.ones(left.shape, np.float32)
            spread[3, 4] = value
            return truth(left.shape), spread

        with pytest.raises(EvalError) as raised:
            evaluate(data, predict, tmp_path / "eval", name="bad")
        assert str(raised.value) == (
            "bad (its returned uncertainty): 1 pixels of the uncertainty map are NaN, infinite or negative where the "
            f"disparity is finite (first at row 3, col 4: {shown}); allowed: a spread in px, finite and >= 0 "
            "wherever the disparity is finite"
        )
        assert not (tmp_path / "eval").exists()


class Shifted:
    """A flat 10 px map whose ``predict_uncertain`` pass gives ``shift`` px more on its first ``n`` pixels (row
    order): as a second regression pass whose rounding moves the border fill's source by a column there."""

    name = "shifted"

    def __init__(self, n: int, shift: float = 0.07) -> None:
        self.n, self.shift = n, shift

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: object = None) -> np.ndarray:
        return np.full(left.shape, 10.0, np.float32)

    def predict_uncertain(self, left, right, calib=None, right_disparity=None):
        disp = self(left, right).ravel()
        disp[: self.n] += self.shift
        return disp.reshape(left.shape), {"spread": np.ones(left.shape, np.float32)}


def test_the_uncertain_pass_may_differ_on_a_few_pixels_only() -> None:
    from types import SimpleNamespace

    from sdmnet.evaluation.scoring import uncertainty_maps

    image = np.zeros((20, 50), np.float32)  # 1000 pixels: 0.5 % of them is 5
    sample = SimpleNamespace(left=image, right=image, calib=None, name="s")
    scored = np.full(image.shape, 10.0, np.float32)
    maps = uncertainty_maps(Shifted(5), sample, scored, None)  # 5 of 1000 flipped by 0.07 px: the same network
    np.testing.assert_array_equal(maps["spread"], 1.0)
    with pytest.raises(EvalError, match=re.escape("shifted: predict_uncertain gives another disparity than the method "
                                                  "on s (0.60 % of the pixels differ by more than 1e-3 px, by up to "
                                                  "0.07 px; allowed: 0.5 %, by up to 1 px)")):  # fmt: skip
        uncertainty_maps(Shifted(6), sample, scored, None)
    with pytest.raises(EvalError, match=re.escape("(0.10 % of the pixels differ by more than 1e-3 px, by up to 50 px")):
        uncertainty_maps(Shifted(1, shift=50.0), sample, scored, None)  # one pixel, but far off: another map
    assert uncertainty_maps(Shifted(1000, shift=9e-4), sample, scored, None)  # rounding everywhere is the same map

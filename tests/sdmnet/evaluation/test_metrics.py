"""Metrics against hand-computed values on small arrays (masks, inf labels, KITTI's relative rule)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from sdmnet.data.masks import label_masks
from sdmnet.evaluation.methods import EvalError
from sdmnet.evaluation.metrics import (
    DEFINITIONS,
    depth_metrics,
    disparity_metrics,
    fill_invalid,
    mean_scores,
    reconstruction_scores,
    score_sample,
    warp_x,
)

INF = np.inf
# Errors at the five labelled pixels: 0.5, 0, (no label), 3.5, 4.5, 0.
GT = np.array([[1.0, 2.0, INF], [4.0, 100.0, 10.0]])
PRED = np.array([[1.5, 2.0, 0.0], [0.5, 95.5, 10.0]])
NOCC = np.array([[255, 255, 255], [128, 255, 0]], dtype=np.uint8)
VESSEL = np.array([[0, 1, 1], [0, 2, 0]], dtype=np.uint8)


def test_all_mask_hand_values() -> None:
    m = disparity_metrics(PRED, GT, np.isfinite(GT))
    assert m["pixels"] == 5
    assert m["mae_px"] == pytest.approx(8.5 / 5)
    assert m["rmse_px"] == pytest.approx(math.sqrt((0.25 + 12.25 + 20.25) / 5))
    # Signed: +0.5, 0, -3.5, -4.5, 0.
    assert m["bias_px"] == pytest.approx(-7.5 / 5)
    # 0.5 is not "more than 0.5": strict thresholds like KITTI and Middlebury.
    assert m["bad_0.5_pct"] == pytest.approx(40.0)
    assert m["bad_1_pct"] == pytest.approx(40.0)
    assert m["bad_3_pct"] == pytest.approx(40.0)
    # KITTI 2015 D1: 3.5 px at d=4 is bad; 4.5 px at d=100 is under 5 % (5 px), so not bad.
    assert m["d1_pct"] == pytest.approx(20.0)
    assert m["density_pct"] == pytest.approx(100.0)


def test_each_bad_threshold_counts_its_own_band() -> None:
    # One error in each band: 0.3 (under every threshold), 0.7, 1.5, 2.5, 3.5 (over every one): bad-t counts
    # 4, 3, 2 and 1 of the 5 pixels for t = 0.5, 1, 2, 3, so that swapped or shifted thresholds show.
    gt = np.full(5, 10.0)
    pred = gt + np.array([0.3, -0.7, 1.5, -2.5, 3.5])
    m = disparity_metrics(pred, gt, np.ones(5, bool))
    assert [m[f"bad_{t}_pct"] for t in ("0.5", "1", "2", "3")] == pytest.approx([80.0, 60.0, 40.0, 20.0])


def test_depth_metrics_by_hand_leave_out_disparities_behind_the_cameras() -> None:
    # f b = 1000 px mm, doffs = 2 px: Z = 1000 / (d + 2). Pixel 0: d_gt 8 (Z 100), d_pred 18 (Z 50): 50 mm off.
    # Pixel 1: d_gt 3 (Z 200), d_pred 2 (Z 250): 50 mm. Pixel 2: d_gt 0.5 (Z 400), d_pred 0.5 exact: 0 mm.
    # Pixel 3: d_pred = -doffs - 1 (d + doffs < 0: no depth) is left out, so 3 of 4 pixels are valid.
    pred = np.array([18.0, 2.0, 0.5, -3.0])
    gt = np.array([8.0, 3.0, 0.5, 6.0])
    m = depth_metrics(pred, gt, 1000.0, 2.0)
    assert m["depth_valid_pct"] == pytest.approx(75.0)
    assert m["depth_mae_mm"] == pytest.approx(100.0 / 3)
    assert m["depth_rmse_mm"] == pytest.approx(math.sqrt(2 * 50.0**2 / 3))
    assert depth_metrics(np.array([-5.0]), np.array([1.0]), 1000.0, 2.0) == {
        "depth_mae_mm": None,
        "depth_rmse_mm": None,
        "depth_valid_pct": 0.0,
    }


def test_masks_nocc_and_vessel() -> None:
    masks = label_masks(GT, mask_nocc=NOCC, vessel=VESSEL)
    assert masks["nocc"].tolist() == [[True, True, False], [False, True, False]]
    # (0, 2) is a vessel pixel without a label: not scored.
    assert masks["vessel"].tolist() == [[False, True, False], [False, True, False]]
    result = score_sample(PRED, GT, masks)
    assert result["masks"]["nocc"]["mae_px"] == pytest.approx((0.5 + 0.0 + 4.5) / 3)
    assert result["masks"]["vessel"]["mae_px"] == pytest.approx(2.25)
    assert result["masks"]["vessel"]["bad_3_pct"] == pytest.approx(50.0)
    assert result["kitti2012"]["out_noc_3px_pct"] == pytest.approx(100.0 / 3)
    assert result["kitti2012"]["out_all_3px_pct"] == pytest.approx(40.0)
    # Flat map at the label median (4): errors 3, 2, 0, 96, 6 on all; 3, 2, 96 on nocc.
    assert result["reference_flat"]["all"]["mae_px"] == pytest.approx(107 / 5)
    assert result["reference_flat"]["nocc"]["mae_px"] == pytest.approx(101 / 3)


def test_perfect_prediction_scores_zero_and_offset_scores_k() -> None:
    rng = np.random.default_rng(0)
    gt = rng.uniform(5, 40, size=(16, 24))
    gt[0, :5] = INF
    masks = label_masks(gt, mask_nocc=np.full(gt.shape, 255, np.uint8), vessel=(gt > 20).astype(np.uint8))
    perfect = score_sample(np.where(np.isfinite(gt), gt, 0.0), gt, masks, focal_baseline=5000.0, doffs=10.0)
    for figures in perfect["masks"].values():
        for key in (
            "mae_px",
            "rmse_px",
            "bias_px",
            "bad_0.5_pct",
            "bad_3_pct",
            "d1_pct",
            "depth_mae_mm",
            "depth_rmse_mm",
        ):
            assert figures[key] == 0.0
    for k in (0.25, 2.0):
        off = score_sample(gt + k, gt, masks)
        for figures in off["masks"].values():
            assert figures["mae_px"] == pytest.approx(k)
            assert figures["rmse_px"] == pytest.approx(k)
            assert figures["bias_px"] == pytest.approx(k)
        under = score_sample(gt - k, gt, masks)
        for figures in under["masks"].values():
            assert figures["bias_px"] == pytest.approx(-k)


def test_depth_error_through_calib() -> None:
    gt = np.array([[10.0, 20.0]])
    pred = np.array([[10.0, 25.0]])
    m = disparity_metrics(pred, gt, np.ones_like(gt, bool), focal_baseline=1000.0, doffs=5.0)
    # Z = 1000 / (d + 5): 1000/25 = 40 mm true, 1000/30 = 33.33 mm predicted.
    assert m["depth_mae_mm"] == pytest.approx((40.0 - 1000.0 / 30.0) / 2)
    assert m["depth_rmse_mm"] == pytest.approx(math.sqrt((40.0 - 1000.0 / 30.0) ** 2 / 2))
    assert m["depth_valid_pct"] == 100.0


def test_fill_invalid_background_interpolation() -> None:
    disp = np.array([[1.0, np.nan, np.nan, 5.0, INF, 3.0], [np.nan, 2.0, 4.0, 4.0, 4.0, np.nan]])
    filled = fill_invalid(disp)
    assert filled.tolist() == [[1, 1, 1, 5, 3, 3], [2, 2, 4, 4, 4, 4]]
    m = disparity_metrics(disp, np.full(disp.shape, 3.0), np.ones(disp.shape, bool))
    assert m["density_pct"] == pytest.approx(100.0 * 7 / 12)


def test_empty_mask_is_none_and_mean_skips_it() -> None:
    a = score_sample(PRED, GT, label_masks(GT, vessel=VESSEL))
    b = score_sample(PRED, GT, label_masks(GT, vessel=np.zeros_like(VESSEL)))
    assert b["masks"]["vessel"]["mae_px"] is None
    mean = mean_scores([a, b])
    assert mean["masks"]["vessel"]["mae_px"] == pytest.approx(2.25)
    assert mean["masks"]["vessel"]["n"] == 1
    assert mean["masks"]["all"]["n"] == 2


def test_warp_convention_and_reconstruction() -> None:
    rng = np.random.default_rng(1)
    right = rng.uniform(0.1, 0.9, size=(20, 40))
    # Half-pixel shift: the mean of two neighbours.
    warped, inside = warp_x(right, np.full(right.shape, 0.5))
    assert warped[3, 10] == pytest.approx(0.5 * (right[3, 10] + right[3, 11]))
    assert not inside[:, -1].any() and inside[:, :-1].all()
    # Left view sees x_left = x_right + 3: left(x) = right(x - 3).
    d = 3
    left = np.zeros_like(right)
    left[:, d:] = right[:, :-d]
    scores = reconstruction_scores(left, right, np.full(left.shape, float(d)))
    assert scores["ssim_left"] == pytest.approx(1.0)
    assert scores["l1_left"] == pytest.approx(0.0, abs=1e-9)
    brighter = reconstruction_scores(np.clip(left + 0.1, 0, 1), right, np.full(left.shape, float(d)))
    assert brighter["l1_left"] == pytest.approx(25.5)  # 0.1 on the 0-255 scale


def test_reconstruction_both_views_matches_hand_shift() -> None:
    rng = np.random.default_rng(2)
    base = rng.uniform(0, 1, size=(24, 48))
    d = 4
    left, right = base[:, :-d], base[:, d:]
    scores = reconstruction_scores(left, right, np.full(left.shape, float(d)), np.full(left.shape, float(d)))
    assert scores["ssim"] == pytest.approx(1.0)
    assert scores["l1"] == pytest.approx(0.0, abs=1e-9)
    wrong = reconstruction_scores(left, right, np.zeros(left.shape), np.zeros(left.shape))
    assert wrong["l1"] == pytest.approx(255.0 * np.abs(left - right).mean())


def test_bad_input_and_definitions() -> None:
    with pytest.raises(ValueError, match="shapes differ"):
        disparity_metrics(np.zeros((2, 2)), np.zeros((2, 3)), np.ones((2, 3), bool))
    with pytest.raises(ValueError, match="finite label"):
        disparity_metrics(PRED, GT, np.ones(GT.shape, bool))
    m = disparity_metrics(PRED, GT, np.isfinite(GT), focal_baseline=1.0)
    assert set(m) <= set(DEFINITIONS)


def test_inputs_the_figures_cannot_mean_anything_for_are_one_eval_error_line() -> None:
    """Shapes, unlabelled mask pixels, a mask set without ``all``, images of another size or colour, and a depth
    product that is negative or NaN: each one line naming what was given, never a figure that reads as real."""
    with pytest.raises(EvalError, match=re.escape("shapes differ: prediction (2, 2), label (2, 3), mask (2, 3)")):
        disparity_metrics(np.zeros((2, 2)), np.zeros((2, 3)), np.ones((2, 3), bool))
    holed = GT.copy()
    holed[1, 1] = np.nan
    with pytest.raises(
        EvalError, match=re.escape("the mask holds 2 pixels without a finite label (first at (0, 2): inf)")
    ):
        disparity_metrics(PRED, holed, np.ones(GT.shape, bool))
    for value in (-300.0, float("nan"), 0.0, True):
        with pytest.raises(EvalError, match=re.escape(f"focal_baseline = {value!r}: allowed: focal_px * baseline_mm")):
            disparity_metrics(PRED, GT, np.isfinite(GT), focal_baseline=value)
    with pytest.raises(EvalError, match=re.escape("doffs = nan: allowed: a finite number of px")):
        depth_metrics(np.ones(3), np.ones(3), 100.0, float("nan"))
    with pytest.raises(EvalError, match=re.escape("masks = ['vessel']: no 'all' mask (every labelled pixel)")):
        score_sample(PRED, GT, {"vessel": label_masks(GT, vessel=VESSEL)["vessel"]})
    vessel_too = score_sample(PRED, GT, {"all": np.isfinite(GT), "vessel": label_masks(GT, vessel=VESSEL)["vessel"]})
    assert vessel_too["masks"]["vessel"]["mae_px"] == pytest.approx(4.5 / 2)  # pixels (0, 1) and (1, 1)
    image = np.linspace(0.0, 1.0, 24).reshape(4, 6)
    message = "reconstruction scores: left (4, 6), right (4, 6), disparity (4, 5); allowed: (H, W) grey images"
    with pytest.raises(EvalError, match=re.escape(message)):
        score_sample(np.ones((4, 5)), None, left=image, right=image)
    colour = np.repeat(image[..., None], 3, axis=2)
    with pytest.raises(EvalError, match=re.escape("reconstruction scores: left (4, 6, 3), right (4, 6, 3)")):
        reconstruction_scores(colour, colour, np.ones((4, 6)))
    with pytest.raises(EvalError, match=re.escape("warp_x: image (4, 6) and shift (4, 5)")):
        warp_x(image, np.zeros((4, 5)))

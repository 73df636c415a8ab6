"""The oracle references: the least-squares plane equals numpy's lstsq and is scored per mask in every evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from sdmnet.data.masks import label_masks
from sdmnet.evaluation.metrics import score_sample
from sdmnet.evaluation.oracles import fit_plane, plane_map


def synthetic_label(seed: int = 0) -> np.ndarray:
    """A tilted plane plus a bump and noise, with a block of missing labels (inf)."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:40, 0:64]
    disp = 20.0 + 0.07 * cols - 0.03 * rows + 2.0 * np.exp(-((cols - 30) ** 2 + (rows - 20) ** 2) / 50.0)
    disp = disp + rng.normal(0.0, 0.2, disp.shape)
    disp[5:12, 40:55] = np.inf
    return disp


def test_plane_equals_numpy_lstsq() -> None:
    disp = synthetic_label()
    rows, cols = np.nonzero(np.isfinite(disp))
    design = np.stack([cols, rows, np.ones_like(cols)], axis=1).astype(np.float64)
    expected, *_ = np.linalg.lstsq(design, disp[rows, cols], rcond=None)
    assert fit_plane(disp) == pytest.approx(tuple(expected), rel=1e-9, abs=1e-9)
    plane = plane_map(disp)
    assert plane[7, 3] == pytest.approx(expected[0] * 3 + expected[1] * 7 + expected[2], rel=1e-12)


def test_plane_is_exact_on_a_plane_and_flat_on_degenerate_labels() -> None:
    rows, cols = np.mgrid[0:10, 0:20]
    disp = 4.0 + 0.5 * cols + 0.25 * rows
    assert fit_plane(disp) == pytest.approx((0.5, 0.25, 4.0))
    one_row = np.full((10, 20), np.inf)
    one_row[3, :] = 7.0  # collinear pixels: no tilt across rows can be fitted
    assert fit_plane(one_row) == (0.0, 0.0, 7.0)
    assert np.isnan(fit_plane(np.full((4, 4), np.inf))[2])


def test_score_sample_reports_the_plane_per_mask() -> None:
    disp = synthetic_label(1)
    vessel = np.zeros(disp.shape, dtype=np.uint8)
    vessel[18:22, 10:50] = 1
    masks = label_masks(disp, vessel=vessel)
    scores = score_sample(np.zeros(disp.shape), disp, masks)
    # by hand: one numpy lstsq plane through every label of the sample, its residuals averaged over each mask
    rows, cols = np.nonzero(np.isfinite(disp))
    design = np.stack([cols, rows, np.ones_like(cols)], axis=1).astype(np.float64)
    (a, b, c), *_ = np.linalg.lstsq(design, disp[rows, cols], rcond=None)
    yy, xx = np.mgrid[0 : disp.shape[0], 0 : disp.shape[1]]
    residual = np.abs(a * xx + b * yy + c - disp)
    assert set(masks) == {"all", "vessel"}  # no occlusion mask given
    for name, mask in masks.items():
        scored = mask & np.isfinite(disp)
        assert scores["reference_plane"][name]["mae_px"] == pytest.approx(residual[scored].mean(), rel=1e-9)
        assert scores["reference_plane"][name]["bad_1_pct"] == pytest.approx(100 * (residual[scored] > 1).mean())
    # The plane knows the tilt the flat map does not: it is the stronger reference on all pixels.
    assert scores["reference_plane"]["all"]["mae_px"] < scores["reference_flat"]["all"]["mae_px"]

"""Uncertainty scores against hand-computed values: sparsification with ties, AUSE/AURG, conformal calibration,
interval coverage, and the two figures."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from render.formats import read_png
from sdmnet.evaluation.confidence import (
    CONFIDENCE_DEFINITIONS,
    RELIABILITY_LEVELS,
    SPARSIFICATION_STEPS,
    calibration_residuals,
    confidence_scores,
    coverage,
    fit_calibration,
    gaussian_z,
    mean_curves,
    oracle_curve,
    sparsification_curve,
    sparsification_scores,
)
from sdmnet.evaluation.confidence_figures import PALETTE, reliability_figure, sparsification_figure
from sdmnet.evaluation.errors import EvalError
from sdmnet.evaluation.figures import write_rgb
from sdmnet.evaluation.metrics import disparity_metrics

ERR = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
UNC = np.array([5.0, 1.0, 4.0, 2.0, 3.0])


# ------------------------------------------------------------------------------------- sparsification
def test_hand_curve_removes_one_pixel_per_step() -> None:
    # steps = n: step k removes k pixels, most uncertain first: errors 1 (u 5), 3 (u 4), 5 (u 3), 4 (u 2).
    curve = sparsification_curve(ERR, UNC, steps=5)
    np.testing.assert_allclose(curve, [3.0, 14 / 4, 11 / 3, 6 / 2, 2.0], rtol=0, atol=1e-12)
    # The oracle removes the largest errors first.
    np.testing.assert_allclose(oracle_curve(ERR, steps=5), [3.0, 2.5, 2.0, 1.5, 1.0], rtol=0, atol=1e-12)
    s = sparsification_scores(ERR, UNC, steps=5)
    auc = (3 + 3.5 + 11 / 3 + 3 + 2) / 5
    assert s["auc_px"] == pytest.approx(auc)
    assert s["oracle_auc_px"] == pytest.approx(2.0)
    assert s["random_auc_px"] == pytest.approx(3.0)
    assert s["ause_px"] == pytest.approx(auc - 2.0)
    assert s["aurg_px"] == pytest.approx(3.0 - auc)  # -1/30: this ranking is a little worse than chance
    assert s["curve"] == pytest.approx(list(curve)) and len(s["oracle_curve"]) == 5


def test_a_partly_removed_tie_group_counts_at_its_mean_error() -> None:
    err, unc = np.array([1.0, 2.0, 3.0, 4.0]), np.array([1.0, 1.0, 2.0, 2.0])
    # k=1 removes one of {3, 4} (u 2) at their mean 3.5: (10 - 3.5) / 3; k=3 removes one of {1, 2} at 1.5.
    np.testing.assert_allclose(sparsification_curve(err, unc, 4), [2.5, 6.5 / 3, 1.5, 1.5], rtol=0, atol=1e-12)
    # The pixel order does not matter.
    perm = np.array([3, 0, 2, 1])
    np.testing.assert_allclose(sparsification_curve(err[perm], unc[perm], 4), sparsification_curve(err, unc, 4))


def test_removed_counts_round_half_up_and_keep_one_pixel() -> None:
    # n = 5, steps = 2: k = 1 removes round(2.5) = 3 pixels, leaving errors 1 and 2.
    np.testing.assert_allclose(sparsification_curve(ERR, ERR, 2), [3.0, 1.5])
    # One pixel: never removed, the curve is flat at its error.
    np.testing.assert_allclose(sparsification_curve([2.5], [1.0]), np.full(SPARSIFICATION_STEPS, 2.5))
    assert sparsification_curve(ERR, UNC).shape == (SPARSIFICATION_STEPS,)


def test_non_finite_uncertainty_is_removed_first() -> None:
    err, unc = np.array([1.0, 2.0, 3.0]), np.array([np.nan, 1.0, 2.0])
    np.testing.assert_allclose(sparsification_curve(err, unc, 3), [2.0, 2.5, 2.0])
    np.testing.assert_allclose(sparsification_curve(err, [-np.inf, 1.0, 2.0], 3), [2.0, 2.5, 2.0])


def test_perfect_ranking_has_zero_ause() -> None:
    err = np.random.default_rng(1).gamma(2.0, 1.0, 1000)
    s = sparsification_scores(err, 3.0 * err + 1.0)  # any increasing function of the error
    assert s["ause_px"] == pytest.approx(0.0, abs=1e-12)
    assert s["aurg_px"] == pytest.approx(s["random_auc_px"] - s["oracle_auc_px"])
    assert s["aurg_px"] > 0


@pytest.mark.parametrize(("n", "steps"), [(1000, 50), (7, 3), (101, 50), (3, 50)])
def test_constant_uncertainty_gives_the_random_curve(n: int, steps: int) -> None:
    err = np.random.default_rng(n).exponential(1.0, n)
    s = sparsification_scores(err, np.full(n, 0.7), steps)
    np.testing.assert_allclose(s["curve"], np.full(steps, err.mean()), rtol=0, atol=1e-12)
    assert s["aurg_px"] == pytest.approx(0.0, abs=1e-12)
    assert s["ause_px"] == pytest.approx(s["random_auc_px"] - s["oracle_auc_px"])


def test_reversed_ranking_is_worse_than_chance() -> None:
    err = np.random.default_rng(2).exponential(1.0, 500)
    s = sparsification_scores(err, -err)
    assert s["aurg_px"] < 0
    assert s["curve"][-1] > s["curve"][0]
    assert sparsification_curve(err, -err, steps=500)[-1] == pytest.approx(err.max())  # kept to the end


def test_empty_input_and_bad_input() -> None:
    s = sparsification_scores(np.zeros(0), np.zeros(0))
    assert {k: s[k] for k in ("auc_px", "ause_px", "aurg_px", "random_auc_px", "oracle_auc_px")} == dict.fromkeys(
        ("auc_px", "ause_px", "aurg_px", "random_auc_px", "oracle_auc_px")
    )
    assert s["curve"] == [] and s["oracle_curve"] == []
    with pytest.raises(EvalError, match="at least one pixel"):
        sparsification_curve(np.zeros(0), np.zeros(0))
    with pytest.raises(EvalError, match="differ in length"):
        sparsification_curve(ERR, UNC[:3])
    with pytest.raises(EvalError, match="finite"):
        sparsification_curve([1.0, np.nan], [1.0, 2.0])


def test_a_million_pixels_in_well_under_a_second() -> None:
    rng = np.random.default_rng(3)
    err, unc = rng.random(1_000_000), np.round(rng.random(1_000_000), 3)  # many ties
    start = time.perf_counter()
    sparsification_curve(err, unc)
    assert time.perf_counter() - start < 1.0


def test_mean_curves_skip_empty_samples() -> None:
    samples = [{"curve": [1.0, 2.0], "oracle_curve": [0.0, 1.0]}, {"curve": [], "oracle_curve": []}]
    samples.append({"curve": [3.0, 4.0], "oracle_curve": [2.0, 1.0]})
    assert mean_curves(samples) == ([2.0, 3.0], [1.0, 1.0])
    assert mean_curves([{"curve": [], "oracle_curve": []}]) == ([], [])
    with pytest.raises(EvalError, match="differ in length"):
        mean_curves([samples[0], {"curve": [1.0], "oracle_curve": [1.0]}])


# ------------------------------------------------------------------------------------------ intervals
def test_gaussian_z() -> None:
    assert gaussian_z(0.95) == pytest.approx(1.959964, abs=1e-6)
    assert gaussian_z(0.68) == pytest.approx(0.994458, abs=1e-6)
    with pytest.raises(EvalError):
        gaussian_z(1.0)


def test_conformal_rank_rule_by_hand() -> None:
    # r = 1..9 over two pairs; n = 9: p = 0.5 -> ceil(5) = 5th; 0.9 -> ceil(9) = 9th; 0.95 -> ceil(9.5) = 10 > 9.
    errs = [np.array([2.0, 4.0, 6.0, 8.0]), np.array([5.0, 6.0, 7.0, 8.0, 9.0, 1.0, 2.0, np.nan])]
    uncs = [np.array([2.0, 2.0, 2.0, 2.0]), np.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0, np.inf, 1.0])]
    scales = fit_calibration(errs, uncs, levels=(0.1, 0.5, 0.9, 0.95))
    assert scales == {"0.1": 1.0, "0.5": 5.0, "0.9": 9.0, "0.95": math.inf}
    assert set(fit_calibration(errs, uncs)) == {f"{p:g}" for p in RELIABILITY_LEVELS}
    with pytest.raises(EvalError, match="no calibration pixel"):
        fit_calibration([np.array([1.0])], [np.array([0.0])])


def test_conformal_scale_of_a_gaussian() -> None:
    rng = np.random.default_rng(4)
    s, u = 0.7, rng.uniform(0.5, 2.0, 200_000)
    err = np.abs(rng.normal(0.0, s * u))
    scales = fit_calibration([err[:100_000], err[100_000:]], [u[:100_000], u[100_000:]])
    assert scales["0.95"] == pytest.approx(1.959964 * s, rel=0.02)
    assert scales["0.68"] == pytest.approx(0.994458 * s, rel=0.02)


def test_coverage_by_hand() -> None:
    err, unc = np.array([0.0, 1.0, 2.0, 3.0]), np.array([1.0, 1.0, 1.0, np.nan])
    assert coverage(err, unc, 2.0) == pytest.approx(100.0)  # 2 <= 2 is covered; nan u is an infinite interval
    assert coverage(err, unc, 1.5) == pytest.approx(75.0)
    assert coverage(err, unc, 0.0) == pytest.approx(25.0)  # only the zero error; 0 * inf covers nothing
    assert coverage(np.zeros(0), np.zeros(0), 1.0) is None


def test_calibration_residuals_fill_and_keep_labelled_pixels() -> None:
    pred = np.array([[1.0, np.nan], [3.0, 4.0]])
    gt = np.array([[1.5, 2.0], [np.inf, 4.0]])
    unc = np.array([[0.1, 0.2], [0.3, 0.4]])
    err, u = calibration_residuals(pred, gt, unc)
    np.testing.assert_allclose(err, [0.5, 1.0, 0.0])  # the nan takes its row neighbour 1.0
    np.testing.assert_allclose(u, [0.1, 0.2, 0.4])


def _pair(rng: np.random.Generator, scale: float, shape=(120, 150)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A label plane, a spread map and a prediction off by N(0, (scale * u)^2)."""
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
    gt = 20.0 + 0.05 * xx + 0.02 * yy
    u = rng.uniform(0.2, 2.0, shape)
    return gt + rng.normal(0.0, scale * u), gt, u


def test_confidence_scores_calibrated_interval_covers_its_level() -> None:
    rng = np.random.default_rng(5)
    scale = 1.5  # the map is 1.5 times too confident
    pairs = [_pair(rng, scale) for _ in range(3)]
    residuals = [calibration_residuals(*pair) for pair in pairs]
    calib = {"sigma": fit_calibration([r[0] for r in residuals], [r[1] for r in residuals])}
    assert calib["sigma"]["0.95"] == pytest.approx(1.959964 * scale, rel=0.03)
    pred, gt, u = _pair(rng, scale)
    pred[5, 7:12] = np.nan  # filled the metrics' way
    masks = {"all": np.isfinite(gt), "vessel": np.zeros(gt.shape, bool)}
    out = confidence_scores(pred, gt, masks, {"sigma": u, "rank": u}, intervals=("sigma",), calibration=calib)
    fig = out["sigma"]["all"]
    assert fig["pixels"] == gt.size
    assert fig["calibrated"]["0.95"] == pytest.approx(95.0, abs=0.7)
    assert fig["calibrated"]["0.68"] == pytest.approx(68.0, abs=1.2)
    # Nominal 95 %: P(|Z| <= 1.96 / 1.5) = 2 Phi(1.3066) - 1 = 80.9 %.
    assert fig["nominal"]["0.95"] == pytest.approx(80.87, abs=1.0)
    assert set(fig["nominal"]) == {f"{p:g}" for p in RELIABILITY_LEVELS}
    assert fig["halfwidth_95_px"] == pytest.approx(calib["sigma"]["0.95"] * u.mean())
    assert fig["random_auc_px"] == pytest.approx(disparity_metrics(pred, gt, masks["all"])["mae_px"])
    assert fig["aurg_px"] > 0  # a spread map ranks its own errors better than chance
    # A measure not named in intervals has no interval figures; the empty mask gives None figures.
    assert "nominal" not in out["rank"]["all"] and out["rank"]["all"]["auc_px"] == fig["auc_px"]
    empty = out["sigma"]["vessel"]
    assert empty["pixels"] == 0 and empty["auc_px"] is None and empty["curve"] == []
    assert empty["halfwidth_95_px"] is None and set(empty["nominal"].values()) == {None}
    assert set(empty["calibrated"].values()) == {None}
    # Without calibration: only the nominal intervals, and the Gaussian half-width.
    plain = confidence_scores(pred, gt, masks, {"sigma": u}, intervals=("sigma",))["sigma"]["all"]
    assert "calibrated" not in plain and plain["halfwidth_95_px"] == pytest.approx(gaussian_z(0.95) * u.mean())


def test_confidence_scores_validate_their_inputs() -> None:
    pred, gt, u = _pair(np.random.default_rng(6), 1.0, shape=(4, 5))
    masks = {"all": np.isfinite(gt)}
    with pytest.raises(EvalError, match=r"map sigma \(4, 4\)"):
        confidence_scores(pred, gt, masks, {"sigma": u[:, :4]})
    with pytest.raises(EvalError, match="without an uncertainty map"):
        confidence_scores(pred, gt, masks, {"sigma": u}, intervals=("std",))
    gt[0, 0] = np.inf
    with pytest.raises(EvalError, match="without a finite label"):
        confidence_scores(pred, gt, {"all": np.ones(gt.shape, bool)}, {"sigma": u})


def test_every_figure_is_defined() -> None:
    pred, gt, u = _pair(np.random.default_rng(7), 1.0, shape=(10, 10))
    calib = {"sigma": fit_calibration([np.ones(5)], [np.ones(5)])}
    fig = confidence_scores(pred, gt, {"all": np.isfinite(gt)}, {"sigma": u}, intervals=("sigma",), calibration=calib)
    assert set(fig["sigma"]["all"]) <= set(CONFIDENCE_DEFINITIONS)
    assert all(isinstance(v, str) and v for v in CONFIDENCE_DEFINITIONS.values())


# -------------------------------------------------------------------------------------------- figures
def colour_pixels(img: np.ndarray, colour: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    return np.nonzero(np.all(img == np.array(colour, np.uint8), axis=2))


def test_sparsification_figure_draws_each_curve(tmp_path) -> None:
    down = list(np.linspace(1.0, 0.2, 50))
    one = sparsification_figure({"a": (down, down)}, "one")
    assert one.shape == (420, 640, 3) and one.dtype == np.uint8
    assert colour_pixels(one, PALETTE[0])[0].size > 100 and colour_pixels(one, PALETTE[1])[0].size == 0
    two = sparsification_figure({"a": (down, down), "b": (down[::-1], down[::-1])}, "two")
    assert colour_pixels(two, PALETTE[1])[0].size > 100
    # The falling curve lies high on the left and low on the right (image rows grow downwards).
    rows, cols = colour_pixels(one, PALETTE[0])
    plot = cols < 450
    left, right = plot & (cols < 190), plot & (cols > 330)
    assert rows[left].mean() < rows[right].mean()
    write_rgb(tmp_path / "s.png", two)
    np.testing.assert_array_equal(read_png(tmp_path / "s.png"), two)


def test_reliability_figure_puts_markers_at_their_levels() -> None:
    low = reliability_figure({"a": {"0.2": 20.0}}, "low")
    high = reliability_figure({"a": {"0.8": 80.0}}, "high")
    assert low.shape == (420, 640, 3) and low.dtype == np.uint8
    inside = low[45:355, 75:385].astype(int)  # the diagonal: grey pixels inside the plot box
    grey = (inside[..., 0] == inside[..., 1]) & (inside[..., 1] == inside[..., 2]) & (inside[..., 0] < 230)
    rows, cols = np.nonzero(grey & (np.abs(inside[..., 0] - 150) < 60))
    assert rows.size > 100 and np.all(np.abs((309 - rows) - cols) < 8)
    (r_low, c_low), (r_high, c_high) = colour_pixels(low, PALETTE[0]), colour_pixels(high, PALETTE[0])
    in_plot = c_low < 400, c_high < 400  # the legend swatch lies to the right of the plot
    assert c_high[in_plot[1]].mean() > c_low[in_plot[0]].mean() + 100
    assert r_high[in_plot[1]].mean() < r_low[in_plot[0]].mean() - 100
    both = reliability_figure({"a": {"0.2": 20.0, "0.8": 70.0}, "b": {"0.5": 50.0, "0.95": None}}, "both")
    assert colour_pixels(both, PALETTE[1])[0].size > 10

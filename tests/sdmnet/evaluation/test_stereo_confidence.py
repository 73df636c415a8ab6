"""Confidence measures of stereo matchers: left-right difference, SGBM's cost peak ratio and its own checks."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter
from stereo_fixtures import calib_for, textured_pair

from sdmnet.evaluation import sgbm
from sdmnet.evaluation.stereo_confidence import (
    REJECTED_OFFSET,
    ConfidentSGBM,
    left_right_difference,
    sgbm_cost_uncertainty,
    sgbm_rejected,
)
from sdmnet.matching import SGBMMatcher, SGBMParams

PARAMS = SGBMParams(ndisp_default=32)


# ------------------------------------------------------------------------------------ left-right difference
def test_left_right_difference_of_constant_maps() -> None:
    d_left = np.full((3, 10), 3.0)
    same = left_right_difference(d_left, np.full((3, 10), 3.0))
    assert same.dtype == np.float32 and same.shape == (3, 10)
    assert np.isinf(same[:, :3]).all()  # x - 3 < 0: no right pixel
    assert (same[:, 3:] == 0).all()
    off = left_right_difference(d_left, np.full((3, 10), 4.5))
    np.testing.assert_allclose(off[:, 3:], 1.5)
    assert np.isinf(off[:, :3]).all()


def test_left_right_difference_of_a_consistent_slanted_plane() -> None:
    # d_L(x) = 0.5 x + 2 sends x to x_r = 0.5 x - 2, where the same plane has d_R(x_r) = x_r + 4 = d_L(x).
    x = np.arange(20, dtype=np.float64)
    d_left = np.tile(0.5 * x + 2.0, (2, 1))
    d_right = np.tile(x + 4.0, (2, 1))
    out = left_right_difference(d_left, d_right)
    assert np.isinf(out[:, :4]).all()  # x_r < 0 for x < 4
    np.testing.assert_allclose(out[:, 4:], 0.0, atol=1e-6)  # x_r = 0 at x = 4, 7.5 at x = 19


def test_left_right_difference_interpolates_and_guards() -> None:
    # d_L = 2.5 everywhere, d_R(x) = x: d_R sampled at x - 2.5 is x - 2.5, so the difference is |5 - x|.
    width = 12
    x = np.arange(width, dtype=np.float64)
    d_right = np.tile(x, (2, 1))
    out = left_right_difference(np.full((2, width), 2.5), d_right)
    np.testing.assert_allclose(out[:, 3:], np.tile(np.abs(5.0 - x[3:]), (2, 1)), atol=1e-6)
    assert np.isinf(out[:, :3]).all()
    # x - d_L beyond W - 1 (a negative disparity) and a non-finite d_L are inf too.
    d_left = np.zeros((2, width))
    d_left[0, 5], d_left[1, 2] = -7.0, np.nan
    out = left_right_difference(d_left, d_right * 0.0)
    assert np.isinf(out[0, 5]) and np.isinf(out[1, 2])
    assert np.isfinite(np.delete(out.ravel(), [5, width + 2])).all()
    # A non-finite right value spoils the pixels that interpolate from it, and no others.
    d_right = np.zeros((1, width))
    d_right[0, 6] = np.inf
    out = left_right_difference(np.full((1, width), 2.5), d_right)
    assert np.isinf(out[0, [8, 9]]).all()  # x_r = 5.5 and 6.5 use column 6
    assert (out[0, [3, 4, 5, 6, 7, 10, 11]] == 2.5).all()
    exact = left_right_difference(np.full((1, width), 2.0), d_right)
    assert np.isinf(exact[0, 8]) and exact[0, 9] == 2.0 and exact[0, 7] == 2.0  # x_r = 6 exactly: only column 6


# ------------------------------------------------------------------------------------ the cost peak ratio
def _hand_costs(left_u8: np.ndarray, right_u8: np.ndarray, block: int, cap: int, ds: range) -> dict[int, np.ndarray]:
    """C(x, y, d) by loops: the mean over the block's pixels inside both images of |S_L - S_R| + |I_L - I_R| / 4."""

    def sobel(im: np.ndarray) -> np.ndarray:
        p = np.pad(im.astype(np.float64), 1, mode="edge")
        s = np.zeros(im.shape)
        for y in range(im.shape[0]):
            for x in range(im.shape[1]):
                s[y, x] = sum(w * (p[y + 1 + dy, x + 2] - p[y + 1 + dy, x]) for dy, w in ((-1, 1), (0, 2), (1, 1)))
        s[:, -1] = 0.0
        return np.clip(s, -cap, cap)

    sl, sr = sobel(left_u8), sobel(right_u8)
    il, ir = left_u8.astype(np.float64), right_u8.astype(np.float64)
    height, width = il.shape
    r = block // 2
    out = {}
    for d in ds:
        c = np.full((height, width), np.inf)
        for y in range(height):
            for x in range(width):
                if not 0 <= x - d <= width - 1:
                    continue
                terms = [
                    abs(sl[v, u] - sr[v, u - d]) + abs(il[v, u] - ir[v, u - d]) / 4
                    for v in range(y - r, y + r + 1)
                    for u in range(x - r, x + r + 1)
                    if 0 <= v < height and 0 <= u < width and 0 <= u - d < width
                ]
                c[y, x] = np.mean(terms)
        out[d] = c
    return out


def test_peak_ratio_matches_a_hand_computation() -> None:
    rng = np.random.default_rng(5)
    height, width = 5, 22
    left_u8 = rng.integers(0, 256, size=(height, width)).astype(np.uint8)
    right_u8 = rng.integers(0, 256, size=(height, width)).astype(np.uint8)
    params = SGBMParams(block_size=3, pre_filter_cap=31, ndisp_default=16)
    d_left = rng.uniform(-0.4, 15.4, size=(height, width))
    d_left[0, 0] = np.nan
    d_left[1, 1] = 20.0  # outside the window [0, 16)
    got = sgbm_cost_uncertainty(left_u8 / 255.0, right_u8 / 255.0, d_left, params)
    costs = _hand_costs(left_u8, right_u8, 3, 31, range(16))
    want = np.full((height, width), np.inf)
    for y in range(height):
        for x in range(width):
            if not np.isfinite(d_left[y, x]) or not 0 <= round(d_left[y, x]) < 16:
                continue
            ds = round(float(d_left[y, x]))
            chosen = costs[ds][y, x]
            others = [costs[d][y, x] for d in range(16) if abs(d - ds) >= 2]
            if np.isfinite(chosen):
                best = min(others)
                want[y, x] = 1.0 if not np.isfinite(best) else (chosen + 1e-3) / (best + 1e-3)
    assert np.isinf(got[0, 0]) and np.isinf(got[1, 1])
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    np.testing.assert_allclose(got[np.isfinite(want)], want[np.isfinite(want)], rtol=1e-5)


def test_peak_ratio_on_a_ramp() -> None:
    # left(x) = 10 + 2x, right(x') = 10 + 2(x' + 4): equal Sobel inside, grey difference 2 |d - 4|, so inside the
    # image C(d) = |d - 4| / 2: 0 at d* = 4 (the best alternative, d = 2 or 6, costs 1), and d* = 5 or 3 ties with
    # the best alternative (d = 3 or 5: ratio 1).
    width, s = 40, 4
    x = np.arange(width)
    left = np.tile(10 + 2 * x, (5, 1)) / 255.0
    right = np.tile(10 + 2 * (x + s), (5, 1)) / 255.0
    params = SGBMParams(block_size=3, ndisp_default=16)
    inner = np.s_[:, s + 8 : width - 3]

    def ratio(d: float) -> np.ndarray:
        return sgbm_cost_uncertainty(left, right, np.full(left.shape, d), params)[inner]

    np.testing.assert_allclose(ratio(4.2), 1e-3 / (1.0 + 1e-3), rtol=1e-4)
    np.testing.assert_allclose(ratio(5), 1.0, rtol=1e-5)
    np.testing.assert_allclose(ratio(3), 1.0, rtol=1e-5)
    np.testing.assert_allclose(ratio(7), (1.5 + 1e-3) / 1e-3, rtol=1e-4)  # d = 4 costs 0
    # A flat pair costs 0 everywhere: ratio 1.
    flat = np.full((5, width), 0.5)
    np.testing.assert_allclose(sgbm_cost_uncertainty(flat, flat, np.full(flat.shape, 6.0), params)[:, 6:], 1.0)


def test_peak_ratio_tells_the_true_shift_from_a_wrong_one() -> None:
    left, right, disp = textured_pair(48, 96, d0=5.0, slope=0.0, seed=1)
    pred = SGBMMatcher(PARAMS)(left, right)
    inner = np.s_[2:-2, 12:-4]
    assert np.median(np.abs(pred - disp)[inner]) < 0.1
    good = sgbm_cost_uncertainty(left, right, pred, PARAMS)
    assert good.shape == left.shape and good.dtype == np.float32
    assert (good[inner] < 0.5).mean() > 0.95
    truth = sgbm_cost_uncertainty(left, right, disp, PARAMS)
    assert np.isinf(truth[:, :5]).all() and np.isfinite(truth[:, 5:]).all()  # x - 5 < 0: no match in the right view
    assert (truth[inner] < 0.5).mean() > 0.95
    wrong = sgbm_cost_uncertainty(left, right, np.full(left.shape, 9.0), PARAMS)
    assert (wrong[inner] > 1).mean() > 0.95


# ------------------------------------------------------------------------------------ SGBM's own checks
def _occluded_pair(seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Background at 4 px, a foreground strip at 12 px on left columns [60, 90): left columns [52, 60) are
    background the strip hides in the right view."""
    rng = np.random.default_rng(seed)
    height, width = 40, 128

    def texture(w: int) -> np.ndarray:
        t = gaussian_filter(rng.uniform(size=(height, w)), 1.0)
        return 0.1 + 0.8 * (t - t.min()) / (t.max() - t.min())

    back, front = texture(width + 8), texture(30)
    left, right = back[:, :width].copy(), back[:, 4 : width + 4].copy()
    left[:, 60:90], right[:, 48:78] = front, front
    return left, right


def test_sgbm_rejects_the_occluded_band() -> None:
    left, right = _occluded_pair()
    rejected = sgbm_rejected(left, right, PARAMS)
    assert rejected.dtype == bool and rejected.shape == left.shape
    assert rejected[:, 52:60].mean() > 0.6  # 0.9 on this pair
    assert rejected[:, 10:48].mean() < 0.02 and rejected[:, 95:120].mean() < 0.02  # 0 on this pair
    unfilled = SGBMMatcher(SGBMParams(ndisp_default=32, fill=False))(left, right)
    np.testing.assert_array_equal(rejected, ~np.isfinite(unfilled))


# ------------------------------------------------------------------------------------ the matcher
def test_confident_sgbm_is_the_matcher_with_maps() -> None:
    left, right = _occluded_pair()
    calib = calib_for(128, 40, ndisp=24)
    for params in (PARAMS, SGBMParams(block_size=7, fill=False, prefilter_sigma_px=1.0)):
        model = ConfidentSGBM(params)
        assert model.name == "sgbm" and model.config == SGBMMatcher(params).config and model.params == params
        disp, maps = model.predict_uncertain(left, right, calib)
        expected = SGBMMatcher(params)(left, right, calib)
        assert disp.dtype == expected.dtype
        np.testing.assert_array_equal(disp, expected)
        np.testing.assert_array_equal(model(left, right, calib), expected)
        assert set(maps) == set(ConfidentSGBM.uncertainty_measures)
        np.testing.assert_array_equal(maps["cost"], sgbm_cost_uncertainty(left, right, disp, params, calib))
        rejected = sgbm_rejected(left, right, params, calib)
        assert rejected[:, 52:60].mean() > 0.5
        finite = np.isfinite(maps["cost"])
        np.testing.assert_allclose(maps["checks"][~rejected & finite], maps["cost"][~rejected & finite])
        np.testing.assert_allclose(
            maps["checks"][rejected & finite], maps["cost"][rejected & finite] + REJECTED_OFFSET, rtol=1e-6
        )
        # Ranked by "checks", every rejected pixel comes after every accepted one with a finite cost.
        assert maps["checks"][rejected].min() > maps["checks"][~rejected & finite].max()
    assert ConfidentSGBM.interval_measures == ()


def test_confident_sgbm_survives_the_tuning_record() -> None:
    model = sgbm._with_tuning(ConfidentSGBM(PARAMS), {"tuned": False, "reason": "test", "samples": []})
    assert isinstance(model, ConfidentSGBM) and model.config["tuning"]["reason"] == "test"
    left, right, _ = textured_pair(32, 64, d0=5.0, slope=0.0, seed=2)
    disp, maps = model.predict_uncertain(left, right)
    np.testing.assert_array_equal(disp, SGBMMatcher(PARAMS)(left, right))
    assert maps["cost"].shape == left.shape

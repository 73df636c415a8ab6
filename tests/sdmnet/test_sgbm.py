"""SGBM wrapper: known shifts, the search window, tuning and stored parameters."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from stereo_fixtures import calib_for, textured_pair, write_ours_dataset

from phantom.common.config import ConfigError
from sdmnet.readers import read_split
from sdmnet.sgbm import SGBMMatcher, SGBMParams, load_params, search_window, tune_sgbm, tuned_params


def test_known_slanted_shift() -> None:
    left, right, disp = textured_pair(48, 96, d0=6.0, slope=0.05, seed=3)
    pred = SGBMMatcher()(left, right, calib_for(96, 48, ndisp=16))
    assert pred.shape == disp.shape and np.isfinite(pred).all()
    err = np.abs(pred - disp)[:, 10:]  # the first columns have no match in the right view
    assert err.mean() < 0.35
    assert np.median(err) < 0.25


def test_search_window_from_calib_and_min_disparity() -> None:
    assert search_window(SGBMParams(), calib_for(96, 48, ndisp=40)) == (0, 48)  # OpenCV wants multiples of 16
    assert search_window(SGBMParams(min_disparity=4), None) == (4, 128)
    left, right, disp = textured_pair(48, 128, d0=10.0, slope=0.0, seed=4)
    shifted = SGBMMatcher(SGBMParams(min_disparity=4))(left, right, calib_for(128, 48, ndisp=16))
    assert np.abs(shifted - disp)[:, 24:].mean() < 0.35
    # A window [12, 28) cannot hold the true 10 px: the answer stays inside the window.
    outside = SGBMMatcher(SGBMParams(min_disparity=12, fill=False))(left, right, calib_for(128, 48, ndisp=16))
    finite = outside[np.isfinite(outside)]
    assert finite.size == 0 or (finite.min() >= 12 and finite.max() < 28)


def test_unfilled_marks_invalid_as_inf() -> None:
    left, right, _ = textured_pair(32, 64, seed=5)
    raw = SGBMMatcher(SGBMParams(fill=False, uniqueness=30))(left, right, calib_for(64, 32))
    assert np.isinf(raw).any()
    assert not np.isnan(raw).any()


def test_tuning_picks_the_grid_minimum_and_stores_it(tmp_path: Path) -> None:
    write_ours_dataset(tmp_path, (0, 2, 1))
    samples = read_split(tmp_path, "val")
    best, rows = tune_sgbm(samples, {"block_size": (3, 7), "uniqueness": (0, 10)})
    assert len(rows) == 4
    low = min(rows, key=lambda r: r["mae_px"])
    assert (best.block_size, best.uniqueness) == (low["block_size"], low["uniqueness"])
    params = tuned_params(tmp_path, None, None, tmp_path / "out")
    stored = json.loads((tmp_path / "sgbm_params.json").read_text())
    assert stored["tuned_on"]["split"] == "val" and stored["tuned_on"]["samples"] == 2
    assert load_params(tmp_path / "sgbm_params.json") == params
    # Once stored, the file is used as it is (no re-tuning).
    (tmp_path / "sgbm_params.json").write_text(json.dumps({"params": {"block_size": 9}}))
    assert tuned_params(tmp_path, None, None, tmp_path / "out").block_size == 9


def test_bad_parameters() -> None:
    with pytest.raises(ConfigError, match="block_size"):
        SGBMParams(block_size=4)
    with pytest.raises(ConfigError, match="p2_factor"):
        SGBMParams(p1_factor=32, p2_factor=8)
    with pytest.raises(ConfigError, match="unknown key 'blocksize'"):
        tune_sgbm([], {"blocksize": (3,)})


def test_gaussian_prefilter_helps_on_noisy_images() -> None:
    left, right, disp = textured_pair(48, 96, d0=6.0, slope=0.0, seed=6)
    rng = np.random.default_rng(7)
    noisy = [np.clip(im + rng.normal(0, 0.12, im.shape), 0, 1) for im in (left, right)]
    calib = calib_for(96, 48)
    raw = SGBMMatcher(SGBMParams(block_size=5))(*noisy, calib)
    smooth = SGBMMatcher(SGBMParams(block_size=5, prefilter_sigma_px=1.5))(*noisy, calib)
    assert np.abs(smooth - disp)[:, 10:].mean() < 0.8 * np.abs(raw - disp)[:, 10:].mean()

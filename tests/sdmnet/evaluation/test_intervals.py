"""Bootstrap intervals: nominal coverage on a known distribution, exact paired intervals, determinism."""

from __future__ import annotations

import re

import numpy as np
import pytest

from phantom.common.config import ConfigError
from sdmnet.evaluation.intervals import (
    Bootstrap,
    bootstrap_interval,
    flat_map_check,
    flat_map_warning,
    paired_differences,
    paired_interval,
)


def test_coverage_of_a_known_mean_is_near_nominal() -> None:
    # 200 seeded experiments of 30 draws from a normal distribution of mean 1. (The percentile bootstrap covers
    # less with few, skewed samples: measured 0.92 for 40 exponential draws, 0.87 for 8.)
    rng = np.random.default_rng(123)
    boot = Bootstrap(resamples=1000, seed=5)
    covered = 0
    for _ in range(200):
        interval = bootstrap_interval(rng.normal(1.0, 0.5, size=30), boot)
        covered += interval["lo"] <= 1.0 <= interval["hi"]
    assert 0.90 <= covered / 200 <= 0.99


def test_interval_is_seeded_and_holds_the_mean() -> None:
    values = np.random.default_rng(0).normal(1.0, 0.3, size=12)
    a = bootstrap_interval(values, Bootstrap(resamples=500, seed=1))
    assert a == bootstrap_interval(values, Bootstrap(resamples=500, seed=1))
    assert a != bootstrap_interval(values, Bootstrap(resamples=500, seed=2))
    assert a["mean"] == pytest.approx(values.mean()) and a["n"] == 12
    assert a["lo"] <= a["mean"] <= a["hi"]
    # The percentile bootstrap's width is about 2 * 1.96 standard errors of the mean.
    se = values.std(ddof=1) / np.sqrt(values.size)
    assert a["hi"] - a["lo"] == pytest.approx(2 * 1.96 * se, rel=0.3)


def test_missing_figures_drop_the_sample_and_empty_gives_none() -> None:
    assert bootstrap_interval([1.0, np.nan, 3.0])["n"] == 2
    assert bootstrap_interval([None, np.nan]) is None
    # With seeds: a sample missing in one seed is dropped for all seeds.
    assert bootstrap_interval([[1.0, 2.0, np.nan], [1.5, 2.5, 3.0]])["n"] == 2


def test_paired_interval_of_identical_and_offset_methods() -> None:
    a = np.random.default_rng(3).gamma(2.0, 0.2, size=25)
    same = paired_interval(a, a.copy())
    assert (same["mean"], same["lo"], same["hi"], same["real"]) == (0.0, 0.0, 0.0, False)
    shifted = paired_interval(a + 0.25, a)
    assert shifted["mean"] == pytest.approx(0.25) and shifted["real"]
    assert shifted["lo"] == pytest.approx(0.25) and shifted["hi"] == pytest.approx(0.25)
    # Two seeds x 25 samples: the seeds are resampled too, the offset stays exact.
    two = paired_interval(np.stack([a, 2 * a]) - 0.1, np.stack([a, 2 * a]))
    assert (two["lo"], two["hi"], two["seeds"]) == (pytest.approx(-0.1), pytest.approx(-0.1), 2)


def test_pairing_removes_what_the_methods_share() -> None:
    # Sample difficulty varies a lot, the two methods differ by a small constant plus little noise: only the
    # paired interval separates them; the unpaired intervals of the two means overlap.
    rng = np.random.default_rng(7)
    hard = rng.uniform(0.2, 3.0, size=20)
    a, b = hard + 0.05 + rng.normal(0, 0.01, 20), hard
    ia, ib = bootstrap_interval(a), bootstrap_interval(b)
    assert ia["lo"] < ib["hi"]
    assert paired_interval(a, b)["lo"] > 0.0


def test_paired_differences_per_mask_and_oracle() -> None:
    scores = [
        {"masks": {"all": {"mae_px": 1.0 + i, "bad_1_pct": 10.0}}, "reference_plane": {"all": {"mae_px": 0.5 + i}}}
        for i in range(5)
    ]
    rows = paired_differences([scores], [scores], Bootstrap(200), ["all"], group_b="reference_plane")
    assert rows["all"]["mae_px"]["mean"] == pytest.approx(0.5) and rows["all"]["mae_px"]["real"]
    assert rows["all"]["bad_1_pct"] is None  # the oracle has no bad-1 here: nothing to pair


def vessel_scores(method: list[float], flat: list[float | None]) -> list[dict]:
    """Per-sample score documents with only the vessel MAE of a method and of the flat-map oracle."""
    return [
        {"masks": {"vessel": {"mae_px": m}}, "reference_flat": {"vessel": {"mae_px": f}} if f is not None else {}}
        for m, f in zip(method, flat, strict=True)
    ]


def test_flat_map_check_flags_a_method_the_flat_map_matches() -> None:
    boot = Bootstrap(resamples=500)
    flat = [2.0, 2.4, 1.8, 2.2]
    # A collapsed run: the flat map's error on every sample.
    same = flat_map_check([vessel_scores(flat, flat)], boot)
    assert same["near_flat"] and same["mae_minus_flat_px"]["mean"] == pytest.approx(0.0)
    # One that learned the vessels: 1.5 px better on every sample.
    better = flat_map_check([vessel_scores([f - 1.5 for f in flat], flat)], boot)
    assert not better["near_flat"] and better["mae_minus_flat_px"]["mean"] == pytest.approx(-1.5)
    assert flat_map_warning("good", better) is None
    # Better on average, but not on every sample: -0.25 with differences -1.0, +0.5, -1.0, +0.5 is no real gain.
    mixed = flat_map_check([vessel_scores([1.0, 2.9, 0.8, 2.7], flat)], boot)
    assert mixed["mae_minus_flat_px"]["mean"] == pytest.approx(-0.25) and mixed["near_flat"]
    warning = flat_map_warning("run-7", mixed)
    assert warning.startswith("run-7 is not better than a flat map on the vessels") and "4 samples" in warning
    # Two seeds: one collapsed, one not; pooled, the interval over seeds reaches 0.
    pooled = flat_map_check([vessel_scores(flat, flat), vessel_scores([f - 1.5 for f in flat], flat)], boot)
    assert pooled["mae_minus_flat_px"]["mean"] == pytest.approx(-0.75) and pooled["near_flat"]
    # Data without a vessel mask (KITTI, Middlebury): no check.
    assert flat_map_check([vessel_scores([1.0, 1.0], [None, None])], boot) is None


def test_bootstrap_settings_are_checked_before_any_draw() -> None:
    """``level=95`` meant 95 %, ``resamples=2.5`` and ``seed=-1`` failed inside numpy: one ConfigError line each."""
    cases = [
        ({"level": 95}, "bootstrap level = 95: allowed: a fraction in (0, 1), e.g. 0.95 for a 95 % interval"),
        ({"level": float("nan")}, "bootstrap level = nan: allowed: a fraction in (0, 1)"),
        ({"resamples": 2.5}, "bootstrap resamples = 2.5: allowed: an integer >= 1"),
        ({"resamples": 0}, "bootstrap resamples = 0: allowed: an integer >= 1"),
        ({"resamples": 10**6}, "bootstrap resamples = 1000000: allowed: an integer >= 1 and <= 100000"),  # 800 MB
        ({"seed": -1}, "bootstrap seed = -1: allowed: an integer >= 0"),
        ({"seed": 1.5}, "bootstrap seed = 1.5: allowed: an integer >= 0"),
    ]
    for kwargs, message in cases:
        with pytest.raises(ConfigError, match=re.escape(message)):
            Bootstrap(**kwargs)
    wide = bootstrap_interval(np.arange(20.0), Bootstrap(resamples=400, seed=0, level=0.99))
    narrow = bootstrap_interval(np.arange(20.0), Bootstrap(resamples=400, seed=0, level=0.5))
    assert wide["mean"] == narrow["mean"] == pytest.approx(9.5)
    assert wide["lo"] < narrow["lo"] < 9.5 < narrow["hi"] < wide["hi"]

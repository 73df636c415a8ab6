"""Bootstrap intervals: nominal coverage on a known distribution, exact paired intervals, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from sdmnet.intervals import Bootstrap, bootstrap_interval, paired_differences, paired_interval


def test_coverage_of_a_known_mean_is_near_nominal() -> None:
    # 200 seeded experiments of 30 draws from a normal distribution of mean 1. (The percentile bootstrap covers
    # less with few, skewed samples: measured 0.92 for 40 exponential draws, 0.87 for 8; see the README.)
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

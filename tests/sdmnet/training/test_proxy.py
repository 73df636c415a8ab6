"""Proxy labels: the L1 to them by hand, and SGBM's confident labels on a pair shifted by a known integer."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter

from phantom.common.config import ConfigError
from sdmnet.config import LossConfig
from sdmnet.matching import SGBMMatcher
from sdmnet.training import proxy as proxy_module
from sdmnet.training.proxy import (
    confident_disparity,
    fill_border,
    fill_proxy,
    proxy_loss,
    proxy_params,
    sgbm_proxy,
    surface_fit,
)

H, W, SHIFT = 32, 64, 6


def shifted_pair(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Blurred noise in [0, 1]; left x shows what right x - SHIFT shows (right = base[:, SHIFT:])."""
    base = gaussian_filter(np.random.default_rng(seed).random((H, W + SHIFT)), 0.7)
    base = (base - base.min()) / (base.max() - base.min())
    as_t = lambda a: torch.from_numpy(a.astype(np.float32).copy())[None, None]  # noqa: E731
    return as_t(base[:, :W]), as_t(base[:, SHIFT : W + SHIFT])


def test_proxy_loss_by_hand_over_the_finite_labels() -> None:
    """Mean |d - p| over finite p only (NaN and inf skipped), gradient sign(d - p) / count there."""
    nan, inf = float("nan"), float("inf")
    disp = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]).view(1, 1, 2, 3).requires_grad_(True)
    proxy = torch.tensor([[nan, 2.5, 1.0], [4.0, inf, 7.0]]).view(1, 1, 2, 3)
    value = proxy_loss(disp, proxy)
    assert value.item() == pytest.approx((0.5 + 2.0 + 0.0 + 1.0) / 4)
    (grad,) = torch.autograd.grad(value, disp)
    # sign(d - p) / 4 at the 4 labels; |x| at 0 has subgradient 0 in torch
    assert grad.flatten().tolist() == [0.0, -0.25, 0.25, 0.0, 0.0, -0.25]


def test_proxy_loss_without_labels_is_zero_with_a_gradient_path() -> None:
    """No finite label: the loss is 0, still attached to the graph, and backward gives zero gradients."""
    disp = torch.full((1, 1, 2, 3), 2.0, requires_grad=True)
    value = proxy_loss(disp, torch.full((1, 1, 2, 3), float("nan")))
    assert value.item() == 0.0 and value.requires_grad
    value.backward()
    assert disp.grad is not None and disp.grad.abs().max().item() == 0.0


def test_confident_labels_recover_an_integer_shift_and_stay_inside_the_other_image() -> None:
    """SGBM's kept labels are SHIFT (median exact, 95 % within 1 px), cover most pixels, match inside the image."""
    left, right = shifted_pair()
    matcher = SGBMMatcher(proxy_params(16))
    labels = confident_disparity(left[0, 0].numpy(), right[0, 0].numpy(), 0.0, 16.0, matcher)
    ok = np.isfinite(labels)
    assert labels.shape == (H, W) and labels.dtype == np.float32
    assert ok.mean() > 0.7  # 6 / 64 columns have no match at all
    assert np.median(labels[ok]) == SHIFT
    assert np.percentile(np.abs(labels[ok] - SHIFT), 95) <= 1.0
    assert (np.arange(W)[None, :] - labels)[ok].min() >= 0
    assert not ok[:, : SHIFT - 1].any()  # the true match leaves the image at x < SHIFT: no label 2 px beyond


def test_border_fill_carries_each_rows_first_label_over_the_unmatchable_band() -> None:
    """Columns x < min(first, ceil(d0)) take the row's first label d0; other gaps stay NaN; a copy is returned."""
    nan = np.nan
    proxy = np.array(
        [
            [nan, nan, nan, 2.5, nan, 3.0],  # first label 2.5 at x = 3: band x < min(3, 3)
            [nan, nan, nan, nan, 1.2, 1.0],  # first label 1.2 at x = 4: band x < 2, x = 2, 3 stay NaN
            [nan] * 6,  # no label: nothing filled
        ],
        dtype=np.float32,
    )
    filled = fill_border(proxy)
    expected = np.array([[2.5, 2.5, 2.5, 2.5, nan, 3.0], [1.2, 1.2, nan, nan, 1.2, 1.0], [nan] * 6], dtype=np.float32)
    np.testing.assert_array_equal(filled, expected)
    assert np.isnan(proxy[0, 0])  # the input is left as it was


def test_sgbm_proxy_labels_both_views_and_fills_their_borders() -> None:
    """Both views get SHIFT at their labels; the left view's x < SHIFT band and the right's x > W-1-SHIFT are filled."""
    left, right = shifted_pair()
    p_l, p_r = (p[0, 0].numpy() for p in sgbm_proxy(left, right, 0.0, 16.0))
    for labels in (p_l, p_r):
        ok = np.isfinite(labels)
        assert ok.mean() > 0.7 and np.median(labels[ok]) == SHIFT
    rows_l = np.isfinite(p_l).any(axis=1)
    assert np.isfinite(p_l[rows_l, :SHIFT]).all()
    rows_r = np.isfinite(p_r).any(axis=1)
    assert np.isfinite(p_r[rows_r, W - SHIFT :]).all()


def test_sgbm_proxy_drops_labels_outside_the_window() -> None:
    """A window [lo, hi] keeps only labels inside it; one that excludes the shift leaves no label at all."""
    left, right = shifted_pair(1)
    for lo, hi in ((5.5, 7.0), (0.0, 6.0)):
        for labels in sgbm_proxy(left, right, lo, hi):
            ok = torch.isfinite(labels)
            assert ok.float().mean().item() > 0.3
            assert labels[ok].min().item() >= lo and labels[ok].max().item() <= hi
    for labels in sgbm_proxy(left, right, 9.0, 16.0):
        assert torch.isnan(labels).all()


def quadratic(h: int = 24, w: int = 40) -> np.ndarray:
    """A known surface d = 20 + 3x - 2y + 4x^2 + xy - 5y^2 over x, y = (column - centre) / w, (row - centre) / w."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    x, y = (xx - 0.5 * (w - 1)) / w, (yy - 0.5 * (h - 1)) / w
    return (20 + 3 * x - 2 * y + 4 * x * x + x * y - 5 * y * y).astype(np.float32)


def test_surface_fit_bounds_the_pull_of_gross_outliers_as_huber_regression_does() -> None:
    """Half the pixels missing and about 6 % of the rest off by +6 px.

    Least squares moves the surface by about the outliers' share times 6 px; Huber regression with a 1 px corner
    lets each outlier pull by at most 1 px, so the surface moves by about the share times 1 px. Without outliers
    the fit is exact.
    """
    truth = quadratic()
    rng = np.random.default_rng(3)
    labels = truth.copy()
    labels[rng.random(truth.shape) < 0.5] = np.nan
    np.testing.assert_allclose(surface_fit(labels), truth, atol=1e-4)
    outliers = np.isfinite(labels) & (rng.random(truth.shape) < 0.05)
    labels[outliers] += 6.0
    share = outliers.sum() / np.isfinite(labels).sum()
    huber = np.abs(surface_fit(labels) - truth).mean()
    least_squares = np.abs(surface_fit(labels, huber_px=1e9) - truth).mean()
    assert 0.9 * share * 6 < least_squares < 1.1 * share * 6
    assert huber < 1.2 * share * 1.0
    assert np.isnan(surface_fit(np.full((4, 4), np.nan, np.float32))).all()


def test_surface_fit_on_one_blas_thread_gives_the_bits_of_the_default_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    """The fit's solves run on one BLAS thread (for speed beside torch); that changes no bit of a 64x256 fit.

    The reference is the same fit with the thread limit taken away (NumPy's BLAS on its own thread count), and the
    limit is undone after the fit.
    """
    rng = np.random.default_rng(5)
    labels = (quadratic(64, 256) + rng.normal(0.0, 0.5, (64, 256))).astype(np.float32)
    labels[rng.random(labels.shape) < 0.3] = np.nan
    before = [lib["num_threads"] for lib in proxy_module._BLAS.info()]
    limited = surface_fit(labels)
    assert [lib["num_threads"] for lib in proxy_module._BLAS.info()] == before

    class NoLimit:
        def limit(self, **_: object) -> contextlib.nullcontext:
            return contextlib.nullcontext()

    monkeypatch.setattr(proxy_module, "_BLAS", NoLimit())
    assert np.array_equal(limited, surface_fit(labels))


def test_fill_proxy_modes_keep_or_replace_the_labels_as_named() -> None:
    """'surface' keeps every label and fills the rest from the fit; 'surface_only' is the fit; 'row' is fill_border."""
    truth = quadratic()
    labels = truth.copy()
    labels[:, :8] = np.nan  # an unmatchable band, where a constant cannot follow the tilt
    labels[5, 20] = 30.0  # one label off the surface
    filled = fill_proxy(labels, "surface")
    assert filled[5, 20] == 30.0
    np.testing.assert_allclose(filled[:, :8], truth[:, :8], atol=0.01)
    only = fill_proxy(labels, "surface_only")
    np.testing.assert_allclose(only, truth, atol=0.01)
    np.testing.assert_array_equal(fill_proxy(labels, "row"), fill_border(labels))


def test_proxy_block_and_pre_filter_reach_the_matcher() -> None:
    """``block`` and ``sigma_px`` set the SGBM that labels the left view: the same labels as that matcher's."""
    left, right = shifted_pair(seed=2)
    a, b = left[0, 0].numpy(), right[0, 0].numpy()
    wide = SGBMMatcher(proxy_params(16, block=15, sigma_px=3.0))
    assert (wide.params.block_size, wide.params.prefilter_sigma_px) == (15, 3.0)
    expected = fill_proxy(confident_disparity(a, b, 0.0, 16.0, wide), "row")
    got = sgbm_proxy(left, right, 0.0, 16.0, block=15, sigma_px=3.0)[0][0, 0].numpy()
    np.testing.assert_array_equal(got, expected)
    default = sgbm_proxy(left, right, 0.0, 16.0)[0][0, 0].numpy()
    assert not np.array_equal(np.isfinite(default), np.isfinite(got)) or not np.allclose(default, got, equal_nan=True)


def test_even_proxy_block_is_one_line() -> None:
    with pytest.raises(ConfigError) as bad:
        LossConfig(proxy_block=10)
    assert "proxy_block" in str(bad.value) and "odd" in str(bad.value)

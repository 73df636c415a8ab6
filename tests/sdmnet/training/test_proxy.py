"""Proxy labels: the L1 to them by hand, and SGBM's confident labels on a pair shifted by a known integer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter

from sdmnet.matching import SGBMMatcher
from sdmnet.training.proxy import confident_disparity, fill_border, proxy_loss, proxy_params, sgbm_proxy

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

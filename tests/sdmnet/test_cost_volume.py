"""The vectorised concatenation volume against a loop over disparities written out by hand."""

from __future__ import annotations

import pytest
import torch

from sdmnet.cost_volume import concat_volume, disparity_levels


def loop_volume(left: torch.Tensor, right: torch.Tensor, k_lo: int, k_hi: int) -> torch.Tensor:
    b, c, h, w = left.shape
    out = torch.zeros(b, 2 * c, k_hi - k_lo + 1, h, w, dtype=left.dtype)
    for i, k in enumerate(range(k_lo, k_hi + 1)):
        for x in range(w):
            if 0 <= x - k < w:
                out[:, :c, i, :, x] = left[:, :, :, x]
                out[:, c:, i, :, x] = right[:, :, :, x - k]
    return out


@pytest.mark.parametrize(("k_lo", "k_hi"), [(0, 5), (2, 6), (-3, 2), (0, 0)])
def test_volume_equals_the_loop_reference(k_lo: int, k_hi: int) -> None:
    gen = torch.Generator().manual_seed(0)
    left, right = torch.randn(2, 3, 4, 9, generator=gen), torch.randn(2, 3, 4, 9, generator=gen)
    assert torch.equal(concat_volume(left, right, k_lo, k_hi), loop_volume(left, right, k_lo, k_hi))


def test_window_levels_and_bad_window() -> None:
    assert disparity_levels(0, 160) == (0, 40)  # D + 1 = 161 full-resolution levels, 41 at quarter resolution
    assert disparity_levels(40, 48) == (10, 22)
    with pytest.raises(ValueError, match="empty disparity window"):
        concat_volume(torch.zeros(1, 1, 2, 2), torch.zeros(1, 1, 2, 2), 3, 2)


def test_volume_is_differentiable_in_both_features() -> None:
    left = torch.randn(1, 2, 3, 6, dtype=torch.float64, requires_grad=True)
    right = torch.randn(1, 2, 3, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: concat_volume(a, b, -1, 3), (left, right))

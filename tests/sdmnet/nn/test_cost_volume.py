"""The concatenation volume against a loop over disparities and columns written out by hand."""

from __future__ import annotations

import pytest
import torch

from sdmnet.nn.cost_volume import concat_volume, disparity_levels


def loop_volume(left: torch.Tensor, right: torch.Tensor, k_lo: int, k_hi: int) -> torch.Tensor:
    b, c, h, w = left.shape
    out = torch.zeros(b, 2 * c, k_hi - k_lo + 1, h, w, dtype=left.dtype)
    for i, k in enumerate(range(k_lo, k_hi + 1)):
        for x in range(w):
            if 0 <= x - k < w:
                out[:, :c, i, :, x] = left[:, :, :, x]
                out[:, c:, i, :, x] = right[:, :, :, x - k]
    return out


LAYOUTS = (torch.contiguous_format, torch.channels_last_3d)


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize(("k_lo", "k_hi"), [(0, 5), (2, 6), (-3, 2), (0, 0), (8, 12), (-12, -9)])
def test_volume_equals_the_loop_reference(k_lo: int, k_hi: int, layout: torch.memory_format) -> None:
    gen = torch.Generator().manual_seed(0)
    left, right = torch.randn(2, 3, 4, 9, generator=gen), torch.randn(2, 3, 4, 9, generator=gen)
    volume = concat_volume(left, right, k_lo, k_hi, layout)
    assert torch.equal(volume, loop_volume(left, right, k_lo, k_hi))  # (8, 12), (-12, -9): no partner at all
    assert volume.is_contiguous(memory_format=layout)


def test_window_levels_and_bad_window() -> None:
    assert disparity_levels(0, 160) == (0, 40)  # D + 1 = 161 full-resolution levels, 41 at quarter resolution
    assert disparity_levels(40, 48) == (10, 22)
    with pytest.raises(ValueError, match="empty disparity window"):
        concat_volume(torch.zeros(1, 1, 2, 2), torch.zeros(1, 1, 2, 2), 3, 2)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_volume_is_differentiable_in_both_features(layout: torch.memory_format) -> None:
    left = torch.randn(1, 2, 3, 6, dtype=torch.float64, requires_grad=True)
    right = torch.randn(1, 2, 3, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: concat_volume(a, b, -1, 3, layout), (left, right))


def test_bfloat16_feature_gradients_are_rounded_once() -> None:
    """A feature's gradient sums one slice per level; in bfloat16 it is accumulated in float32 and rounded once."""
    gen = torch.Generator().manual_seed(1)
    left, right = (torch.randn(1, 4, 3, 50, generator=gen) for _ in range(2))
    grad = torch.randn(1, 8, 40, 3, 50, generator=gen).to(torch.bfloat16)
    exact = [t.double().requires_grad_() for t in (left, right)]
    loop_volume(*exact, 0, 39).backward(grad.double())
    ours = [t.to(torch.bfloat16).requires_grad_() for t in (left, right)]
    concat_volume(*ours, 0, 39, torch.channels_last_3d).backward(grad)
    for got, want in zip(ours, exact, strict=True):
        assert got.grad.dtype == torch.bfloat16
        torch.testing.assert_close(got.grad.double(), want.grad.to(torch.bfloat16).double(), atol=0, rtol=0)

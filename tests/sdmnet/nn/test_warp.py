"""Warping along x: the sampling convention, exact integer shifts, identity, interpolation, gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sdmnet.nn.warp import sample_x, warp_left_to_right, warp_right_to_left


def random_image(h: int = 12, w: int = 20, seed: int = 0, dtype=torch.float32) -> torch.Tensor:
    return torch.rand(1, 1, h, w, generator=torch.Generator().manual_seed(seed), dtype=dtype)


@pytest.mark.parametrize("d", [1, 3, 7])
def test_constant_disparity_reproduces_the_shifted_left_view_exactly(d: int) -> None:
    # right(x) = left(x + d), i.e. x_right = x_left - d: warping the right view by d_l = d gives the left view.
    base = random_image(w=40)
    left, right = base[..., :32], base[..., d : d + 32]
    recon = warp_right_to_left(right, torch.full_like(left, float(d)))
    assert torch.equal(recon[..., d:], left[..., d:])
    assert torch.all(recon[..., :d] == 0)  # the margin the warp cannot fill reads zero
    recon_right = warp_left_to_right(left, torch.full_like(left, float(d)))
    assert torch.equal(recon_right[..., : 32 - d], right[..., : 32 - d])


@settings(max_examples=20, deadline=None)
@given(st.integers(1, 6), st.integers(1, 30), st.integers(0, 1000))
def test_zero_disparity_is_the_identity(h: int, w: int, seed: int) -> None:
    image = random_image(h, w, seed)
    assert torch.equal(sample_x(image, torch.zeros_like(image)), image)


def test_fractional_shift_is_linear_interpolation_like_numpy() -> None:
    image = random_image(3, 16, seed=4, dtype=torch.float64)
    offset = torch.linspace(-2.5, 3.7, 16, dtype=torch.float64).expand(1, 1, 3, 16)
    out = sample_x(image, offset).numpy()[0, 0]
    xs = np.arange(16) + offset.numpy()[0, 0, 0]
    for row in range(3):
        expected = np.interp(xs, np.arange(16), image.numpy()[0, 0, row], left=np.nan, right=np.nan)
        inside = np.isfinite(expected)
        np.testing.assert_allclose(out[row][inside], expected[inside], atol=1e-12)
    half = sample_x(image, torch.full_like(image, -0.5))  # column 0 reads x = -0.5: half column 0, half zero
    assert half[0, 0, :, 0].tolist() == pytest.approx((0.5 * image[0, 0, :, 0]).tolist())


def test_gradcheck_of_the_warp_in_image_and_disparity() -> None:
    image = random_image(3, 8, seed=1, dtype=torch.float64).requires_grad_(True)
    disp = torch.rand(1, 1, 3, 8, dtype=torch.float64, generator=torch.Generator().manual_seed(2)) * 3 + 0.3
    disp.requires_grad_(True)
    assert torch.autograd.gradcheck(warp_right_to_left, (image, disp))
    assert torch.autograd.gradcheck(warp_left_to_right, (image, disp))


def test_channels_share_the_one_channel_disparity() -> None:
    image = torch.cat([random_image(seed=1), random_image(seed=2)], dim=1)
    disp = torch.full((1, 1, 12, 20), 2.0)
    out = sample_x(image, disp)
    assert out.shape == image.shape
    assert torch.equal(out[:, 1:2], sample_x(image[:, 1:2], disp))

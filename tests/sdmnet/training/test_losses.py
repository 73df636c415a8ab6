"""The loss terms: SSIM against scikit-image, hand-computed values, zero at a perfect reconstruction, gradcheck."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from phantom.common.config import ConfigError
from sdmnet.config import LossConfig
from sdmnet.nn.vgg import border_reach_cells, random_vgg16
from sdmnet.nn.warp import warp_left_to_right, warp_right_to_left
from sdmnet.training.losses import (
    SelfSupervisedLoss,
    appearance_loss,
    cycle_consistency_loss,
    perceptual_loss,
    perceptual_skip_columns,
    region_masks,
    smoothness_loss,
    ssim_map,
)


def rand(shape, seed: int, dtype=torch.float64) -> torch.Tensor:
    return torch.rand(*shape, generator=torch.Generator().manual_seed(seed), dtype=dtype)


@pytest.mark.parametrize("window", [3, 7])
def test_ssim_agrees_with_scikit_image(window: int) -> None:
    x = rand((1, 1, 24, 30), 0)
    y = (x + 0.2 * rand((1, 1, 24, 30), 1)).clamp(0, 1)
    ours = ssim_map(x, y, window)[0, 0].numpy()
    _, ref = structural_similarity(
        x[0, 0].numpy(),
        y[0, 0].numpy(),
        win_size=window,
        gaussian_weights=False,
        data_range=1.0,
        use_sample_covariance=False,
        full=True,
    )
    r = window // 2
    # float64 both: they agree to rounding, so that a sample covariance (a change of about 1e-5 at 7x7) shows
    np.testing.assert_allclose(ours[r:-r, r:-r], ref[r:-r, r:-r], atol=1e-10, rtol=0)


def test_the_loss_takes_its_ssim_window_from_the_config() -> None:
    left, right = rand((1, 1, 16, 24), 2), rand((1, 1, 16, 24), 3)
    disp = torch.full((1, 1, 16, 24), 2.0, dtype=torch.float64)
    alphas = (0.85, 0.15, 0.15)
    loss = SelfSupervisedLoss(LossConfig(ssim_window=7, w_p=0.0, perceptual="off"), margin_px=4, disp_scale=8.0)
    mask_l, mask_r = loss.masks(left, right, disp, disp)
    expected = appearance_loss(left, warp_right_to_left(right, disp), mask_l, alphas, 7) + appearance_loss(
        right, warp_left_to_right(left, disp), mask_r, alphas, 7
    )
    got = loss(left, right, disp, disp)["appearance"]
    torch.testing.assert_close(got, expected, atol=1e-12, rtol=0)
    three = appearance_loss(left, warp_right_to_left(right, disp), mask_l, alphas, 3)
    assert abs(float(three) - float(appearance_loss(left, warp_right_to_left(right, disp), mask_l, alphas, 7))) > 1e-3
    with pytest.raises(ConfigError, match="ssim_window"):
        LossConfig(ssim_window=4)


def test_appearance_by_hand_for_a_constant_offset() -> None:
    # I' = I + c on a constant image: SSIM = (2 mu mu' + C1) / (mu^2 + mu'^2 + C1), L1 = c, gradients equal.
    image = torch.full((1, 1, 8, 8), 0.4, dtype=torch.float64)
    recon = image + 0.1
    ssim = (2 * 0.4 * 0.5 + 1e-4) / (0.4**2 + 0.5**2 + 1e-4)
    expected = 0.85 * (1 - ssim) / 2 + 0.15 * 0.1
    assert appearance_loss(image, recon).item() == pytest.approx(expected, abs=1e-12)


def test_smoothness_by_hand() -> None:
    # d = x^2 has d_xx = 2 everywhere, d_yy = 0; a flat image gives weights exp(0) = 1.
    d = (torch.arange(6, dtype=torch.float64) ** 2).expand(1, 1, 4, 6)
    flat = torch.zeros(1, 1, 4, 6, dtype=torch.float64)
    assert smoothness_loss(d, flat).item() == pytest.approx(2.0)
    # an image step of 1 between columns 2 and 3: weight exp(-|I(x+1) - I(x-1)| / 2) = exp(-0.5) at x = 2, 3
    step = (torch.arange(6) >= 3).to(torch.float64).expand(1, 1, 4, 6)
    assert smoothness_loss(d, step).item() == pytest.approx(2.0 * (2 + 2 * np.exp(-0.5)) / 4)


def test_each_loss_is_zero_for_a_perfect_reconstruction() -> None:
    image = rand((1, 1, 10, 32), 3)
    assert appearance_loss(image, image.clone()).item() == 0.0
    plane = (0.3 * torch.arange(32, dtype=torch.float64) + 2.0).expand(1, 1, 10, 32)
    assert smoothness_loss(plane, image).item() == pytest.approx(0.0, abs=1e-12)
    const = torch.full((1, 1, 10, 32), 4.0, dtype=torch.float64)
    mask_l, mask_r = region_masks(const.shape, 8, const.device, const.dtype)
    cyc_l, cyc_r = cycle_consistency_loss(const, const, mask_l, mask_r)
    assert cyc_l.item() == 0.0 and cyc_r.item() == 0.0
    vgg = random_vgg16(0, width_div=16).double()
    assert perceptual_loss(vgg, rand((1, 1, 32, 32), 4), rand((1, 1, 32, 32), 4)).item() == 0.0


def test_full_loss_is_zero_for_an_exactly_shifted_pair_with_its_disparity() -> None:
    base = rand((1, 1, 16, 48), 5)
    d = 4
    left, right = base[..., :40], base[..., d : d + 40]
    disp = torch.full_like(left, float(d))
    loss = SelfSupervisedLoss(
        LossConfig(), margin_px=8, disp_scale=8.0, perceptual_network=random_vgg16(1, 16).double()
    )
    terms = loss(left, right, disp, disp)
    for name in ("appearance", "smoothness", "consistency", "perceptual", "total"):
        assert terms[name].item() == pytest.approx(0.0, abs=1e-12), name
    wrong = loss(left, right, disp + 1.5, disp + 1.5)
    assert wrong["appearance"].item() > 0.01 and wrong["total"].item() > 0.01


def test_region_masks_drop_the_margins() -> None:
    mask_l, mask_r = region_masks(torch.Size([1, 1, 2, 10]), 3, torch.device("cpu"), torch.float32)
    assert mask_l.flatten().tolist() == [0, 0, 0, 1, 1, 1, 1, 1, 1, 1]
    assert mask_r.flatten().tolist() == [1, 1, 1, 1, 1, 1, 1, 0, 0, 0]


@pytest.mark.slow
def test_gradcheck_every_term() -> None:
    image = rand((1, 1, 6, 9), 6)
    recon = rand((1, 1, 6, 9), 7).requires_grad_(True)
    mask = (torch.arange(9) >= 2).to(torch.float64).expand(1, 1, 6, 9)
    assert torch.autograd.gradcheck(lambda r: appearance_loss(image, r, mask), (recon,))
    disp = (rand((1, 1, 6, 9), 8) * 3 + 0.2).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda d: smoothness_loss(d, image), (disp,))
    disp_r = (rand((1, 1, 6, 9), 9) * 3 + 0.2).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b: sum(cycle_consistency_loss(a, b, mask, mask)), (disp, disp_r))
    vgg = random_vgg16(2, width_div=16).double()
    ref, rec = rand((1, 1, 16, 16), 10), rand((1, 1, 16, 16), 11).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda r: perceptual_loss(vgg, ref, r), (rec,))


def uncut_perceptual(vgg, left, right, disp_l, disp_r, margin: int, cut: int = 0) -> torch.Tensor:
    """The perceptual term of both views on whole images (``cut`` = 0), as written before the cut existed."""
    mask_l, mask_r = region_masks(left.shape, margin, left.device, left.dtype)
    recon_l, recon_r = warp_right_to_left(right, disp_l), warp_left_to_right(left, disp_r)
    w = left.shape[-1]
    views = lambda a, b: torch.cat([a[..., cut:], b[..., : w - cut]])  # noqa: E731
    masks = views(mask_l.expand_as(left), mask_r.expand_as(right))
    return 2 * perceptual_loss(vgg, views(left, right), views(recon_l, recon_r), masks)


def test_perceptual_term_skips_only_columns_no_counted_feature_sees() -> None:
    # hand count along VGG16's layers (2, 1, 3, 2, 5, 3, 6, 3, 6); paper window [116, 168]: first cell 11
    assert border_reach_cells() == 6
    assert perceptual_skip_columns(512, 168) == 16 * (11 - 6)
    assert perceptual_skip_columns(256, 44) == 0  # cpu window: nothing to leave out
    assert perceptual_skip_columns(500, 168) == 0  # off the pooling grid
    vgg = random_vgg16(3, width_div=16).double()
    left, right = rand((1, 1, 32, 512), 12), rand((1, 1, 32, 512), 13)
    disp_l = (140 + 10 * rand((1, 1, 32, 512), 14)).requires_grad_(True)
    disp_r = (140 + 10 * rand((1, 1, 32, 512), 15)).requires_grad_(True)
    loss = SelfSupervisedLoss(LossConfig(), margin_px=168, disp_scale=168.0, perceptual_network=vgg)
    cut = loss(left, right, disp_l, disp_r)["perceptual"]
    grads = torch.autograd.grad(cut, (disp_l, disp_r))
    whole = uncut_perceptual(vgg, left, right, disp_l, disp_r, 168).float()  # the loss returns float32 terms
    torch.testing.assert_close(cut, whole, rtol=1e-6, atol=0)
    for ours, ref in zip(grads, torch.autograd.grad(whole, (disp_l, disp_r)), strict=True):
        assert ref.abs().max() > 0
        torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-6 * ref.abs().max().item())
    # one cell more reaches counted features (float64, where rounding is ~1e-16): the reach is not over-counted
    exact = uncut_perceptual(vgg, left, right, disp_l, disp_r, 168).item()
    assert uncut_perceptual(vgg, left, right, disp_l, disp_r, 168, 80).item() == pytest.approx(exact, rel=1e-12)
    assert abs(uncut_perceptual(vgg, left, right, disp_l, disp_r, 168, 96).item() - exact) > 1e-9 * exact

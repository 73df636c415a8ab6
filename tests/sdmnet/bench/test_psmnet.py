"""The PSMNet reference of ``sdmnet bench`` (:mod:`sdmnet.bench.psmnet`): its outputs, its regression against
PSMNet's own code path, and its loss against a hand computation."""

from __future__ import annotations

import pytest
import torch

from sdmnet.bench.psmnet import PSMNetReference, psmnet_loss, psmnet_regression
from sdmnet.config import ModelConfig

SMALL = ModelConfig(feature_channels=8, feature_blocks=(1, 1, 1, 1), volume_channels=4)


def test_outputs_are_three_maps_in_training_and_one_in_eval() -> None:
    torch.manual_seed(0)
    net = PSMNetReference(SMALL, max_disp=24)
    left, right = torch.rand(1, 1, 30, 50), torch.rand(1, 1, 30, 50)  # not multiples of 16: padded and cropped
    outs = net.train()(left, right)
    assert len(outs) == 3 and all(o.shape == (1, 1, 30, 50) for o in outs)
    assert all(float(o.detach().min()) >= 0.0 and float(o.detach().max()) <= 23.0 for o in outs)  # mean of 0..D-1
    assert net.eval()(left, right).shape == (1, 1, 30, 50)
    # A score peaked at quarter level 3 of 6 regresses to 4 * 3 + 1.5 = 13.5 px: PSMNet's trilinear upsampling
    # (align_corners=False) puts quarter level k at full-resolution level (k + 0.5) * 4 - 0.5.
    score = torch.full((1, 1, 6, 4, 4), -50.0)
    score[:, :, 3] = 50.0
    assert psmnet_regression(score, (16, 16), 24)[..., 4:12, 4:12].numpy() == pytest.approx(13.5, abs=1e-3)


def official_regression(score: torch.Tensor, out_size: tuple[int, int], max_disp: int) -> torch.Tensor:
    """PSMNet's own code path: one trilinear interpolation to (D, H, W), softmax, ``sum_d d p_d``."""
    up = torch.nn.functional.interpolate(score, size=(max_disp, *out_size), mode="trilinear", align_corners=False)
    prob = torch.softmax(up[:, 0], dim=1)
    return (prob * torch.arange(max_disp, dtype=prob.dtype).view(1, -1, 1, 1)).sum(1, keepdim=True)


@pytest.mark.parametrize("grad", [False, True])
def test_regression_is_psmnets_one_trilinear_interpolation_with_and_without_autograd(grad: bool) -> None:
    # Interpolating the levels first and then rows and columns (banded without autograd) is PSMNet's one
    # trilinear interpolation; checked against its code path in float64, value and gradient, to the float32
    # rounding of the regression (a level or pixel misplaced would be off by a large fraction of a px).
    gen = torch.Generator().manual_seed(3)
    score = (4 * torch.randn(2, 1, 10, 6, 9, generator=gen, dtype=torch.float64)).requires_grad_(grad)
    with torch.set_grad_enabled(grad):
        ours = psmnet_regression(score, (24, 36), 40)
    ref = official_regression(score, (24, 36), 40)
    torch.testing.assert_close(ours.double(), ref, atol=1e-4, rtol=0)
    if grad:
        weights = torch.rand(ref.shape, generator=gen, dtype=torch.float64)
        (g_ours,) = torch.autograd.grad((ours * weights).sum(), score)
        (g_ref,) = torch.autograd.grad((ref * weights).sum(), score)
        torch.testing.assert_close(g_ours, g_ref, atol=1e-4, rtol=0)


def test_loss_is_the_weighted_smooth_l1_of_the_three_outputs_on_labels_below_d() -> None:
    label = torch.tensor([[[[1.0, 5.0, 30.0, float("inf")]]]])
    outs = tuple(torch.tensor([[[row]]]) for row in ([1.5, 5.5, 0.0, 0.0], [3.0, 7.0, 9.0, 9.0], [0.0, 0.0, 0.0, 0.0]))
    # By hand, pixels 1 and 5 (30 >= D = 24 and inf are dropped); smooth-L1 with beta 1: 0.5 e^2 or |e| - 0.5.
    per_output = [
        (0.5 * 0.5**2 + 0.5 * 0.5**2) / 2,  # errors 0.5, 0.5
        ((2.0 - 0.5) + (2.0 - 0.5)) / 2,  # errors 2, 2
        ((1.0 - 0.5) + (5.0 - 0.5)) / 2,  # errors 1, 5
    ]
    expected = 0.5 * per_output[0] + 0.7 * per_output[1] + 1.0 * per_output[2]
    assert float(psmnet_loss(outs, label, 24)) == pytest.approx(expected)


def test_the_loss_trains_every_weight() -> None:
    torch.manual_seed(0)
    net = PSMNetReference(SMALL, max_disp=16).train()
    left, right = torch.rand(1, 1, 32, 48), torch.rand(1, 1, 32, 48)
    psmnet_loss(net(left, right), torch.full((1, 1, 32, 48), 6.0), 16).backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert not missing

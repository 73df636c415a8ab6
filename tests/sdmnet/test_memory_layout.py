"""Channels-last layouts on the CPU (``use_cpu_layout``, VGG's input, 3D batch norm) change speed, not results."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from sdmnet.aggregation import BatchNorm3d
from sdmnet.config import ModelConfig
from sdmnet.model import SDMNet, use_cpu_layout
from sdmnet.vgg import random_vgg16

SMALL = ModelConfig(max_disp=16, feature_channels=8, feature_blocks=(1, 2, 1, 1), volume_channels=4)


def run(layout: bool) -> tuple[torch.Tensor, torch.Tensor]:
    torch.manual_seed(0)
    model = SDMNet(SMALL)
    if layout:
        use_cpu_layout(model)
    gen = torch.Generator().manual_seed(1)
    left, right = torch.rand(1, 1, 32, 64, generator=gen), torch.rand(1, 1, 32, 64, generator=gen)
    d_left, d_right = model(left, right, both=True)
    (d_left.square().mean() + d_right.mean()).backward()
    return torch.cat([d_left, d_right]).detach(), torch.cat([p.grad.flatten() for p in model.parameters()])


def test_channels_last_gives_the_same_disparities_and_gradients() -> None:
    (disp_a, grad_a), (disp_b, grad_b) = run(False), run(True)
    assert torch.allclose(disp_a, disp_b, atol=1e-4)
    assert float((grad_a - grad_b).norm() / grad_a.norm()) < 1e-4


def test_vgg_features_do_not_depend_on_the_layout() -> None:
    images = torch.rand(2, 1, 48, 64, generator=torch.Generator().manual_seed(2))
    vgg = random_vgg16(0, width_div=8)
    with torch.no_grad():
        reference = vgg.features((images.expand(-1, 3, -1, -1) - vgg.mean) / vgg.std)
        got = vgg(images)
    assert vgg.features[0].weight.is_contiguous(memory_format=torch.channels_last)
    assert torch.allclose(reference, got, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_batch_norm_of_a_channels_last_volume_equals_torchs_batch_norm_3d(dtype: torch.dtype) -> None:
    gen = torch.Generator().manual_seed(3)
    volume = (torch.randn(2, 6, 5, 7, 9, generator=gen) * 3 + 1).to(dtype)
    results = []
    for cls in (nn.BatchNorm3d, BatchNorm3d):
        torch.manual_seed(0)
        norm = cls(6)
        with torch.no_grad():
            norm.weight.uniform_(0.5, 1.5)
            norm.bias.uniform_(-1, 1)
        x = volume.contiguous(memory_format=torch.channels_last_3d).requires_grad_()
        out = norm(x)
        (out.float() * torch.linspace(-1, 1, out.numel()).view(out.shape)).sum().backward()
        assert out.is_contiguous(memory_format=torch.channels_last_3d)
        results.append([out.float(), x.grad.float(), norm.weight.grad, norm.running_mean, norm.running_var])
        norm.eval()
        results[-1].append(norm(x).float())
    tol = 1e-5 if dtype == torch.float32 else 2e-2
    for a, b in zip(*results, strict=True):
        assert torch.allclose(a, b, rtol=tol, atol=tol)

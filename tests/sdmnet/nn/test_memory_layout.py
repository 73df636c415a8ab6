"""Channels-last layouts on the CPU (``use_cpu_layout``, VGG's input, 3D batch norm) change speed, not results."""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from unittest import mock

import pytest
import torch
from torch import nn

import sdmnet.nn.kernels as kernel_layer
from sdmnet.config import ModelConfig
from sdmnet.nn.aggregation import Deconv3d, StackedHourglass
from sdmnet.nn.kernels import (
    ONEDNN_BF16,
    ONEDNN_POINTWISE,
    ONEDNN_TRANSPOSE,
    BatchNorm3d,
    Conv3d,
    ConvReLU,
    ConvTranspose3d,
    ReLU,
    add_,
    frozen_conv_relu,
    fused_conv,
    residual,
)
from sdmnet.nn.model import SDMNet, fold_batch_norm, use_cpu_layout
from sdmnet.nn.vgg import random_vgg16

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


def test_batch_norm_brings_a_training_volume_into_channels_last_and_leaves_inference_alone() -> None:
    volume = torch.randn(1, 4, 3, 5, 6, generator=torch.Generator().manual_seed(4))  # NCDHW, as small convs return
    norm = BatchNorm3d(4)
    out = norm(volume.clone().requires_grad_())
    assert out.is_contiguous(memory_format=torch.channels_last_3d) and not out.is_contiguous()
    with torch.no_grad():
        assert norm(volume).is_contiguous()
    with torch.no_grad():
        reference = nn.functional.batch_norm(volume, None, None, norm.weight, norm.bias, training=True)
    assert torch.allclose(out, reference, atol=1e-5)


def test_relu_is_out_of_place_under_autograd_and_in_place_without() -> None:
    x = torch.tensor([-1.0, 0.5, -2.0, 3.0])
    trained = x.clone().requires_grad_()
    y = ReLU()(trained * 1)
    y.sum().backward()
    assert torch.equal(y.detach(), torch.tensor([0.0, 0.5, 0.0, 3.0]))
    assert torch.equal(trained.grad, torch.tensor([0.0, 1.0, 0.0, 1.0]))
    with torch.inference_mode():
        z = x.clone()
        assert ReLU()(z) is z and torch.equal(z, torch.tensor([0.0, 0.5, 0.0, 3.0]))


def with_torch_modules(net: nn.Module) -> nn.Module:
    """``net`` with torch's own modules and the same weights: nn.Conv3d, nn.ConvTranspose3d, nn.BatchNorm3d,
    in-place nn.ReLU (in place)."""
    swaps = {
        Conv3d: lambda m: nn.Conv3d(
            m.in_channels, m.out_channels, m.kernel_size, m.stride, m.padding, bias=m.bias is not None
        ),
        ConvTranspose3d: lambda m: nn.ConvTranspose3d(
            m.in_channels, m.out_channels, m.kernel_size, m.stride, m.padding, bias=m.bias is not None
        ),
        BatchNorm3d: lambda m: nn.BatchNorm3d(m.num_features),
    }
    for module in list(net.modules()):
        for name, child in module.named_children():
            if type(child) in swaps:
                fresh = swaps[type(child)](child)
                fresh.load_state_dict(child.state_dict())
                setattr(module, name, fresh)
            elif isinstance(child, ReLU):
                setattr(module, name, nn.ReLU(inplace=True))
    return net


def test_stacked_hourglass_matches_torchs_own_modules_at_batch_1() -> None:
    """The layout and kernel fixes (channels-last batch norm input, out-of-place ReLU, oneDNN float32
    convolutions) change no value or gradient."""
    gen = torch.Generator().manual_seed(5)
    volume = torch.randn(1, 8, 6, 8, 16, generator=gen)
    results = []
    for plain in (False, True):
        torch.manual_seed(0)
        net = StackedHourglass(8, 4)
        if plain:
            with_torch_modules(net)
        net.to(memory_format=torch.channels_last_3d)
        x = volume.contiguous(memory_format=torch.channels_last_3d).requires_grad_()
        score = net(x)
        (score * torch.linspace(-1, 1, score.numel()).view(score.shape)).sum().backward()
        grads = torch.cat([p.grad.flatten() for p in net.parameters()])
        results.append((score.detach(), x.grad, grads))
    for a, b in zip(*results, strict=True):
        assert float((a - b).norm() / a.norm()) < 1e-5


def kernels(fn: Callable[[], object]) -> set[str]:
    """Names of the operators ``fn()`` runs (torch profiler)."""
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        fn()
    return {event.key for event in prof.key_averages()}


@pytest.mark.skipif(not ONEDNN_TRANSPOSE, reason="this torch build has no oneDNN transposed convolution")
def test_float32_inference_of_a_small_batch_1_volume_runs_in_onednn_with_the_same_scores() -> None:
    """PyTorch's own rule sends these convolutions (batch 1, C * D * H <= 20480) to its slow im2col kernels."""
    torch.manual_seed(0)
    ours = fold_batch_norm(StackedHourglass(8, 4)).to(memory_format=torch.channels_last_3d)
    plain = with_torch_modules(copy.deepcopy(ours))
    volume = torch.randn(1, 8, 6, 8, 16, generator=torch.Generator().manual_seed(7))
    volume = volume.contiguous(memory_format=torch.channels_last_3d)
    with torch.inference_mode():
        expected, got = plain(volume), ours(volume)
        slow = {"aten::slow_conv3d_forward", "aten::slow_conv_transpose3d"}
        assert kernels(lambda: plain(volume)) & slow == slow  # the case this fixes
        used = kernels(lambda: ours(volume))
    assert not used & slow
    assert {"aten::mkldnn_convolution", "mkldnn::_convolution_transpose_pointwise"} <= used
    assert float((expected - got).norm() / expected.norm()) < 1e-5
    with torch.autocast("cpu", dtype=torch.bfloat16), torch.inference_mode():  # bfloat16: torch's path, unchanged
        assert torch.equal(plain(volume), ours(volume))


@pytest.mark.parametrize("aggregation", ["hourglass", "basic"])
def test_folded_batch_norms_give_the_same_disparities_in_inference(aggregation: str) -> None:
    """``fold_batch_norm`` (what ``load_predictor`` and the inference bench use) against the eval-mode model."""
    torch.manual_seed(0)
    model = SDMNet(dataclasses.replace(SMALL, aggregation=aggregation))
    gen = torch.Generator().manual_seed(6)
    model.train()
    for _ in range(2):  # running statistics that are not the identity
        model(torch.rand(1, 1, 32, 64, generator=gen), torch.rand(1, 1, 32, 64, generator=gen), both=True)
    model.eval()
    folded = use_cpu_layout(fold_batch_norm(copy.deepcopy(model)))
    assert not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in folded.modules())
    assert aggregation == "basic" or any(isinstance(m, Deconv3d) for m in folded.modules())
    left, right = torch.rand(1, 1, 40, 72, generator=gen), torch.rand(1, 1, 40, 72, generator=gen)
    with torch.inference_mode():
        expected, got = model(left, right), folded(left, right)
        pair = torch.cat([left, right])[..., :32, :64]
        feats, feats_folded = model.features_of(pair), folded.features_of(pair)
        volume = model._volume(feats)
        score, score_folded = model.aggregation(volume), folded.aggregation(volume)
    assert float((expected - got).abs().max()) < 1e-3
    for a, b in ((feats, feats_folded), (score, score_folded)):  # the maps before the soft-argmin smooths them
        assert float(a.std()) > 1e-3
        assert float((a - b).norm() / a.norm()) < 1e-5


def assert_fused_where_onednn_runs(used: set[str], dtype: torch.dtype, separate_ops: set[str]) -> None:
    """One oneDNN call with the post-ops folded in, where oneDNN runs ``dtype`` on this CPU; else (bfloat16 on
    a CPU without AVX-512, such as an AVX2-only AMD EPYC) PyTorch's own modules and none of oneDNN's fused ops."""
    if dtype == torch.float32 or ONEDNN_BF16:
        assert "mkldnn::_convolution_pointwise" in used and not used & separate_ops
    else:
        assert "mkldnn::_convolution_pointwise" not in used and used & separate_ops


@pytest.mark.skipif(not ONEDNN_POINTWISE, reason="this torch build has no oneDNN pointwise convolution")
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize(
    "conv",
    [nn.Conv2d(6, 8, 3, 2, 2, dilation=2, bias=True), Conv3d(6, 8, 3, 1, 1, bias=False)],
    ids=["2d-strided-dilated", "3d"],
)
def test_conv_relu_is_relu_of_the_convolution_in_one_onednn_call(conv: nn.Module, dtype: torch.dtype) -> None:
    torch.manual_seed(0)
    conv = copy.deepcopy(conv)
    conv.reset_parameters()  # the same weights whatever ran before this test
    fused = ConvReLU(conv)
    shape = (2, 6, 12, 16) if isinstance(conv, nn.Conv2d) else (1, 6, 5, 8, 10)
    x = torch.randn(shape, generator=torch.Generator().manual_seed(8))
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
        expected, got = torch.relu(conv(x)), fused(x)
        used = kernels(lambda: fused(x))
    assert got.dtype == expected.dtype == dtype
    assert float(expected.float().abs().max()) > 0 and float(expected.float().min()) == 0.0
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    assert_fused_where_onednn_runs(used, dtype, {"aten::relu", "aten::clamp_min"})
    with torch.inference_mode():  # float64, which oneDNN does not run: the plain modules
        double = copy.deepcopy(fused).double()
        torch.testing.assert_close(double(x.double()), torch.relu(double.conv(x.double())), atol=0, rtol=0)
    x.requires_grad_()
    y = fused(x)  # with autograd: the plain modules, and a gradient
    y.sum().backward()
    assert x.grad is not None and torch.equal(y.detach(), torch.relu(conv(x)).detach())


@pytest.mark.skipif(not ONEDNN_POINTWISE, reason="this torch build has no oneDNN pointwise convolution")
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_a_frozen_convolution_takes_its_relu_as_a_post_op_with_autograd_and_the_same_gradient(
    dtype: torch.dtype,
) -> None:
    """The perceptual VGG16's layers: forward one oneDNN call, backward the input's gradient of autograd's own
    ``relu(conv(x))`` for weights that take none."""
    torch.manual_seed(0)
    conv = nn.Conv2d(6, 8, 3, 1, 1).to(memory_format=torch.channels_last).requires_grad_(False)
    x = torch.randn(2, 6, 12, 16, generator=torch.Generator().manual_seed(3)).contiguous(
        memory_format=torch.channels_last
    )
    weight = torch.randn(2, 8, 12, 16, generator=torch.Generator().manual_seed(4))
    results = []
    for fn in (frozen_conv_relu, lambda c, t: torch.relu(c(t))):
        xg = x.clone().requires_grad_()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
            y = fn(conv, xg)
            used = kernels(lambda: fn(conv, xg))  # noqa: B023 (called at once)
        (y.float() * weight).sum().backward()
        results.append((y.detach(), xg.grad, used))
    (got, got_grad, used), (plain, plain_grad, _) = results
    assert got.dtype == plain.dtype == dtype and got_grad.dtype == torch.float32
    assert float(plain.float().min()) == 0.0 and float((plain > 0).float().mean()) > 0.2  # the ReLU masks
    assert_fused_where_onednn_runs(used, dtype, {"aten::relu", "aten::clamp_min"})
    # the same oneDNN kernels, so the same bits; allow the last float32 bit for another kernel choice
    torch.testing.assert_close(got, plain, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(got_grad, plain_grad, atol=1e-6, rtol=1e-6)
    trained = copy.deepcopy(conv).requires_grad_(True)  # weights that take a gradient: the plain modules
    frozen_conv_relu(trained, x).sum().backward()
    assert trained.weight.grad is not None and trained.bias.grad is not None


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_vgg_with_autograd_gives_the_plain_layers_values_and_input_gradient(dtype: torch.dtype) -> None:
    """The perceptual term differentiates VGG16 by its input: the fused layers change neither value nor gradient,
    whether or not oneDNN's fused op is there."""
    images = torch.rand(2, 1, 48, 64, generator=torch.Generator().manual_seed(5))
    vgg = random_vgg16(0, width_div=8)
    runs = []
    for fused in (True, False):
        x = images.clone().requires_grad_()
        with (
            mock.patch.object(kernel_layer, "ONEDNN_POINTWISE", fused and ONEDNN_POINTWISE),
            torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16),
        ):
            out = vgg(x)
        out.float().square().mean().backward()
        runs.append((out.detach(), x.grad))
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
        target = vgg(images)  # no autograd: fused_conv's inference path
    (out, grad), (plain_out, plain_grad) = runs
    assert float(grad.abs().max()) > 0
    torch.testing.assert_close(out, plain_out, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(grad, plain_grad, atol=1e-9, rtol=1e-5)
    torch.testing.assert_close(target, plain_out, atol=1e-6, rtol=1e-6)


@pytest.mark.skipif(not ONEDNN_POINTWISE, reason="this torch build has no oneDNN pointwise convolution")
@pytest.mark.parametrize("relu", [False, True])
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize(
    "conv",
    [nn.Conv2d(6, 8, 3, 1, 2, dilation=2, bias=True), Conv3d(6, 8, 3, 1, 1, bias=False)],
    ids=["2d-dilated", "3d"],
)
def test_a_residual_sum_is_a_post_op_of_the_convolution(conv: nn.Module, dtype: torch.dtype, relu: bool) -> None:
    """``conv(x) + other`` (and its ReLU) in one oneDNN call: in float32 the same values, in bfloat16 the
    float32 sum rounded once (PyTorch's modules round the convolution, then the sum)."""
    torch.manual_seed(0)
    conv = copy.deepcopy(conv)
    conv.reset_parameters()  # the same weights whatever ran before this test
    gen = torch.Generator().manual_seed(9)
    shape = (2, 6, 12, 16) if isinstance(conv, nn.Conv2d) else (1, 6, 5, 8, 10)
    layout = torch.channels_last if len(shape) == 4 else torch.channels_last_3d
    x = torch.randn(shape, generator=gen).contiguous(memory_format=layout)
    other = torch.randn(shape[0], 8, *shape[2:], generator=gen).to(dtype).contiguous(memory_format=layout)
    finish = torch.relu if relu else (lambda t: t)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
        got = fused_conv(conv, x, other, relu)
        used = kernels(lambda: fused_conv(conv, x, other, relu))
        plain = finish(conv(x) + other)
    with torch.inference_mode():  # the same operands in float32, summed before any rounding
        cast = [t.to(dtype).float() for t in (x, conv.weight)]
        bias = None if conv.bias is None else conv.bias.to(dtype).float()
        exact = finish(conv._conv_forward(cast[0], cast[1], bias) + other.float())
    assert got.dtype == dtype and got.shape == plain.shape
    assert_fused_where_onednn_runs(used, dtype, {"aten::add", "aten::relu", "aten::clamp_min"})
    if dtype == torch.float32:
        torch.testing.assert_close(got, plain, atol=1e-5, rtol=1e-5)
    else:
        torch.testing.assert_close(plain.float(), exact, atol=0.05, rtol=2**-7)
        if ONEDNN_BF16:
            # one rounding to bfloat16 is within 2^-8 of the value (oneDNN's float32 sum may differ in its last bits)
            torch.testing.assert_close(got.float(), exact, atol=1e-5, rtol=2**-8)
        else:  # PyTorch's modules, rounding the convolution and then the sum, as autocast does
            assert torch.equal(got, plain)
    xg = x.clone().requires_grad_()  # with autograd: the plain modules, and a gradient
    fused_conv(conv, xg, other.float(), relu).sum().backward()
    assert xg.grad is not None and float(xg.grad.abs().sum()) > 0


def test_without_onednn_bfloat16_kernels_the_fused_ops_are_torchs_modules() -> None:
    """A CPU without AVX-512 has no oneDNN bfloat16 kernels; called directly, the fused ops would fail there."""
    conv = nn.Conv2d(4, 4, 3, 1, 1)
    x, other = (torch.randn(1, 4, 6, 7, generator=torch.Generator().manual_seed(s)) for s in (1, 2))
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        plain = torch.relu(conv(x) + other)
        with mock.patch.object(kernel_layer, "ONEDNN_BF16", False):
            used = kernels(lambda: fused_conv(conv, x, other, relu=True))
            got = fused_conv(conv, x, other, relu=True)
    assert not any(name.startswith("mkldnn::") for name in used)
    assert torch.equal(got, plain)


def test_residual_fuses_the_sum_into_the_last_convolution_of_a_folded_block_only() -> None:
    torch.manual_seed(0)
    conv_bn = [nn.Sequential(nn.Conv2d(4, 4, k, 1, k // 2), nn.BatchNorm2d(4)) for k in (3, 1)]
    block = nn.Sequential(conv_bn[0], nn.ReLU(), conv_bn[1])  # as the 3D stem's residual pair is built
    x = torch.randn(1, 4, 6, 7, generator=torch.Generator().manual_seed(1))
    other = torch.randn(1, 4, 6, 7, generator=torch.Generator().manual_seed(2))
    block.eval()
    with torch.inference_mode():
        expected = block(x) + other
        folded = fold_batch_norm(copy.deepcopy(block))
        used = kernels(lambda: residual(folded, x, other))
        got = residual(folded, x, other)
        with_bn = residual(block, x, x)  # an unfolded batch norm last: nothing to fuse into, the plain sum
    assert isinstance(folded[0], ConvReLU)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    assert not ONEDNN_POINTWISE or not used & {"aten::add", "aten::relu"}
    torch.testing.assert_close(with_bn, block(x) + x)
    block.train()
    xg = x.clone().requires_grad_()
    out = residual(block, xg, other, relu=True)  # training: autograd through the plain modules
    out.sum().backward()
    assert out.grad_fn is not None and xg.grad is not None


def test_sums_after_transposed_convolutions_are_in_place_only_without_autograd() -> None:
    a, b = torch.tensor([-2.0, 1.0]), torch.tensor([1.0, 1.0])
    with torch.no_grad():
        out = a.clone()
        assert add_(out, b, relu=True) is out and torch.equal(out, torch.tensor([0.0, 2.0]))
    ag = a.clone().requires_grad_()
    out = add_(ag, b, relu=True)
    out.sum().backward()
    assert torch.equal(ag, a) and torch.equal(ag.grad, torch.tensor([0.0, 1.0]))


def test_fold_batch_norm_leaves_no_relu_after_a_convolution() -> None:
    model = fold_batch_norm(SDMNet(SMALL))
    fused = [m for m in model.modules() if isinstance(m, ConvReLU)]
    assert len(fused) >= 10  # features: first, every block's conv1, pooling branches, fusion; 3D: stems, classifiers
    convs = (nn.Conv2d, nn.Conv3d)
    for module in model.modules():
        if isinstance(module, nn.Sequential):
            for a, b in zip(module, list(module)[1:], strict=False):
                holds_conv = isinstance(a, convs) or (isinstance(a, nn.Sequential) and isinstance(a[0], convs))
                assert not (holds_conv and isinstance(b, (nn.ReLU, ReLU)))

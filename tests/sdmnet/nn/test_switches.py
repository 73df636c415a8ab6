"""Model switches: the 2D feature width (channels, parameter count, shapes) and batch-norm statistics ('batch')."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from torch import nn
from torch.nn.modules.batchnorm import _BatchNorm

from sdmnet.config import ModelConfig
from sdmnet.nn.features import POOL_WINDOWS, FeatureExtractor
from sdmnet.nn.model import SDMNet, count_parameters, fold_batch_norm, use_batch_statistics

TINY = ModelConfig(
    max_disp=16,
    min_disp=0,
    feature_channels=8,
    feature_width=8,
    feature_blocks=(1, 1, 1, 1),
    aggregation="basic",
    volume_channels=8,
    basic_blocks=1,
)
RUNNING_KEYS = ("running_mean", "running_var", "num_batches_tracked")


@pytest.fixture(autouse=True)
def _single_thread(one_thread: None) -> None:
    """Tiny convolutions on one thread: fastest, and no fight for the busy cores."""


def conv_bn_params(cin: int, cout: int, k: int) -> int:
    """Parameters of a bias-free k x k convolution and its batch norm's weight and bias."""
    return cin * cout * k * k + 2 * cout


def block_params(cin: int, cout: int, projected: bool) -> int:
    """Parameters of a BasicBlock: two 3x3 conv-bn, plus a 1x1 conv-bn shortcut when projected."""
    return conv_bn_params(cin, cout, 3) + conv_bn_params(cout, cout, 3) + (conv_bn_params(cin, cout, 1) * projected)


def hand_count(out: int, w: int) -> int:
    """The parameter count of FeatureExtractor(out, (1, 1, 1, 1), width=w) on 1-channel images, by hand."""
    first = conv_bn_params(1, w, 3) + 2 * conv_bn_params(w, w, 3)
    stages = (
        block_params(w, w, False)
        + block_params(w, 2 * w, True)
        + block_params(2 * w, 4 * w, True)
        + block_params(4 * w, 4 * w, False)
    )
    branches = len(POOL_WINDOWS) * (4 * w * w + w)  # 1x1 convolution with a bias, no batch norm
    fuse = conv_bn_params(2 * w + 4 * w + 4 * w, 4 * w, 3) + 4 * w * out
    return first + stages + branches + fuse


def convs(module: nn.Module) -> list[tuple[int, int]]:
    """(in, out) channels of every 2D convolution of ``module``, in order."""
    return [(m.in_channels, m.out_channels) for m in module.modules() if isinstance(m, nn.Conv2d)]


def norms(module: nn.Module) -> list[_BatchNorm]:
    """Every batch norm of ``module``."""
    return [m for m in module.modules() if isinstance(m, _BatchNorm)]


def pair(h: int = 32, w: int = 64, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A seeded random (1, 1, h, w) image pair."""
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(1, 1, h, w, generator=gen), torch.rand(1, 1, h, w, generator=gen)


def build(config: ModelConfig, seed: int = 0) -> SDMNet:
    """A seeded model whose batch norms have non-trivial learned scale and shift."""
    torch.manual_seed(seed)
    model = SDMNet(config)
    with torch.no_grad():
        for bn in norms(model):
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.uniform_(-0.2, 0.2)
    return model


@pytest.mark.parametrize("w", [8, 32])
def test_feature_layers_have_w_2w_4w_4w_channels(w: int) -> None:
    """Every 2D stage, pyramid branch and the fusion have the channel counts the width gives."""
    net = FeatureExtractor(8, (1, 1, 1, 1), width=w)
    assert convs(net.first) == [(1, w), (w, w), (w, w)]
    assert convs(net.stage1) == [(w, w), (w, w)]  # no shortcut projection: same channels, stride 1
    assert convs(net.stage2) == [(w, 2 * w), (2 * w, 2 * w), (w, 2 * w)]
    assert convs(net.stage3) == [(2 * w, 4 * w), (4 * w, 4 * w), (2 * w, 4 * w)]
    assert convs(net.stage4) == [(4 * w, 4 * w), (4 * w, 4 * w)]
    assert [convs(b) for b in net.branches] == [[(4 * w, w)]] * 4
    assert convs(net.fuse) == [(10 * w, 4 * w), (4 * w, 8)]
    assert [bn.num_features for bn in norms(net.stage3)] == [4 * w] * 3
    assert count_parameters(net) == hand_count(8, w)


def test_default_width_is_psmnet_with_its_parameter_count() -> None:
    """The default width 32 gives PSMNet's 32/64/128/128 stages and exactly 1,010,272 parameters."""
    default = FeatureExtractor(32, (1, 1, 1, 1))
    assert count_parameters(default) == hand_count(32, 32) == 1_010_272
    assert count_parameters(FeatureExtractor(32, (1, 1, 1, 1), width=32)) == 1_010_272
    assert [convs(s)[0][1] for s in (default.stage1, default.stage2, default.stage3, default.stage4)] == [
        32,
        64,
        128,
        128,
    ]
    assert ModelConfig().feature_width == 32
    assert count_parameters(SDMNet(dataclasses.replace(TINY, feature_width=32)).features) == hand_count(8, 32)


@pytest.mark.parametrize(("w", "h", "width"), [(8, 32, 64), (8, 30, 62), (32, 29, 61)])
def test_feature_output_is_quarter_resolution_rounded_up(w: int, h: int, width: int) -> None:
    """Features are (B, C, ceil(H/4), ceil(W/4)) at any width and odd sizes."""
    torch.manual_seed(0)
    net = FeatureExtractor(8, (1, 1, 1, 1), width=w).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 1, h, width))
    assert out.shape == (2, 8, math.ceil(h / 4), math.ceil(width / 4))
    assert torch.isfinite(out).all()


def test_batch_mode_has_no_running_statistics() -> None:
    """'batch' batch norms track no running stats and their state dict is 'running' minus the running buffers."""
    batch = build(dataclasses.replace(TINY, batch_norm="batch"))
    running = build(TINY)
    assert len(norms(batch)) == len(norms(running)) > 10
    for bn in norms(batch):
        assert not bn.track_running_stats
        assert bn.running_mean is None and bn.running_var is None and bn.num_batches_tracked is None
    assert not [k for k in batch.state_dict() if k.endswith(RUNNING_KEYS)]
    assert not [name for name, _ in batch.named_buffers()]
    expected = {k for k in running.state_dict() if not k.endswith(RUNNING_KEYS)}
    assert set(batch.state_dict()) == expected
    assert count_parameters(batch) == count_parameters(running)
    assert [k for k in running.state_dict() if k.endswith("running_var")]  # the default keeps them


def test_use_batch_statistics_is_in_place_and_returns_the_model() -> None:
    """use_batch_statistics turns a 'running' model's norms off its buffers in place and returns it."""
    model = build(TINY)
    assert use_batch_statistics(model) is model
    assert all(not bn.track_running_stats and bn.running_mean is None for bn in norms(model))


def test_batch_mode_gives_the_same_output_in_eval_and_train_mode() -> None:
    """With 'batch', eval mode normalises as train mode does: the same disparity on the same input."""
    model = build(dataclasses.replace(TINY, batch_norm="batch"))
    left, right = pair()
    with torch.no_grad():
        trained = model.train()(left, right)
        evaluated = model.eval()(left, right)
        again = model.train()(left, right)  # train mode leaves nothing behind that changes the next pass
    torch.testing.assert_close(evaluated, trained, atol=1e-6, rtol=0)
    torch.testing.assert_close(again, trained, atol=1e-6, rtol=0)
    assert trained.std() > 0


def test_running_mode_differs_between_eval_and_train_mode() -> None:
    """With 'running', a fresh model after one train-mode pass gives another disparity in eval mode."""
    model = build(TINY)
    left, right = pair()
    with torch.no_grad():
        trained = model.train()(left, right)
        evaluated = model.eval()(left, right)
    assert all(int(bn.num_batches_tracked) == 1 for bn in norms(model))
    assert (evaluated - trained).abs().max() > 1e-2


@pytest.mark.parametrize("aggregation", ["basic", "hourglass"])
def test_folding_keeps_batch_statistics_norms_and_the_output(aggregation: str) -> None:
    """fold_batch_norm leaves 'batch' norms in place and the folded model gives the same disparity."""
    model = build(dataclasses.replace(TINY, batch_norm="batch", aggregation=aggregation, volume_channels=4))
    left, right = pair(seed=1)
    count = len(norms(model))
    with torch.no_grad():
        before = model.eval()(left, right)
        folded = fold_batch_norm(model)
        after = folded(left, right)
    assert folded is model and not model.training
    assert len(norms(model)) == count
    assert all(not bn.track_running_stats for bn in norms(model))
    torch.testing.assert_close(after, before, atol=1e-5, rtol=0)


@pytest.mark.parametrize("aggregation", ["basic", "hourglass"])
def test_folding_removes_running_norms_and_keeps_the_output(aggregation: str) -> None:
    """With 'running', folding removes every batch norm and the disparity stays (1e-4)."""
    model = build(dataclasses.replace(TINY, aggregation=aggregation, volume_channels=4))
    left, right = pair(seed=2)
    with torch.no_grad():
        for seed in (3, 4):  # running statistics away from their initial 0 / 1
            model.train()(*pair(seed=seed))
        before = model.eval()(left, right)
        fold_batch_norm(model)
        after = model(left, right)
    assert not norms(model)
    torch.testing.assert_close(after, before, atol=1e-4, rtol=0)
    assert before.std() > 0


def test_pool_windows_set_the_branches_and_without_them_features_stay_local() -> None:
    """The default keeps PSMNet's four branches (old checkpoints' keys); none drops them and the fusion's inputs.

    With a 2D receptive field of a few dozen px, a change in the image's right quarter leaves the features of
    its left quarter alone when no branch pools the whole map; with the default pyramid every feature moves,
    since the 64-px window pools the 32x64 feature map into one cell. Batch statistics are off for the check
    (both extractors in eval mode with fresh running averages), so only the receptive field connects pixels.
    """
    torch.manual_seed(0)
    default, local = (
        FeatureExtractor(8, (1, 1, 1, 1), width=8),
        FeatureExtractor(8, (1, 1, 1, 1), width=8, pool_windows=()),
    )
    assert default.pool_windows == POOL_WINDOWS and len(default.branches) == 4
    assert len(local.branches) == 0 and local.fuse[0][0].in_channels == 6 * 8
    image = torch.rand(1, 1, 128, 256)
    changed = image.clone()
    changed[..., 192:] = torch.rand(1, 1, 128, 64)
    for extractor in (default, local):
        extractor.eval()
    with torch.no_grad():
        moved_default = (default(changed) - default(image))[..., :16].abs().max().item()
        moved_local = (local(changed) - local(image))[..., :16].abs().max().item()
    assert moved_local == 0.0
    assert moved_default > 0.0  # small at initialisation, but through the pooled cells only

"""The network: output shapes at odd sizes, mirror consistency of the two views, soft-argmin, pre-filter."""

from __future__ import annotations

import dataclasses
from unittest import mock

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy.ndimage import gaussian_filter
from torch import nn

import sdmnet.nn.model as model_module
from sdmnet.config import ModelConfig
from sdmnet.nn.features import FeatureExtractor
from sdmnet.nn.model import PAD_MULTIPLE, SDMNet, banded_expectation, count_parameters, prefilter, soft_argmin

TINY = ModelConfig(
    max_disp=16, feature_channels=8, feature_blocks=(1, 1, 1, 1), aggregation="basic", basic_blocks=1, volume_channels=4
)


def tiny_model(config: ModelConfig = TINY) -> SDMNet:
    torch.manual_seed(0)
    return SDMNet(config).eval()


@pytest.mark.parametrize(("h", "w"), [(17, 33), (21, 45), (32, 64)])
def test_output_shape_and_padding_for_odd_sizes(h: int, w: int) -> None:
    model = tiny_model()
    gen = torch.Generator().manual_seed(1)
    left, right = torch.rand(2, 1, h, w, generator=gen), torch.rand(2, 1, h, w, generator=gen)
    with torch.no_grad():
        disp = model(left, right)
        disp_l, disp_r = model(left, right, both=True)
    assert disp.shape == (2, 1, h, w) and disp_r.shape == (2, 1, h, w)
    torch.testing.assert_close(disp_l, disp, atol=1e-4, rtol=0)
    # An odd size is the map of the images edge-padded by hand (numpy) to the next multiple of 16, cropped back.
    assert PAD_MULTIPLE == 16
    hp, wp = -(-h // 16) * 16, -(-w // 16) * 16
    pad = lambda x: torch.from_numpy(np.pad(x.numpy(), ((0, 0), (0, 0), (0, hp - h), (0, wp - w)), mode="edge"))  # noqa: E731
    with torch.no_grad():
        by_hand = model(pad(left), pad(right))[..., :h, :w]
    torch.testing.assert_close(disp, by_hand, atol=1e-4, rtol=0)


def test_hourglass_handles_odd_level_counts_and_a_shifted_window() -> None:
    cfg = ModelConfig(max_disp=20, min_disp=8, feature_channels=8, feature_blocks=(1, 1, 1, 1), volume_channels=4)
    model = tiny_model(cfg)
    with torch.no_grad():
        disp = model(torch.rand(1, 1, 24, 40), torch.rand(1, 1, 24, 40))  # 6 levels at quarter resolution
    assert disp.shape == (1, 1, 24, 40)
    assert disp.min() >= 8 and disp.max() <= 28


def test_both_views_are_mirror_consistent() -> None:
    model = tiny_model()
    gen = torch.Generator().manual_seed(2)
    left, right = torch.rand(1, 1, 20, 36, generator=gen), torch.rand(1, 1, 20, 36, generator=gen)
    with torch.no_grad():
        disp_l, disp_r = model(left, right, both=True)
        # the right view's disparity is the left-view network on the mirrored, swapped pair
        torch.testing.assert_close(disp_r, model(right.flip(-1), left.flip(-1)).flip(-1), atol=1e-4, rtol=0)
        # and swapping the roles through mirroring swaps the outputs
        mirror_l, mirror_r = model(right.flip(-1), left.flip(-1), both=True)
    torch.testing.assert_close(mirror_l.flip(-1), disp_r, atol=1e-4, rtol=0)
    torch.testing.assert_close(mirror_r.flip(-1), disp_l, atol=1e-4, rtol=0)


class BlockMeanFeatures(nn.Module):
    """A mirror-equivariant stand-in for the 2D features: a 1x1 convolution, then means of 4x4 blocks."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(1, channels, 1)

    def forward(self, images: torch.Tensor, recompute: bool = False) -> torch.Tensor:
        return F.avg_pool2d(self.conv(images), 4)


def counted_feature_images(model: SDMNet, left: torch.Tensor, right: torch.Tensor) -> tuple[int, tuple]:
    """Images that went through the 2D features in one two-view pass, and the pass's output."""
    seen = []
    hook = model.features.register_forward_hook(lambda _m, args, _out: seen.append(args[0].shape[0]))
    with torch.no_grad():
        out = model(left, right, both=True)
    hook.remove()
    return sum(seen), out


def test_feature_mirroring_matches_image_mirroring_for_mirror_equivariant_features() -> None:
    gen = torch.Generator().manual_seed(5)
    left, right = torch.rand(1, 1, 16, 48, generator=gen), torch.rand(1, 1, 16, 48, generator=gen)
    by_images = tiny_model()
    by_features = tiny_model(dataclasses.replace(TINY, mirror="features"))
    for model in (by_images, by_features):  # the same weights in both
        torch.manual_seed(6)
        model.features = BlockMeanFeatures(TINY.feature_channels)
    n_images, (img_l, img_r) = counted_feature_images(by_images, left, right)
    n_features, (feat_l, feat_r) = counted_feature_images(by_features, left, right)
    assert (n_images, n_features) == (4, 2)  # the mirrored views' features come from flipping, not a pass
    # with features that commute with mirroring, flipping maps is flipping images: the same disparities
    torch.testing.assert_close(feat_l, img_l, atol=1e-5, rtol=0)
    torch.testing.assert_close(feat_r, img_r, atol=1e-5, rtol=0)
    assert (feat_r - feat_l).abs().max() > 1e-3  # the two views differ, so the right view is really tested


@pytest.mark.parametrize("mirror", ["images", "features"])
def test_encoded_images_are_the_batch_the_2d_features_see(mirror: str) -> None:
    # sdmnet bench times the features of this batch alone as the floor under a training step
    gen = torch.Generator().manual_seed(8)
    left, right = torch.rand(1, 1, 19, 37, generator=gen), torch.rand(1, 1, 19, 37, generator=gen)
    model = tiny_model(dataclasses.replace(TINY, mirror=mirror))
    seen = []
    hook = model.features.register_forward_hook(lambda _m, args, _out: seen.append(args[0].clone()))
    with torch.no_grad():
        model(left, right, both=True)
    hook.remove()
    encoded = model.encoded_images(left, right)
    assert len(seen) == 1 and torch.equal(seen[0], encoded)
    assert encoded.shape == ((4 if mirror == "images" else 2), 1, 32, 48)  # padded to multiples of 16
    views = [left, right.flip(-1), right, left.flip(-1)] if mirror == "images" else [left, right]
    for image, view in zip(encoded, views, strict=True):  # each view in order, replicated into the padding
        assert torch.equal(image[:, :19, :37], view[0]) and torch.equal(
            image[:, 19:, :37], view[0, :, -1:].expand(1, 13, 37)
        )


def test_feature_mirroring_keeps_the_left_view_and_odd_sizes() -> None:
    gen = torch.Generator().manual_seed(7)
    left, right = torch.rand(2, 1, 21, 45, generator=gen), torch.rand(2, 1, 21, 45, generator=gen)
    model = tiny_model(dataclasses.replace(TINY, mirror="features"))
    n_images, (disp_l, disp_r) = counted_feature_images(model, left, right)
    assert n_images == 4 and disp_r.shape == disp_l.shape == (2, 1, 21, 45)  # 2 pairs, 2 images each
    assert disp_r.min() >= 0 and disp_r.max() <= 16
    with torch.no_grad():  # inference, the left view, is the same function in both modes
        torch.testing.assert_close(disp_l, model(left, right), atol=1e-4, rtol=0)
        torch.testing.assert_close(tiny_model()(left, right), model(left, right), atol=0, rtol=0)


def test_soft_argmin_of_a_sharp_peak_is_its_level() -> None:
    score = torch.full((1, 1, 5, 2, 3), -1e4)  # quarter-resolution levels 0..4 -> px 8, 12, 16, 20, 24
    score[:, :, 3] = 0.0
    disp = soft_argmin(score, (8, 12), min_disp=8, max_disp=16)
    torch.testing.assert_close(disp, torch.full((1, 1, 8, 12), 20.0), atol=1e-3, rtol=0)


def test_soft_argmin_is_the_expected_disparity_with_its_gradient_at_batch_2() -> None:
    """The regression's reduction against ``sum_d d p_d`` written out in float64 (value and score gradient)."""
    gen = torch.Generator().manual_seed(4)
    score = (3 * torch.randn(2, 1, 5, 4, 6, generator=gen)).requires_grad_()
    weights = torch.randn(2, 1, 16, 24, generator=gen, dtype=torch.float64)
    disp = soft_argmin(score, (16, 24), min_disp=8, max_disp=16)
    (disp.double() * weights).sum().backward()
    ours = score.grad.clone()
    score.grad = None
    up = F.interpolate(score.double(), size=(17, 4, 6), mode="trilinear", align_corners=True)[:, 0]
    prob = torch.softmax(F.interpolate(up, size=(16, 24), mode="bilinear", align_corners=False), dim=1)
    expected = (prob * (8.0 + torch.arange(17, dtype=torch.float64)).view(1, -1, 1, 1)).sum(1, keepdim=True)
    (expected * weights).sum().backward()
    torch.testing.assert_close(disp.double(), expected, atol=1e-4, rtol=0)
    torch.testing.assert_close(ours, score.grad, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize(("factor", "rows"), [(4, 1), (4, 2), (4, 3), (2, 2), (3, 10)])
def test_banded_regression_is_the_whole_map_regression_in_float64(factor: int, rows: int) -> None:
    """Band by band (one halo row) against interpolating, normalising and summing the whole map in float64."""
    gen = torch.Generator().manual_seed(factor * 10 + rows)
    score = 4 * torch.randn(2, 9, 5, 7, generator=gen)
    values = 30.0 + torch.arange(9.0)
    size = (factor * 5, 19)  # any width; the height a whole multiple
    ours = banded_expectation(score, values, size, rows)
    up = F.interpolate(score.double(), size=size, mode="bilinear", align_corners=False)
    expected = (torch.softmax(up, dim=1) * values.double().view(1, -1, 1, 1)).sum(1, keepdim=True)
    torch.testing.assert_close(ours.double(), expected, atol=2e-5, rtol=0)


def test_soft_argmin_takes_the_banded_path_in_inference_only_with_the_same_values() -> None:
    gen = torch.Generator().manual_seed(6)
    score = (3 * torch.randn(2, 1, 5, 8, 6, generator=gen)).requires_grad_()
    with torch.no_grad():
        banded = soft_argmin(score, (32, 24), min_disp=8, max_disp=16)
    whole = soft_argmin(score, (32, 24), min_disp=8, max_disp=16)
    assert whole.grad_fn is not None and banded.grad_fn is None
    torch.testing.assert_close(banded, whole.detach(), atol=1e-4, rtol=0)
    with torch.no_grad(), mock.patch.object(model_module, "BAND_VALUES", 1):  # one score row per band
        torch.testing.assert_close(soft_argmin(score, (32, 24), 8, 16), banded, atol=1e-4, rtol=0)


def test_prefilter_matches_scipy_gaussian() -> None:
    image = torch.rand(1, 1, 30, 40, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    ours = prefilter(image, 1.5)[0, 0].numpy()
    ref = gaussian_filter(image[0, 0].numpy(), 1.5, mode="nearest", truncate=3.0)
    assert abs(ours - ref).max() < 1e-12  # float64: a kernel cut at another radius (truncate=4: 1e-4) shows
    assert torch.equal(prefilter(image, 0.0), image)


def test_features_work_below_psmnet_pooling_size_and_paper_model_has_psmnet_size() -> None:
    feats = FeatureExtractor(32, (1, 1, 1, 1))(torch.rand(1, 1, 12, 20))
    assert feats.shape == (1, 32, 3, 5)
    assert count_parameters(SDMNet(ModelConfig())) == pytest.approx(5.22e6, rel=0.01)  # PSMNet: 5.2 M


def loss_and_gradients(config: ModelConfig, left: torch.Tensor, right: torch.Tensor):
    """One training forward/backward of both views: loss, parameter gradients, batch-norm buffers after."""
    from sdmnet.config import LossConfig
    from sdmnet.training.losses import SelfSupervisedLoss

    model = tiny_model(config).train()
    loss = SelfSupervisedLoss(LossConfig(perceptual="off"), config.margin_px, float(config.max_disp))
    disp_l, disp_r = model(left, right, both=True)
    total = loss(left, right, disp_l, disp_r)["total"]
    total.backward()
    grads = {name: p.grad.clone() for name, p in model.named_parameters()}
    return total.detach(), grads, {name: b.clone() for name, b in model.named_buffers()}


@pytest.mark.slow
@pytest.mark.parametrize(
    ("aggregation", "mirror"), [("hourglass", "images"), ("basic", "images"), ("basic", "features")]
)
def test_recompute_gives_the_same_loss_gradients_and_running_stats(aggregation: str, mirror: str) -> None:
    cfg = ModelConfig(
        max_disp=16,
        feature_channels=8,
        feature_blocks=(1, 1, 1, 1),
        aggregation=aggregation,
        volume_channels=4,
        mirror=mirror,
    )
    gen = torch.Generator().manual_seed(4)
    left, right = torch.rand(1, 1, 20, 40, generator=gen), torch.rand(1, 1, 20, 40, generator=gen)
    ref_loss, ref_grads, ref_buffers = loss_and_gradients(cfg, left, right)
    assert all(g.abs().max() > 0 for g in ref_grads.values())
    assert any(b.ne(0).any() and "running_mean" in n for n, b in ref_buffers.items())
    for recompute in ("volume", "all"):
        changed = dataclasses.replace(cfg, recompute=recompute)
        loss, grads, buffers = loss_and_gradients(changed, left, right)
        torch.testing.assert_close(loss, ref_loss, rtol=1e-5, atol=1e-7)
        assert grads.keys() == ref_grads.keys()
        for name, grad in grads.items():
            torch.testing.assert_close(grad, ref_grads[name], rtol=1e-4, atol=1e-6, msg=name)
        # the recomputation in the backward pass must not update the batch-norm running statistics a second time
        for name, buffer in buffers.items():
            torch.testing.assert_close(buffer, ref_buffers[name], rtol=1e-5, atol=1e-7, msg=name)
        with torch.no_grad():  # inference skips checkpointing altogether
            torch.testing.assert_close(tiny_model(changed)(left, right), tiny_model(cfg)(left, right), rtol=0, atol=0)

"""The network: output shapes at odd sizes, mirror consistency of the two views, soft-argmin, pre-filter."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from scipy.ndimage import gaussian_filter

from sdmnet.config import ModelConfig
from sdmnet.features import FeatureExtractor
from sdmnet.model import SDMNet, count_parameters, prefilter, soft_argmin

TINY = ModelConfig(
    max_disp=16, feature_channels=8, feature_blocks=(1, 1, 1, 1), aggregation="basic", basic_blocks=1, volume_channels=4
)


def tiny_model(config: ModelConfig = TINY) -> SDMNet:
    torch.manual_seed(0)
    return SDMNet(config).eval()


@pytest.mark.parametrize(("h", "w"), [(17, 33), (21, 45), (32, 64)])
def test_output_shape_and_range_for_odd_sizes(h: int, w: int) -> None:
    model = tiny_model()
    gen = torch.Generator().manual_seed(1)
    left, right = torch.rand(2, 1, h, w, generator=gen), torch.rand(2, 1, h, w, generator=gen)
    with torch.no_grad():
        disp = model(left, right)
        disp_l, disp_r = model(left, right, both=True)
    assert disp.shape == (2, 1, h, w) and disp_r.shape == (2, 1, h, w)
    assert disp.min() >= 0 and disp.max() <= 16  # soft-argmin stays inside the window [0, D]
    torch.testing.assert_close(disp_l, disp, atol=1e-4, rtol=0)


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


def test_soft_argmin_of_a_sharp_peak_is_its_level() -> None:
    score = torch.full((1, 1, 5, 2, 3), -1e4)  # quarter-resolution levels 0..4 -> px 8, 12, 16, 20, 24
    score[:, :, 3] = 0.0
    disp = soft_argmin(score, (8, 12), min_disp=8, max_disp=16)
    torch.testing.assert_close(disp, torch.full((1, 1, 8, 12), 20.0), atol=1e-3, rtol=0)


def test_prefilter_matches_scipy_gaussian() -> None:
    image = torch.rand(1, 1, 30, 40, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    ours = prefilter(image, 1.5)[0, 0].numpy()
    ref = gaussian_filter(image[0, 0].numpy(), 1.5, mode="nearest", truncate=3.0)
    assert abs(ours - ref).max() < 1e-3
    assert torch.equal(prefilter(image, 0.0), image)


def test_features_work_below_psmnet_pooling_size_and_paper_model_has_psmnet_size() -> None:
    feats = FeatureExtractor(32, (1, 1, 1, 1))(torch.rand(1, 1, 12, 20))
    assert feats.shape == (1, 32, 3, 5)
    assert count_parameters(SDMNet(ModelConfig())) == pytest.approx(5.22e6, rel=0.01)  # PSMNet: 5.2 M


def loss_and_gradients(config: ModelConfig, left: torch.Tensor, right: torch.Tensor):
    """One training forward/backward of both views: loss, parameter gradients, batch-norm buffers after."""
    from sdmnet.config import LossConfig
    from sdmnet.losses import SelfSupervisedLoss

    model = tiny_model(config).train()
    loss = SelfSupervisedLoss(LossConfig(perceptual="off"), config.margin_px, float(config.max_disp))
    disp_l, disp_r = model(left, right, both=True)
    total = loss(left, right, disp_l, disp_r)["total"]
    total.backward()
    grads = {name: p.grad.clone() for name, p in model.named_parameters()}
    return total.detach(), grads, {name: b.clone() for name, b in model.named_buffers()}


@pytest.mark.slow
@pytest.mark.parametrize("aggregation", ["hourglass", "basic"])
def test_recompute_gives_the_same_loss_gradients_and_running_stats(aggregation: str) -> None:
    cfg = ModelConfig(
        max_disp=16, feature_channels=8, feature_blocks=(1, 1, 1, 1), aggregation=aggregation, volume_channels=4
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

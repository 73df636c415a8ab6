"""The tiny SDMNet configuration that the training, loader, inference and device tests share."""

from __future__ import annotations

import torch

from sdmnet.config import LossConfig, ModelConfig, RunConfig, TrainConfig

TINY_MODEL = ModelConfig(
    max_disp=16, feature_channels=8, feature_blocks=(1, 1, 1, 1), aggregation="basic", basic_blocks=1, volume_channels=4
)


def as_map(rows: list[list[float]]) -> torch.Tensor:
    """A (1, 1, H, W) float32 disparity map written out row by row."""
    return torch.tensor(rows, dtype=torch.float32)[None, None]


def random_pair(h: int = 20, w: int = 36) -> tuple[torch.Tensor, torch.Tensor]:
    """Two (1, 1, h, w) noise images in [0, 1], the same on every run."""
    gen = torch.Generator().manual_seed(5)
    return torch.rand(1, 1, h, w, generator=gen), torch.rand(1, 1, h, w, generator=gen)


def inference_twins(config: ModelConfig, **settings: str):
    """A seeded network of ``config`` and its twin with the same weights and ``settings`` changed, both returned in
    eval mode after checking that in training mode the two give both views bit for bit alike on
    :func:`random_pair` (the settings change inference only)."""
    import dataclasses

    from sdmnet.nn.model import SDMNet

    torch.manual_seed(0)
    plain = SDMNet(config)
    twin = SDMNet(dataclasses.replace(config, **settings))
    twin.load_state_dict(plain.state_dict())
    left, right = random_pair()
    with torch.no_grad():
        for a, b in zip(plain.train()(left, right, both=True), twin.train()(left, right, both=True), strict=True):
            torch.testing.assert_close(a, b, atol=0, rtol=0)
    return plain.eval(), twin.eval()


def tiny_config(**train) -> RunConfig:
    """A run of 4 iterations on 32x64 crops, without the perceptual term; ``train`` overrides TrainConfig keys."""
    base = {"iterations": 4, "crop_height": 32, "crop_width": 64, "log_every": 1, "curve_every": 2}
    base.update(train)
    return RunConfig(model=TINY_MODEL, loss=LossConfig(perceptual="off"), train=TrainConfig(**base))


# The ablation tests' preset file (TOML): a tiny network, the random perceptual term, 5 iterations on 48x96 crops.
ABLATION_PRESET = """
[model]
max_disp = 16
min_disp = 0
feature_channels = 8
feature_blocks = [1, 1, 1, 1]
aggregation = "basic"
volume_channels = 8
basic_blocks = 1

[loss]
perceptual = "random"

[train]
iterations = 5
crop_height = 48
crop_width = 96
seed = 3
log_every = 1
curve_every = 1
checkpoint_every = 1
"""

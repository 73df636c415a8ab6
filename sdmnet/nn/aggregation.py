"""3D cost aggregation over the concatenation volume: PSMNet's stacked hourglass and its lighter basic variant.

Both map a volume (B, 2C, D, h, w) to a matching score (B, 1, D, h, w) at the same size. The transposed
convolutions are given the size of their skip connection, so any number of disparity levels and any feature
size works (no padding of the disparity axis). The layers are those of :mod:`sdmnet.nn.kernels` (the oneDNN
paths and channels-last batch norm); ``recompute=True`` checkpoints every stage
(:func:`sdmnet.nn.recompute.checkpointed`).
"""

from __future__ import annotations

import torch
from torch import nn

from sdmnet.nn.kernels import BatchNorm3d, Conv3d, ConvTranspose3d, ReLU, add_, residual
from sdmnet.nn.recompute import checkpointed


def conv_bn_3d(in_ch: int, out_ch: int, stride: int = 1) -> nn.Sequential:
    """A bias-free 3x3x3 convolution followed by batch normalisation."""
    return nn.Sequential(Conv3d(in_ch, out_ch, 3, stride, 1, bias=False), BatchNorm3d(out_ch))


class Deconv3d(nn.Module):
    """A stride-2 transposed 3x3x3 convolution with batch normalisation that outputs a requested size."""

    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.conv = ConvTranspose3d(in_ch, out_ch, 3, stride=2, padding=1, bias=False)
        self.bn = BatchNorm3d(out_ch)

    def forward(self, x: torch.Tensor, size: torch.Size) -> torch.Tensor:
        """Upsample (B, in_ch, d, h, w) to (B, out_ch, *size)."""
        return self.bn(self.conv(x, output_size=list(size)))


class Hourglass(nn.Module):
    """PSMNet's 3D encoder-decoder with the skip connections of its stacked hourglass."""

    def __init__(self, ch: int) -> None:
        super().__init__()
        self.conv1 = nn.Sequential(conv_bn_3d(ch, 2 * ch, 2), ReLU())
        self.conv2 = conv_bn_3d(2 * ch, 2 * ch)
        self.conv3 = nn.Sequential(conv_bn_3d(2 * ch, 2 * ch, 2), ReLU())
        self.conv4 = nn.Sequential(conv_bn_3d(2 * ch, 2 * ch), ReLU())
        self.conv5 = Deconv3d(2 * ch, 2 * ch)
        self.conv6 = Deconv3d(2 * ch, ch)

    def forward(
        self, x: torch.Tensor, presqu: torch.Tensor | None, postsqu: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns the refined volume (like ``x``) and the two skip tensors PSMNet passes on."""
        out = self.conv1(x)
        pre = residual(self.conv2, out, postsqu, relu=True)  # the first hourglass has no postsqu
        out = self.conv4(self.conv3(pre))
        up = self.conv5(out, pre.shape[2:])
        post = add_(up, presqu if presqu is not None else pre, relu=True)
        return self.conv6(post, x.shape[2:]), pre, post


def classifier(ch: int) -> nn.Sequential:
    """conv-bn-relu then a 1-channel 3D convolution: the matching score of every level."""
    return nn.Sequential(conv_bn_3d(ch, ch), ReLU(), Conv3d(ch, 1, 3, 1, 1, bias=False))


class StackedHourglass(nn.Module):
    """PSMNet's stacked hourglass; the score is the sum of the three classifiers (as in PSMNet).

    Args:
        in_ch: channels of the cost volume (2 x feature channels).
        ch: channels of the 3D CNN (PSMNet: 32).
    """

    def __init__(self, in_ch: int, ch: int = 32) -> None:
        super().__init__()
        self.dres0 = nn.Sequential(conv_bn_3d(in_ch, ch), ReLU(), conv_bn_3d(ch, ch), ReLU())
        self.dres1 = nn.Sequential(conv_bn_3d(ch, ch), ReLU(), conv_bn_3d(ch, ch))
        self.hourglasses = nn.ModuleList(Hourglass(ch) for _ in range(3))
        self.classifiers = nn.ModuleList(classifier(ch) for _ in range(3))

    def stem(self, volume: torch.Tensor) -> torch.Tensor:
        """The first four 3D convolutions: (B, in_ch, D, h, w) -> (B, ch, D, h, w)."""
        cost0 = self.dres0(volume)
        return residual(self.dres1, cost0, cost0)

    def head(
        self, cost0: torch.Tensor, recompute: bool = False, all_scores: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The three hourglasses and classifiers: (B, ch, D, h, w) -> (B, 1, D, h, w).

        Args:
            cost0: the stem's output.
            recompute: checkpoint every hourglass and every classifier (see :func:`checkpointed`).
            all_scores: return PSMNet's three outputs, the running sums after the first, second and third
                classifier (the last is the usual score), for its three-output training loss.
        """

        def stage(module: nn.Module, *args: torch.Tensor | None):
            if not recompute:
                return module(*args)
            tensors = [a for a in args if a is not None]  # checkpoint takes tensors; the first hourglass has None
            slots = [a is not None for a in args]

            def fn(*inner: torch.Tensor):
                it = iter(inner)
                return module(*(next(it) if used else None for used in slots))

            return checkpointed(fn, module, *tensors)

        def plus(module: nn.Module, x: torch.Tensor, other: torch.Tensor) -> torch.Tensor:
            return stage(module, x) + other if recompute else residual(module, x, other)

        out1, pre1, post1 = stage(self.hourglasses[0], cost0, None, None)
        out1 = add_(out1, cost0)
        out2, _, post2 = stage(self.hourglasses[1], out1, pre1, post1)
        out2 = add_(out2, cost0)
        out3, _, _ = stage(self.hourglasses[2], out2, pre1, post2)
        out3 = add_(out3, cost0)
        score1 = stage(self.classifiers[0], out1)
        score2 = plus(self.classifiers[1], out2, score1)
        score3 = plus(self.classifiers[2], out3, score2)
        return (score1, score2, score3) if all_scores else score3

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        """(B, in_ch, D, h, w) -> (B, 1, D, h, w)."""
        return self.head(self.stem(volume))


class BasicAggregation(nn.Module):
    """PSMNet's 'basic' 3D CNN: two convolutions, ``blocks`` residual pairs, a classifier."""

    def __init__(self, in_ch: int, ch: int = 32, blocks: int = 4) -> None:
        super().__init__()
        self.dres0 = nn.Sequential(conv_bn_3d(in_ch, ch), ReLU(), conv_bn_3d(ch, ch), ReLU())
        self.blocks = nn.ModuleList(
            nn.Sequential(conv_bn_3d(ch, ch), ReLU(), conv_bn_3d(ch, ch)) for _ in range(blocks)
        )
        self.classifier = classifier(ch)

    def stem(self, volume: torch.Tensor) -> torch.Tensor:
        """The first two 3D convolutions: (B, in_ch, D, h, w) -> (B, ch, D, h, w)."""
        return self.dres0(volume)

    def head(self, cost: torch.Tensor, recompute: bool = False) -> torch.Tensor:
        """The residual blocks and the classifier, each checkpointed when ``recompute``; -> (B, 1, D, h, w)."""
        for block in self.blocks:
            cost = checkpointed(block, block, cost) + cost if recompute else residual(block, cost, cost)
        return checkpointed(self.classifier, self.classifier, cost) if recompute else self.classifier(cost)

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        """(B, in_ch, D, h, w) -> (B, 1, D, h, w)."""
        return self.head(self.stem(volume))


def build_aggregation(kind: str, in_ch: int, ch: int, basic_blocks: int = 4) -> nn.Module:
    """The 3D CNN named in the model config ('hourglass' or 'basic')."""
    if kind == "hourglass":
        return StackedHourglass(in_ch, ch)
    if kind == "basic":
        return BasicAggregation(in_ch, ch, basic_blocks)
    raise ValueError(f"unknown aggregation '{kind}' (allowed: 'hourglass', 'basic')")

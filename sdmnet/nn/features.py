"""PSMNet-style 2D feature extractor with spatial pyramid pooling, at quarter resolution, for any input size.

Cascaded 3x3 convolutions (the first with stride 2), four residual stages (the second with stride 2, the last
dilated), and a spatial pyramid pooling module whose four branches pool the quarter-resolution map into grids
of ``(h // s, w // s)`` cells for ``s`` in 64, 32, 16, 8 feature pixels (at least one cell). At the paper's
256x512 input these are PSMNet's 64/32/16/8 average-pooling windows exactly; smaller inputs keep working
instead of failing on a window larger than the map. The pooled branches have no batch normalisation: at batch
size 1 a 1x1 pooled map has no spatial statistics. The extractor is shared by both views (same weights).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from sdmnet.nn.kernels import residual
from sdmnet.nn.recompute import checkpointed

POOL_WINDOWS = (64, 32, 16, 8)


def conv_bn(in_ch: int, out_ch: int, kernel: int, stride: int, dilation: int = 1) -> nn.Sequential:
    """A bias-free 2D convolution with 'same'-style padding followed by batch normalisation."""
    pad = dilation * (kernel - 1) // 2
    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, kernel, stride, pad, dilation=dilation, bias=False), nn.BatchNorm2d(out_ch)
    )


class BasicBlock(nn.Module):
    """PSMNet's residual block: conv-bn-relu-conv-bn plus a (projected) shortcut, no final ReLU."""

    def __init__(self, in_ch: int, out_ch: int, stride: int, dilation: int) -> None:
        super().__init__()
        self.conv1 = nn.Sequential(conv_bn(in_ch, out_ch, 3, stride, dilation), nn.ReLU(inplace=True))
        self.conv2 = conv_bn(out_ch, out_ch, 3, 1, dilation)
        self.shortcut = conv_bn(in_ch, out_ch, 1, stride) if (stride != 1 or in_ch != out_ch) else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_ch, H, W) -> (B, out_ch, H / stride, W / stride)."""
        return residual(self.conv2, self.conv1(x), self.shortcut(x))  # one oneDNN call in inference


def make_stage(in_ch: int, out_ch: int, blocks: int, stride: int, dilation: int) -> nn.Sequential:
    """``blocks`` residual blocks, the first one changing channels and stride."""
    layers = [BasicBlock(in_ch, out_ch, stride, dilation)]
    layers += [BasicBlock(out_ch, out_ch, 1, dilation) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class FeatureExtractor(nn.Module):
    """Images (B, 1, H, W) in [0, 1] -> features (B, C, ceil(H/4), ceil(W/4)), C = ``out_channels``.

    Args:
        out_channels: channels of the output (32 in the paper).
        blocks: residual blocks of the four stages (PSMNet: 3, 16, 3, 3).
        in_channels: image channels (1 for the grey NIR images).
        width: channels of the first stage w; the stages have w, 2w, 4w, 4w, the pyramid branches w each and
            the fusion 4w (PSMNet: w = 32). The 2D cost grows as w squared.
        pool_windows: the pyramid's pooling windows in feature px, one branch each (PSMNet's 64, 32, 16, 8).
            On a 128x256 input the 64 and 32 windows pool the whole 32x64 map into one or two cells: a code of
            the whole image that every pixel's feature carries; fewer windows keep the features local.
    """

    def __init__(
        self,
        out_channels: int = 32,
        blocks: tuple[int, ...] = (3, 16, 3, 3),
        in_channels: int = 1,
        width: int = 32,
        pool_windows: tuple[int, ...] = POOL_WINDOWS,
    ):
        super().__init__()
        w = width
        self.pool_windows = tuple(pool_windows)
        self.first = nn.Sequential(
            conv_bn(in_channels, w, 3, 2),
            nn.ReLU(inplace=True),
            conv_bn(w, w, 3, 1),
            nn.ReLU(inplace=True),
            conv_bn(w, w, 3, 1),
            nn.ReLU(inplace=True),
        )
        self.stage1 = make_stage(w, w, blocks[0], 1, 1)
        self.stage2 = make_stage(w, 2 * w, blocks[1], 2, 1)
        self.stage3 = make_stage(2 * w, 4 * w, blocks[2], 1, 1)
        self.stage4 = make_stage(4 * w, 4 * w, blocks[3], 1, 2)
        self.branches = nn.ModuleList(
            nn.Sequential(nn.Conv2d(4 * w, w, 1, bias=True), nn.ReLU(inplace=True)) for _ in self.pool_windows
        )
        self.fuse = nn.Sequential(
            conv_bn(2 * w + 4 * w + w * len(self.pool_windows), 4 * w, 3, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(4 * w, out_channels, 1, bias=False),
        )

    def forward(self, images: torch.Tensor, recompute: bool = False) -> torch.Tensor:
        """Extract quarter-resolution features; see the class docstring for shapes.

        ``recompute`` checkpoints the stages (:func:`sdmnet.nn.recompute.checkpointed`): the same output and
        gradients, with only the maps between stages kept for the backward pass.
        """
        if not recompute:
            return self.pool_and_fuse(*self.backbone(images))
        raw = checkpointed(self.stage2, self, checkpointed(lambda t: self.stage1(self.first(t - 0.5)), self, images))
        skip = checkpointed(lambda t: self.stage4(self.stage3(t)), self, raw)
        return checkpointed(self.pool_and_fuse, self, raw, skip)

    def backbone(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The residual stages: the quarter-resolution maps after stage 2 (2w ch) and stage 4 (4w ch)."""
        raw = self.stage2(self.stage1(self.first(images - 0.5)))
        return raw, self.stage4(self.stage3(raw))

    def pool_and_fuse(self, raw: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        """Spatial pyramid pooling of ``skip`` and the fusion with ``raw`` into the output features."""
        h, w = skip.shape[-2:]
        pooled = []
        for window, branch in zip(self.pool_windows, self.branches, strict=True):
            grid = (max(1, h // window), max(1, w // window))
            branch_out = branch(F.adaptive_avg_pool2d(skip, grid))
            pooled.append(F.interpolate(branch_out, size=(h, w), mode="bilinear", align_corners=False))
        return self.fuse(torch.cat([raw, skip, *pooled[::-1]], dim=1))

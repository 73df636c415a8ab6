"""PSMNet (Chang and Chen 2018, stacked hourglass) as the speed and memory reference of ``sdmnet bench``.

The network is SDMNet's own backbone (:class:`sdmnet.nn.features.FeatureExtractor` and
:class:`sdmnet.nn.aggregation.StackedHourglass`, the PSMNet design both follow) with PSMNet's choices where the two
differ:

* the concatenation volume over the quarter-resolution levels ``0 .. D/4 - 1``, i.e. disparities ``[0, D)``
  (PSMNet's ``maxdisp``), whatever the rig can see;
* three outputs: the running sums of the three classifiers, each upsampled to ``(D, H, W)`` as PSMNet's one
  trilinear interpolation does (``align_corners=False``, PSMNet's call on current torch: quarter level k lands
  at ``4k + 1.5`` px), a softmax over the D levels and the regression ``sum_d d p_d``; inference returns the
  last;
* one view and supervised training: smooth-L1 against the label on the pixels with ``label < D``, the three
  outputs weighted 0.5, 0.7 and 1.0.

Precision, memory layout and code follow SDMNet's (the convolutions under the same autocast, channels-last 3D
tensors on the CPU, the same cost-volume code, and the regression in float32 in SDMNet's own code, see
:func:`psmnet_regression`), so that a side-by-side timing compares the designs, not the implementations.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from sdmnet.config import ModelConfig
from sdmnet.nn.aggregation import StackedHourglass
from sdmnet.nn.cost_volume import concat_volume, volume_layout
from sdmnet.nn.features import FeatureExtractor
from sdmnet.nn.model import pad_to_multiple, regress_levels
from sdmnet.nn.precision import autocast

OUTPUT_WEIGHTS = (0.5, 0.7, 1.0)


def psmnet_regression(score: torch.Tensor, out_size: tuple[int, int], max_disp: int) -> torch.Tensor:
    """PSMNet's disparity regression of quarter-resolution scores (B, 1, D/4, h, w) -> (B, 1, H, W) px in [0, D).

    PSMNet interpolates the scores trilinearly to (D, H, W) at once. Trilinear interpolation is the product of
    three linear ones, so SDMNet's :func:`sdmnet.nn.model.regress_levels` (the levels first, then the rows and
    columns; banded in CPU inference, one matmul in training) gives PSMNet's values to float rounding, with the
    same implementation as SDMNet's regression.
    """
    return regress_levels(score, out_size, max_disp, 0, align_corners=False)


class PSMNetReference(nn.Module):
    """PSMNet's stacked-hourglass network over disparities ``[0, max_disp)``, one view.

    Args:
        config: SDMNet's model config, for the backbone sizes and the precision (its window is not used).
        max_disp: PSMNet's ``maxdisp`` D in px, a multiple of 4.
    """

    def __init__(self, config: ModelConfig, max_disp: int) -> None:
        super().__init__()
        if max_disp <= 0 or max_disp % 4:
            raise ValueError(f"PSMNet max_disp = {max_disp} must be a positive multiple of 4")
        self.config = config
        self.max_disp = max_disp
        self.features = FeatureExtractor(
            config.feature_channels, config.feature_blocks, width=config.feature_width, pool_windows=config.pool_windows
        )
        self.aggregation = StackedHourglass(2 * config.feature_channels, config.volume_channels)

    def forward(
        self, left: torch.Tensor, right: torch.Tensor
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Left-view disparity (B, 1, H, W) px of the pair (B, 1, H, W) x 2; in training mode the three outputs."""
        h, w = left.shape[-2:]
        pair = torch.cat([pad_to_multiple(left), pad_to_multiple(right)], dim=0)
        size = (pair.shape[-2], pair.shape[-1])
        with autocast(self.config.precision, left.device.type):
            feats = self.features(pair)
            b = left.shape[0]
            volume = concat_volume(feats[:b], feats[b:], 0, self.max_disp // 4 - 1, volume_layout(feats.device))
            agg = self.aggregation
            scores = agg.head(agg.stem(volume), all_scores=True)
        if not self.training:
            return psmnet_regression(scores[-1], size, self.max_disp)[..., :h, :w]
        preds = [psmnet_regression(s, size, self.max_disp)[..., :h, :w] for s in scores]
        return preds[0], preds[1], preds[2]


def psmnet_loss(
    outputs: tuple[torch.Tensor, torch.Tensor, torch.Tensor], label: torch.Tensor, max_disp: int
) -> torch.Tensor:
    """PSMNet's supervised loss: ``0.5 L1s(out1) + 0.7 L1s(out2) + L1s(out3)`` on the pixels with a label < D.

    Args:
        outputs: the three (B, 1, H, W) disparity maps of :class:`PSMNetReference` in training mode.
        label: (B, 1, H, W) disparity label in px (non-finite: no label).
        max_disp: D in px.

    Returns:
        The scalar loss (mean smooth-L1 over the labelled pixels, beta 1 px, per output).
    """
    mask = torch.isfinite(label) & (label < max_disp)
    target = label[mask]
    return sum(w * F.smooth_l1_loss(out[mask], target) for w, out in zip(OUTPUT_WEIGHTS, outputs, strict=True))

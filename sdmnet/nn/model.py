"""SDMNet: shared 2D features, a concatenation cost volume, 3D aggregation and soft-argmin regression.

``d_l = f(I_l, I_r)`` and ``d_r = f(I_r, I_l)`` use the same weights through mirroring: flipping a pair
left-right turns the right view into a left view with positive disparity, because a right pixel x matches the
left pixel ``x + d_r`` and, in flipped columns ``x' = W - 1 - x``, that is ``x' - d_r``. So
``d_r = flip(f(flip(I_r), flip(I_l)))``. Both views go through the network as one batch.

Shapes: images (B, 1, H, W) float in [0, 1]; disparity (B, 1, H, W) in px inside
``[min_disp, min_disp + max_disp]``. Any H, W work: the inputs are padded (replicated bottom and right rows and
columns) to a multiple of 16 and the output is cropped back.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.modules.batchnorm import _BatchNorm
from torch.nn.utils.fusion import fuse_conv_bn_eval

from sdmnet.config import ModelConfig
from sdmnet.nn.aggregation import Deconv3d, build_aggregation
from sdmnet.nn.cost_volume import concat_volume, disparity_levels, volume_layout
from sdmnet.nn.distribution import distribution_of_scores
from sdmnet.nn.features import FeatureExtractor
from sdmnet.nn.kernels import ConvReLU, ReLU, lone_conv
from sdmnet.nn.precision import autocast
from sdmnet.nn.recompute import checkpointed
from sdmnet.nn.warp import warp_right_to_left

PAD_MULTIPLE = 16


def prefilter(images: torch.Tensor, sigma_px: float) -> torch.Tensor:
    """Gaussian pre-filter of (B, 1, H, W) images (paper 5.4, against skin texture); identity for sigma 0."""
    if sigma_px <= 0:
        return images
    radius = max(1, math.ceil(3 * sigma_px))
    x = torch.arange(-radius, radius + 1, dtype=images.dtype, device=images.device)
    kernel = torch.exp(-0.5 * (x / sigma_px) ** 2)
    kernel = kernel / kernel.sum()
    padded = F.pad(images, (radius, radius, radius, radius), mode="replicate")
    out = F.conv2d(padded, kernel.view(1, 1, 1, -1))
    return F.conv2d(out, kernel.view(1, 1, -1, 1))


BAND_VALUES = 1 << 20  # full-resolution scores per band of rows in CPU inference (4 MB in float32)


def soft_argmin(score: torch.Tensor, out_size: tuple[int, int], min_disp: int, max_disp: int) -> torch.Tensor:
    """Regress sub-pixel disparity from quarter-resolution scores (B, 1, K, h, w), K = max_disp / 4 + 1.

    The scores are interpolated to the D + 1 full-resolution levels ``min_disp .. min_disp + max_disp`` (level k
    lands exactly on 4k) and to the image size, and ``sum_d d * softmax(score)_d`` is returned as (B, 1, H, W)
    (:func:`regress_levels`).
    """
    return regress_levels(score, out_size, max_disp + 1, min_disp, align_corners=True)


def regress_levels(
    score: torch.Tensor, out_size: tuple[int, int], levels: int, first: int, align_corners: bool
) -> torch.Tensor:
    """``sum_l d_l softmax_l(up(score))`` (B, 1, H, W) of quarter-resolution scores (B, 1, K, h, w), in float32.

    ``up`` interpolates the K quarter levels linearly to ``levels`` full-resolution levels of disparity
    ``d_l = first + l`` (``align_corners`` as in ``F.interpolate``), then the rows and columns bilinearly
    (``align_corners=False``) to ``out_size``. In CPU inference, when H is a whole multiple of h (always so inside
    the networks, whose inputs are padded to a multiple of 16), the second step runs in bands of rows
    (:func:`banded_expectation`): the same values to float rounding, with no full-resolution (B, L, H, W) volume.
    SDMNet's regression and the PSMNet reference's are both this function, so a timing of the two compares
    windows, not implementations.
    """
    score = score.float()
    h, w = score.shape[-2:]
    score = F.interpolate(score, size=(levels, h, w), mode="trilinear", align_corners=align_corners)[:, 0]
    values = torch.arange(levels, dtype=score.dtype, device=score.device) + float(first)
    if score.is_cpu and out_size[0] % h == 0 and not (torch.is_grad_enabled() and score.requires_grad):
        rows = max(1, BAND_VALUES // (score.shape[0] * levels * out_size[0] // h * out_size[1]))
        return banded_expectation(score, values, out_size, rows)
    score = F.interpolate(score, size=out_size, mode="bilinear", align_corners=False)
    prob = torch.softmax(score, dim=1)
    # L x (B, L, H W) -> (B, H W): no product volume in memory, and no transposed copy of ``prob``
    # (einsum makes one at batch 2)
    return torch.matmul(values, prob.flatten(2)).view(prob.shape[0], 1, *prob.shape[2:])


def banded_expectation(score: torch.Tensor, values: torch.Tensor, size: tuple[int, int], rows: int) -> torch.Tensor:
    """``sum_l values_l softmax_l(bilinear(score))`` (B, 1, H, W) of (B, L, h, w) scores, ``rows`` rows at a time.

    A band of output rows needs the score rows under it and one more on each side: bilinear interpolation
    (``align_corners=False``) at an integer factor ``H / h`` reads at most one row beyond a band's own, and
    interpolating that crop at the same factor gives the band's rows exactly as interpolating the whole map
    does. Each band's upsampled scores and weights stay in cache, where the whole-map path writes and reads
    back a (B, L, H, W) volume three times (at the paper shape 28 MB per pair). No
    autograd: training takes the whole-map path, whose backward pass is cheaper than recomputing bands.

    Args:
        score: (B, L, h, w) scores at the L full-resolution levels.
        values: (L,) the disparity of each level.
        size: (H, W) output size, H a whole multiple of h; any W.
        rows: score rows per band.
    """
    b, _, h, _ = score.shape
    factor = size[0] // h
    sums = torch.stack([values, torch.ones_like(values)])  # one pass gives numerator and denominator
    out = score.new_empty(b, 1, *size)
    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        a, c = max(0, r0 - 1), min(h, r1 + 1)
        up = F.interpolate(score[:, :, a:c], size=(factor * (c - a), size[1]), mode="bilinear", align_corners=False)
        up = up[:, :, factor * (r0 - a) : factor * (r1 - a)]
        weight = up.sub_(up.amax(1, keepdim=True)).exp_()  # softmax numerators, max-shifted against overflow
        num_den = torch.matmul(sums, weight.flatten(2))
        out[:, 0, factor * r0 : factor * r1] = (num_den[:, 0] / num_den[:, 1]).view(b, -1, size[1])
    return out


def pad_to_multiple(images: torch.Tensor, multiple: int = PAD_MULTIPLE) -> torch.Tensor:
    """(B, C, H, W) images padded at the bottom and right (replicated) to a multiple of ``multiple`` px."""
    h, w = images.shape[-2:]
    ph, pw = (-h) % multiple, (-w) % multiple
    return F.pad(images, (0, pw, 0, ph), mode="replicate") if (ph or pw) else images


def fill_unmatched(disp: torch.Tensor) -> torch.Tensor:
    """Left-view disparity (B, 1, H, W) px with each row's unmatched band filled; a new tensor.

    A pixel whose match ``x - d`` lies left of the other image (``x < d``) sees nothing of it: neither the cost
    volume nor any loss term says anything there, and the network's guess drifts towards the middle of its window
    (on the validation pairs of the acrylic sets it erred 1.5-2.0 px in the 44 leftmost columns against 0.9-1.2
    px elsewhere). Such pixels left of the row's first pixel with ``x >= d`` take that pixel's disparity: the
    background fill KITTI's devkit applies to a map's invalid pixels, and the one SGBM's scored maps get. A row
    with no such pixel is left as it is.
    """
    w = disp.shape[-1]
    cols = torch.arange(w, device=disp.device, dtype=disp.dtype).view(1, 1, 1, w)
    inside = cols >= disp
    first = inside.to(torch.uint8).argmax(dim=-1, keepdim=True)  # the first True of each row (0 where none)
    value = disp.gather(-1, first)
    band = (cols < first) & inside.any(dim=-1, keepdim=True)
    return torch.where(band, value.expand_as(disp), disp)


def fill_unmatched_right(disp: torch.Tensor) -> torch.Tensor:
    """:func:`fill_unmatched` of a right-view disparity (match ``x + d`` right of the other image), as mirrored."""
    return fill_unmatched(disp.flip(-1)).flip(-1)


def fuse_views(d_left: torch.Tensor, d_right: torch.Tensor) -> torch.Tensor:
    """Left-view disparity (B, 1, H, W) px averaged with the right view's at each pixel's match; a new tensor.

    ``(d_L(x) + d_R(x - d_L(x))) / 2``, ``d_R`` sampled linearly between its two neighbouring columns, wherever the
    match ``x - d_L`` lies inside the right image; elsewhere ``d_L``. The two views are two estimates of one
    surface from two passes whose errors are partly their own, so their mean errs less where both see it; where
    the right view sees an occluder instead, the mean mixes the two depths. For the right view, mirror both maps.
    """
    w = d_left.shape[-1]
    x = torch.arange(w, device=d_left.device, dtype=d_left.dtype).view(1, 1, 1, w) - d_left
    inside = (x >= 0) & (x <= w - 1)
    return torch.where(inside, 0.5 * (d_left + warp_right_to_left(d_right, d_left)), d_left)


def fuse_both_views(d_left: torch.Tensor, d_right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(d_l, d_r)`` each fused with the other at its match (:func:`fuse_views`, the right view on mirrored maps)."""
    return fuse_views(d_left, d_right), fuse_views(d_right.flip(-1), d_left.flip(-1)).flip(-1)


class SDMNet(nn.Module):
    """The self-supervised disparity network of the paper (PSMNet backbone, both views, one set of weights)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.features = FeatureExtractor(
            config.feature_channels, config.feature_blocks, width=config.feature_width, pool_windows=config.pool_windows
        )
        self.aggregation = build_aggregation(
            config.aggregation, 2 * config.feature_channels, config.volume_channels, config.basic_blocks
        )
        if config.batch_norm == "batch":
            use_batch_statistics(self)

    def _autocast(self, device_type: str) -> torch.autocast:
        return autocast(self.config.precision, device_type)

    def _volume(self, feats: torch.Tensor) -> torch.Tensor:
        """The concatenation volume of the left half of a (2B, C, h, w) feature batch against the right half."""
        k_lo, k_hi = disparity_levels(self.config.min_disp, self.config.max_disp)
        b = feats.shape[0] // 2
        return concat_volume(feats[:b], feats[b:], k_lo, k_hi, volume_layout(feats.device))

    def features_of(self, images: torch.Tensor) -> torch.Tensor:
        """2D features (N, C, h, w) of padded images (N, 1, Hp, Wp), at the model's precision and checkpointing."""
        with self._autocast(images.device.type):
            return self.features(images, recompute=self.config.recompute == "all")

    def _match(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """Disparity of ``left`` against ``right`` for an already padded batch; (B, 1, Hp, Wp)."""
        return self._disparity(self.features_of(torch.cat([left, right], dim=0)), left.shape[-2:])

    def _disparity(self, feats: torch.Tensor, size: torch.Size) -> torch.Tensor:
        """Disparity (B, 1, *size) of a (2B, C, h, w) feature batch: B reference views, then the B others.

        With ``recompute`` on, the volume and the 3D stem form one checkpointed stage, so the (B, 2C, D/4 + 1,
        h, w) volume is never kept for the backward pass (see :func:`sdmnet.nn.recompute.checkpointed`).
        """
        cfg = self.config
        score = self._scores(feats)
        regress = lambda s: soft_argmin(s, size, cfg.min_disp, cfg.max_disp)  # noqa: E731
        return checkpointed(regress, None, score) if cfg.recompute == "all" else regress(score)

    def _scores(self, feats: torch.Tensor) -> torch.Tensor:
        """The aggregated quarter-resolution scores (B, 1, K, h, w) of a (2B, C, h, w) feature batch."""
        agg = self.aggregation
        with self._autocast(feats.device.type):
            if self.config.recompute == "off":
                return agg(self._volume(feats))
            return agg.head(checkpointed(lambda f: agg.stem(self._volume(f)), agg, feats), recompute=True)

    def distribution(
        self, left: torch.Tensor, right: torch.Tensor, right_view: bool = False
    ) -> dict[str, torch.Tensor]:
        """The left view's disparity distribution (:func:`sdmnet.nn.distribution.distribution_of_scores`): its
        ``mean`` (the disparity ``forward`` returns, to float rounding), ``std`` in px and ``entropy`` in nats,
        each (B, 1, H, W). Inference only (no autograd through the band loop).

        ``right_view`` adds ``right``, the right view's disparity as ``forward`` of the mirrored pair gives it (to
        float rounding). With :attr:`fuses_views` the pass of the mirrored pair is made anyway, so the right view
        costs nothing more: two passes in all, where the distribution and then ``forward`` would take four.
        """
        h, w = left.shape[-2:]
        padded = pad_to_multiple(left), pad_to_multiple(right)
        score = self._scores(self.features_of(torch.cat(padded, dim=0)))
        out = distribution_of_scores(score, padded[0].shape[-2:], self.config.min_disp, self.config.max_disp)
        out = {key: value[..., :h, :w] for key, value in out.items()}
        if self.fills_border:
            out["mean"] = fill_unmatched(out["mean"])
        if not (self.fuses_views or right_view):
            return out
        d_right = self._single_right(left, right)
        if self.fuses_views:
            out["mean"], d_right = fuse_both_views(out["mean"], d_right)
        if right_view:
            out["right"] = d_right
        return out

    @property
    def fills_border(self) -> bool:
        """Whether outputs get :func:`fill_unmatched`: ``border_fill = "row"`` and eval mode (never in training)."""
        return self.config.border_fill == "row" and not self.training

    @property
    def fuses_views(self) -> bool:
        """Whether outputs get :func:`fuse_views`: ``view_fusion = "mean"`` and eval mode (never in training)."""
        return self.config.view_fusion == "mean" and not self.training

    def forward(
        self, left: torch.Tensor, right: torch.Tensor, both: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Left-view disparity (B, 1, H, W) px of the pair (B, 1, H, W) x 2; ``(d_l, d_r)`` when ``both``.

        Training calls ``model(left, right, both=True)`` so that DistributedDataParallel sees the forward.
        """
        if both:
            return self.both_views(left, right)
        if self.fuses_views:
            return self.inference_views(left, right)[0]
        return self._single(left, right)

    def _single(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """The left view's disparity from a pass of the pair alone (filled where :attr:`fills_border`)."""
        h, w = left.shape[-2:]
        disp = self._match(pad_to_multiple(left), pad_to_multiple(right))[..., :h, :w]
        return fill_unmatched(disp) if self.fills_border else disp

    def _single_right(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """The right view's disparity from a pass of the mirrored pair, ``flip(_single(flip(I_r), flip(I_l)))``."""
        return self._single(right.flip(-1), left.flip(-1)).flip(-1)

    def inference_views(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(d_l, d_r)`` as inference gives them, from two passes: the left view as ``forward`` matches it and the
        right view as ``forward`` of the mirrored pair does, ``flip(forward(flip(I_r), flip(I_l)))``. Each pass is
        filled where :attr:`fills_border`; where :attr:`fuses_views` each view is then fused with the other
        (:func:`fuse_views`), which ``forward`` alone would take two passes for each view to do."""
        d_left, d_right = self._single(left, right), self._single_right(left, right)
        return fuse_both_views(d_left, d_right) if self.fuses_views else (d_left, d_right)

    def both_views(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(d_l, d_r)``, each (B, 1, H, W) px, from one batched pass with the mirrored pair.

        ``mirror = "images"``: the right view is matched on the mirrored images, ``flip(f(flip(I_r),
        flip(I_l)))``, 2D features of four images. ``mirror = "features"``: the 2D features of the two views
        are computed once and the right view is matched on their mirrored maps, ``flip(F_r)`` against
        ``flip(F_l)``; the 3D network and the regression are the same. The left view's disparity, the one
        inference returns, is the same function of the pair either way. In eval mode with ``border_fill = "row"``
        each view's unmatched band is filled (:func:`fill_unmatched`), as ``forward`` fills the left view's. With
        ``view_fusion = "mean"`` in eval mode both views come from their own passes, fused (:meth:`inference_views`).
        """
        if self.fuses_views:
            return self.inference_views(left, right)
        h, w = left.shape[-2:]
        b = left.shape[0]
        images = self.encoded_images(left, right)
        feats = self.features_of(images)
        if self.config.mirror == "images":
            disp = self._disparity(feats, images.shape[-2:])[..., :h, :w]
            d_left, d_right = disp[:b], disp[b:].flip(-1)
        else:
            f_left, f_right = feats[:b], feats[b:]
            mirrored = torch.cat([f_left, f_right.flip(-1), f_right, f_left.flip(-1)], dim=0)  # refs, then others
            disp = self._disparity(mirrored, images.shape[-2:])
            d_left, d_right = disp[:b, ..., :h, :w], disp[b:].flip(-1)[..., :h, :w]
        if self.fills_border:
            return fill_unmatched(d_left), fill_unmatched_right(d_right)
        return d_left, d_right

    def encoded_images(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """The padded batch of images whose 2D features a training step (:meth:`both_views`) computes.

        ``mirror = "images"``: ``(I_l, flip I_r, I_r, flip I_l)``, the reference views then the others, 4B
        images; ``mirror = "features"``: ``(I_l, I_r)``, 2B images.
        """
        if self.config.mirror == "images":
            return pad_to_multiple(torch.cat([left, right.flip(-1), right, left.flip(-1)], dim=0))
        return pad_to_multiple(torch.cat([left, right], dim=0))


def use_batch_statistics(model: nn.Module) -> nn.Module:
    """Make every batch norm of ``model`` normalise by the statistics of its current batch, always; in place.

    At batch 1 a training step's statistics are those of one pair's two views, while PyTorch's running averages
    (what eval mode uses) mix the pairs and the iterations of training; on the main job's varied scenes eval mode
    scored 0.2-0.5 px worse than the same weights in train mode. Without running buffers (``track_running_stats``
    off) eval and training normalise alike: per image pair, as instance-style normalisation does. The learned
    scale and shift stay; the state dict has no running buffers.
    """
    for module in model.modules():
        if isinstance(module, _BatchNorm):
            module.track_running_stats = False
            module.running_mean = module.running_var = module.num_batches_tracked = None
    return model


def use_cpu_layout(model: nn.Module) -> nn.Module:
    """Channels-last weights for the CPU: 2D ``features`` (NHWC) and 3D ``aggregation`` (NDHWC); in place.

    oneDNN runs convolutions in channels-last; with weights in the default layout every 2D convolution first
    copies its input into it. Same arithmetic, no copies.
    """
    model.features.to(memory_format=torch.channels_last)
    model.aggregation.to(memory_format=torch.channels_last_3d)
    return model


def fold_batch_norm(model: nn.Module) -> nn.Module:
    """Fold every batch norm that follows a convolution into it, for inference only; in place, eval mode.

    In eval mode a batch norm is an affine map per channel, so ``bn(conv(x))`` is one convolution with scaled
    weights and a bias: the same disparities to float rounding, without a pass over every feature map and
    volume (PyTorch's ``fuse_conv_bn_eval``). In bfloat16 that rounding is bfloat16's, so single pixels may move
    by a fraction of a pixel. Batch norms without running statistics (``batch_norm = "batch"``) depend on the
    batch and stay as they are. A ReLU that then follows a convolution becomes its post-op
    (:class:`sdmnet.nn.kernels.ConvReLU`), which saves one more pass. The model cannot be trained afterwards: its
    batch norms are gone.
    """
    model.eval()
    for module in list(model.modules()):
        if isinstance(module, Deconv3d) and module.bn.track_running_stats:
            module.conv = fuse_conv_bn_eval(module.conv, module.bn, transpose=True)
            module.bn = nn.Identity()
        elif isinstance(module, nn.Sequential):
            layers = list(module)
            for i in range(len(layers) - 1):
                conv, norm = layers[i], layers[i + 1]
                if (
                    isinstance(conv, (nn.Conv2d, nn.Conv3d))
                    and isinstance(norm, _BatchNorm)
                    and norm.track_running_stats
                ):
                    module[i] = fuse_conv_bn_eval(conv, norm)
                    module[i + 1] = nn.Identity()
    for module in list(model.modules()):  # then every convolution that a ReLU follows takes it as a post-op
        if isinstance(module, nn.Sequential):
            for i in range(len(module) - 1):
                conv = lone_conv(module[i])
                if conv is not None and isinstance(module[i + 1], (nn.ReLU, ReLU)):
                    module[i] = ConvReLU(conv)
                    module[i + 1] = nn.Identity()
    return model


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)

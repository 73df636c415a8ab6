"""The self-supervised loss of SDMNet (paper equations 1 to 6) and the region strategy (section 3.3).

For each view v in (left, right), with I_v' the other view warped by the predicted disparity (:mod:`sdmnet.nn.warp`):

* appearance (eq. 3): ``0.85 (1 - SSIM(I, I'))/2 + 0.15 |I - I'| + 0.15 |grad I - grad I'|``, SSIM on 3x3 windows
  (``ssim_window``);
* smoothness (eq. 4): ``|d_xx| exp(-|I_x|) + |d_yy| exp(-|I_y|)``, second differences of the disparity,
  central first differences of the image;
* cycle consistency (eq. 5): ``d_r' = d_l`` warped to the right view, ``d_l'' = d_r'`` warped back to the left,
  ``|d_l'' - d_l|``; and the symmetric right term ``|d_r'' - d_r|``;
* perceptual (eq. 6): mean squared difference of frozen VGG16 conv5_3 features of I and I'.

Smoothness and consistency measure disparity as a fraction of the top of the search window,
``d / (min_disp + D)`` (``d / D`` for a window from 0), as Monodepth [5] normalises it, so the paper's weights
do not change meaning with the rig's disparities or with how narrow the window is. The region strategy
restricts the reconstruction terms (appearance, consistency, perceptual) to the columns the warp can fill:
``x >= margin`` in the left view and ``x <= W - 1 - margin`` in the right view, ``margin = min_disp + D``;
smoothness, a prior, covers the whole image. Each term is a mean over its valid pixels; the total is
``w_a l_a + w_s l_s + w_c l_c + w_p l_p``, every term summed over both views.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from sdmnet.config import LossConfig
from sdmnet.nn.vgg import border_reach_cells
from sdmnet.nn.warp import sample_x, warp_left_to_right, warp_right_to_left
from sdmnet.training.proxy import proxy_loss, sgbm_proxy

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
VGG_STRIDE = 16  # conv5_3 lies after four 2x2 poolings
TERMS = ("appearance", "smoothness", "consistency", "perceptual", "proxy")


def masked_mean(values: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``values`` over the pixels where ``mask`` is 1 (all pixels when ``mask`` is None)."""
    if mask is None:
        return values.mean()
    mask = mask.expand_as(values)
    return (values * mask).sum() / mask.sum().clamp(min=1.0)


def ssim_map(x: torch.Tensor, y: torch.Tensor, window: int = 3) -> torch.Tensor:
    """SSIM of (B, C, H, W) images on ``window`` x ``window`` uniform windows (population statistics, reflected
    borders); ``window`` odd, the paper's 3 by default.

    Equals scikit-image's ``structural_similarity(win_size=window, gaussian_weights=False, data_range=1,
    use_sample_covariance=False, full=True)`` map away from the ``window // 2``-pixel border.
    """
    r = window // 2
    pad = (r, r, r, r)
    x, y = F.pad(x, pad, mode="reflect"), F.pad(y, pad, mode="reflect")
    mean = lambda a: F.avg_pool2d(a, window, 1)  # noqa: E731
    mu_x, mu_y = mean(x), mean(y)
    var_x = mean(x * x) - mu_x**2
    var_y = mean(y * y) - mu_y**2
    cov = mean(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * cov + SSIM_C2)
    den = (mu_x**2 + mu_y**2 + SSIM_C1) * (var_x + var_y + SSIM_C2)
    return num / den


def appearance_loss(
    image: torch.Tensor,
    recon: torch.Tensor,
    mask: torch.Tensor | None = None,
    alphas: tuple[float, float, float] = (0.85, 0.15, 0.15),
    ssim_window: int = 3,
) -> torch.Tensor:
    """Eq. 3 between an image and its reconstruction, (B, 1, H, W) each; ``mask`` (B, 1, H, W) of 0/1.

    ``ssim_window``: the SSIM's window (:func:`ssim_map`; the paper's 3).
    """
    a_ssim, a_l1, a_grad = alphas
    ssim_term = masked_mean((1 - ssim_map(image, recon, ssim_window)) / 2, mask)
    l1_term = masked_mean((image - recon).abs(), mask)
    gx = (image[..., :, 1:] - image[..., :, :-1]) - (recon[..., :, 1:] - recon[..., :, :-1])
    gy = (image[..., 1:, :] - image[..., :-1, :]) - (recon[..., 1:, :] - recon[..., :-1, :])
    mx = None if mask is None else mask[..., :, 1:] * mask[..., :, :-1]
    my = None if mask is None else mask[..., 1:, :] * mask[..., :-1, :]
    grad_term = masked_mean(gx.abs(), mx) + masked_mean(gy.abs(), my)
    return a_ssim * ssim_term + a_l1 * l1_term + a_grad * grad_term


def smoothness_loss(disp: torch.Tensor, image: torch.Tensor, edge_gain: float = 1.0) -> torch.Tensor:
    """Eq. 4: edge-aware second-order smoothness of (B, 1, H, W) disparity (in any unit) on its image.

    ``edge_gain`` g scales the image gradient in the edge weight ``exp(-g |dI|)``; the paper's is 1. On NIR images
    in [0, 1] a vessel edge changes the image by a few hundredths per px, so at g = 1 the weight stays above 0.95
    across it and the prior smooths straight over the vessel; g = 20-50 lets the disparity bend there.
    """
    dxx = disp[..., :, 2:] - 2 * disp[..., :, 1:-1] + disp[..., :, :-2]
    dyy = disp[..., 2:, :] - 2 * disp[..., 1:-1, :] + disp[..., :-2, :]
    ix = edge_gain * (image[..., :, 2:] - image[..., :, :-2]).abs() / 2
    iy = edge_gain * (image[..., 2:, :] - image[..., :-2, :]).abs() / 2
    return (dxx.abs() * torch.exp(-ix)).mean() + (dyy.abs() * torch.exp(-iy)).mean()


def cycle_consistency_loss(
    disp_left: torch.Tensor,
    disp_right: torch.Tensor,
    mask_left: torch.Tensor | None = None,
    mask_right: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 5 and its symmetric term for (B, 1, H, W) disparities: ``(|d_l'' - d_l|, |d_r'' - d_r|)`` means.

    ``d_r'(x) = d_l(x + d_r(x))``, ``d_l''(x) = d_r'(x - d_l(x))``; ``d_l'(x) = d_r(x - d_l(x))``,
    ``d_r''(x) = d_l'(x + d_r(x))``.
    """
    right_from_left = sample_x(disp_left, disp_right)
    left_cycle = sample_x(right_from_left, -disp_left)
    left_from_right = sample_x(disp_right, -disp_left)
    right_cycle = sample_x(left_from_right, disp_right)
    return (
        masked_mean((left_cycle - disp_left).abs(), mask_left),
        masked_mean((right_cycle - disp_right).abs(), mask_right),
    )


def perceptual_loss(
    network: nn.Module, image: torch.Tensor, recon: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Eq. 6: MSE of the network's features of ``image`` (a fixed target) and ``recon``; (B, 1, H, W) each.

    Where ``mask`` is 0 the reconstruction is replaced by the image itself before the features are taken (VGG's
    receptive field would otherwise carry the black margin into valid cells), and ``mask`` is reduced to the
    feature grid by a 16x16 minimum: a feature column counts only when every
    pixel under it is valid (conv5_3 features have a stride of 16 px).
    """
    with torch.no_grad():
        target = network(image)
    if mask is not None:
        recon = recon * mask + image * (1 - mask)  # the unfillable margin must not leak into valid features
    feats = network(recon)
    feat_mask = None
    if mask is not None:
        feat_mask = -F.max_pool2d(-mask, VGG_STRIDE, VGG_STRIDE)[..., : feats.shape[-2], : feats.shape[-1]]
    return masked_mean((feats.float() - target.float()) ** 2, feat_mask)


def perceptual_skip_columns(width: int, margin: int) -> int:
    """Columns on each view's unfillable side that the perceptual term can leave out without a change.

    Under the region strategy the left view's feature cells count from ``ceil(margin / 16)`` on (the right
    view's mirror-wise); columns further out than :func:`sdmnet.nn.vgg.border_reach_cells` cells before the first
    counted one change no counted feature and get no gradient, so VGG16 can run on the image without them. A
    multiple of 16 (the pooling grid stays put); 0 when the width is not one or nothing can go.
    """
    if width % VGG_STRIDE:
        return 0
    first_cell = -(-margin // VGG_STRIDE)
    return max(0, VGG_STRIDE * (first_cell - border_reach_cells()))


def match_masks(disp_left: torch.Tensor, disp_right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel region masks, (B, 1, H, W) of 0/1 each: ``x - d_l >= 0`` (left) and ``x + d_r <= W - 1`` (right).

    A pixel counts when the predicted match lies inside the other image. Unlike the fixed cut of
    :func:`region_masks` (``x >= min_disp + D``) this keeps the left-border pixels whose match is inside, which
    the fixed cut drops whenever the disparity is below the window's top (17 % of a 256-px crop at [8, 44]). The
    masks carry no gradient.
    """
    w = disp_left.shape[-1]
    cols = torch.arange(w, device=disp_left.device, dtype=disp_left.dtype).view(1, 1, 1, w)
    left = (cols - disp_left.detach() >= 0).to(disp_left.dtype)
    right = (cols + disp_right.detach() <= w - 1).to(disp_right.dtype)
    return left, right


def region_masks(
    shape: torch.Size, margin: int, device: torch.device, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor]:
    """Left mask ``x >= margin`` and right mask ``x <= W - 1 - margin``, each (1, 1, 1, W) of 0/1."""
    w = shape[-1]
    cols = torch.arange(w, device=device)
    left = (cols >= margin).to(dtype).view(1, 1, 1, w)
    right = (cols <= w - 1 - margin).to(dtype).view(1, 1, 1, w)
    return left, right


class SelfSupervisedLoss(nn.Module):
    """All terms of the SDMNet loss for both views.

    Args:
        config: weights and switches.
        margin_px: the region strategy's margin (``min_disp + max_disp``).
        disp_scale: disparities are divided by this for smoothness and consistency (``min_disp + D``).
        perceptual_network: frozen VGG16 features, or None for no perceptual term.
        bf16: run the perceptual network under bfloat16 autocast (the loss itself stays float32).
        window: the network's disparity window ``(min_disp, min_disp + D)`` px, which sets the proxy matcher's search
            width and drops proxy labels outside it; needed when ``config.proxy`` is not 'off'.
    """

    def __init__(
        self,
        config: LossConfig,
        margin_px: int,
        disp_scale: float,
        perceptual_network: nn.Module | None = None,
        bf16: bool = False,
        window: tuple[float, float] | None = None,
    ):
        super().__init__()
        self.config = config
        self.margin_px = margin_px
        self.disp_scale = float(disp_scale)
        self.perceptual_network = perceptual_network
        self.bf16 = bf16
        self.window = window

    def masks(
        self, left: torch.Tensor, right: torch.Tensor, disp_left: torch.Tensor, disp_right: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """The region strategy's masks of the left and right view, each the images' shape; None without it."""
        if not self.config.region:
            return None, None
        if self.config.region_mode == "per_pixel":
            return match_masks(disp_left, disp_right)
        mask_l, mask_r = region_masks(left.shape, self.margin_px, left.device, left.dtype)
        return mask_l.expand_as(left), mask_r.expand_as(right)

    def perceptual_term(
        self,
        left: torch.Tensor,
        right: torch.Tensor,
        recon_l: torch.Tensor,
        recon_r: torch.Tensor,
        mask_l: torch.Tensor | None,
        mask_r: torch.Tensor | None,
    ) -> torch.Tensor:
        """Eq. 6 summed over both views (a float32 scalar), for images, reconstructions and :meth:`masks`.

        Both views go through VGG16 in one pass; under the fixed cut the two masks hold equally many pixels, so
        twice the joint mean is the sum of the two views' means (with per-pixel masks, twice the pooled mean).
        The columns no counted feature depends on are cut off first
        (:func:`perceptual_skip_columns`: the same value and gradients for less work).
        """
        w = left.shape[-1]
        fixed = mask_l is not None and self.config.region_mode == "fixed"
        cut = perceptual_skip_columns(w, self.margin_px) if fixed else 0
        views = lambda a, b: torch.cat([a[..., cut:], b[..., : w - cut]])  # noqa: E731
        masks = None if mask_l is None else views(mask_l, mask_r)
        with torch.autocast(left.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            joint = perceptual_loss(self.perceptual_network, views(left, right), views(recon_l, recon_r), masks)
        return 2 * joint.float()

    def proxy_term(
        self, left: torch.Tensor, right: torch.Tensor, disp_left: torch.Tensor, disp_right: torch.Tensor
    ) -> torch.Tensor:
        """The proxy-label term summed over both views, in units of ``disp_scale`` (0 when proxy is 'off').

        :func:`sdmnet.training.proxy.sgbm_proxy` labels the pair's confident pixels; the term is the mean
        ``|d - proxy| / disp_scale`` over them, as the consistency term measures disparity.
        """
        if self.config.proxy == "off":
            return torch.zeros((), dtype=left.dtype, device=left.device)
        if self.window is None:
            raise ValueError("proxy labels need the network's disparity window: pass window=(min_disp, min_disp + D)")
        lo, hi = self.window
        cfg = self.config
        proxy_l, proxy_r = sgbm_proxy(left, right, lo, hi, cfg.proxy_fill, cfg.proxy_block, cfg.proxy_sigma_px)
        return (proxy_loss(disp_left, proxy_l) + proxy_loss(disp_right, proxy_r)) / self.disp_scale

    def forward(
        self, left: torch.Tensor, right: torch.Tensor, disp_left: torch.Tensor, disp_right: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Loss terms (scalars): 'appearance', 'smoothness', 'consistency', 'perceptual', 'proxy' and 'total'.

        Args:
            left, right: images (B, 1, H, W) in [0, 1].
            disp_left, disp_right: predicted disparities (B, 1, H, W) in px.
        """
        cfg = self.config
        mask_l, mask_r = self.masks(left, right, disp_left, disp_right)
        recon_l = warp_right_to_left(right, disp_left)
        recon_r = warp_left_to_right(left, disp_right)
        alphas = (cfg.alpha_ssim, cfg.alpha_l1, cfg.alpha_grad)
        window = cfg.ssim_window
        terms = {
            "appearance": appearance_loss(left, recon_l, mask_l, alphas, window)
            + appearance_loss(right, recon_r, mask_r, alphas, window)
        }
        dl, dr = disp_left / self.disp_scale, disp_right / self.disp_scale
        terms["smoothness"] = smoothness_loss(dl, left, cfg.edge_gain) + smoothness_loss(dr, right, cfg.edge_gain)
        cyc_l, cyc_r = cycle_consistency_loss(disp_left, disp_right, mask_l, mask_r)  # warps need px
        terms["consistency"] = (cyc_l + cyc_r) / self.disp_scale
        if self.perceptual_network is not None and cfg.w_p > 0:
            terms["perceptual"] = self.perceptual_term(left, right, recon_l, recon_r, mask_l, mask_r)
        else:
            terms["perceptual"] = torch.zeros((), dtype=left.dtype, device=left.device)
        terms["proxy"] = self.proxy_term(left, right, disp_left, disp_right)
        weights = {
            "appearance": cfg.w_a,
            "smoothness": cfg.w_s,
            "consistency": cfg.w_c,
            "perceptual": cfg.w_p,
            "proxy": cfg.w_x if cfg.proxy != "off" else 0.0,
        }
        terms["total"] = sum(weights[name] * terms[name] for name in TERMS)
        return terms

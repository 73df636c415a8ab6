"""Differentiable bilinear warping along x (rectified stereo), with the sampling convention of the project.

Disparity is positive px from the left view, ``x_right = x_left - d_l``; the right view's disparity ``d_r`` has
``x_left = x_right + d_r``. Hence the reconstructions

    I_l'(x, y) = I_r(x - d_l(x, y), y)        (:func:`warp_right_to_left`)
    I_r'(x, y) = I_l(x + d_r(x, y), y)        (:func:`warp_left_to_right`)

Pixel centres are at integer columns (OpenCV/Middlebury). Sampling is linear between the two neighbouring
columns and reads zero outside ``[0, W - 1]`` (the black margins of the paper's Fig. 5). An integer shift
reproduces the shifted image exactly: the interpolation weights are then exactly 0 and 1.
"""

from __future__ import annotations

import torch


def sample_x(source: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """``out(x, y) = source(x + offset(x, y), y)`` with linear interpolation along x, zero outside.

    Args:
        source: (B, C, H, W) image or disparity.
        offset: (B, 1, H, W) column offset in px (broadcast over C); differentiable.

    Returns:
        (B, C, H, W) the sampled values.
    """
    b, c, h, w = source.shape
    cols = torch.arange(w, device=source.device, dtype=offset.dtype)
    xs = cols.view(1, 1, 1, w) + offset
    x0 = torch.floor(xs)
    frac = xs - x0
    x0 = x0.long()

    def tap(index: torch.Tensor) -> torch.Tensor:
        valid = ((index >= 0) & (index <= w - 1)).to(source.dtype)
        gathered = torch.gather(source, 3, index.clamp(0, w - 1).expand(b, c, h, w))
        return gathered * valid

    return tap(x0) * (1 - frac) + tap(x0 + 1) * frac


def warp_right_to_left(right: torch.Tensor, disp_left: torch.Tensor) -> torch.Tensor:
    """Reconstruct the left view: ``I_l'(x) = I_r(x - d_l(x))``; shapes (B, C, H, W) and (B, 1, H, W)."""
    return sample_x(right, -disp_left)


def warp_left_to_right(left: torch.Tensor, disp_right: torch.Tensor) -> torch.Tensor:
    """Reconstruct the right view: ``I_r'(x) = I_l(x + d_r(x))``; shapes (B, C, H, W) and (B, 1, H, W)."""
    return sample_x(left, disp_right)

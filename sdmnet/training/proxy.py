"""Proxy labels for self-supervised training: the matches a classical matcher is most sure of, no ground truth.

Tonioni et al. (ICCV 2017, "Unsupervised adaptation for deep stereo") train a stereo network on the disparities
of a classical matcher at the pixels its confidence keeps. Here the matcher is OpenCV's StereoSGBM
(:mod:`sdmnet.matching`) and the confidence is its own: the left-right check (a pixel is kept when the right
view's match maps back within 1 px), a uniqueness ratio of 15 % (the best cost beats the second best by that
much) and the speckle filter. Pixels whose match would fall outside the other image (``x - d < 0`` in the left
view) and disparities outside the network's window are dropped too.

Why: on low-texture NIR images the photometric gradient through the warp reaches the network only where the
image has structure near the current estimate, and a network that starts at the window's middle, about 10 px
from the background's disparity, feels almost none of it; the priors (smoothness, consistency) are then best
met by a flat map. The proxy gives a direct pull toward the right basin wherever SGBM is confident, and the
photometric and smoothness terms fill in the rest.

The labels are computed on the training crop itself (SGBM takes a few ms on a 128x256 crop), so every crop and
every validation crop gets them without a cache and without the crop's offsets.
"""

from __future__ import annotations

import numpy as np
import torch
from threadpoolctl import ThreadpoolController

from sdmnet.matching import SGBMMatcher, SGBMParams


def proxy_params(window_top: int, block: int = 9, sigma_px: float = 1.5) -> SGBMParams:
    """SGBM settings of the proxy labels for a network window ending at ``window_top`` px.

    The search width is the window's top rounded up to OpenCV's multiple of 16; invalid pixels stay invalid
    (``fill = False``); left-right check 1 px, uniqueness 15 %, P2 = 96 block^2. ``block`` (px) and the Gaussian
    pre-filter ``sigma_px`` are the loss's ``proxy_block`` and ``proxy_sigma_px``; the defaults 9 and 1.5 px were
    chosen on the validation split of the main job's data among blocks 5, 9 and 13, P2 factors 32 and 96 and
    pre-filters 0 and 1.5 px (the low-texture NIR images are noisy at the pixel scale).
    """
    return SGBMParams(
        block_size=block,
        p2_factor=96,
        prefilter_sigma_px=sigma_px,
        uniqueness=15,
        disp12_max_diff=1,
        speckle_window=100,
        speckle_range=2,
        ndisp_default=int(16 * np.ceil(max(window_top, 16) / 16)),
        fill=False,
    )


def confident_disparity(left: np.ndarray, right: np.ndarray, lo: float, hi: float, matcher: SGBMMatcher) -> np.ndarray:
    """(H, W) float32 left-view disparity in px of one pair of (H, W) images in [0, 1]; NaN where not confident.

    Kept: SGBM's valid pixels (left-right check, uniqueness, speckles), whose match ``x - d`` lies inside the
    right image and whose disparity lies in ``[lo, hi]``.
    """
    disp = matcher(left, right)
    cols = np.arange(disp.shape[1], dtype=np.float32)[None, :]
    keep = np.isfinite(disp) & (cols - disp >= 0) & (disp >= lo) & (disp <= hi)
    return np.where(keep, disp, np.nan).astype(np.float32)


def fill_border(proxy: np.ndarray) -> np.ndarray:
    """(H, W) proxy with each row's unmatchable left band filled by the row's first label; a copy, NaN elsewhere.

    The pixels ``x < d`` of the left view see nothing of the right image, so no matcher and no photometric term
    says anything there, and the network's guess in that band (17 % of a 256-px crop at the `cpu` window) was off
    by 4-14 px. The first confident label ``d0`` of a row is carried left over the columns ``x < d0``: the
    background interpolation KITTI's devkit applies to a sparse map (and SGBM's scored maps get), a constant
    extrapolation whose error is the row's disparity slope times the distance.
    """
    out = proxy.copy()
    valid = np.isfinite(proxy)
    for row, ok, dst in zip(proxy, valid, out, strict=True):
        if not ok.any():
            continue
        first = int(np.argmax(ok))
        band = min(first, int(np.ceil(row[first])))
        dst[:band] = row[first]
    return out


# NumPy's BLAS, for :func:`surface_fit`'s solves. OpenBLAS's threads keep spinning for a while after each call and
# take the cores from torch's threads: on 2 cores the `cpu` preset's training step took 0.11 s with them against
# 0.06 s on one BLAS thread, which gives the same fit to the bit (the fit's test checks it).
_BLAS = ThreadpoolController()


def surface_fit(proxy: np.ndarray, huber_px: float = 1.0, iterations: int = 10) -> np.ndarray:
    """(H, W) float32 quadratic surface ``d(x, y)`` fitted to the finite labels of ``proxy`` by Huber regression.

    Six terms (1, x, y, x^2, xy, y^2, coordinates scaled by the width), solved by iteratively reweighted least
    squares with the Huber weight ``min(1, huber_px / |r|)``: a label more than ``huber_px`` from the surface
    counts by its absolute, not its squared, residual, so a vessel's relief and SGBM's gross mismatches pull the
    surface little. Fewer than 6 labels give NaN everywhere. The solves run on one BLAS thread.
    """
    h, w = proxy.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    xs, ys = (xx - 0.5 * (w - 1)) / w, (yy - 0.5 * (h - 1)) / w
    design = np.stack([np.ones_like(xs), xs, ys, xs * xs, xs * ys, ys * ys], axis=-1).reshape(-1, 6)
    ok = np.isfinite(proxy).ravel()
    if ok.sum() < design.shape[1]:
        return np.full((h, w), np.nan, np.float32)
    a, b = design[ok], proxy.ravel()[ok].astype(np.float64)
    sqrt_w = np.ones_like(b)
    with _BLAS.limit(limits=1, user_api="blas"):
        for _ in range(iterations):
            coef = np.linalg.lstsq(a * sqrt_w[:, None], b * sqrt_w, rcond=None)[0]
            resid = np.abs(a @ coef - b)
            sqrt_w = np.sqrt(np.minimum(1.0, huber_px / np.maximum(resid, 1e-12)))
    return (design @ coef).reshape(h, w).astype(np.float32)


def fill_proxy(proxy: np.ndarray, fill: str) -> np.ndarray:
    """The proxy of one view with its unlabelled pixels filled as ``fill`` says (a copy; see ``LossConfig``).

    'row': :func:`fill_border`. 'surface': every unlabelled pixel, the border band included, takes the
    :func:`surface_fit` of the labels: a tilted, curved surface extrapolates into the band where a constant cannot.
    'surface_only': every pixel takes the fit, the confident labels too (their pixel noise averaged out, their
    relief smoothed away).
    """
    if fill == "row":
        return fill_border(proxy)
    surface = surface_fit(proxy)
    if fill == "surface_only":
        return surface
    return np.where(np.isfinite(proxy), proxy, surface).astype(np.float32)


def sgbm_proxy(
    left: torch.Tensor,
    right: torch.Tensor,
    lo: float,
    hi: float,
    fill: str = "row",
    block: int = 9,
    sigma_px: float = 1.5,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Proxy disparities of both views of a batch, (B, 1, H, W) float32 px each, NaN where there is none.

    The right view's are matched on the mirrored pair, ``flip(SGBM(flip(I_r), flip(I_l)))``, as the network
    matches it (:mod:`sdmnet.nn.model`). Each view's unmatchable border band takes its row's first label
    (:func:`fill_border`). The images are read on the CPU without gradients.

    Args:
        left, right: (B, 1, H, W) images in [0, 1].
        lo, hi: the network's disparity window in px; proxy values outside it are dropped.
        fill: where a view has no label (:func:`fill_proxy`).
        block, sigma_px: the SGBM block and pre-filter (:func:`proxy_params`).
    """
    matcher = SGBMMatcher(proxy_params(int(np.ceil(hi)), block, sigma_px))
    ims_l = left.detach().float().cpu().numpy()[:, 0]
    ims_r = right.detach().float().cpu().numpy()[:, 0]
    out_l, out_r = [], []
    for a, b in zip(ims_l, ims_r, strict=True):
        out_l.append(fill_proxy(confident_disparity(a, b, lo, hi, matcher), fill))
        mirrored = confident_disparity(b[:, ::-1].copy(), a[:, ::-1].copy(), lo, hi, matcher)
        out_r.append(fill_proxy(mirrored, fill)[:, ::-1])
    as_tensor = lambda maps: torch.from_numpy(np.ascontiguousarray(np.stack(maps)[:, None])).to(left.device)  # noqa: E731
    return as_tensor(out_l), as_tensor(out_r)


def proxy_loss(disp: torch.Tensor, proxy: torch.Tensor) -> torch.Tensor:
    """Mean ``|d - proxy|`` (px) over the pixels that have a proxy label; 0 (with a gradient path) where none."""
    valid = torch.isfinite(proxy)
    if not bool(valid.any()):
        return disp.sum() * 0.0
    return (disp[valid] - proxy[valid]).abs().mean()

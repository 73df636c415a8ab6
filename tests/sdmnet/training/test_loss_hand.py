"""Every term of the self-supervised loss against a hand computation on a few pixels (plain numpy/python).

The references below re-derive each formula from the docstrings of :mod:`sdmnet.training.losses` and
:mod:`sdmnet.nn.warp` with explicit loops; where a number is small enough it is a literal derived in a comment.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity
from torch import nn

import sdmnet.training.losses as losses_module
from sdmnet.config import LossConfig
from sdmnet.training.losses import (
    SelfSupervisedLoss,
    appearance_loss,
    cycle_consistency_loss,
    perceptual_loss,
    smoothness_loss,
    ssim_map,
)

# ----------------------------------------------------------------------------------------- references

C1, C2 = 0.01**2, 0.03**2


def t4(a) -> torch.Tensor:
    """A (H, W) array as a (1, 1, H, W) float64 tensor."""
    return torch.tensor(np.asarray(a, dtype=np.float64))[None, None]


def ref_ssim(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """SSIM map on 3x3 windows, population statistics, whole-sample reflected borders (d c b | a b c d)."""
    xp, yp = np.pad(x, 1, mode="reflect"), np.pad(y, 1, mode="reflect")
    out = np.zeros_like(x)
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            a, b = xp[i : i + 3, j : j + 3].ravel(), yp[i : i + 3, j : j + 3].ravel()
            ma, mb = sum(a) / 9, sum(b) / 9
            va = sum((v - ma) ** 2 for v in a) / 9
            vb = sum((v - mb) ** 2 for v in b) / 9
            cov = sum((u - ma) * (v - mb) for u, v in zip(a, b, strict=True)) / 9
            out[i, j] = (2 * ma * mb + C1) * (2 * cov + C2) / ((ma**2 + mb**2 + C1) * (va + vb + C2))
    return out


def ref_sample_x(source: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """``out(x) = source(x + offset(x))`` per row, linear between the two neighbour columns, zero outside."""
    h, w = source.shape
    tap = lambda row, k: source[row, k] if 0 <= k <= w - 1 else 0.0  # noqa: E731
    out = np.zeros_like(source)
    for r in range(h):
        for x in range(w):
            p = x + offset[r, x]
            k = math.floor(p)
            f = p - k
            out[r, x] = tap(r, k) * (1 - f) + tap(r, k + 1) * f
    return out


def ref_appearance(image, recon, mask, alphas) -> float:
    """Eq. 3: mean (1 - SSIM)/2, mean |I - I'|, mean |d_x(I - I')| + mean |d_y(I - I')| over valid pixels/pairs."""
    mask = np.ones_like(image) if mask is None else mask
    diff = image - recon
    ssim_part = ((1 - ref_ssim(image, recon)) / 2 * mask).sum() / mask.sum()
    l1_part = (np.abs(diff) * mask).sum() / mask.sum()
    h, w = image.shape
    gx = [(abs(diff[r, x + 1] - diff[r, x]), mask[r, x] * mask[r, x + 1]) for r in range(h) for x in range(w - 1)]
    gy = [(abs(diff[r + 1, x] - diff[r, x]), mask[r, x] * mask[r + 1, x]) for r in range(h - 1) for x in range(w)]
    grad_part = sum(v * m for v, m in gx) / sum(m for _, m in gx) + sum(v * m for v, m in gy) / sum(m for _, m in gy)
    return alphas[0] * ssim_part + alphas[1] * l1_part + alphas[2] * grad_part


def ref_smoothness(d: np.ndarray, image: np.ndarray, gain: float) -> float:
    """Eq. 4: mean |d_xx| exp(-g |I(x+1) - I(x-1)| / 2) + mean |d_yy| exp(-g |I(y+1) - I(y-1)| / 2)."""
    h, w = d.shape
    xs = [
        abs(d[r, x + 1] - 2 * d[r, x] + d[r, x - 1]) * math.exp(-gain * abs(image[r, x + 1] - image[r, x - 1]) / 2)
        for r in range(h)
        for x in range(1, w - 1)
    ]
    ys = [
        abs(d[r + 1, x] - 2 * d[r, x] + d[r - 1, x]) * math.exp(-gain * abs(image[r + 1, x] - image[r - 1, x]) / 2)
        for r in range(1, h - 1)
        for x in range(w)
    ]
    return sum(xs) / len(xs) + sum(ys) / len(ys)


# A 3x4 pair: recon = image + DELTA, DELTA chosen so that the L1 and gradient parts are round numbers.
IMAGE = np.array([[0.1, 0.2, 0.4, 0.8], [0.3, 0.3, 0.6, 0.5], [0.9, 0.7, 0.2, 0.0]])
DELTA = np.array([[0.1, 0.0, 0.0, -0.1], [0.0, 0.2, 0.0, 0.0], [0.0, 0.0, -0.1, 0.1]])
RECON = IMAGE + DELTA
MASK = np.array([[0.0, 1.0, 1.0, 1.0]] * 3)  # a left-view region mask: column 0 dropped

# The cycle example of W = 6 (every row the same): d_l an integer staircase, d_r partly consistent.
D_L = [1.0, 1.0, 2.0, 2.0, 3.0, 3.0]
D_R = [1.0, 0.5, 2.0, 2.5, 0.0, 1.0]
# d_r'(x) = d_l(x + d_r) at x + d_r = [1, 1.5, 4, 5.5, 4, 6]  -> [1, 1.5, 3, 3/2 (3 and the zero outside), 3, 0]
# d_l''(x) = d_r'(x - d_l) at x - d_l = [-1, 0, 0, 1, 1, 2]    -> [0, 1, 1, 1.5, 1.5, 3]
ERR_L = [1.0, 0.0, 1.0, 0.5, 1.5, 0.0]  # |d_l'' - d_l|: exact at x = 1 and 5
# d_l'(x) = d_r(x - d_l) at [-1, 0, 0, 1, 1, 2]                -> [0, 1, 1, 0.5, 0.5, 2]
# d_r''(x) = d_l'(x + d_r) at [1, 1.5, 4, 5.5, 4, 6]           -> [1, 1, 0.5, 1 (2 and 0), 0.5, 0]
ERR_R = [0.0, 0.5, 1.5, 1.5, 0.5, 1.0]  # |d_r'' - d_r|: exact at x = 0


# ------------------------------------------------------------------------------------------ appearance


def test_ssim_map_of_a_3x4_pair_by_hand_and_against_scikit_image() -> None:
    """ssim_map equals the explicit 3x3-window SSIM everywhere and scikit-image's at the interior pixels."""
    ours = ssim_map(t4(IMAGE), t4(RECON))[0, 0].numpy()
    np.testing.assert_allclose(ours, ref_ssim(IMAGE, RECON), rtol=0, atol=1e-12)
    _, ski = structural_similarity(
        IMAGE, RECON, win_size=3, gaussian_weights=False, data_range=1.0, use_sample_covariance=False, full=True
    )
    np.testing.assert_allclose(ours[1, 1:3], ski[1, 1:3], rtol=0, atol=1e-12)
    assert ours.max() < 0.999  # the pair differs: SSIM < 1 everywhere


def test_appearance_parts_and_weights_by_hand_without_a_mask() -> None:
    """SSIM, L1 and gradient parts of eq. 3 on a 3x4 pair, each alone and weighted by non-default alphas."""
    image, recon = t4(IMAGE), t4(RECON)
    ssim_part = float(np.mean((1 - ref_ssim(IMAGE, RECON)) / 2))
    l1_part = 0.6 / 12  # |DELTA| sums to 0.6 over 12 pixels
    # d_x DELTA per row: [-0.1, 0, -0.1], [0.2, -0.2, 0], [0, -0.1, 0.2] -> 0.9 / 9;
    # d_y DELTA: [-0.1, 0.2, 0, 0.1], [0, -0.2, -0.1, 0.1] -> 0.8 / 8
    grad_part = 0.9 / 9 + 0.8 / 8
    assert appearance_loss(image, recon, None, (1, 0, 0)).item() == pytest.approx(ssim_part, abs=1e-12)
    assert appearance_loss(image, recon, None, (0, 1, 0)).item() == pytest.approx(l1_part, abs=1e-12)
    assert appearance_loss(image, recon, None, (0, 0, 1)).item() == pytest.approx(grad_part, abs=1e-12)
    expected = 0.85 * ssim_part + 0.15 * l1_part + 0.15 * grad_part
    assert appearance_loss(image, recon).item() == pytest.approx(expected, abs=1e-12)
    weighted = 0.5 * ssim_part + 0.3 * l1_part + 0.2 * grad_part
    assert appearance_loss(image, recon, None, (0.5, 0.3, 0.2)).item() == pytest.approx(weighted, abs=1e-12)


def test_appearance_parts_by_hand_with_a_mask() -> None:
    """With column 0 masked: means over 9 pixels, and gradients only between two valid pixels."""
    image, recon, mask = t4(IMAGE), t4(RECON), t4(MASK)
    ssim_part = float(((1 - ref_ssim(IMAGE, RECON)) / 2)[:, 1:].mean())
    l1_part = 0.5 / 9  # |DELTA| over columns 1..3: 0.1 + 0.2 + 0.2
    # d_x pairs (1,2), (2,3): [0, -0.1], [-0.2, 0], [-0.1, 0.2] -> 0.6 / 6;
    # d_y over columns 1..3: [0.2, 0, 0.1], [-0.2, -0.1, 0.1] -> 0.7 / 6
    grad_part = 0.6 / 6 + 0.7 / 6
    assert appearance_loss(image, recon, mask, (1, 0, 0)).item() == pytest.approx(ssim_part, abs=1e-12)
    assert appearance_loss(image, recon, mask, (0, 1, 0)).item() == pytest.approx(l1_part, abs=1e-12)
    assert appearance_loss(image, recon, mask, (0, 0, 1)).item() == pytest.approx(grad_part, abs=1e-12)
    expected = 0.85 * ssim_part + 0.15 * l1_part + 0.15 * grad_part
    assert appearance_loss(image, recon, mask).item() == pytest.approx(expected, abs=1e-12)
    assert appearance_loss(image, recon, mask).item() != pytest.approx(appearance_loss(image, recon).item())


# ------------------------------------------------------------------------------------------ smoothness

SMOOTH_D = [[0, 1, 4, 9, 16], [1, 1, 1, 1, 1], [0, 2, 0, 2, 0]]
SMOOTH_I = [[0, 0, 0.1, 0.1, 0.1], [0, 0.2, 0.4, 0.6, 0.8], [0.5] * 5]


@pytest.mark.parametrize("gain", [1.0, 20.0])
def test_smoothness_by_hand_on_3x5(gain: float) -> None:
    """Second differences times exp(-g |central diff| / 2), both directions, for edge_gain 1 and 20."""
    # d_xx: row 0 [2, 2, 2] at weights |I_x|/2 = [0.05, 0.05, 0]; row 1 [0, 0, 0]; row 2 [-4, 4, -4] at 0
    x_term = (2 * math.exp(-0.05 * gain) * 2 + 2 + 12) / 9
    # d_yy (row 1): [-2, 1, 2, 9, 14] at |I_y|/2 = [0.25, 0.25, 0.2, 0.2, 0.2]
    y_term = (3 * math.exp(-0.25 * gain) + 25 * math.exp(-0.2 * gain)) / 5
    got = smoothness_loss(t4(SMOOTH_D), t4(SMOOTH_I), gain).item()
    assert got == pytest.approx(x_term + y_term, rel=1e-12)
    assert got == pytest.approx(ref_smoothness(np.array(SMOOTH_D, float), np.array(SMOOTH_I), gain), rel=1e-12)


def test_smoothness_is_linear_in_the_disparity_unit() -> None:
    """Dividing the disparity by s divides the term by s (what disp_scale relies on)."""
    d, image = t4(SMOOTH_D), t4(SMOOTH_I)
    assert smoothness_loss(d / 4.0, image, 5.0).item() == pytest.approx(smoothness_loss(d, image, 5.0).item() / 4)


# ------------------------------------------------------------------------------------ cycle consistency


def test_cycle_consistency_by_hand_away_from_constant_disparities() -> None:
    """|d_l'' - d_l| and |d_r'' - d_r| of a staircase d_l and a partly consistent, fractional d_r."""
    d_l, d_r = t4([D_L] * 2), t4([D_R] * 2)
    a_l, a_r = np.array([D_L]), np.array([D_R])  # the literals above agree with the docstring's formulas
    np.testing.assert_allclose(abs(ref_sample_x(ref_sample_x(a_l, a_r), -a_l) - a_l)[0], ERR_L, atol=1e-12)
    np.testing.assert_allclose(abs(ref_sample_x(ref_sample_x(a_r, -a_l), a_r) - a_r)[0], ERR_R, atol=1e-12)
    cyc_l, cyc_r = cycle_consistency_loss(d_l, d_r)
    assert cyc_l.item() == pytest.approx(4.0 / 6, abs=1e-12)  # sum(ERR_L) / 6
    assert cyc_r.item() == pytest.approx(5.0 / 6, abs=1e-12)  # sum(ERR_R) / 6
    mask_l, mask_r = t4([[0, 1, 1, 1, 1, 1]] * 2), t4([[1, 1, 1, 1, 1, 0]] * 2)
    cyc_l, cyc_r = cycle_consistency_loss(d_l, d_r, mask_l, mask_r)
    assert cyc_l.item() == pytest.approx(3.0 / 5, abs=1e-12)  # ERR_L[1:]
    assert cyc_r.item() == pytest.approx(4.0 / 5, abs=1e-12)  # ERR_R[:5]


def test_cycle_consistency_of_a_step_closes_exactly_where_the_views_see_each_other() -> None:
    """A disparity step (3 | 1) and its right map: zero on the mutually visible pixels, hand errors elsewhere."""
    d_l = t4([[3, 3, 3, 3, 1, 1, 1, 1]])
    d_r = t4([[3, 3, 1, 1, 1, 1, 1, 0]])
    # d_r' = d_l(x + d_r) at [3, 4, 3, 4, 5, 6, 7, 7] = [3, 1, 3, 1, 1, 1, 1, 1];
    # d_l'' = d_r'(x - d_l) at [-3, -2, -1, 0, 3, 4, 5, 6] = [0, 0, 0, 3, 1, 1, 1, 1]: |.| = [3, 3, 3, 0, 0, 0, 0, 0]
    # d_l' = d_r(x - d_l) = [0, 0, 0, 3, 1, 1, 1, 1]; d_r'' = d_l'(x + d_r) = [3, 1, 3, 1, 1, 1, 1, 1]:
    # |d_r'' - d_r| = [0, 2, 2, 0, 0, 0, 0, 1] (right pixels 1, 2 are occluded, 7 sees nothing)
    cyc_l, cyc_r = cycle_consistency_loss(d_l, d_r)
    assert cyc_l.item() == pytest.approx(9 / 8, abs=1e-12)
    assert cyc_r.item() == pytest.approx(5 / 8, abs=1e-12)
    mask_l, mask_r = t4([[0, 0, 0, 1, 1, 1, 1, 1]]), t4([[1, 0, 0, 1, 1, 1, 1, 0]])
    cyc_l, cyc_r = cycle_consistency_loss(d_l, d_r, mask_l, mask_r)
    assert cyc_l.item() == 0.0 and cyc_r.item() == 0.0


# ------------------------------------------------------------------------------------------ perceptual


def test_perceptual_by_hand_with_a_16px_average_pool_as_the_network() -> None:
    """Eq. 6 with 16x16 mean features: MSE over the cells whose pixels are all valid; masked recon = image."""
    image = torch.zeros(1, 1, 16, 32, dtype=torch.float64)
    halves = [torch.full((1, 1, 16, 16), v, dtype=torch.float64) for v in (0.5, 0.2)]
    recon = torch.cat(halves, -1).requires_grad_(True)
    pool = nn.AvgPool2d(16)  # the loss compares features in float32
    assert perceptual_loss(pool, image, recon).item() == pytest.approx((0.5**2 + 0.2**2) / 2, rel=1e-6)
    mask = (torch.arange(32) >= 4).double().expand(1, 1, 16, 32)  # cell 0 loses 4 columns, cell 1 is whole
    value = perceptual_loss(pool, image, recon, mask)
    assert value.item() == pytest.approx(0.2**2, rel=1e-6)
    (grad,) = torch.autograd.grad(value, recon)
    assert grad[..., :16].abs().max().item() == 0.0  # the uncounted cell gets nothing
    # d/dr of (mean(r) - 0)^2 over one cell: 2 * 0.2 / 256 at each of its pixels
    torch.testing.assert_close(grad[..., 16:], torch.full_like(grad[..., 16:], 2 * 0.2 / 256), rtol=1e-6, atol=0)


# --------------------------------------------------------------------------------- region masks, total


def loss_with(margin: int = 2, scale: float = 4.0, **overrides) -> SelfSupervisedLoss:
    cfg = LossConfig(**{"perceptual": "off", **overrides})
    return SelfSupervisedLoss(cfg, margin_px=margin, disp_scale=scale, window=(0.0, 8.0))


def test_fixed_region_masks_by_hand() -> None:
    """'fixed': left keeps x >= margin, right keeps x <= W - 1 - margin, shaped like the images."""
    img = torch.zeros(1, 1, 1, 6)
    mask_l, mask_r = loss_with(margin=2, region_mode="fixed").masks(img, img, img, img)
    assert mask_l.shape == img.shape and mask_r.shape == img.shape
    assert mask_l.flatten().tolist() == [0, 0, 1, 1, 1, 1]
    assert mask_r.flatten().tolist() == [1, 1, 1, 1, 0, 0]


def test_per_pixel_region_masks_by_hand() -> None:
    """'per_pixel': left keeps x - d_l >= 0, right keeps x + d_r <= W - 1, whatever the margin; no gradient."""
    img = torch.zeros(1, 1, 1, 6)
    d_l = torch.tensor([0.0, 1.5, 1.0, 4.0, 3.0, 6.0]).view(1, 1, 1, 6).requires_grad_(True)
    d_r = torch.tensor([5.0, 5.0, 2.5, 3.0, 1.0, 0.0]).view(1, 1, 1, 6).requires_grad_(True)
    mask_l, mask_r = loss_with(margin=5, region_mode="per_pixel").masks(img, img, d_l, d_r)
    assert mask_l.flatten().tolist() == [1, 0, 1, 0, 1, 0]  # x - d_l = [0, -0.5, 1, -1, 1, -1]
    assert mask_r.flatten().tolist() == [1, 0, 1, 0, 1, 1]  # x + d_r = [5, 6, 4.5, 6, 5, 5]
    assert not mask_l.requires_grad and not mask_r.requires_grad


@pytest.mark.parametrize("mode", ["fixed", "per_pixel"])
def test_no_region_means_no_masks(mode: str) -> None:
    """With region=False both masks are None."""
    img = torch.ones(1, 1, 1, 6)
    assert loss_with(region=False, region_mode=mode).masks(img, img, img, img) == (None, None)


LEFT = np.array([[0.2, 0.5, 0.9, 0.4, 0.1, 0.7], [0.6, 0.3, 0.8, 0.2, 0.5, 0.9], [0.1, 0.4, 0.3, 0.7, 0.6, 0.2]])
RIGHT = np.array([[0.5, 0.9, 0.3, 0.2, 0.8, 0.1], [0.3, 0.7, 0.2, 0.6, 0.9, 0.4], [0.4, 0.2, 0.8, 0.6, 0.1, 0.5]])
# per setting: (mask_l, mask_r) of the example and the consistency sums / counts they give from ERR_L, ERR_R
REGIONS = {
    "off": (None, None, 4.0 / 6 + 5.0 / 6),
    "fixed": ([0, 0, 1, 1, 1, 1], [1, 1, 1, 1, 0, 0], 3.0 / 4 + 3.5 / 4),  # margin 2
    "per_pixel": ([0, 1, 1, 1, 1, 1], [1, 1, 1, 0, 1, 0], 3.0 / 5 + 2.5 / 4),  # x - d_l >= 0, x + d_r <= 5
}


@pytest.mark.parametrize("region", list(REGIONS))
def test_weighted_total_and_every_term_by_hand(region: str) -> None:
    """total = 0.7 appearance + 0.2 smoothness + 1.1 consistency (+ 0 perceptual, proxy off despite w_x = 2)."""
    row_l, row_r, cons_px = REGIONS[region]
    cfg = dict(w_a=0.7, w_s=0.2, w_c=1.1, w_p=0.0, w_x=2.0, edge_gain=5.0, proxy="off")
    cfg.update(region=region != "off", region_mode="fixed" if region == "off" else region)
    loss = loss_with(margin=2, scale=4.0, **cfg)
    dl, dr = np.array([D_L] * 3), np.array([D_R] * 3)
    terms = loss(t4(LEFT), t4(RIGHT), t4(dl), t4(dr))
    m_l = None if row_l is None else np.array([row_l] * 3, float)
    m_r = None if row_r is None else np.array([row_r] * 3, float)
    alphas = (0.85, 0.15, 0.15)
    appearance = ref_appearance(LEFT, ref_sample_x(RIGHT, -dl), m_l, alphas) + ref_appearance(
        RIGHT, ref_sample_x(LEFT, dr), m_r, alphas
    )
    smoothness = ref_smoothness(dl / 4, LEFT, 5.0) + ref_smoothness(dr / 4, RIGHT, 5.0)
    # d_l's d_xx is [1, -1, 1, -1] (px), d_r's [2, -1, -3, 3.5]: without edges the term would be 1/4 + 2.375/4
    assert smoothness < (1 + 2.375) / 4
    consistency = cons_px / 4  # the px means divided by disp_scale
    assert terms["appearance"].item() == pytest.approx(appearance, rel=1e-10)
    assert terms["smoothness"].item() == pytest.approx(smoothness, rel=1e-10)
    assert terms["consistency"].item() == pytest.approx(consistency, rel=1e-12)
    assert terms["perceptual"].item() == 0.0 and terms["proxy"].item() == 0.0
    expected = 0.7 * appearance + 0.2 * smoothness + 1.1 * consistency
    assert terms["total"].item() == pytest.approx(expected, rel=1e-10)


def test_proxy_term_is_weighted_by_w_x_in_disp_scale_units(monkeypatch: pytest.MonkeyPatch) -> None:
    """With proxy='sgbm' the total adds w_x * (mean|d_l - p_l| + mean|d_r - p_r|) / disp_scale."""
    nan = float("nan")
    p_l = t4([[nan, 1.5, 2.0, nan, 5.0, nan]] * 3)  # |d_l - p_l| = [0.5, 0, 2] on 3 rows -> 2.5 / 3
    p_r = t4([[0.0, nan, nan, nan, nan, nan]] * 3)  # |d_r - p_r| = 1 -> 1
    seen = []

    def fake_proxy(left, right, lo, hi, fill, block, sigma_px):
        seen.append((lo, hi, fill, block, sigma_px))
        return p_l, p_r

    monkeypatch.setattr(losses_module, "sgbm_proxy", fake_proxy)
    loss = loss_with(scale=4.0, w_a=0.0, w_s=0.0, w_c=0.0, w_p=0.0, w_x=2.0, proxy="sgbm")
    terms = loss(t4(LEFT), t4(RIGHT), t4([D_L] * 3), t4([D_R] * 3))
    assert seen == [(0.0, 8.0, "row", 9, 1.5)]  # the network's window, the default fill, block and pre-filter
    assert terms["proxy"].item() == pytest.approx((2.5 / 3 + 1.0) / 4, abs=1e-12)
    assert terms["total"].item() == pytest.approx(2.0 * (2.5 / 3 + 1.0) / 4, abs=1e-12)

"""The full disparity distribution behind SDMNet's soft-argmin: its mean, spread and entropy per pixel.

The regression (:func:`sdmnet.nn.model.regress_levels`) turns the aggregated scores into a softmax ``p_l`` over
the full-resolution disparity levels ``d_l`` of each pixel and returns its mean ``sum_l p_l d_l``. The same
``p_l`` also says how sure the network is: its standard deviation ``sqrt(sum_l p_l (d_l - mean)^2)`` in px (a
spread: wide where several disparities score alike, as on untextured skin or in an occluded border) and its
entropy ``-sum_l p_l log p_l`` in nats (0 for one level, ``log L`` for a uniform distribution; it does not care
how far apart the competing levels are). Nothing here is trained: both come from the scores that give the
disparity, so they cost one more pass over the score volume.

The sums are taken in float64 from float32 softmax weights: the variance is a difference of two large moments
(``sum p d^2 - mean^2``, with ``d`` up to a few hundred px), which float32 would round to nothing for a spread of a
tenth of a pixel.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

BAND_VALUES = 1 << 20  # full-resolution scores per band of rows (4 MB in float32)


def band_moments(up: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """(4, B, H', W) float64 ``sum w, sum w d, sum w d^2, sum w s`` of upsampled scores ``up`` (B, L, H', W).

    ``w = exp(s)`` are the softmax numerators of the max-shifted scores ``s = up - max_l up`` (so ``s <= 0``).
    """
    shifted = up - up.amax(1, keepdim=True)
    weight = shifted.exp()
    v = values.to(torch.float64).view(1, -1, 1, 1)
    w = weight.to(torch.float64)
    return torch.stack([w.sum(1), (w * v).sum(1), (w * v * v).sum(1), (w * shifted.to(torch.float64)).sum(1)])


def distribution_of_scores(
    score: torch.Tensor, out_size: tuple[int, int], min_disp: int, max_disp: int
) -> dict[str, torch.Tensor]:
    """Mean, standard deviation and entropy of the disparity distribution of quarter-resolution scores.

    Args:
        score: (B, 1, K, h, w) aggregated scores, K = max_disp / 4 + 1 (as :func:`sdmnet.nn.model.soft_argmin`
            takes them).
        out_size: (H, W) output size.
        min_disp, max_disp: the network's window; the levels are ``min_disp .. min_disp + max_disp``.

    Returns:
        ``{"mean": px, "std": px, "entropy": nats}``, each (B, 1, H, W) float32. ``mean`` is the soft-argmin's
        disparity (to float rounding).
    """
    levels = max_disp + 1
    score = score.float()
    h, w = score.shape[-2:]
    score = F.interpolate(score, size=(levels, h, w), mode="trilinear", align_corners=True)[:, 0]
    values = torch.arange(levels, dtype=score.dtype, device=score.device) + float(min_disp)
    b = score.shape[0]
    if out_size[0] % h:
        moments = band_moments(F.interpolate(score, size=out_size, mode="bilinear", align_corners=False), values)
    else:
        # Bands of output rows as in sdmnet.nn.model.banded_expectation: one score row either side is enough.
        factor = out_size[0] // h
        rows = max(1, BAND_VALUES // (b * levels * factor * out_size[1]))
        moments = torch.empty(4, b, *out_size, dtype=torch.float64, device=score.device)
        for r0 in range(0, h, rows):
            r1 = min(h, r0 + rows)
            a, c = max(0, r0 - 1), min(h, r1 + 1)
            size = (factor * (c - a), out_size[1])
            up = F.interpolate(score[:, :, a:c], size=size, mode="bilinear", align_corners=False)
            band = up[:, :, factor * (r0 - a) : factor * (r1 - a)]
            moments[:, :, factor * r0 : factor * r1] = band_moments(band, values)
    total, first, second, shifted = moments
    mean = first / total
    variance = (second / total - mean * mean).clamp_min(0.0)
    entropy = torch.log(total) - shifted / total
    named = {"mean": mean, "std": variance.sqrt(), "entropy": entropy}
    return {key: value.float()[:, None] for key, value in named.items()}

"""The concatenation cost volume of SDMNet (paper section 3.1.2), vectorised over the disparity levels.

For every level k of the quarter-resolution window ``k_lo .. k_hi`` (``k = d / 4``), the left feature at column
x is concatenated with the right feature at column ``x - k`` (the match under ``x_right = x_left - d``). Entries
whose partner column falls outside the image are zero, as in PSMNet. The right features are padded once and
every shift is read as a window of one ``unfold`` view, so there is no Python loop over disparities.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def disparity_levels(min_disp: int, max_disp: int, scale: int = 4) -> tuple[int, int]:
    """Quarter-resolution level range ``(k_lo, k_hi)`` of the window ``[min_disp, min_disp + max_disp]`` px."""
    return min_disp // scale, (min_disp + max_disp) // scale


def concat_volume(left: torch.Tensor, right: torch.Tensor, k_lo: int, k_hi: int) -> torch.Tensor:
    """Build the concatenation volume over the levels ``k_lo .. k_hi`` (inclusive, feature pixels).

    Args:
        left: left features (B, C, h, w).
        right: right features (B, C, h, w).
        k_lo: smallest shift in feature pixels (may be negative).
        k_hi: largest shift in feature pixels, ``>= k_lo``.

    Returns:
        (B, 2C, k_hi - k_lo + 1, h, w): channels ``[:C]`` the left feature at x, ``[C:]`` the right feature at
        ``x - k``; zero where ``x - k`` lies outside ``[0, w)``.
    """
    if k_hi < k_lo:
        raise ValueError(f"empty disparity window: k_lo={k_lo} > k_hi={k_hi}")
    w = left.shape[-1]
    pad_l, pad_r = max(k_hi, 0), max(-k_lo, 0)
    padded = F.pad(right, (pad_l, pad_r))
    windows = padded.unfold(-1, w, 1)  # (B, C, h, pad_l + pad_r + 1, w); window o reads columns o .. o + w - 1
    ks = torch.arange(k_lo, k_hi + 1, device=left.device)
    shifted = windows.index_select(3, pad_l - ks)  # column x of level k reads right[x - k]
    cols = torch.arange(w, device=left.device)
    src = cols[None, :] - ks[:, None]
    valid = ((src >= 0) & (src < w)).to(left.dtype)  # (D, w)
    shifted = shifted.permute(0, 1, 3, 2, 4) * valid[None, None, :, None, :]
    left_part = left[:, :, None, :, :] * valid[None, None, :, None, :]
    return torch.cat([left_part, shifted], dim=1)

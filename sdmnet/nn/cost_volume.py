"""The concatenation cost volume of SDMNet (paper section 3.1.2), written level by level into its final layout.

For every level k of the quarter-resolution window ``k_lo .. k_hi`` (``k = d / 4``), the left feature at column
x is concatenated with the right feature at column ``x - k`` (the match under ``x_right = x_left - d``). Entries
whose partner column falls outside the image are zero, as in PSMNet.

Each level is two slice copies into a volume allocated in the layout the 3D network wants (channels-last on
the CPU), plus zeros in the columns without a partner. Building it with one vectorised expression (a padded,
unfolded view of the right features, a mask, a concatenation) and then converting its layout would pass over
the whole volume four times.
The backward pass (:class:`_ConcatVolume`) adds each level's gradient slices back onto the two feature maps,
again without a pass over anything but the incoming gradient.
"""

from __future__ import annotations

from typing import Any

import torch


def disparity_levels(min_disp: int, max_disp: int, scale: int = 4) -> tuple[int, int]:
    """Quarter-resolution level range ``(k_lo, k_hi)`` of the window ``[min_disp, min_disp + max_disp]`` px."""
    return min_disp // scale, (min_disp + max_disp) // scale


def _partner_columns(k: int, w: int) -> tuple[int, int]:
    """The left columns ``[x0, x1)`` whose partner ``x - k`` lies in ``[0, w)`` (``x0 == x1``: none)."""
    x0 = min(max(0, k), w)
    return x0, max(x0, min(w, w + k))


class _ConcatVolume(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any, left: torch.Tensor, right: torch.Tensor, k_lo: int, k_hi: int, memory_format: torch.memory_format
    ) -> torch.Tensor:
        b, c, h, w = left.shape
        ctx.k_lo, ctx.k_hi = k_lo, k_hi
        shape = (b, 2 * c, k_hi - k_lo + 1, h, w)
        out = torch.empty(shape, dtype=left.dtype, device=left.device, memory_format=memory_format)
        for i, k in enumerate(range(k_lo, k_hi + 1)):
            x0, x1 = _partner_columns(k, w)
            out[:, :, i, :, :x0] = 0
            out[:, :, i, :, x1:] = 0
            out[:, :c, i, :, x0:x1] = left[..., x0:x1]
            out[:, c:, i, :, x0:x1] = right[..., x0 - k : x1 - k]
        return out

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        b, c2, _, h, w = grad.shape
        c = c2 // 2
        # a feature's gradient sums one slice per level: in float32 for half-precision volumes, rounded once
        acc = torch.float32 if grad.dtype in (torch.bfloat16, torch.float16) else grad.dtype
        channels_last = grad.is_contiguous(memory_format=torch.channels_last_3d)
        layout = torch.channels_last if channels_last else torch.contiguous_format
        grad_left, grad_right = (
            torch.empty(b, c, h, w, dtype=acc, device=grad.device, memory_format=layout).zero_() for _ in range(2)
        )
        for i, k in enumerate(range(ctx.k_lo, ctx.k_hi + 1)):
            x0, x1 = _partner_columns(k, w)
            grad_left[..., x0:x1] += grad[:, :c, i, :, x0:x1]
            grad_right[..., x0 - k : x1 - k] += grad[:, c:, i, :, x0:x1]
        return grad_left.to(grad.dtype), grad_right.to(grad.dtype), None, None, None


def volume_layout(device: torch.device) -> torch.memory_format:
    """The layout the 3D network wants its volume in: channels-last for oneDNN on the CPU, else the default."""
    return torch.channels_last_3d if device.type == "cpu" else torch.contiguous_format


def concat_volume(
    left: torch.Tensor,
    right: torch.Tensor,
    k_lo: int,
    k_hi: int,
    memory_format: torch.memory_format = torch.contiguous_format,
) -> torch.Tensor:
    """Build the concatenation volume over the levels ``k_lo .. k_hi`` (inclusive, feature pixels).

    Args:
        left: left features (B, C, h, w).
        right: right features (B, C, h, w), same dtype and device.
        k_lo: smallest shift in feature pixels (may be negative).
        k_hi: largest shift in feature pixels, ``>= k_lo``.
        memory_format: layout of the volume (:func:`volume_layout` for the 3D network).

    Returns:
        (B, 2C, k_hi - k_lo + 1, h, w): channels ``[:C]`` the left feature at x, ``[C:]`` the right feature at
        ``x - k``; zero where ``x - k`` lies outside ``[0, w)``. Differentiable in both feature maps.
    """
    if k_hi < k_lo:
        raise ValueError(f"empty disparity window: k_lo={k_lo} > k_hi={k_hi}")
    return _ConcatVolume.apply(left, right, k_lo, k_hi, memory_format)

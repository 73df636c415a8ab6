"""The evaluation masks of a sample: what its label files say is labelled, visible in both views, or vessel.

A mask is a property of the data, not of a score: each layout's reader turns its own validity rules (a finite
label, ``mask0nocc == 255``, KITTI's ``disp_noc > 0``, ``vessel0 > 0``) into these boolean maps, and the metrics
only count pixels inside them.
"""

from __future__ import annotations

import numpy as np

MASK_NAMES = ("all", "nocc", "vessel")

MASK_DEFINITIONS = {
    "all": "every pixel with a finite disparity label (KITTI: disp_occ > 0; Middlebury/ours: label not inf)",
    "nocc": "labelled pixels visible in both views: mask0nocc == 255 (KITTI: disp_noc > 0)",
    "vessel": "labelled pixels on a vessel: vessel0 > 0",
}


def label_masks(
    disp_gt: np.ndarray,
    mask_nocc: np.ndarray | None = None,
    vessel: np.ndarray | None = None,
    nocc_bool: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The evaluation masks of one sample (only those whose source exists).

    Args:
        disp_gt: (H, W) disparity label in px, inf (or nan) where there is no label.
        mask_nocc: (H, W) uint8 Middlebury occlusion mask (255 = visible in both views), or None.
        vessel: (H, W) integer vessel ids (0 = background), or None.
        nocc_bool: (H, W) bool non-occluded mask given directly (KITTI's disp_noc > 0), or None.

    Returns:
        ``{"all": ..., "nocc": ..., "vessel": ...}`` boolean (H, W) arrays, each inside the labelled pixels.
    """
    labelled = np.isfinite(disp_gt)
    masks = {"all": labelled}
    if nocc_bool is not None:
        masks["nocc"] = labelled & np.asarray(nocc_bool, dtype=bool)
    elif mask_nocc is not None:
        masks["nocc"] = labelled & (np.asarray(mask_nocc) == 255)
    if vessel is not None:
        masks["vessel"] = labelled & (np.asarray(vessel) > 0)
    return masks


__all__ = ["MASK_DEFINITIONS", "MASK_NAMES", "label_masks"]

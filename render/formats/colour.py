"""False-colour pictures of disparity maps, shared by the dataset preview and the evaluation figures."""

from __future__ import annotations

import numpy as np


def colormap(values01: np.ndarray, cmap: int) -> np.ndarray:
    """(H, W) values in [0, 1] as (H, W, 3) uint8 RGB through OpenCV's colormap ``cmap``."""
    import cv2

    index = np.clip(np.rint(values01 * 255.0), 0, 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(index, cmap), cv2.COLOR_BGR2RGB)


def colorize_disparity(disp: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(H, W) disparity in px as (H, W, 3) uint8 RGB with the turbo colormap over ``[lo, hi]``; non-finite black."""
    import cv2

    disp = np.asarray(disp, dtype=np.float64)
    finite = np.isfinite(disp)
    scaled = np.where(finite, (disp - lo) / max(hi - lo, 1e-9), 0.0)
    rgb = colormap(scaled, cv2.COLORMAP_TURBO)
    rgb[~finite] = 0
    return rgb

"""KITTI's 16-bit disparity PNG: float px <-> ``round(d * 256)`` with 0 for no label, and reading such a file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from render.formats.images import FormatError, read_png

DISP_SCALE = 256.0
MAX_DISPARITY = 65535 / DISP_SCALE


def disparity_to_kitti(disparity: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Float disparity in px as KITTI's uint16 PNG values ``round(d * 256)``, 0 where there is no label.

    Args:
        disparity: (H, W) float px; inf or nan = no label.
        valid: optional (H, W) bool; False pixels get 0 too.

    Returns:
        (H, W) uint16. Labels outside [0, 65535 / 256] are refused (KITTI cannot store them).
    """
    disparity = np.asarray(disparity, dtype=np.float64)
    labelled = np.isfinite(disparity)
    if valid is not None:
        labelled &= np.asarray(valid, dtype=bool)
    values = disparity[labelled]
    if values.size and (values.min() < 0 or values.max() > MAX_DISPARITY):
        raise FormatError(
            f"disparity range [{values.min():.3f}, {values.max():.3f}] px does not fit KITTI's uint16 "
            f"format; allowed: [0, {MAX_DISPARITY:.3f}]"
        )
    out = np.zeros(disparity.shape, dtype=np.uint16)
    out[labelled] = np.clip(np.rint(values * DISP_SCALE), 1, 65535).astype(np.uint16)
    return out


def disparity_from_kitti(png: np.ndarray) -> np.ndarray:
    """KITTI's uint16 disparity PNG values as float32 px, inf where the value is 0 (no label)."""
    png = np.asarray(png)
    if png.dtype != np.uint16:
        raise FormatError(f"KITTI disparity PNG must be uint16, got {png.dtype}")
    return np.where(png > 0, png.astype(np.float32) / DISP_SCALE, np.float32(np.inf)).astype(np.float32)


def read_kitti_disparity(path: str | Path) -> np.ndarray:
    """A KITTI disparity PNG (uint16 (H, W), disparity * 256, 0 = no label) as float32 px, inf for no label."""
    raw = read_png(path)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise FormatError(f"{path}: KITTI disparity must be a 16-bit grey PNG, got {raw.dtype} {raw.shape}")
    return disparity_from_kitti(raw)

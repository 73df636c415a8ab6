"""Colour images of disparity and error maps, and labelled grids of them (OpenCV only; no matplotlib).

Every map of one figure shares one scale: disparity in ``[lo, hi]`` px through OpenCV's TURBO colour map, the
absolute error in ``[0, error_max]`` px through INFERNO (saturating at ``error_max``). Pixels without a value
are drawn black (disparity) or grey (error: no label).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from render.formats import write_png
from render.formats.colour import colorize_disparity, colormap

NO_LABEL_RGB = (96, 96, 96)


def colorize_error(error: np.ndarray, error_max: float) -> np.ndarray:
    """(H, W) absolute error in px as (H, W, 3) uint8 RGB on ``[0, error_max]``; non-finite (no label) grey."""
    import cv2

    error = np.asarray(error, dtype=np.float64)
    finite = np.isfinite(error)
    rgb = colormap(np.where(finite, error / max(error_max, 1e-9), 0.0), cv2.COLORMAP_INFERNO)
    rgb[~finite] = NO_LABEL_RGB
    return rgb


def grey_rgb(image: np.ndarray) -> np.ndarray:
    """(H, W) float image in [0, 1] as (H, W, 3) uint8 RGB."""
    grey = np.clip(np.rint(np.asarray(image, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def colour_bar(width: int, lo: float, hi: float, kind: str, unit: str = "px") -> np.ndarray:
    """A horizontal colour bar ``width`` px wide with its end values written on it ((H, W, 3) uint8 RGB)."""
    import cv2

    ramp = np.tile(np.linspace(lo, hi, width)[None, :], (14, 1))
    bar = colorize_disparity(ramp, lo, hi) if kind == "disparity" else colorize_error(ramp, hi)
    strip = np.full((14, width, 3), 255, np.uint8)
    text = np.ascontiguousarray(strip)
    cv2.putText(text, f"{lo:.3g} {unit}", (2, 11), cv2.FONT_HERSHEY_PLAIN, 0.8, (0, 0, 0), 1, cv2.LINE_AA)
    label = f"{hi:.3g} {unit}"
    size = cv2.getTextSize(label, cv2.FONT_HERSHEY_PLAIN, 0.8, 1)[0][0]
    cv2.putText(text, label, (max(width - size - 2, 0), 11), cv2.FONT_HERSHEY_PLAIN, 0.8, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, text], axis=0)


def _caption(text: str, width: int) -> np.ndarray:
    import cv2

    strip = np.full((16, width, 3), 255, np.uint8)
    scale = 0.9
    while scale > 0.6 and cv2.getTextSize(text, cv2.FONT_HERSHEY_PLAIN, scale, 1)[0][0] > width - 2:
        scale -= 0.05
    cv2.putText(strip, text, (2, 12), cv2.FONT_HERSHEY_PLAIN, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return strip


def grid(
    tiles: Sequence[Sequence[np.ndarray]],
    column_titles: Sequence[str],
    row_titles: Sequence[str] | None = None,
    footer: Sequence[np.ndarray] = (),
    gap: int = 4,
) -> np.ndarray:
    """Tile RGB images into a labelled grid (rows x columns), with optional footers (e.g. colour bars).

    Args:
        tiles: rows of (H, W, 3) uint8 images; all tiles of a column share its width.
        column_titles: one title per column, written above the first row.
        row_titles: one title per row, written above each row's first tile (None: none).
        footer: images appended under the grid (e.g. colour bars), left-aligned.
        gap: white px between tiles.

    Returns:
        the (H, W, 3) uint8 figure.
    """
    ncols = len(column_titles)
    height = max(t.shape[0] for row in tiles for t in row)
    widths = [max(row[c].shape[1] for row in tiles if c < len(row)) for c in range(ncols)]
    total_w = sum(widths) + gap * (ncols + 1)

    def pad(tile: np.ndarray, w: int) -> np.ndarray:
        out = np.full((height, w, 3), 255, np.uint8)
        out[: tile.shape[0], : tile.shape[1]] = tile
        return out

    def hrow(parts: list[np.ndarray]) -> np.ndarray:
        spacer = np.full((parts[0].shape[0], gap, 3), 255, np.uint8)
        items = [spacer]
        for p in parts:
            items += [p, spacer]
        return np.concatenate(items, axis=1)

    blocks = [hrow([_caption(t, w) for t, w in zip(column_titles, widths, strict=True)])]
    for r, row in enumerate(tiles):
        if row_titles is not None:
            blocks.append(_caption(row_titles[r], total_w))
        blocks.append(hrow([pad(t, w) for t, w in zip(row, widths, strict=True)]))
        blocks.append(np.full((gap, total_w, 3), 255, np.uint8))
    for extra in footer:
        strip = np.full((extra.shape[0] + gap, total_w, 3), 255, np.uint8)
        w = min(extra.shape[1], total_w - gap)
        strip[: extra.shape[0], gap : gap + w] = extra[:, :w]
        blocks.append(strip)
    return np.concatenate(blocks, axis=0)


def write_rgb(path: str | Path, image: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB image as PNG (atomically)."""
    return write_png(path, np.ascontiguousarray(image))


__all__ = ["colorize_disparity", "colorize_error", "colour_bar", "grey_rgb", "grid", "write_rgb"]

"""Loss curves drawn with OpenCV into a PNG (matplotlib is not a dependency of the project)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from render.formats import write_png

COLOURS = {
    "total": (0, 0, 0),
    "appearance": (31, 119, 180),
    "smoothness": (44, 160, 44),
    "consistency": (214, 39, 40),
    "perceptual": (148, 103, 189),
    "val_total": (255, 127, 14),
    "val_mae_px": (140, 86, 75),
}
LABELS = {"val_total": "val loss", "val_mae_px": "val MAE px"}


def running_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over ``window`` points (shorter at the start), same length as ``values``."""
    csum = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


def draw_loss_curves(
    records: Sequence[dict], path: str | Path, terms: Sequence[str] = tuple(COLOURS), size: tuple[int, int] = (900, 520)
) -> Path:
    """Plot every positive term of ``records`` (dicts with 'iteration' and the terms) on a log10 axis.

    Thin lines are the raw values, thick ones a running mean over ~2 % of the run. A term missing from some
    records (the validation figures, logged every ``val_every`` iterations) is drawn through the records that
    have it, raw, with a dot at each value. Returns ``path``.
    """
    import cv2

    width, height = size
    left, right, top, bottom = 80, 170, 30, 50
    img = np.full((height, width, 3), 255, np.uint8)
    its = np.array([r["iteration"] for r in records], dtype=float)
    series = {}
    for name in terms:
        have = [r for r in records if name in r]
        vals = np.array([r[name] for r in have], dtype=float)
        if len(vals) and np.all(np.isfinite(vals)) and np.all(vals > 0):
            series[name] = (np.array([r["iteration"] for r in have], dtype=float), np.log10(vals))
    if len(its) == 0 or not series:
        cv2.putText(img, "no loss values yet", (left, height // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1)
        return write_png(path, img)
    lo = math.floor(min(v.min() for _, v in series.values()) * 2) / 2
    hi = math.ceil(max(v.max() for _, v in series.values()) * 2) / 2
    hi = hi if hi > lo else lo + 0.5
    x_max = max(its.max(), 1.0)
    x_min = min(its.min(), x_max - 1)

    def to_px(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        px = left + (x - x_min) / (x_max - x_min) * (width - left - right)
        py = top + (hi - y) / (hi - lo) * (height - top - bottom)
        return np.stack([px, py], axis=-1).round().astype(np.int32)

    cv2.rectangle(img, (left, top), (width - right, height - bottom), (0, 0, 0), 1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for tick in np.arange(lo, hi + 1e-9, 0.5):
        _, py = to_px(np.array([x_min]), np.array([tick]))[0]
        cv2.line(img, (left, int(py)), (width - right, int(py)), (225, 225, 225), 1)
        cv2.putText(img, f"{10**tick:.3g}", (5, int(py) + 4), font, 0.4, (0, 0, 0), 1)
    for frac in np.linspace(0, 1, 6):
        x = x_min + frac * (x_max - x_min)
        px, _ = to_px(np.array([x]), np.array([lo]))[0]
        cv2.putText(img, f"{x:.0f}", (int(px) - 12, height - bottom + 18), font, 0.4, (0, 0, 0), 1)
    cv2.putText(img, "iteration", (width // 2 - 60, height - 10), font, 0.5, (0, 0, 0), 1)
    cv2.putText(img, "loss (log scale)", (left, 20), font, 0.5, (0, 0, 0), 1)
    window = max(1, len(its) // 50)
    for row, (name, (xs, vals)) in enumerate(series.items()):
        colour = COLOURS.get(name, (100, 100, 100))
        if len(xs) < len(its):  # sparse: the validation figures
            cv2.polylines(img, [to_px(xs, vals)], False, colour, 2, cv2.LINE_AA)
            for point in to_px(xs, vals):
                cv2.circle(img, (int(point[0]), int(point[1])), 3, colour, -1, cv2.LINE_AA)
        else:
            light = tuple(int(c + (255 - c) * 0.6) for c in colour)
            cv2.polylines(img, [to_px(xs, vals)], False, light, 1, cv2.LINE_AA)
            cv2.polylines(img, [to_px(xs, running_mean(vals, window))], False, colour, 2, cv2.LINE_AA)
        y = top + 20 + 22 * row
        cv2.line(img, (width - right + 10, y), (width - right + 35, y), colour, 2)
        cv2.putText(img, LABELS.get(name, name), (width - right + 40, y + 4), font, 0.45, (0, 0, 0), 1)
    return write_png(path, img)

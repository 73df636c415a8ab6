"""The two figures of the uncertainty scores (:mod:`sdmnet.evaluation.confidence`), drawn with OpenCV: the
sparsification curves of each map beside their oracle, and the reliability diagram of the intervals' coverage
against their nominal levels."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

# Colours of the figures' series (RGB, matplotlib's tab10).
PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75))


def _nice_step(raw: float) -> float:
    """The smallest of 1, 2 or 5 times a power of ten that is at least ``raw`` (> 0) (axis ticks)."""
    power = 10.0 ** math.floor(math.log10(max(raw, 1e-9)))
    return next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw * (1 - 1e-9))


class _Axes:
    """A plot box on an RGB canvas: data-to-pixel mapping, frame, ticks, axis labels and title."""

    def __init__(self, img: np.ndarray, box: tuple[int, int, int, int], x_max: float, y_max: float) -> None:
        import cv2

        self.cv2, self.img, self.box, self.x_max, self.y_max = cv2, img, box, x_max, y_max
        self.font, self.aa = cv2.FONT_HERSHEY_SIMPLEX, cv2.LINE_AA

    def px(self, x: float, y: float) -> tuple[int, int]:
        left, top, right, bottom = self.box
        return round(left + x / self.x_max * (right - left)), round(bottom - y / self.y_max * (bottom - top))

    def text(self, s: str, org: tuple[int, int], scale: float = 0.4, colour=(0, 0, 0)) -> None:
        self.cv2.putText(self.img, s, org, self.font, scale, colour, 1, self.aa)

    def frame(self, x_step: float, y_step: float, x_label: str, y_label: str, title: str) -> None:
        cv2 = self.cv2
        left, top, right, bottom = self.box
        for x in np.arange(0.0, self.x_max + x_step / 2, x_step):
            (u, _), s = self.px(x, 0), f"{x:g}"
            cv2.line(self.img, (u, top), (u, bottom), (235, 235, 235), 1)
            cv2.line(self.img, (u, bottom), (u, bottom + 4), (0, 0, 0), 1)
            self.text(s, (u - 4 * len(s), bottom + 18))
        for y in np.arange(0.0, self.y_max + y_step / 2, y_step):
            (_, v), s = self.px(0, y), f"{y:g}"
            cv2.line(self.img, (left, v), (right, v), (235, 235, 235), 1)
            cv2.line(self.img, (left - 4, v), (left, v), (0, 0, 0), 1)
            self.text(s, (left - 8 - 8 * len(s), v + 4))
        cv2.rectangle(self.img, (left, top), (right, bottom), (0, 0, 0), 1)
        self.text(x_label, ((left + right) // 2 - 3 * len(x_label), bottom + 38), 0.45)
        self.text(title[:70], (left, top - 12), 0.5)
        # The y label, written on a strip and turned a quarter.
        strip = np.full((18, bottom - top, 3), 255, np.uint8)
        org = (max(0, (bottom - top) // 2 - 3 * len(y_label)), 13)
        cv2.putText(strip, y_label, org, self.font, 0.45, (0, 0, 0), 1, self.aa)
        self.img[top:bottom, 4:22] = np.rot90(strip)

    def line(self, xs, ys, colour, thickness: int = 2, dash: tuple[int, int] | None = None) -> None:
        """A polyline through the finite points; ``dash`` = (on, off) px draws it dashed."""
        pts = np.array([self.px(x, y) for x, y in zip(xs, ys, strict=True) if np.isfinite(x) and np.isfinite(y)])
        if len(pts) < 2:
            return
        if dash is None:
            self.cv2.polylines(self.img, [pts.astype(np.int32)], False, colour, thickness, self.aa)
            return
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        s = np.arange(0.0, arc[-1] + 0.5, 1.0)
        dense = np.stack([np.interp(s, arc, pts[:, 0]), np.interp(s, arc, pts[:, 1])], axis=1)
        on = (s % sum(dash)) < dash[0]
        edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(np.int8), [0]])))
        runs = [np.rint(dense[a : max(b, a + 2)]).astype(np.int32) for a, b in edges.reshape(-1, 2)]
        self.cv2.polylines(self.img, runs, False, colour, thickness, self.aa)

    def legend(self, x: int, y: int, entries: Sequence[tuple[str, tuple[int, int, int]]]) -> None:
        for i, (label, colour) in enumerate(entries):
            v = y + 18 * i
            self.cv2.line(self.img, (x, v - 4), (x + 22, v - 4), colour, 3, self.aa)
            self.text(label[:24], (x + 28, v))


def sparsification_figure(curves: Mapping[str, tuple[Sequence[float], Sequence[float]]], title: str) -> np.ndarray:
    """Mean sparsification curves (``{label: (curve, oracle curve)}`` of :func:`mean_curves`) as a (420, 640, 3)
    uint8 RGB plot: each curve solid, its oracle thin and dashed, its random level (``curve[0]``) dotted, one
    colour per label; x the fraction removed 0..1, y the MAE of the rest in px from 0."""
    img = np.full((420, 640, 3), 255, np.uint8)
    values = [v for c, o in curves.values() for v in [*c, *o] if v is not None and np.isfinite(v)]
    top = max(values, default=1.0) or 1.0
    y_step = _nice_step(top / 5)
    ax = _Axes(img, (70, 40, 450, 360), 1.0, y_step * max(1, math.ceil(top / y_step - 1e-9)))
    ax.frame(0.2, y_step, "fraction of pixels removed", "MAE of the rest, px", title)
    entries = []
    for i, (label, (curve, oracle)) in enumerate(curves.items()):
        colour = PALETTE[i % len(PALETTE)]
        entries.append((label, colour))
        c = np.array([np.nan if v is None else v for v in curve], dtype=np.float64)
        o = np.array([np.nan if v is None else v for v in oracle], dtype=np.float64)
        if c.size and np.isfinite(c[0]):
            ax.line([0.0, 1.0], [c[0], c[0]], colour, 1, dash=(2, 4))
        ax.line(np.arange(o.size) / max(o.size, 1), o, colour, 1, dash=(8, 5))
        ax.line(np.arange(c.size) / max(c.size, 1), c, colour, 2)
    ax.legend(465, 60, entries)
    for j, key in enumerate(("solid: by uncertainty", "dashed: oracle (by error)", "dotted: random")):
        ax.text(key, (465, 80 + 18 * len(entries) + 16 * j), 0.38, (90, 90, 90))
    return img


def reliability_figure(series: Mapping[str, Mapping[str, float]], title: str) -> np.ndarray:
    """Observed interval coverage (``{label: {level string ("0.95"): coverage %}}``, None left out) against the
    nominal level, one polyline with markers per series, the diagonal dashed ((420, 640, 3) uint8 RGB)."""
    img = np.full((420, 640, 3), 255, np.uint8)
    ax = _Axes(img, (70, 40, 390, 360), 100.0, 100.0)
    ax.frame(20.0, 20.0, "nominal level, %", "observed coverage, %", title)
    ax.line([0.0, 100.0], [0.0, 100.0], (150, 150, 150), 1, dash=(6, 4))
    entries = []
    for i, (label, levels) in enumerate(series.items()):
        colour = PALETTE[i % len(PALETTE)]
        entries.append((label, colour))
        points = sorted((100.0 * float(p), float(v)) for p, v in levels.items() if v is not None)
        ax.line([p for p, _ in points], [v for _, v in points], colour, 2)
        for p, v in points:
            ax.cv2.circle(img, ax.px(p, v), 4, colour, -1, ax.aa)
    ax.legend(410, 60, entries)
    ax.text("dashed: perfect calibration", (410, 80 + 18 * len(entries)), 0.38, (90, 90, 90))
    return img


__all__ = ["PALETTE", "reliability_figure", "sparsification_figure"]

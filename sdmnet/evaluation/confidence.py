"""Per-pixel uncertainty maps scored against exact disparity labels (numpy only; OpenCV for the two figures).

An *uncertainty map* ``u`` is an (H, W) float map, larger = less trustworthy; a non-finite ``u`` counts as +inf
(the least trusted). The error of a pixel is ``|d_pred - d_gt|`` in px, non-finite predictions filled first by
:func:`sdmnet.matching.fill_invalid` as :mod:`sdmnet.evaluation.metrics` does.

- Sparsification (Ilg et al., ECCV 2018; Poggi et al., CVPR 2020): remove the pixels of highest ``u`` step by step
  and follow the mean error of the rest. Its area (AUC) against the oracle's (pixels removed by their true error)
  gives AUSE, and against a random order's (the mean error itself) gives AURG.
- Intervals, for a map that is a spread in px (a standard deviation): the fraction of pixels whose label lies in
  ``d_pred +- z u``, with the Gaussian ``z`` of a nominal level or a split-conformal scale fitted on held-out
  pairs (:func:`fit_calibration`).

Every figure is defined once in :data:`CONFIDENCE_DEFINITIONS`, which the evaluation writes into ``metrics.json``.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from statistics import NormalDist

import numpy as np

from sdmnet.matching import fill_invalid

SPARSIFICATION_STEPS = 50
COVERAGE_LEVELS = (0.68, 0.95)
RELIABILITY_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.68, 0.7, 0.8, 0.9, 0.95, 0.99)

CONFIDENCE_DEFINITIONS = {
    "pixels": "number of mask pixels an uncertainty map is scored on",
    "curve": (
        "sparsification curve: entry k (k = 0 .. steps-1) is the mean |d_pred - d_gt| in px of the mask pixels "
        "left after removing the round(k / steps * n) pixels of highest uncertainty (at least one pixel is kept; "
        "within a group of equal uncertainty that is removed only in part, the removed part counts at the "
        "group's mean error, so ties never favour a map)"
    ),
    "oracle_curve": "the sparsification curve when the pixels are removed by their true error |d_pred - d_gt|",
    "auc_px": "area under the sparsification curve over the removed fraction 0..1 = mean of its steps entries, px",
    "oracle_auc_px": "area under the oracle curve (the smallest area any ranking of the pixels can reach), px",
    "random_auc_px": "area of a random ranking = mean |d_pred - d_gt| over the mask (its expected curve is flat), px",
    "ause_px": "AUSE (Ilg et al. 2018) = auc_px - oracle_auc_px, >= 0; 0: the map ranks pixels as their errors do",
    "aurg_px": "AURG (Poggi et al. 2020) = random_auc_px - auc_px; > 0: the uncertainty ranks better than chance",
    "nominal": (
        "per nominal level p, 100 * fraction of mask pixels with |d_pred - d_gt| <= z_p * u, z_p the two-sided "
        "normal quantile (1.96 at 0.95): the coverage of the Gaussian interval d_pred +- z_p * u"
    ),
    "calibrated": (
        "per level p, 100 * fraction of mask pixels with |d_pred - d_gt| <= s_p * u, s_p the split-conformal "
        "scale fitted on the validation pairs (the ceil((n + 1) p)-th smallest |d_pred - d_gt| / u of their "
        "pooled labelled pixels)"
    ),
    "halfwidth_95_px": (
        "mean over the mask of the 95 % interval's half-width s_0.95 * u in px (s_0.95: the conformal scale when "
        "fitted, else 1.96); inf when some u in the mask is not finite"
    ),
    "calibration": "the conformal scales s_p per measure and level (see calibrated; inf when ceil((n + 1) p) > n)",
}

# Colours of the figures' series (RGB, matplotlib's tab10).
PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75))


# ------------------------------------------------------------------------------------- sparsification
def _flat_pair(err: np.ndarray, unc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    err, unc = np.asarray(err, dtype=np.float64).ravel(), np.asarray(unc, dtype=np.float64).ravel()
    if err.shape != unc.shape:
        raise ValueError(f"error and uncertainty differ in length: {err.size} and {unc.size}")
    if not np.all(np.isfinite(err)):
        raise ValueError("the errors must be finite")
    return err, np.where(np.isfinite(unc), unc, np.inf)


def sparsification_curve(err: np.ndarray, unc: np.ndarray, steps: int = SPARSIFICATION_STEPS) -> np.ndarray:
    """Mean error of the pixels kept as the most uncertain ones are removed (see ``curve`` in the definitions).

    Args:
        err: (n,) finite absolute errors in px (n >= 1; any shape is flattened).
        unc: (n,) uncertainty, larger = less trusted; non-finite counts as +inf.
        steps: number of removed fractions ``0, 1/steps, ..., (steps-1)/steps``.

    Returns:
        (steps,) float64: entry k is the mean error after removing ``round(k / steps * n)`` pixels (half up, at
        most n - 1). A tie group of equal ``unc`` removed in part counts at its mean error, so a constant map
        gives the flat curve ``err.mean()``.
    """
    err, unc = _flat_pair(err, unc)
    if (n := err.size) == 0:
        raise ValueError("a sparsification curve needs at least one pixel")
    if steps < 1:
        raise ValueError(f"sparsification steps {steps} must be >= 1")
    order = np.argsort(unc, kind="stable")
    u_sorted = unc[order]
    # Sums of the errors less their mean: accurate, and exactly the mean for a single tie group.
    mean = float(err.mean())
    cum = np.concatenate([[0.0], np.cumsum(err[order] - mean)])
    k = np.arange(steps, dtype=np.int64)
    removed = np.minimum((2 * k * n + steps) // (2 * steps), n - 1)
    kept = n - removed  # the kept pixels are the first `kept` ones in ascending uncertainty
    boundary = u_sorted[kept - 1]
    start = np.searchsorted(u_sorted, boundary, side="left")
    stop = np.searchsorted(u_sorted, boundary, side="right")
    group_mean = (cum[stop] - cum[start]) / (stop - start)
    return mean + (cum[start] + (kept - start) * group_mean) / kept


def oracle_curve(err: np.ndarray, steps: int = SPARSIFICATION_STEPS) -> np.ndarray:
    """The sparsification curve of ``err`` ranked by itself (the lowest any ranking reaches), (steps,) float64."""
    return sparsification_curve(err, err, steps)


def sparsification_scores(err: np.ndarray, unc: np.ndarray, steps: int = SPARSIFICATION_STEPS) -> dict:
    """``{"auc_px", "oracle_auc_px", "random_auc_px", "ause_px", "aurg_px", "curve", "oracle_curve"}`` of one
    uncertainty map (curves as lists); every figure None and the curves ``[]`` when there is no pixel."""
    err, unc = _flat_pair(err, unc)
    keys = ("auc_px", "oracle_auc_px", "random_auc_px", "ause_px", "aurg_px")
    if err.size == 0:
        return {**dict.fromkeys(keys), "curve": [], "oracle_curve": []}
    curve, oracle = sparsification_curve(err, unc, steps), oracle_curve(err, steps)
    auc, oracle_auc, random_auc = float(curve.mean()), float(oracle.mean()), float(err.mean())
    figures = dict(zip(keys, (auc, oracle_auc, random_auc, auc - oracle_auc, random_auc - auc), strict=True))
    return {**figures, "curve": curve.tolist(), "oracle_curve": oracle.tolist()}


def mean_curves(per_sample: Sequence[Mapping]) -> tuple[list[float], list[float]]:
    """Entry-wise mean of the ``curve`` and ``oracle_curve`` of :func:`sparsification_scores` results, samples
    with empty curves left out (``([], [])`` when none is left)."""
    kept = [s for s in per_sample if s.get("curve")]
    if not kept:
        return [], []
    if len({len(s["curve"]) for s in kept} | {len(s["oracle_curve"]) for s in kept}) != 1:
        raise ValueError("the samples' sparsification curves differ in length")
    curves = np.mean([s["curve"] for s in kept], axis=0)
    oracles = np.mean([s["oracle_curve"] for s in kept], axis=0)
    return curves.tolist(), oracles.tolist()


# ------------------------------------------------------------------------------------------ intervals
def gaussian_z(level: float) -> float:
    """The two-sided normal quantile of ``level`` in (0, 1): ``P(|Z| <= z) = level`` (0.95 -> 1.95996)."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"interval level {level} must lie in (0, 1)")
    return NormalDist().inv_cdf((1.0 + level) / 2.0)


def fit_calibration(
    errs: Sequence[np.ndarray], uncs: Sequence[np.ndarray], levels: Sequence[float] = RELIABILITY_LEVELS
) -> dict[str, float]:
    """Split-conformal interval scales of one measure from held-out (validation) pairs.

    Args:
        errs, uncs: per pair, absolute errors in px and the uncertainty of the same pixels
            (:func:`calibration_residuals`).
        levels: coverage levels in (0, 1).

    Returns:
        ``{f"{p:g}": s_p}``: over the pooled pixels with a finite ``u > 0`` and a finite error, the residuals
        ``r = err / u``; ``s_p`` is the ``ceil((n + 1) p)``-th smallest (inf when that rank exceeds n), so
        ``err <= s_p u`` holds with probability >= p on a fresh pixel exchangeable with them.
    """
    if len(errs) != len(uncs):
        raise ValueError(f"calibration has {len(errs)} error arrays and {len(uncs)} uncertainty arrays")
    residuals = []
    for e, u in zip(errs, uncs, strict=True):
        e, u = np.asarray(e, dtype=np.float64).ravel(), np.asarray(u, dtype=np.float64).ravel()
        if e.shape != u.shape:
            raise ValueError(f"calibration error and uncertainty differ in length: {e.size} and {u.size}")
        ok = np.isfinite(e) & np.isfinite(u) & (u > 0)
        residuals.append(e[ok] / u[ok])
    r = np.sort(np.concatenate(residuals)) if residuals else np.zeros(0)
    if (n := r.size) == 0:
        raise ValueError("no calibration pixel has a finite error and a finite uncertainty > 0")
    out = {}
    for p in levels:
        if not 0.0 < p < 1.0:
            raise ValueError(f"calibration level {p} must lie in (0, 1)")
        rank = math.ceil((n + 1) * p - 1e-9)  # the tolerance keeps e.g. 20 * 0.95 at 19
        out[f"{p:g}"] = float(r[rank - 1]) if rank <= n else math.inf
    return out


def coverage(err: np.ndarray, unc: np.ndarray, half_width_scale: float) -> float | None:
    """100 * fraction of pixels with ``err <= half_width_scale * u`` (a non-finite u is +inf: covered unless the
    scale is 0); None when there is no pixel."""
    err, unc = _flat_pair(err, unc)
    if err.size == 0:
        return None
    with np.errstate(invalid="ignore"):
        covered = err <= half_width_scale * unc
    return 100.0 * float(covered.mean())


def calibration_residuals(disp_pred: np.ndarray, disp_gt: np.ndarray, unc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The flat errors in px and uncertainties of one pair's labelled pixels, for :func:`fit_calibration`."""
    disp_gt, unc = np.asarray(disp_gt, dtype=np.float64), np.asarray(unc, dtype=np.float64)
    if np.shape(disp_pred) != disp_gt.shape or unc.shape != disp_gt.shape:
        raise ValueError(f"shapes differ: prediction {np.shape(disp_pred)}, label {disp_gt.shape}, map {unc.shape}")
    labelled = np.isfinite(disp_gt)
    err = np.abs(fill_invalid(disp_pred) - np.where(labelled, disp_gt, 0.0))
    return err[labelled], unc[labelled]


def _interval_figures(err: np.ndarray, unc: np.ndarray, scales: Mapping[str, float] | None) -> dict:
    out: dict = {"nominal": {f"{p:g}": coverage(err, unc, gaussian_z(p)) for p in RELIABILITY_LEVELS}}
    if scales is not None:
        out["calibrated"] = {level: coverage(err, unc, scale) for level, scale in scales.items()}
    scale95 = scales["0.95"] if scales is not None and "0.95" in scales else gaussian_z(0.95)
    out["halfwidth_95_px"] = float(np.mean(scale95 * unc)) if err.size else None
    return out


def confidence_scores(
    disp_pred: np.ndarray,
    disp_gt: np.ndarray,
    masks: Mapping[str, np.ndarray],
    uncertainty: Mapping[str, np.ndarray],
    *,
    intervals: Collection[str] = (),
    calibration: Mapping[str, Mapping[str, float]] | None = None,
    mask_calibration: Mapping[str, Mapping[str, Mapping[str, float]]] | None = None,
    steps: int = SPARSIFICATION_STEPS,
) -> dict:
    """Every confidence figure of one sample (see :data:`CONFIDENCE_DEFINITIONS`).

    Args:
        disp_pred, disp_gt: (H, W) prediction (non-finite filled by :func:`fill_invalid`) and label in px.
        masks: the masks of :func:`sdmnet.data.masks.label_masks` (labels finite inside them).
        uncertainty: ``{measure: (H, W) uncertainty map}``.
        intervals: the measures whose map is a spread in px (a standard deviation); they get interval figures.
        calibration: ``{measure: {level: scale}}`` of :func:`fit_calibration` (a measure without: nominal only).
        mask_calibration: ``{measure: {mask: {level: scale}}}``, scales fitted on one mask's pixels; a mask that has
            one is scored with it instead of ``calibration``'s.
        steps: sparsification steps.

    Returns:
        ``{measure: {mask: {"pixels", sparsification figures, and for interval measures "nominal",
        "calibrated" (when fitted), "halfwidth_95_px"}}}``; None figures for a mask without pixels.
    """
    disp_pred, disp_gt = np.asarray(disp_pred, dtype=np.float64), np.asarray(disp_gt, dtype=np.float64)
    shapes = {"prediction": disp_pred.shape, "label": disp_gt.shape}
    shapes |= {f"mask {k}": np.shape(v) for k, v in masks.items()}
    shapes |= {f"map {k}": np.shape(v) for k, v in uncertainty.items()}
    if len(set(shapes.values())) != 1:
        raise ValueError("shapes differ: " + ", ".join(f"{k} {v}" for k, v in shapes.items()))
    if unknown := sorted(set(intervals) - set(uncertainty)):
        raise ValueError(f"interval measures without an uncertainty map: {unknown}")
    masks = {k: np.asarray(v, dtype=bool) for k, v in masks.items()}
    labelled = np.isfinite(disp_gt)
    if any(np.any(m & ~labelled) for m in masks.values()):
        raise ValueError("a mask holds pixels without a finite label")
    err_map = np.abs(fill_invalid(disp_pred) - np.where(labelled, disp_gt, 0.0))
    calibration, mask_calibration = calibration or {}, mask_calibration or {}
    out: dict = {}
    for measure, unc_map in uncertainty.items():
        unc_map = np.asarray(unc_map, dtype=np.float64)
        out[measure] = {}
        for name, mask in masks.items():
            err, unc = err_map[mask], unc_map[mask]
            figures = {"pixels": int(err.size), **sparsification_scores(err, unc, steps)}
            if measure in intervals:
                unc = np.where(np.isfinite(unc), unc, np.inf)
                own = (mask_calibration.get(measure) or {}).get(name)
                figures.update(_interval_figures(err, unc, own or calibration.get(measure)))
            out[measure][name] = figures
    return out


# -------------------------------------------------------------------------------------------- figures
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


__all__ = [
    "CONFIDENCE_DEFINITIONS",
    "COVERAGE_LEVELS",
    "RELIABILITY_LEVELS",
    "SPARSIFICATION_STEPS",
    "calibration_residuals",
    "confidence_scores",
    "coverage",
    "fit_calibration",
    "gaussian_z",
    "mean_curves",
    "oracle_curve",
    "reliability_figure",
    "sparsification_curve",
    "sparsification_figure",
    "sparsification_scores",
]

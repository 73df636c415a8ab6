"""Per-pixel uncertainty maps scored against exact disparity labels (numpy only; the figures are in
:mod:`sdmnet.evaluation.confidence_figures`).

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

from sdmnet.evaluation.errors import EvalError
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


# ------------------------------------------------------------------------------------- sparsification
def _flat_pair(err: np.ndarray, unc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    err, unc = np.asarray(err, dtype=np.float64).ravel(), np.asarray(unc, dtype=np.float64).ravel()
    if err.shape != unc.shape:
        raise EvalError(f"error and uncertainty differ in length: {err.size} and {unc.size}")
    if not np.all(np.isfinite(err)):
        raise EvalError("the errors must be finite")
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
        raise EvalError("a sparsification curve needs at least one pixel")
    if steps < 1:
        raise EvalError(f"sparsification steps {steps} must be >= 1")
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
        raise EvalError("the samples' sparsification curves differ in length")
    curves = np.mean([s["curve"] for s in kept], axis=0)
    oracles = np.mean([s["oracle_curve"] for s in kept], axis=0)
    return curves.tolist(), oracles.tolist()


# ------------------------------------------------------------------------------------------ intervals
def gaussian_z(level: float) -> float:
    """The two-sided normal quantile of ``level`` in (0, 1): ``P(|Z| <= z) = level`` (0.95 -> 1.95996)."""
    if not 0.0 < level < 1.0:
        raise EvalError(f"interval level {level} must lie in (0, 1)")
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
        raise EvalError(f"calibration has {len(errs)} error arrays and {len(uncs)} uncertainty arrays")
    residuals = []
    for e, u in zip(errs, uncs, strict=True):
        e, u = np.asarray(e, dtype=np.float64).ravel(), np.asarray(u, dtype=np.float64).ravel()
        if e.shape != u.shape:
            raise EvalError(f"calibration error and uncertainty differ in length: {e.size} and {u.size}")
        ok = np.isfinite(e) & np.isfinite(u) & (u > 0)
        residuals.append(e[ok] / u[ok])
    r = np.sort(np.concatenate(residuals)) if residuals else np.zeros(0)
    if (n := r.size) == 0:
        raise EvalError("no calibration pixel has a finite error and a finite uncertainty > 0")
    out = {}
    for p in levels:
        if not 0.0 < p < 1.0:
            raise EvalError(f"calibration level {p} must lie in (0, 1)")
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
        raise EvalError(f"shapes differ: prediction {np.shape(disp_pred)}, label {disp_gt.shape}, map {unc.shape}")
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
        raise EvalError("shapes differ: " + ", ".join(f"{k} {v}" for k, v in shapes.items()))
    if unknown := sorted(set(intervals) - set(uncertainty)):
        raise EvalError(f"interval measures without an uncertainty map: {unknown}")
    masks = {k: np.asarray(v, dtype=bool) for k, v in masks.items()}
    labelled = np.isfinite(disp_gt)
    if any(np.any(m & ~labelled) for m in masks.values()):
        raise EvalError("a mask holds pixels without a finite label")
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
    "sparsification_curve",
    "sparsification_scores",
]

"""Per-pixel uncertainty in an evaluation: which maps a method gives, and how they are scored.

**The maps.** A method may give, beside its disparity, uncertainty maps ``{measure: (H, W)}``, larger = less sure
(``predict_uncertain``; SDMNet: ``spread`` and ``entropy`` of its disparity distribution; SGBM: ``cost`` and
``checks``; a prediction folder: ``unc0.pfm``; a Python callable: its second return value). Every method that
gives the right view's disparity too also gets ``left-right``, the disagreement of its two views (no labels
needed). Each map is scored against the labels by :func:`sdmnet.evaluation.confidence.confidence_scores`:
sparsification against the oracle and a random order, AUSE, AURG.

The intervals of the measures a method names in ``interval_measures`` are calibrated by
:mod:`sdmnet.evaluation.calibration`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from render.formats import first_bad
from sdmnet.data.masks import label_masks
from sdmnet.evaluation.confidence import confidence_scores
from sdmnet.evaluation.stereo_confidence import left_right_difference

LEFT_RIGHT = "left-right"
LEFT_RIGHT_DEFINITION = (
    "|d_left(x) - d_right(x - d_left(x))| in px, the disagreement of the method's left view and its right view "
    "(from the mirrored pair), d_right read by linear interpolation along x; inf where x - d_left leaves the image"
)
CURVE_KEYS = ("curve", "oracle_curve")


def interval_measures(method: Any) -> tuple[str, ...]:
    """The measures of ``method`` that are spreads in px (its ``interval_measures``, none if it has none)."""
    return tuple(getattr(method, "interval_measures", ()) or ())


def measure_definitions(method: Any, right_view: bool) -> dict[str, str]:
    """``{measure: definition}`` of every map the method's evaluation scores (its own, then ``left-right``)."""
    out = dict(getattr(method, "uncertainty_measures", {}) or {})
    if right_view:
        out[LEFT_RIGHT] = LEFT_RIGHT_DEFINITION
    return out


def with_left_right(maps: Mapping[str, np.ndarray], d_left: np.ndarray, d_right: np.ndarray | None) -> dict:
    """The method's own maps plus ``left-right`` where the right view's disparity is known."""
    out = dict(maps)
    if d_right is not None:
        out[LEFT_RIGHT] = left_right_difference(d_left, d_right)
    return out


def sample_confidence(
    d_left: np.ndarray,
    disp_gt: np.ndarray | None,
    masks: Mapping[str, np.ndarray] | None,
    maps: Mapping[str, np.ndarray],
    *,
    intervals: Sequence[str] = (),
    calibration: Mapping | None = None,
) -> tuple[dict, dict]:
    """The confidence figures of one sample and its sparsification curves, kept apart (the figures are averaged
    over samples, the curves only drawn).

    Returns:
        ``({measure: {mask: figures}}, {measure: {mask: {"curve": [...], "oracle_curve": [...]}}})``; both empty
        without labels or maps.
    """
    if disp_gt is None or not maps:
        return {}, {}
    gt = np.where(np.isfinite(disp_gt), disp_gt, np.inf)
    scales = (calibration or {}).get("scales")
    by_mask = (calibration or {}).get("mask_scales")
    intervals = [m for m in intervals if m in maps]
    figures = confidence_scores(
        d_left, gt, masks or label_masks(gt), maps, intervals=intervals, calibration=scales, mask_calibration=by_mask
    )
    curves: dict = {}
    for measure, per_mask in figures.items():
        for mask, values in per_mask.items():
            if values is None:
                continue
            kept = {key: values.pop(key, []) for key in CURVE_KEYS}
            curves.setdefault(measure, {})[mask] = kept
    return figures, curves


SPREAD_ALLOWED = "allowed: a spread in px, finite and >= 0 wherever the disparity is finite"


def check_spread(
    spread: np.ndarray, disp: np.ndarray, path: str | Path, error: type[Exception] = ValueError
) -> np.ndarray:
    """Return a given spread map (px) unchanged, or refuse in one line naming ``path`` a map without a single
    finite value, or one that is NaN, infinite or negative on a pixel whose disparity is finite (where the
    disparity is not finite, nothing is measured and the spread is not read).

    Raises:
        error: the class raised (``sdmnet measure``'s MeasureError, the evaluation's EvalError), with the count
            of bad pixels, the first one and its value, and what is allowed.
    """
    if not np.isfinite(spread).any():
        raise error(f"{path}: no pixel of the uncertainty map is finite (all NaN or inf); {SPREAD_ALLOWED}")
    bad = first_bad(np.isfinite(disp) & ~(np.isfinite(spread) & (spread >= 0)))
    if bad:
        count, row, col = bad
        raise error(
            f"{path}: {count} pixels of the uncertainty map are NaN, infinite or negative where the "
            f"disparity is finite (first at row {row}, col {col}: {float(spread[row, col])}); {SPREAD_ALLOWED}"
        )
    return spread

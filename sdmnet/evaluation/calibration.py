"""Interval scales fitted on the val pairs (:func:`calibrate`, for eval, compare and measure) and ``calibration.json``.

**Intervals.** The measures a method names in ``interval_measures`` are spreads in px (a standard deviation):
they make intervals ``d +- s_p u`` at each level ``p``. Their nominal reading is Gaussian (``s_p = z_p``, 1.96 at
95 %); their calibrated one is split-conformal (:func:`sdmnet.evaluation.confidence.fit_calibration`): ``s_p`` is
the ``p`` quantile of ``|d - d_gt| / u`` over the labelled pixels of the dataset's ``val`` split, so the scale is
fitted on pairs that are never scored. It is fitted per mask (``all``, and ``nocc`` and ``vessel`` where their val
pixels number at least :data:`MIN_MASK_PIXELS`: ``mask_scales``), and each mask's coverage is that of its own
scale: a conformal interval conditional on the pixel being, say, a vessel pixel, which is the interval a user
reports for the vessel pixels of a segmentation (``sdmnet measure`` scales the vessel pixels with it). One scale
for all pixels sizes every interval by the background's errors, which on these phantoms are several times the
vessels'. No calibration is fitted when the scored split is ``val`` itself, when
there is no ``val`` folder, when a ``val`` pair has the pixels of a scored pair, or for a prediction folder
(which holds the scored split only); ``calibration.why`` says which, and only the nominal coverage is reported.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sdmnet.data.masks import label_masks
from sdmnet.data.pairs import find_pairs
from sdmnet.data.readers import ReaderError
from sdmnet.evaluation.confidence import calibration_residuals, fit_calibration
from sdmnet.evaluation.methods import EvalError, predict_views
from sdmnet.evaluation.scoring import scored_records
from sdmnet.evaluation.uncertainty import interval_measures
from sdmnet.provenance import PairRecord

CALIBRATION_METHOD = (
    "split conformal: per level p, the scale s_p of the interval d +- s_p u is the ceil((n + 1) p)-th smallest "
    "|d - d_gt| / u over the n labelled pixels of the val pairs"
)

MIN_MASK_PIXELS = 500  # labelled val pixels a mask needs for scales of its own


def not_fitted(why: str) -> dict[str, Any]:
    """A calibration record that says why none was fitted."""
    return {"fitted": False, "why": why, "procedure": CALIBRATION_METHOD}


def calibrate(
    method: Any,
    data: str,
    split: str,
    scored: Sequence[PairRecord],
    *,
    fmt: str | None = None,
    skip_bad: bool = False,
) -> dict[str, Any] | None:
    """Fit the interval scales of ``method``'s interval measures on the dataset's ``val`` pairs (module docstring).

    Returns:
        None for a method without interval measures; else ``{"fitted": True, "split": "val", "pairs": [...],
        "pixels": n, "scales": {measure: {level: s}}, "procedure": ...}`` or ``{"fitted": False, "why": ...}``.
    """
    names = interval_measures(method)
    if not names:
        return None
    if hasattr(method, "predict_sample") and not hasattr(method, "predict_uncertain"):
        return not_fitted("a prediction folder holds the scored split only, so nothing is left to fit on")
    if split == "val":
        return not_fitted("the scored split is val, and the scale is never fitted on the split it scores")
    try:
        found = find_pairs(data, "val", fmt, skip_bad=skip_bad)
    except ReaderError as exc:
        return not_fitted(f"no val pairs to fit on ({exc})")
    if not found.held_out:
        return not_fitted(f"{data} has no val folder to fit on")
    records = scored_records(found.pairs, "val")  # the process's hash cache: SGBM tuning may have read them
    shared = {r.sha256 for r in records} & {r.sha256 for r in scored}
    if shared:
        return not_fitted(f"{len(shared)} val pairs have the pixels of scored pairs")
    # residuals[measure][mask] = ([errors per pair], [uncertainties per pair]) on that mask's val pixels
    residuals: dict[str, dict[str, tuple[list, list]]] = {name: {} for name in names}
    for ref in found.pairs:
        sample = ref.load()
        if sample.disp is None:
            continue
        d_left, _, maps = predict_views(method, sample.left, sample.right, sample.calib, right_view=False)
        gt = np.where(np.isfinite(sample.disp), sample.disp, np.inf)
        for mask, where in (sample.masks or label_masks(gt)).items():
            label = np.where(where, gt, np.inf)
            for name in names:
                if name in maps:
                    err, unc = calibration_residuals(d_left, label, maps[name])
                    kept = residuals[name].setdefault(mask, ([], []))
                    kept[0].append(err)
                    kept[1].append(unc)
    fits = {
        name: {mask: fit_calibration(*kept) for mask, kept in per_mask.items() if usable(kept)}
        for name, per_mask in residuals.items()
    }
    scales = {name: per_mask["all"] for name, per_mask in fits.items() if "all" in per_mask}
    if not scales:
        return not_fitted(f"the val pairs of {data} have no labels, or the method gave no map on them")
    first = residuals[names[0]]
    return {
        "fitted": True,
        "split": "val",
        "pairs": [r.as_dict() for r in records],
        "pixels": {mask: int(sum(e.size for e in kept[0])) for mask, kept in first.items()},
        "scales": scales,
        "mask_scales": {name: {m: v for m, v in per_mask.items() if m != "all"} for name, per_mask in fits.items()},
        "procedure": CALIBRATION_METHOD,
    }


def usable(kept: tuple[list, list]) -> bool:
    """Enough val pixels on a mask (:data:`MIN_MASK_PIXELS`) to fit its own scales."""
    return sum(int(e.size) for e in kept[0]) >= MIN_MASK_PIXELS


CALIBRATION_FILE = "calibration.json"


def read_calibration(path: str | Path, measure: str) -> dict[str, Any]:
    """A ``calibration.json`` that ``eval`` or ``compare`` wrote (``EVAL/calibration.json``,
    ``CMP/methods/NAME/calibration.json``), checked to hold fitted scales of ``measure`` (``scales[measure]``, a
    95 % one among them; ``mask_scales`` where fitted per mask).

    Raises:
        EvalError: a missing or unreadable file, one without a fitted calibration, or none for ``measure``.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        written = f"eval and compare write EVAL/{CALIBRATION_FILE}"
        raise EvalError(f"{path}: calibration file not found ({written})") from None
    except (OSError, ValueError) as exc:
        raise EvalError(f"{path}: unreadable calibration ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict) or not doc.get("fitted"):
        why = doc.get("why", "no 'fitted' entry") if isinstance(doc, dict) else "not a JSON object"
        raise EvalError(f"{path}: holds no fitted calibration ({why})")
    scales = (doc.get("scales") or {}).get(measure)
    if not isinstance(scales, dict) or "0.95" not in scales:
        known = ", ".join(doc.get("scales") or {}) or "none"
        raise EvalError(f"{path}: no calibration of measure {measure!r} (it has: {known})")
    return doc

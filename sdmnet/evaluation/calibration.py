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
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sdmnet.data.masks import label_masks
from sdmnet.data.pairs import find_pairs
from sdmnet.data.readers import ReaderError
from sdmnet.evaluation.confidence import calibration_residuals, fit_calibration
from sdmnet.evaluation.methods import EvalError, naming_pair, predict_views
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
        with naming_pair(sample.path):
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
        return not_fitted(
            f"the val pairs of {data} have no labels, or the method gave no map on them that is finite and > 0 on "
            f"{MIN_MASK_PIXELS} labelled pixels"
        )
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
    """Enough val pixels on a mask (:data:`MIN_MASK_PIXELS`) to fit its own scales: pixels with a finite error
    and a finite uncertainty > 0 (a map that is NaN, inf or 0 everywhere leaves none)."""
    fit = sum(int((np.isfinite(e) & np.isfinite(u) & (np.asarray(u) > 0)).sum()) for e, u in zip(*kept, strict=True))
    return fit >= MIN_MASK_PIXELS


CALIBRATION_FILE = "calibration.json"


def read_calibration(path: str | Path, measure: str) -> dict[str, Any]:
    """A ``calibration.json`` that ``eval`` or ``compare`` wrote (``EVAL/calibration.json``,
    ``CMP/methods/NAME/calibration.json``), checked to hold fitted scales of ``measure`` (``scales[measure]``, a
    finite positive 95 % one among them; ``mask_scales`` where fitted per mask).

    Its structure is checked whole (:func:`check_scales`): ``scales`` maps each measure to its levels,
    ``mask_scales`` each measure to its masks and their levels; a level is a coverage in (0, 1) and its scale a
    number >= 0, or null (inf: too few val pixels for the level's rank).

    Raises:
        EvalError: a missing or unreadable file, one without a fitted calibration, none for ``measure``, no finite
            positive 95 % scale of ``measure``, or an entry of the wrong type or out of range (its key path named).
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        written = f"eval and compare write EVAL/{CALIBRATION_FILE}"
        raise EvalError(f"{path}: calibration file not found ({written})") from None
    except (OSError, ValueError) as exc:
        raise EvalError(f"{path}: unreadable calibration ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise EvalError(f"{path}: holds no fitted calibration (not a JSON object)")
    if doc.get("fitted", False) is False:
        why = doc.get("why", "no 'fitted' entry")
        raise EvalError(f"{path}: holds no fitted calibration ({why})")
    if doc["fitted"] is not True:
        raise EvalError(f"{path}: fitted is {shown(doc['fitted'])}; allowed: true or false")
    if "scales" not in doc:
        raise EvalError(f"{path}: no calibration of measure {measure!r} (it has no 'scales' entry)")
    check_scales(path, "scales", doc["scales"], 1)
    if doc.get("mask_scales") is not None:  # absent or null: no per-mask scales
        check_scales(path, "mask_scales", doc["mask_scales"], 2)
    scales = doc["scales"].get(measure)
    if scales is None or LEVEL_95 not in scales:
        known = ", ".join(doc["scales"]) or "none"
        raise EvalError(f"{path}: no calibration of measure {measure!r} (it has: {known})")
    s95 = scales[LEVEL_95]
    if s95 is None or not 0 < s95 < math.inf:
        raise EvalError(
            f"{path}: {key_path('scales', measure, LEVEL_95)} is {shown(s95)}; allowed: a finite number > 0, the 95 % "
            "interval's scale (null: too few val pixels to fit one)"
        )
    return doc


LEVEL_95 = "0.95"
SCALE_ALLOWED = "a number >= 0, or null (too few val pixels)"


def key_path(*keys: str) -> str:
    """``scales["spread"]["0.95"]``: where an entry sits in the file."""
    return keys[0] + "".join(f"[{json.dumps(k)}]" for k in keys[1:])


def shown(value: Any) -> str:
    """A JSON value as the file spells it (NaN and Infinity as Python's json reads them), cut to 40 characters."""
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def check_scales(path: Path, key: str, value: Any, depth: int) -> None:
    """Refuse, in one line naming the key path, a ``scales`` (``depth`` 1: ``{measure: {level: s}}``) or
    ``mask_scales`` (``depth`` 2: ``{measure: {mask: {level: s}}}``) entry of the wrong type or out of range."""
    what = "{measure: {level: scale}}" if depth == 1 else "{measure: {mask: {level: scale}}}"
    if not isinstance(value, dict):
        raise EvalError(f"{path}: {key} is {shown(value)}; allowed: an object {what}")
    for name, inner in value.items():
        if depth == 2:
            if not isinstance(inner, dict):
                raise EvalError(
                    f"{path}: {key_path(key, name)} is {shown(inner)}; allowed: an object {{mask: {{level: scale}}}}"
                )
            for mask, levels in inner.items():
                check_levels(path, (key, name, mask), levels)
        else:
            check_levels(path, (key, name), inner)


def check_levels(path: Path, keys: tuple[str, ...], levels: Any) -> None:
    """One measure's (or mask's) ``{level: scale}``: levels in (0, 1), scales ``>= 0`` or null (inf)."""
    if not isinstance(levels, dict):
        raise EvalError(f"{path}: {key_path(*keys)} is {shown(levels)}; allowed: an object {{level: scale}}")
    for level, scale in levels.items():
        try:
            p = float(level)
        except ValueError:
            p = math.nan
        if not 0.0 < p < 1.0:
            raise EvalError(
                f"{path}: {key_path(*keys)} has level {json.dumps(level)}; allowed: coverage levels in (0, 1), "
                'such as "0.95"'
            )
        ok = scale is None or (isinstance(scale, (int, float)) and not isinstance(scale, bool) and scale >= 0)
        if not ok:  # NaN fails scale >= 0
            raise EvalError(f"{path}: {key_path(*keys, level)} is {shown(scale)}; allowed: {SCALE_ALLOWED}")

"""The scoring loop of an evaluation: run a method on every sample of a split and score it against the labels."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from sdmnet.data.readers import EvalSample
from sdmnet.evaluation.methods import predict_both
from sdmnet.evaluation.metrics import score_sample
from sdmnet.window import outside_share, window_of


def clean(value: Any) -> Any:
    """Nested figures with non-finite floats turned into None (JSON has no inf or nan)."""
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


@dataclass
class Scored:
    """One evaluated sample: its data, both predictions and its figures."""

    sample: EvalSample
    disp: np.ndarray
    disp_right: np.ndarray
    seconds: float | None
    scores: dict


def score_split(samples: Sequence, method: Callable, *, reconstruction: bool = True) -> list[Scored]:
    """Run ``method`` on every sample (``PairRef`` or ``EvalSample``) and score it; a progress bar.

    A method with ``predict_sample(sample) -> (d_left, d_right or None, seconds or None)`` is asked per sample
    (:class:`sdmnet.evaluation.prediction_folder.PredictionFolder`); any other is called on the pair (and the
    mirrored pair).
    """
    results = []
    for item in tqdm(samples, desc=f"eval {getattr(method, 'name', 'method')}", unit="pair", disable=None):
        sample = item.load() if hasattr(item, "load") else item
        if hasattr(method, "predict_sample"):  # a method that reads or computes per sample, e.g. a prediction folder
            d_left, d_right, seconds = method.predict_sample(sample)
        else:
            start = time.perf_counter()
            d_left, d_right = predict_both(method, sample.left, sample.right, sample.calib)
            seconds = time.perf_counter() - start
        calib = sample.calib
        scores = score_sample(
            d_left,
            sample.disp,
            sample.masks or None,
            focal_baseline=None if calib is None else calib.focal_px * calib.baseline_mm,
            doffs=0.0 if calib is None else calib.doffs,
            left=sample.left if reconstruction else None,
            right=sample.right if reconstruction else None,
            disp_right_pred=d_right,
        )
        window = window_of(getattr(method, "config", None))
        if window is not None:
            scores["window"] = {"lo_px": window[0], "hi_px": window[1], **outside_share(sample.disp, window)}
        results.append(Scored(sample, d_left, d_right, seconds, scores))
    return results


def check_methods(methods: Sequence[Callable], split: Sequence, scored: Sequence) -> None:
    """Before anything runs: every method with ``check(names, scored_names)`` (a prediction folder) checks its files.

    Args:
        methods: the methods to score.
        split: every sample (``PairRef``) of the split.
        scored: the samples that will be scored (``--limit`` keeps the first ones).
    """
    for method in methods:
        if hasattr(method, "check"):
            method.check([r.name for r in split], [r.name for r in scored])


def shared_scale(results: Sequence[Scored], error_max: float) -> dict[str, list[float]]:
    """One disparity scale for every map: the range of all labels (else the 1st-99th percentile of predictions)."""
    labels = [r.sample.disp[np.isfinite(r.sample.disp)] for r in results if r.sample.disp is not None]
    values = np.concatenate(labels) if labels and sum(v.size for v in labels) else np.array([])
    if values.size:
        lo, hi = float(values.min()), float(values.max())  # labels are exact: no outliers to clip
    else:
        values = np.concatenate([r.disp[np.isfinite(r.disp)].ravel() for r in results] + [np.zeros(1)])
        lo, hi = np.percentile(values, [1, 99])
    if hi - lo < 1.0:
        lo, hi = lo - 0.5, hi + 0.5
    return {"disparity_px": [float(np.floor(lo)), float(np.ceil(hi))], "error_px": [0.0, float(error_max)]}


def error_map(result: Scored) -> np.ndarray:
    """|prediction - label| in px, inf where there is no label."""
    if result.sample.disp is None:
        return np.full(result.disp.shape, np.inf)
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(result.sample.disp), np.abs(result.disp - result.sample.disp), np.inf)

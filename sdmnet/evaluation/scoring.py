"""The scoring loop of an evaluation: run a method on every sample of a split and score it against the labels.

Also the checks before anything is scored or written: which scored pairs a checkpoint trained on, by content
(:func:`check_unseen`), and what the ``s / pair`` figures measure (:func:`timing_label`).

**Seen in training.** The scored pairs are hashed (:func:`sdmnet.provenance.pair_hash`: both views' decoded
pixels, so a copy under another name, in another split or re-encoded still matches). A *checkpoint method* is one
with a ``training_pairs`` attribute (:class:`sdmnet.evaluation.methods.CheckpointMethod`; a list of
:class:`sdmnet.provenance.PairRecord`, or None for a checkpoint that predates pair records: unknown). Its
``seen_in_training`` is the number of scored pairs whose hash is among its training pairs. Scoring stops with one
line when that is above 0, or when a checkpoint scores a folder without split folders (read whole: nothing held
the pairs out of its training), unless ``allow_seen`` (``--allow-seen``): scoring on the training pairs is
legitimate for a self-supervised model (a transductive setting), but it must be asked for.

**Timing.** A method that runs in the process is timed per pair around its prediction (both views: the pair and
the mirrored pair, or the left view only for a callable with ``right_view=False``); the first pair's call pays
the warm-up (allocations, kernel choice, caches), so it is scored but not timed and ``s / pair`` is the mean over
the other pairs (none with a single pair). Uncertainty maps are asked for after the timed call and are not timed. A
method with a ``timing`` attribute (a prediction folder) reports its own seconds, and that attribute says where
they come from.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from sdmnet.data.layouts import PairRef
from sdmnet.data.pairs import find_pairs
from sdmnet.data.readers import EvalSample
from sdmnet.evaluation.methods import EvalError, predict_both, predict_views
from sdmnet.evaluation.metrics import score_sample
from sdmnet.evaluation.uncertainty import interval_measures, sample_confidence, with_left_right
from sdmnet.provenance import PairHasher, PairRecord
from sdmnet.window import outside_share, window_of

log = logging.getLogger("sdmnet.evaluation.run")

SEEN_SHOWN = 3  # scored pairs named in the one line of a refusal (then the count of the others)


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
    uncertainty: dict[str, np.ndarray] = field(default_factory=dict)  # {measure: (H, W)}, larger = less sure
    curves: dict = field(default_factory=dict)  # {measure: {mask: {"curve", "oracle_curve"}}}


def timing_label(method: Any) -> str:
    """What the method's ``s / pair`` measures: its own ``timing`` attribute (a prediction folder says where its
    seconds come from), else ``in-process, warm, both views`` (``left view only`` with ``right_view`` False)."""
    own = getattr(method, "timing", None)
    if own:
        return str(own)
    views = "both views" if (getattr(method, "config", None) or {}).get("right_view", True) else "left view only"
    return f"in-process, warm, {views}"


def score_split(
    samples: Sequence, method: Callable, *, reconstruction: bool = True, calibration: dict | None = None
) -> list[Scored]:
    """Run ``method`` on every sample (``PairRef`` or ``EvalSample``) and score it; a progress bar.

    A method with ``predict_sample(sample) -> (d_left, d_right or None, seconds or None[, uncertainty maps])`` is
    asked per sample (:class:`sdmnet.evaluation.prediction_folder.PredictionFolder`); any other is called on the
    pair (and the mirrored pair), through its ``predict_uncertain`` where it has one. An in-process method's
    first pair is not timed (its call is the warm-up; module docstring). The uncertainty maps, and ``left-right``
    where there is a right view, are scored under ``scores["confidence"]`` (:mod:`sdmnet.evaluation.uncertainty`),
    their intervals with ``calibration`` (:func:`sdmnet.evaluation.calibration.calibrate`).
    """
    results = []
    in_process = not getattr(method, "timing", None)
    for i, item in enumerate(
        tqdm(samples, desc=f"eval {getattr(method, 'name', 'method')}", unit="pair", disable=None)
    ):
        sample = item.load() if hasattr(item, "load") else item
        if results:
            check_same_labels(results[0].sample, sample)
        if hasattr(method, "predict_sample"):  # a method that reads or computes per sample, e.g. a prediction folder
            d_left, d_right, seconds, *rest = method.predict_sample(sample)
            maps = rest[0] if rest else {}
        else:
            start = time.perf_counter()
            d_left, d_right = predict_both(method, sample.left, sample.right, sample.calib)
            seconds = time.perf_counter() - start
            maps = uncertainty_maps(method, sample, d_left, d_right)
        if in_process and i == 0:
            seconds = None  # the warm-up call: scored, not timed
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
        maps = with_left_right(maps, d_left, d_right)
        confidence, curves = sample_confidence(
            d_left,
            sample.disp,
            sample.masks or None,
            maps,
            intervals=interval_measures(method),
            calibration=calibration if (calibration or {}).get("fitted") else None,
        )
        if confidence:
            scores["confidence"] = confidence
        results.append(Scored(sample, d_left, d_right, seconds, scores, maps, curves))
    return results


def _label_files(sample: EvalSample) -> set[str]:
    have = {f"{name} mask" for name in sample.masks if name != "all"}
    given = {"disparity label": sample.disp, "calibration": sample.calib}
    return have | {what for what, value in given.items() if value is not None}


def check_same_labels(first: EvalSample, sample: EvalSample) -> None:
    """One line where ``sample`` lacks a label, mask or calibration that the split's first scored sample has, or
    has one it lacks: a mean over the samples that have it would be reported as the split's (a missing
    ``disp0.pfm`` scored 7 of 8 samples under "8 samples")."""
    mine, theirs = _label_files(sample), _label_files(first)
    if mine != theirs:
        lacking = sorted(theirs - mine)
        said = f"no {', '.join(lacking)}, which {first.name} has" if lacking else None
        said = said or f"a {', '.join(sorted(mine - theirs))}, which {first.name} has not"
        raise EvalError(
            f"{sample.path}: {said}; allowed: the same labels, masks and calibration for every scored sample "
            "(repair or remove the sample)"
        )


UNCERTAIN_FLIP_SHARE = 0.005  # pixels where predict_uncertain's disparity may differ from the scored one,
UNCERTAIN_FLIP_PX = 1.0  # and by how much there at most (a column's step of the fill's source)


def uncertainty_maps(
    method: Callable, sample: EvalSample, d_left: np.ndarray, d_right: np.ndarray | None
) -> dict[str, np.ndarray]:
    """The left view's uncertainty maps of a method with ``predict_uncertain``, asked after the timed prediction
    (so ``s / pair`` times the disparities alone) and handed the right view's disparity already predicted;
    ``{}`` for any other method. Its disparity must be the one scored: the same network through another
    regression pass, so to 1e-3 px on all but :data:`UNCERTAIN_FLIP_SHARE` of the pixels, and on those to
    :data:`UNCERTAIN_FLIP_PX`. Those few are where the
    border fill's first matched column (``x >= d``) or the view fusion's ``x - d >= 0`` lies within rounding of a
    pixel, so that the two passes' float rounding moves the fill's source or the fusion's edge by a column."""
    if not hasattr(method, "predict_uncertain"):
        return {}
    views = predict_views(method, sample.left, sample.right, sample.calib, right_view=False, right_disparity=d_right)
    disp, maps = views[0], views[2]
    both = np.isfinite(disp) & np.isfinite(d_left)
    diff = np.abs(disp[both] - d_left[both])
    off = float((diff > 1e-3).mean()) if both.any() else 0.0
    worst = float(diff.max()) if both.any() else 0.0
    if off > UNCERTAIN_FLIP_SHARE or worst > UNCERTAIN_FLIP_PX:
        name = getattr(method, "name", "method")
        raise EvalError(
            f"{name}: predict_uncertain gives another disparity than the method on {sample.name} "
            f"({100 * off:.2f} % of the pixels differ by more than 1e-3 px, by up to {worst:.3g} px; allowed: "
            f"{100 * UNCERTAIN_FLIP_SHARE:g} %, by up to {UNCERTAIN_FLIP_PX:g} px)"
        )
    return maps


@dataclass
class ScoredSplit:
    """What an evaluation scores, checked (:func:`checked_split`): the format, the pairs, their records."""

    fmt: str
    refs: list[PairRef]
    records: list[PairRecord]
    held_out: bool


def checked_split(
    data: Any,
    split: str,
    fmt: str | None,
    methods: Sequence[Any],
    *,
    limit: int | None = None,
    skip_bad: bool = False,
    allow_seen: bool = False,
) -> ScoredSplit:
    """The pairs of ``split`` to score (the first ``limit``), once every method has checked its files
    (:func:`check_methods`) and no checkpoint trained on them (:func:`check_unseen`): the steps before anything
    runs, shared by ``eval`` and ``compare``."""
    found = find_pairs(data, split, fmt, skip_bad=skip_bad, whole=False)
    refs = found.pairs[:limit]
    check_methods(methods, found.pairs, refs)
    records = scored_records(refs, found.split)
    check_unseen(methods, records, held_out=found.held_out, allow_seen=allow_seen, data=str(data), split=split)
    return ScoredSplit(found.fmt, refs, records, found.held_out)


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


# ------------------------------------------------------------------------------------------- provenance
_HASHES = PairHasher()  # one for the process: the check before scoring and the scoring itself read a pair once


def scored_records(refs: Sequence[PairRef], split: str) -> list[PairRecord]:
    """The :class:`PairRecord` of every scored pair, in scoring order (``split``: the split folder read, ``""``
    for a folder read whole); hashes are kept per file state, so the check before scoring and the scoring itself
    read each pair once."""
    return [PairRecord(ref.name, split, _HASHES(ref)) for ref in refs]


def is_checkpoint_method(method: Any) -> bool:
    """Whether ``method`` trained on pairs that it can name (it has a ``training_pairs`` attribute, maybe None)."""
    return hasattr(method, "training_pairs")


def seen_pairs(method: Any, samples: Sequence[PairRecord]) -> list[tuple[PairRecord, PairRecord]] | None:
    """``(scored pair, training pair)`` for every scored pair whose content ``method`` trained on, in scoring order;
    None where the method's training pairs are unknown (or it is no checkpoint method)."""
    training = getattr(method, "training_pairs", None)
    if training is None:
        return None
    by_hash = {record.sha256: record for record in training}
    return [(record, by_hash[record.sha256]) for record in samples if record.sha256 in by_hash]


def describe_seen(seen: Sequence[tuple[PairRecord, PairRecord]]) -> str:
    """The first :data:`SEEN_SHOWN` seen pairs (with their training name where it differs), then the count."""
    shown = [
        scored.name
        if (scored.name, scored.split) == (trained.name, trained.split)
        else f"{scored.name} (trained on as {trained.split + '/' if trained.split else ''}{trained.name})"
        for scored, trained in seen[:SEEN_SHOWN]
    ]
    more = f" and {len(seen) - SEEN_SHOWN} more" if len(seen) > SEEN_SHOWN else ""
    return ", ".join(shown) + more


def scored_what(split: str, held_out: bool) -> str:
    """``split test``, or ``the whole folder`` where no folder of that split exists."""
    return f"split {split}" if held_out else "the whole folder, it has no split folders"


class SeenError(EvalError):
    """Scoring that would count pairs a checkpoint trained on (or could have), worded as one line."""


def method_source(method: Any) -> str:
    """The checkpoint file of a checkpoint method (else its name), for messages."""
    return str(getattr(method, "checkpoint", None) or getattr(method, "name", "method"))


def check_unseen(
    methods: Sequence[Any],
    samples: Sequence[PairRecord],
    *,
    held_out: bool,
    allow_seen: bool,
    data: str,
    split: str,
    warn: bool = True,
) -> None:
    """Before anything is scored or written: stop unless the checkpoint methods never trained on a scored pair.

    Args:
        methods: the methods to score (only checkpoint methods, :func:`is_checkpoint_method`, are checked).
        samples: the scored pairs (:func:`scored_records`).
        held_out: whether they come from a split folder (``Discovery.held_out``).
        allow_seen: score anyway (``--allow-seen``); the counts are still recorded, with a warning.
        data, split: what is scored, for the messages.
        warn: log the unknown and the allowed cases (a check repeated before scoring passes False).

    Raises:
        SeenError: a checkpoint trained on a scored pair (named, first few and the count), or a checkpoint scores a
            folder without split folders.
    """
    checkpoints = [m for m in methods if is_checkpoint_method(m)]
    for method in checkpoints:
        seen = seen_pairs(method, samples)
        if seen is None:
            if warn:
                log.warning(
                    "%s predates pair records: whether it trained on the scored pairs is unknown", method_source(method)
                )
            continue
        if not seen:
            continue
        listed = describe_seen(seen)
        if not allow_seen:
            raise SeenError(
                f"{method_source(method)}: trained on {len(seen)} of the {len(samples)} scored pairs of {data} "
                f"({scored_what(split, held_out)}), by content: {listed}; score pairs it did not train on, or pass "
                "--allow-seen (allow_seen=True from Python) to score them anyway"
            )
        if warn:
            log.warning("%s trained on %d of the %d scored pairs (%s): scored anyway (--allow-seen)",
                        method_source(method), len(seen), len(samples), listed)  # fmt: skip
    if checkpoints and not held_out:
        if not allow_seen:
            raise SeenError(
                f"{data}: no split folders, so the whole folder is scored and nothing held its pairs out of the "
                f"training of {method_source(checkpoints[0])}; give a dataset with train/val/test folders and "
                "--split, or pass --allow-seen (allow_seen=True from Python) to score the whole folder"
            )
        if warn:
            log.warning("%s has no split folders: the scored pairs are not held out (--allow-seen)", data)

"""Evaluate a method against the labels of one split (``sdmnet eval`` and :func:`sdmnet.api.evaluate` call this).

A method is an SDMNet checkpoint, SGBM, a prediction folder or, through :mod:`sdmnet.api`, any callable.

Writes ``EVAL/metrics.json`` (every figure per sample and mean, the definitions and the masks used),
``EVAL/summary.md`` (tables), per sample ``EVAL/samples/NAME/{disp0.pfm, disp0.png, error0.png}`` with every
colour map on one shared scale, and ``EVAL/figure.png`` in the paper's Fig. 9 layout (top to bottom: left image,
label, prediction, error map, and the uncertainty map of a method that gives one; one column per sample). A method
with uncertainty maps also gets its confidence scored (sparsification, AUSE, AURG, interval coverage with the
scale fitted on the ``val`` split: :mod:`sdmnet.evaluation.calibration`), ``EVAL/sparsification.png``,
``EVAL/sparsification_vessel.png`` and, for interval measures, ``EVAL/reliability.png``.

Before anything is scored or written, a checkpoint that trained on a scored pair (by content), or a checkpoint
scored on a folder without split folders, stops the evaluation with one line unless ``allow_seen``
(:func:`sdmnet.evaluation.scoring.check_unseen`); ``metrics.json`` records the scored pairs' content hashes,
``held_out`` and ``seen_in_training``.

The pieces: :mod:`sdmnet.evaluation.methods` (what runs), :mod:`sdmnet.evaluation.scoring` (the loop),
:mod:`sdmnet.evaluation.report` (the files) and :mod:`sdmnet.cli.eval` (the command).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from sdmnet.evaluation.calibration import calibrate
from sdmnet.evaluation.intervals import Bootstrap
from sdmnet.evaluation.methods import EvalError
from sdmnet.evaluation.report import write_evaluation
from sdmnet.evaluation.scoring import checked_split, score_split, shared_scale


def evaluate(
    data: str | Path,
    split: str,
    method: Callable,
    out: str | Path,
    *,
    fmt: str | None = None,
    error_max: float = 3.0,
    limit: int | None = None,
    skip_bad: bool = False,
    boot: Bootstrap | None = None,
    allow_seen: bool = False,
) -> dict:
    """Score ``method`` on one split and write every output into ``out``.

    Args:
        data: the dataset folder (any layout of :mod:`sdmnet.data.layouts`).
        split: ``train``, ``val`` or ``test``.
        method: a callable ``(left, right, calib) -> (H, W) disparity`` (see :func:`load_method`), or a
            :class:`sdmnet.evaluation.prediction_folder.PredictionFolder` (see :mod:`sdmnet.api` for any callable).
        out: output folder.
        fmt: the format, or None to detect it.
        error_max: top of the error colour scale in px.
        limit: score only the first ``limit`` samples.
        skip_bad: leave out pairs that cannot be read (see :func:`sdmnet.data.pairs.find_pairs`).
        boot: bootstrap settings of the confidence intervals (default :class:`Bootstrap`).
        allow_seen: score a checkpoint on pairs it trained on, or on a folder without split folders.

    Returns:
        The ``metrics.json`` document.

    Raises:
        SeenError: without ``allow_seen``, a checkpoint trained on a scored pair or scores a folder read whole.
    """
    if error_max <= 0:
        raise EvalError(f"--error-max {error_max} must be > 0 px")
    scored = checked_split(data, split, fmt, [method], limit=limit, skip_bad=skip_bad, allow_seen=allow_seen)
    calibration = calibrate(method, str(data), split, scored.records, fmt=scored.fmt, skip_bad=skip_bad)
    results = score_split(scored.refs, method, calibration=calibration)
    scale = shared_scale(results, error_max)
    return write_evaluation(
        results,
        method,
        out,
        data=str(data),
        split=split,
        fmt=scored.fmt,
        scale=scale,
        boot=boot,
        records=scored.records,
        held_out=scored.held_out,
        calibration=calibration,
    )

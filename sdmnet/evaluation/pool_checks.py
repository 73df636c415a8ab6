"""The ``sdmnet compare`` folders ``sdmnet pool`` reads, and the checks that they may be pooled.

:func:`read_comparison` reads one folder (``comparison.json`` and each method's per-sample scores) into a
:class:`Comparison` (a per-sample figure that is not a number is one line naming the file, the sample and the key);
:func:`check_poolable` refuses, with one line, comparisons that :func:`sdmnet.evaluation.pool.pool` must not pair
sample by sample: fewer than two, one given twice (the same folder, or a copy whose checkpoint method is the same
training run: the same config, seed, iteration and training pairs), a method named twice, a missing method, another
split, other samples or
another order, a folder without content hashes of its samples (``comparison.json`` ``samples``, PairRecord dicts of
:mod:`sdmnet.provenance`), a sample of other pixels under the same name, or a method run at another precision
(``methods[NAME].config.precision.used``) or with another inference-only model setting (``border_fill``,
``view_fusion`` of ``methods[NAME].config.model``).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from phantom.common.config import UserError
from sdmnet.config import INFERENCE_SETTINGS
from sdmnet.provenance import PairRecord

log = logging.getLogger("sdmnet.evaluation.pool")  # the log of ``sdmnet pool``, whose step these checks are


@dataclass(frozen=True)
class Comparison:
    """One ``sdmnet compare`` folder: its split, its methods in table order, and each one's per-sample scores.

    ``records``: the scored pairs with their content hashes (``comparison.json`` ``samples``), None for a folder
    written before compare recorded them; ``precisions``: per method, the inference precision it ran at
    (``config.precision.used``; None for a method without one, such as SGBM); ``inference``: per method, its
    inference-only model settings (:data:`INFERENCE_SETTINGS` of ``config.model``; ``off`` where a comparison
    predates a setting, None for a method without a model); ``runs``: per checkpoint method, what identifies its
    training run (:func:`_training_run`; None for a method that was not trained, such as SGBM).
    """

    folder: Path
    data: str
    split: str
    samples: tuple[str, ...]
    scores: dict[str, list[dict]]
    records: tuple[PairRecord, ...] | None = None
    precisions: dict[str, str | None] = field(default_factory=dict)
    inference: dict[str, dict[str, str] | None] = field(default_factory=dict)
    runs: dict[str, str | None] = field(default_factory=dict)


def read_comparison(folder: str | Path) -> Comparison:
    """Read ``FOLDER/comparison.json`` and every method's ``FOLDER/methods/NAME/metrics.json``.

    Raises:
        UserError: a file is missing or is not what ``sdmnet compare`` writes, or the methods disagree on the
            samples.
    """
    folder = Path(folder)
    doc = _read_json(folder / "comparison.json", "a folder written by `sdmnet compare`")
    methods = doc.get("methods")
    if not isinstance(methods, dict) or not methods:
        raise UserError(f"{folder / 'comparison.json'}: no 'methods' table; is this a `sdmnet compare` folder?")
    scores: dict[str, list[dict]] = {}
    names: tuple[str, ...] | None = None
    for name in methods:
        path = folder / "methods" / name / "metrics.json"
        samples = _read_json(path, f"the evaluation of method {name!r}").get("samples")
        if not isinstance(samples, list) or not samples:
            raise UserError(f"{path}: no per-sample scores ('samples')")
        _check_figures(path, samples)
        these = tuple(str(s.get("name")) for s in samples)
        if names is not None and these != names:
            raise UserError(f"{path}: its samples differ from those of the other methods of {folder}")
        names, scores[name] = these, samples
    assert names is not None
    records = _sample_records(folder / "comparison.json", doc.get("samples"), names)
    precisions = {name: _precision_used(entry) for name, entry in methods.items()}
    inference = {name: _inference_settings(entry) for name, entry in methods.items()}
    runs = {name: _training_run(entry) for name, entry in methods.items()}
    return Comparison(
        folder=folder,
        data=str(doc.get("data")),
        split=str(doc.get("split")),
        samples=names,
        scores=scores,
        records=records,
        precisions=precisions,
        inference=inference,
        runs=runs,
    )


FIGURE_GROUPS = ("masks", "reference_flat", "reference_plane", "confidence")
"""The per-sample groups of figures that pooling reads: tables of tables of numbers (None where there is none)."""


def _not_a_number(value: object, key: str) -> tuple[str, object] | None:
    """The first key under ``value`` (a table of tables of numbers) whose value is not a number, and that value."""
    if isinstance(value, dict):
        for inner, item in value.items():
            found = _not_a_number(item, f"{key}.{inner}")
            if found is not None:
                return found
        return None
    if value is None or (isinstance(value, int | float) and not isinstance(value, bool)):
        return None
    return key, value


def _check_figures(path: Path, samples: list) -> None:
    """One line naming the file, the sample and the key unless every figure :data:`FIGURE_GROUPS` holds is a number
    (a hand-edited or damaged metrics.json would otherwise stop the pooling with a traceback)."""
    for k, sample in enumerate(samples):
        if not isinstance(sample, dict):
            raise UserError(f"{path}: samples[{k}] is not a JSON object (a per-sample entry of sdmnet eval)")
        for group in FIGURE_GROUPS:
            found = _not_a_number(sample.get(group), group)
            if found is not None:
                key, value = found
                raise UserError(
                    f"{path}: sample {sample.get('name', k)}: key '{key}' = {value!r} is not a number; allowed: "
                    "numbers (null where there is none) in tables, as sdmnet eval writes them"
                )


def _training_run(entry: object) -> str | None:
    """What identifies the training run of one ``comparison.json`` checkpoint method: its recorded ``model``, ``loss``,
    ``train`` (the seed among them) and ``augment`` config, the ``iteration`` and the training pairs' hash
    (``trained_on``), as one JSON text; None for a method without a training config (SGBM, a prediction folder).
    The model's inference-only settings (:data:`INFERENCE_SETTINGS`) are left out: they change how a checkpoint is
    run, not which run it is, and a comparison written before them records none where a later one records 'off'."""
    config = (entry or {}).get("config") if isinstance(entry, dict) else None
    if not isinstance(config, dict) or not isinstance(config.get("train"), dict):
        return None
    keys = ("model", "loss", "train", "augment", "iteration", "trained_on")
    run = {key: config.get(key) for key in keys}
    if isinstance(run["model"], dict):
        run["model"] = {k: v for k, v in run["model"].items() if k not in INFERENCE_SETTINGS}
    return json.dumps(run, sort_keys=True)


def _sample_records(path: Path, samples: object, names: tuple[str, ...]) -> tuple[PairRecord, ...] | None:
    """The PairRecords of ``comparison.json``'s ``samples`` (None where it has none), checked against the names
    its methods scored."""
    if samples is None:
        return None
    try:
        records = tuple(PairRecord.from_dict(entry) for entry in samples)  # type: ignore[union-attr]
    except (KeyError, TypeError, AttributeError):
        raise UserError(f"{path}: 'samples' is not a list of {{name, split, sha256}} records") from None
    if tuple(r.name for r in records) != names:
        raise UserError(f"{path}: its 'samples' are not the {len(names)} samples its methods scored, in that order")
    return records


def _precision_used(entry: object) -> str | None:
    """``config.precision.used`` of one ``comparison.json`` method (None where the method has no precision)."""
    precision = ((entry or {}).get("config") or {}).get("precision") if isinstance(entry, dict) else None
    used = precision.get("used") if isinstance(precision, dict) else None
    return None if used is None else str(used)


def _inference_settings(entry: object) -> dict[str, str] | None:
    """The :data:`INFERENCE_SETTINGS` of one ``comparison.json`` method's ``config.model``: ``off`` for a model that
    predates one (it did not have it), None for a method without a model."""
    model = ((entry or {}).get("config") or {}).get("model") if isinstance(entry, dict) else None
    if not isinstance(model, dict):
        return None
    return {key: str(model.get(key, "off")) for key in INFERENCE_SETTINGS}


def _read_json(path: Path, what: str) -> dict:
    if not path.is_file():
        raise UserError(f"{path}: no such file ({what})")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})") from exc
    if not isinstance(doc, dict):
        raise UserError(f"{path}: not a JSON object")
    return doc


def check_poolable(comparisons: Sequence[Comparison], methods: Sequence[str] | None) -> list[str]:
    """The methods to pool (``methods``, or all of the first comparison's), after checking that every comparison
    has them, scored the same pairs (by content) of the same split in the same order, and ran each method at the
    same precision and inference-only model settings (:data:`INFERENCE_SETTINGS`).

    Raises:
        UserError: fewer than two comparisons, one given twice, a missing method, another split, other samples,
            a folder without content hashes, a sample of other content, or a method at another precision or
            inference-only setting.
    """
    if len(comparisons) < 2:
        raise UserError("pool needs two or more comparison folders (one per training seed)")
    seen: set[Path] = set()
    for cmp in comparisons:
        if cmp.folder.resolve() in seen:
            raise UserError(f"{cmp.folder}: given twice; each comparison must stand for another training seed")
        seen.add(cmp.folder.resolve())
    if methods is not None and len(set(methods)) != len(methods):
        twice = next(name for k, name in enumerate(methods) if name in methods[:k])
        raise UserError(f"--methods {' '.join(methods)}: {twice!r} is named twice; name each method once")
    first = comparisons[0]
    names = list(methods) if methods else list(first.scores)
    for cmp in comparisons:
        missing = [n for n in names if n not in cmp.scores]
        if missing:
            have = ", ".join(cmp.scores)
            raise UserError(f"{cmp.folder}: no method {missing[0]!r} (it has: {have}); choose with --methods")
        if cmp.split != first.split:
            raise UserError(f"{cmp.folder}: split {cmp.split!r}, but {first.folder} scored {first.split!r}")
        if cmp.samples != first.samples:
            where = next(
                (i for i, (a, b) in enumerate(zip(cmp.samples, first.samples, strict=False)) if a != b),
                min(len(cmp.samples), len(first.samples)),
            )
            raise UserError(
                f"{cmp.folder}: its {len(cmp.samples)} samples are not {first.folder}'s {len(first.samples)} "
                f"in the same order (first difference at position {where}); pool comparisons of one split"
            )
        _check_content(cmp, first)
        for name in names:
            if cmp.precisions.get(name) != first.precisions.get(name):
                raise UserError(
                    f"{cmp.folder}: method {name!r} ran at {_precision_text(cmp.precisions.get(name))}, but at "
                    f"{_precision_text(first.precisions.get(name))} in {first.folder}; pool runs of one precision"
                )
            mine, theirs = cmp.inference.get(name) or {}, first.inference.get(name) or {}
            for key in INFERENCE_SETTINGS:
                if mine.get(key) != theirs.get(key):
                    raise UserError(
                        f"{cmp.folder}: method {name!r} ran with {key} {mine.get(key)!r}, but with "
                        f"{theirs.get(key)!r} in {first.folder}; pool runs of one {key} (--{key.replace('_', '-')})"
                    )
        if cmp.data != first.data:
            log.info(
                "%s scored %s, %s scored %s: the same pairs by content", cmp.folder, cmp.data, first.folder, first.data
            )
    _check_other_runs(comparisons, names)
    return names


def _check_other_runs(comparisons: Sequence[Comparison], names: Sequence[str]) -> None:
    """One line if two comparisons score the same training run under one of ``names`` (a copy of a comparison folder,
    or a compare run twice on one checkpoint): pooled, it would pass for two seeds that agree to the last digit."""
    for k, cmp in enumerate(comparisons):
        for other in comparisons[:k]:
            for name in names:
                run = cmp.runs.get(name)
                if run is not None and run == other.runs.get(name):
                    seed = (json.loads(run).get("train") or {}).get("seed")
                    raise UserError(
                        f"{cmp.folder}: method {name!r} is the same training run as in {other.folder} (seed {seed}, "
                        "the same config, iteration and training pairs); each comparison must stand for another "
                        "training seed"
                    )


def _precision_text(used: str | None) -> str:
    return "no recorded precision" if used is None else f"precision {used}"


def _check_content(cmp: Comparison, first: Comparison) -> None:
    """One line unless both comparisons record content hashes and these agree sample by sample."""
    for one in (first, cmp):
        if one.records is None:
            raise UserError(
                f"{one.folder / 'comparison.json'}: no content hashes of its samples ('samples'); it predates them: "
                "rerun sdmnet compare into it"
            )
    assert cmp.records is not None and first.records is not None
    for mine, theirs in zip(cmp.records, first.records, strict=True):
        if mine.sha256 != theirs.sha256:
            raise UserError(
                f"{cmp.folder}: sample {mine.name} has other pixels (sha256 {mine.sha256[:12]}) than in "
                f"{first.folder} (sha256 {theirs.sha256[:12]}); pool comparisons of the same pairs"
            )


__all__ = ["Comparison", "check_poolable", "read_comparison"]

"""Reusing ``ABL/runs/*``: whether a run folder an ablation finds may stand for the run this call would train.

A second ``sdmnet experiment ablation`` call resumes unfinished runs and reuses finished ones, but only a run whose
``config.json`` records this call's config (:func:`config_difference`: the budget may grow, the logging intervals
and ``recompute`` may change, ``precision = "auto"`` keeps the run's) and, in ``training_pairs`` and
``validation_pairs``, the pairs ``--data`` gives now (:func:`planned_pairs`, :func:`pairs_difference`: by content
and in order, as a resume checks them). :func:`stale_runs` lists the others, :func:`refuse_or_discard_stale` stops at
the first (:class:`StaleRunError`) or, with ``--overwrite``, removes them and their evaluations; before any of that,
:func:`check_held_out` refuses a plan whose scored pairs are not held out from the runs' training pairs.

The folder itself (``--out``) is checked first, by :func:`check_out`: it is resumed, so unlike the results folders of
the other commands (:mod:`phantom.common.replace_out`) it is never replaced, and it may hold only what an ablation
writes there. :func:`record_out` marks it as the ablation's (the same record file the other commands write), so
that ``train``, ``eval`` and the rest refuse it in turn.

Nothing here trains or scores: :mod:`sdmnet.experiments.ablation` calls these checks before it does.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from phantom.common.config import UserError, first_difference
from phantom.common.replace_out import RECORD_FILE, recorded_command, write_record
from sdmnet.data.layouts import PairRef
from sdmnet.data.pairs import find_pairs
from sdmnet.provenance import PairHasher, PairRecord

if TYPE_CHECKING:
    from sdmnet.config import RunConfig

log = logging.getLogger(__name__)

STALE_HINT = "pass --overwrite to discard the stale runs or choose another --out"
COMMAND = "sdmnet experiment ablation"  # as the record file names the command (the command line's prog)
OUT_NAMES = ("runs", "eval", "error_regions", "ablation.json", "ablation.md", "table3.md", RECORD_FILE)
"""What an ablation writes at the top of its ``--out`` (and nothing else may be there)."""


class StaleRunError(UserError):
    """A run folder under ``ABL/runs`` trained with another config or on other pairs than this call's run would."""


def planned_pairs(config: RunConfig, data: Path, hashes: Callable[[PairRef], str]) -> dict[str, list[PairRecord]]:
    """The pairs a run of ``config`` on ``data`` would record: ``training_pairs`` (its training split less the
    validation hold-out) and ``validation_pairs``, each with its content hash (``hashes``).

    The same choice as :class:`sdmnet.training.train.Trainer` (:func:`sdmnet.training.validation.split_validation`
    with the run's seed, ``val_fraction`` and ``val_pairs``), named by the split each list was read from.
    """
    from sdmnet.training.validation import run_validation_split

    split = run_validation_split(find_pairs(data, "train", skip_hint=False), config.train, data, skip_hint=False)
    return {
        "training_pairs": [PairRecord(r.name, split.train_split, hashes(r)) for r in split.train],
        "validation_pairs": [PairRecord(r.name, split.val_split, hashes(r)) for r in split.val],
    }


def config_difference(recorded: Any, config: RunConfig) -> str | None:
    """How the config a run recorded (its ``config.json`` ``config``) differs from ``config``, or None.

    What a resume may change is left out (:data:`sdmnet.training.train.RESUME_MAY_CHANGE`: the budget, the logging,
    checkpoint and validation intervals; ``RESUME_MAY_CHANGE_MODEL``: ``recompute``, ``border_fill``,
    ``view_fusion``), and the precision where ``config`` asks for ``auto`` (the resume keeps the run's).
    The budget may grow but not shrink: a run trained past this call's budget is not a run of it.
    """
    from sdmnet.config import to_dict
    from sdmnet.training.train import RESUME_MAY_CHANGE, RESUME_MAY_CHANGE_MODEL

    if not isinstance(recorded, dict):
        return "its config.json records no 'config'"
    mine = json.loads(json.dumps(to_dict(config)))  # lists as JSON reads them back
    skip_model = set(RESUME_MAY_CHANGE_MODEL) | ({"precision"} if config.model.precision == "auto" else set())

    def kept(doc: dict) -> dict:
        train = doc.get("train") if isinstance(doc.get("train"), dict) else {}
        model = doc.get("model") if isinstance(doc.get("model"), dict) else {}
        return {
            **doc,
            "train": {k: v for k, v in train.items() if k not in RESUME_MAY_CHANGE},
            "model": {k: v for k, v in model.items() if k not in skip_model},
        }

    diff = first_difference(kept(recorded), kept(mine))
    if diff:
        key, theirs, ours = diff
        return f"config key {key} is {theirs!r} in the run but {ours!r} now"
    budget = (recorded.get("train") or {}).get("iterations")
    if isinstance(budget, int) and budget > config.train.iterations:
        return (
            f"config key train.iterations is {budget} in the run but {config.train.iterations} now "
            "(it may have trained past this budget)"
        )
    return None


def pairs_difference(recorded: dict, planned: dict[str, list[PairRecord]], data: Path) -> str | None:
    """How the pairs a run recorded (its ``config.json``) differ from those ``planned`` now, or None.

    Both ``training_pairs`` and ``validation_pairs`` are compared as a resume compares them
    (:func:`sdmnet.training.records.pair_difference`: by content and in order; a renamed pair of the same pixels at
    the same place is the same), so that a run passed here is never refused by its resume half-way through.
    """
    from sdmnet.training.records import pair_difference

    for key, now in planned.items():
        stored = recorded.get(key)
        if not isinstance(stored, list):
            return f"its config.json has no {key} (the run predates training-pair records)"
        try:
            then = [PairRecord.from_dict(entry) for entry in stored]
        except (KeyError, TypeError, AttributeError):
            return f"its config.json {key} are not {{name, split, sha256}} records"
        difference = pair_difference(now, then)
        if difference:
            what = "training" if key == "training_pairs" else "validation"
            return f"trained on other pairs than {data} gives now: {what} {difference}"
    return None


def _ours(name: str) -> bool:
    """Whether a top-level name of ``--out`` is an ablation's: :data:`OUT_NAMES`, or the temporary file of one of
    its atomic writes that a killed call left (``.ablation.json.XXXX.tmp.json``)."""
    return name in OUT_NAMES or any(name.startswith(f".{ours}.") and ".tmp" in name for ours in OUT_NAMES)


LOG_SUFFIXES = (".log", ".out", ".err", ".txt")
"""Files at the top of ``--out`` that are kept as they are: a ``tee`` or scheduler log, and hidden files (a file
manager's ``.DS_Store``, an NFS ``.nfs*`` leftover). No command's results are named so."""


def _kept(name: str) -> bool:
    """Whether a top-level name of ``--out`` that no ablation wrote may stay beside its files (:data:`LOG_SUFFIXES`,
    hidden files other than another command's record)."""
    return name != RECORD_FILE and (name.startswith(".") or name.endswith(LOG_SUFFIXES))


def check_out(out: Path) -> None:
    """One line, before anything trains or is written, unless ``out`` is new, empty or an earlier ablation's folder.

    An earlier ablation's folder holds only :data:`OUT_NAMES` at its top (a record of this command, or none: a folder
    of a call made before the record), beside logs and hidden files (:func:`_kept`: ``... | tee OUT/abl.log``
    makes its log before the call looks); anything else (a comparison, a training run, another command's results,
    the user's own files) is refused, so that no ablation file is mixed into it and nothing of it is overwritten.
    """
    if not out.is_dir():
        return
    names = sorted(path.name for path in out.iterdir())
    command = recorded_command(out) if RECORD_FILE in names else None
    foreign = [name for name in names if not _ours(name) and not _kept(name)]
    if command not in (None, COMMAND) or foreign:
        example = foreign[0] if foreign else f"{RECORD_FILE} of `{command}`"
        raise UserError(
            f"--out {out}: holds files that no earlier run of this command wrote there (e.g. {example}); allowed: a "
            "new or empty folder, or an earlier --out of the ablation, whose runs it resumes"
        )


def record_out(out: Path) -> None:
    """Write the record file of ``out`` (:func:`phantom.common.replace_out.write_record`), as the other commands
    record their results folders, so that they refuse it as another command's."""
    write_record(out, COMMAND)


def check_held_out(
    plan: Sequence[tuple[Path, Any]], data: Path, hand: Path | None, hashes: Callable[[PairRef], str]
) -> None:
    """One line, before anything trains, unless every scored pair is held out from the runs' training pairs.

    Scoring would refuse such a run only after it trained (:func:`sdmnet.evaluation.scoring.check_unseen`): a data
    folder without split folders (its test split is the whole folder, the training pairs too), a ``hand`` folder
    without split folders (read whole, nothing marks its pairs held out), or a test pair (of ``data`` or of
    ``hand``) whose pixels are those of a training pair of some run of ``plan``.
    """
    scored = find_pairs(data, "test", skip_hint=False)
    if not scored.held_out:
        raise UserError(
            f"{data}: no split folders, so the runs would train on the pairs they are scored on; the ablation needs "
            "a train and a test split"
        )
    hand_pairs = None if hand is None else find_pairs(hand, "test", skip_hint=False)
    if hand_pairs is not None and not hand_pairs.held_out:
        raise UserError(
            f"--hand {hand}: no split folders, so its test split is the whole folder, which the runs' evaluation "
            "refuses to score (nothing marks it held out); allowed: a hand dataset with a test folder (as vein-factory "
            "dataset writes it)"
        )
    tests = list(scored.pairs) + ([] if hand_pairs is None else list(hand_pairs.pairs))
    by_hash = {hashes(ref): ref.name for ref in tests}
    seen: dict[str, PairRecord] = {}
    draws = {(c.train.seed, c.train.val_fraction, c.train.val_pairs): c for _, c in plan}  # what picks the pairs
    for config in draws.values():
        for record in planned_pairs(config, data, hashes)["training_pairs"]:
            seen.setdefault(record.sha256, record)
    shared = [(by_hash[h], seen[h].name) for h in by_hash if h in seen]
    if shared:
        test, train = shared[0]
        raise UserError(
            f"{data}: {len(shared)} test pairs have the pixels of training pairs (e.g. test {test} = train {train}); "
            "the ablation scores pairs held out from training"
        )


def stale_runs(
    plan: Sequence[tuple[Path, Any]], data: Path, hashes: Callable[[PairRef], str] | None = None
) -> list[tuple[Path, str]]:
    """The runs of ``plan`` (``(run folder, config)``) that hold a checkpoint this call must not reuse, and why.

    A folder without ``ckpt.pt`` is trained from scratch and is never stale. ``hashes``: the content hash of a
    pair (default a new :class:`sdmnet.provenance.PairHasher`).
    """
    hashes = hashes or PairHasher()
    stale = []
    for run_dir, config in plan:
        if not (run_dir / "ckpt.pt").exists():
            continue
        try:
            recorded = json.loads((run_dir / "config.json").read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            stale.append((run_dir, f"{run_dir / 'config.json'} is missing or not JSON"))
            continue
        if not isinstance(recorded, dict):
            stale.append((run_dir, f"{run_dir / 'config.json'} is not a JSON object"))
            continue
        why = config_difference(recorded.get("config"), config)
        if why is None:
            why = pairs_difference(recorded, planned_pairs(config, data, hashes), data)
        if why is not None:
            stale.append((run_dir, why))
    return stale


def refuse_or_discard_stale(
    plan: Sequence[tuple[Path, Any]],
    data: Path,
    out: Path,
    overwrite: bool,
    hashes: Callable[[PairRef], str] | None = None,
) -> None:
    """Stop with one line at the first stale run of ``plan``, or with ``overwrite`` remove every stale run folder
    and its evaluations (``ABL/eval/RUN``, ``ABL/eval/RUN-hand``) so that they train again."""
    stale = stale_runs(plan, data, hashes)
    if stale and not overwrite:
        run_dir, why = stale[0]
        more = f" ({len(stale)} of the {len(plan)} runs are stale)" if len(stale) > 1 else ""
        raise StaleRunError(f"{run_dir}: {why}{more}; {STALE_HINT}")
    for run_dir, why in stale:
        log.info("--overwrite: discarding %s (%s)", run_dir, why)
        for folder in (run_dir, out / "eval" / run_dir.name, out / "eval" / f"{run_dir.name}-hand"):
            if folder.is_dir():
                shutil.rmtree(folder)


__all__ = [
    "COMMAND",
    "OUT_NAMES",
    "STALE_HINT",
    "StaleRunError",
    "check_held_out",
    "check_out",
    "config_difference",
    "pairs_difference",
    "planned_pairs",
    "record_out",
    "refuse_or_discard_stale",
    "stale_runs",
]

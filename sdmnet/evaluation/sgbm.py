"""OpenCV's StereoSGBM as a baseline method, with parameters tuned on samples that are never scored, stored as JSON.

The matcher itself and its parameters are :mod:`sdmnet.matching`'s (training uses them too); here they are tuned
on a validation split, saved, read back and run over the samples of a split.

A stored parameter file (``sgbm_params.json``) records in ``tuned_on`` the pairs it was tuned on with their content
hashes (``pairs``: PairRecord dicts of :mod:`sdmnet.provenance`) and their ``set_hash``: the content of the
tuning split in one string. A file found implicitly (``DATA/sgbm_params.json``, ``OUT/sgbm_params.json``) is reused
only when its ``set_hash`` is that of the split being tuned now; a file tuned on other images, or written before
content hashes, is stale and the split is tuned again. A file the user names (``--sgbm-params``, ``sgbm:FILE``) is
used as asked, with one warning line when it was tuned on other images than the split that would be tuned now; the
method's ``tuning`` record (in ``metrics.json`` and ``comparison.json``) says ``tuned_on_hash`` and
``tuned_on_matches`` (true, false, or null where nothing can be compared).
"""

from __future__ import annotations

import itertools
import json
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import fields
from pathlib import Path

import numpy as np
from tqdm import tqdm

from phantom.common.config import ConfigError, from_table, to_dict
from phantom.common.files import atomic_write_json
from sdmnet.data.readers import EvalSample, eval_samples
from sdmnet.evaluation.metrics import disparity_metrics
from sdmnet.evaluation.stereo_confidence import ConfidentSGBM
from sdmnet.matching import SGBMMatcher, SGBMParams, search_window
from sdmnet.provenance import PairHasher, PairRecord, set_hash

log = logging.getLogger(__name__)

DEFAULT_GRID: dict[str, tuple] = {
    "block_size": (3, 5, 7, 9, 11, 15),
    "p2_factor": (32, 96, 192),
    "uniqueness": (0, 10),
    "prefilter_sigma_px": (0.0, 1.0, 2.0, 3.0),
}
TUNE_CRITERION = "mean over the validation samples of MAE (px) on all labelled pixels"


# -------------------------------------------------------------------------------------------- tuning
def tune_sgbm(
    samples: Sequence[EvalSample], grid: Mapping[str, Sequence] | None = None
) -> tuple[SGBMParams, list[dict]]:
    """Pick the grid point with the lowest mean MAE on the samples' ``all`` masks.

    Args:
        samples: :class:`sdmnet.data.readers.EvalSample` objects with labels (the validation split; anything else
            is one line, :func:`sdmnet.data.readers.eval_samples`).
        grid: ``{SGBMParams field: values}``; default :data:`DEFAULT_GRID`.

    Returns:
        The best parameters and one row per grid point (the parameters and their mean MAE in px).
    """
    samples = eval_samples(samples, "sgbm tuning")
    grid = dict(grid or DEFAULT_GRID)
    names = {f.name for f in fields(SGBMParams)}
    for key in grid:
        if key not in names:
            raise ConfigError(f"sgbm grid: unknown key '{key}'; allowed: {', '.join(sorted(names))}")
    labelled = [s for s in samples if s.disp is not None and s.masks.get("all") is not None and s.masks["all"].any()]
    if not labelled:
        raise ConfigError("sgbm tuning needs samples with disparity labels; the validation split has none")
    rows = []
    points = list(itertools.product(*grid.values()))
    for values in tqdm(points, desc="tune sgbm", unit="setting", leave=False, disable=None):
        try:
            params = SGBMParams(**dict(zip(grid, values, strict=True)))
        except ConfigError:
            continue
        matcher = SGBMMatcher(params)
        maes = [
            disparity_metrics(matcher(s.left, s.right, s.calib), s.disp, s.masks["all"])["mae_px"] for s in labelled
        ]
        rows.append({**dict(zip(grid, values, strict=True)), "mae_px": float(np.mean(maes))})
    if not rows:
        raise ConfigError("sgbm grid: no valid setting in the grid")
    best = min(rows, key=lambda r: r["mae_px"])
    return SGBMParams(**{k: v for k, v in best.items() if k != "mae_px"}), rows


def save_params(path: str | Path, params: SGBMParams, **provenance: object) -> Path:
    """Write the parameters (and how they were chosen) as JSON."""
    return atomic_write_json(path, {"params": to_dict(params), **provenance})


def load_params(path: str | Path) -> SGBMParams:
    """Read parameters written by :func:`save_params` (unknown keys are refused by name)."""
    path = Path(path)
    try:
        table = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: SGBM parameter file not found") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not JSON (not UTF-8 text)") from None
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: not an SGBM parameter file (a JSON object with 'params')")
    params = table.get("params", table)
    if isinstance(params, dict) and not params:  # read as every default: a file that names none is no choice
        raise ConfigError(f"{path}: names no SGBM parameter; allowed: 'params' with keys of {', '.join(SGBM_KEYS)}")
    return from_table(SGBMParams, params, source=str(path), section="params")


SGBM_KEYS = tuple(f.name for f in fields(SGBMParams))


class TuningError(ConfigError):
    """A tuning request that would tune on the scored samples, worded as one line."""


def _tuning_record(data: Path, split: str, refs: Sequence, hashes: Callable[[object], str] | None = None) -> dict:
    """Where a tuning set lies, which samples it holds and their content (written into sgbm_params.json and
    metrics.json): ``pairs`` (PairRecord dicts) and ``set_hash``."""
    hashes = hashes or PairHasher()
    pairs = [PairRecord(ref.name, split, hashes(ref)) for ref in refs]
    return {
        "data": str(data),
        "split": split,
        "samples": [ref.name for ref in refs],
        "sample_paths": [str(Path(ref.path).resolve()) for ref in refs if ref.path is not None],
        "pairs": [pair.as_dict() for pair in pairs],
        "set_hash": set_hash(pair.sha256 for pair in pairs),
        "criterion": TUNE_CRITERION,
    }


def split_record(data: str | Path, split: str, fmt: str | None = None, *, skip_bad: bool = False) -> dict:
    """The tuning record (:func:`_tuning_record`, with ``set_hash``) of ``split`` of ``data`` as it is now."""
    from sdmnet.data.pairs import find_pairs

    return _tuning_record(Path(data), split, find_pairs(data, split, fmt, skip_bad=skip_bad).pairs)


def _overlap(tuning_paths: Sequence[str], scored: set[str]) -> list[str]:
    return sorted(set(tuning_paths) & scored)


def _content_overlap(tuning: Sequence[dict], scored: Mapping[str, str]) -> list[str]:
    """``TUNING = SCORED`` for each tuning pair (PairRecord dict) whose pixels are those of a scored sample."""
    return [
        f"{pair['name']} = {scored[pair['sha256']]}"
        for pair in tuning
        if isinstance(pair, dict) and pair.get("sha256") in scored
    ]


def tuning_record(path: str | Path) -> dict:
    """The ``tuned_on`` record of a stored parameter file ({} when it has none or cannot be read)."""
    try:
        record = json.loads(Path(path).read_text()).get("tuned_on") or {}
    except (OSError, ValueError, AttributeError):
        return {}
    return record if isinstance(record, dict) else {}


def stored_matches(path: str | Path, record: Mapping) -> bool:
    """True when a stored parameter file was tuned on the content of ``record`` (:func:`split_record`): the same
    ``set_hash``. A file without one (written before content hashes) never matches."""
    stored = tuning_record(path).get("set_hash")
    return isinstance(stored, str) and stored == record.get("set_hash")


def given_file_tuning(params_file: str | Path, current: Mapping | None) -> dict:
    """What a parameter file the user named says of its tuning, beside the split that would be tuned now.

    Logs one warning line when it was tuned on other images than ``current`` (:func:`split_record`; None where no
    split would be tuned) or when it predates content hashes; the file is used all the same (it was asked for).

    Returns:
        ``{"tuned", "params_file", **its tuned_on record, "tuned_on_hash", "tuned_on_matches", "checked_against"}``:
        ``tuned_on_matches`` is true or false, or None where the file has no hash or there is nothing to compare.
    """
    record = tuning_record(params_file)
    stored = record.get("set_hash") if isinstance(record.get("set_hash"), str) else None
    matches = None if stored is None or current is None else stored == current.get("set_hash")
    checked = None if current is None else {k: current[k] for k in ("data", "split", "set_hash")}
    if record and stored is None:
        log.warning(
            "%s: these SGBM parameters predate content hashes: which images they were tuned on is not known; "
            "used as given",
            params_file,
        )
    elif matches is False and current is not None:
        log.warning(
            "%s: these SGBM parameters were tuned on other images (set hash %s) than split '%s' of %s holds now "
            "(%s); used as given",
            params_file,
            stored[:12],
            current["split"],
            current["data"],
            str(current["set_hash"])[:12],
        )
    return {
        "tuned": bool(record),
        "params_file": str(params_file),
        **record,
        "tuned_on_hash": stored,
        "tuned_on_matches": matches,
        "checked_against": checked,
    }


def _tune_and_store(refs: Sequence, record: dict, target: Path) -> SGBMParams:
    samples = [ref.load() for ref in refs]  # a bad sample stops here, before anything is said or written
    log.info("tuning SGBM on %d samples of %s (%d settings)", len(refs), record["data"], _grid_size())
    params, rows = tune_sgbm(samples)
    grid = {k: list(v) for k, v in DEFAULT_GRID.items()}
    save_params(target, params, tuned_on=record, grid=grid, results=rows)
    log.info("SGBM parameters tuned and stored in %s", target)
    return params


def _tuned_now(record: dict) -> dict:
    """The ``tuning`` of parameters tuned (or reused) on ``record``, the split being tuned now."""
    return {"tuned": True, **record, "tuned_on_hash": record["set_hash"], "tuned_on_matches": True}


def sgbm_for_split(
    data: str | Path,
    split: str,
    fmt: str | None = None,
    *,
    out: str | Path,
    params_file: str | Path | None = None,
    tune_data: str | Path | None = None,
    store_with_data: bool = False,
    skip_bad: bool = False,
) -> SGBMMatcher:
    """The SGBM matcher that scores ``split`` of ``data``, tuned on samples that are never scored.

    The rule, in order: ``params_file`` is used as given (refused if its record names a scored sample, by path or
    by content; a warning if it was tuned on other images than the split that would be tuned now); ``tune_data`` is
    a folder to tune on (its ``val`` split, else the whole folder; refused if it shares a sample with the scored
    split, by path or by content); else ``data``'s own ``val`` split when it has one, it is not the scored split
    and none of its pairs is scored (tuned once, the result reused while the val split's content hash is the
    same); else no tuning at all: the documented defaults of :class:`SGBMParams`, with a warning that says so.
    Tuned parameters go to ``out/sgbm_params.json`` (``data/sgbm_params.json`` with ``store_with_data``).

    Args:
        data: the dataset folder to score.
        split: the split to score.
        fmt: the dataset format, or None to detect it.
        out: the command's output folder.
        params_file: stored parameters (``--sgbm-params``).
        tune_data: a folder to tune on (``--tune-data``).
        store_with_data: store tuned parameters in ``data`` instead of ``out``.
        skip_bad: leave out pairs that cannot be read (see :func:`sdmnet.data.pairs.find_pairs`).

    Returns:
        the matcher; ``matcher.config["tuning"]`` records the tuning set (``samples``: names, ``pairs``,
        ``set_hash``, ``tuned_on_hash``, ``tuned_on_matches``) or why none.

    Raises:
        TuningError: the named parameters or tuning folder hold a scored sample.
    """
    from sdmnet.data.pairs import find_pairs, has_split

    data = Path(data)
    scored_refs = find_pairs(data, split, fmt, skip_bad=skip_bad, whole=False).pairs
    scored = {str(Path(ref.path).resolve()) for ref in scored_refs if ref.path is not None}
    hashes = PairHasher()
    scored_content: dict[str, str] = {}

    def scored_by_content() -> dict[str, str]:  # {hash: name}, read on first use
        if not scored_content:
            scored_content.update({hashes(ref): ref.name for ref in scored_refs})
        return scored_content

    target = (data if store_with_data else Path(out)) / "sgbm_params.json"
    if params_file is not None:
        params = load_params(params_file)
        record = tuning_record(params_file)
        shared = _overlap(record.get("sample_paths", []), scored)
        pairs = record.get("pairs") if isinstance(record.get("pairs"), list) else []
        same = _content_overlap(pairs, scored_by_content()) if pairs and not shared else []
        if shared or same:
            example = shared[0] if shared else same[0]
            raise TuningError(
                f"{params_file}: these SGBM parameters were tuned on {len(shared or same)} of the scored samples "
                f"(e.g. {example}); tune on samples that are not scored (--tune-data DIR)"
            )
        val = _val_split(data, split, fmt, scored, scored_by_content, hashes, skip_bad)
        current = None if isinstance(val, str) else val[1]
        return _with_tuning(ConfidentSGBM(params), given_file_tuning(params_file, current))
    if tune_data is not None:
        tune_root = Path(tune_data)
        tune_split = "val" if has_split(tune_root, "val") else ""  # its val split, else the whole folder
        refs = find_pairs(tune_root, tune_split, skip_bad=skip_bad).pairs
        shared = _overlap([str(Path(r.path).resolve()) for r in refs if r.path is not None], scored)
        if shared:
            raise TuningError(
                f"--tune-data {tune_root}: {len(shared)} of its {len(refs)} samples are scored too (e.g. {shared[0]}); "
                "allowed: a folder whose samples are not in the scored split"
            )
        record = _tuning_record(tune_root, tune_split, refs, hashes)
        same = _content_overlap(record["pairs"], scored_by_content())
        if same:
            raise TuningError(
                f"--tune-data {tune_root}: {len(same)} of its {len(refs)} samples have the pixels of scored samples "
                f"(e.g. {same[0]}); allowed: a folder whose samples are not in the scored split"
            )
        return _with_tuning(ConfidentSGBM(_tune_and_store(refs, record, target)), _tuned_now(record))
    val = _val_split(data, split, fmt, scored, scored_by_content, hashes, skip_bad)
    if isinstance(val, str):
        log.warning(
            "%s: SGBM is not tuned and uses its documented defaults (SGBMParams); give --tune-data DIR "
            "(samples that are not scored) or --sgbm-params FILE to tune",
            val,
        )
        return _with_tuning(ConfidentSGBM(SGBMParams()), {"tuned": False, "reason": val, "samples": []})
    refs, record = val
    for stored in (data / "sgbm_params.json", Path(out) / "sgbm_params.json"):
        if not stored.is_file():
            continue
        if stored_matches(stored, record):
            log.info("SGBM parameters from %s (tuned on the same %d val pairs, by content)", stored, len(refs))
            tuning = {**_tuned_now(record), "params_file": str(stored)}
            return _with_tuning(ConfidentSGBM(load_params(stored)), tuning)
        log.info(
            "%s: tuned on other images than the val split of %s holds now (or before content hashes): not reused",
            stored,
            data,
        )
    return _with_tuning(ConfidentSGBM(_tune_and_store(refs, record, target)), _tuned_now(record))


def _val_split(
    data: Path,
    split: str,
    fmt: str | None,
    scored: set[str],
    scored_by_content: Callable[[], dict[str, str]],
    hashes: PairHasher,
    skip_bad: bool,
) -> tuple[list, dict] | str:
    """``data``'s val split as the tuning set of :func:`sgbm_for_split` (its pairs and their record), or why it
    cannot be one: there is none, it is the scored split, or it shares a sample with the scored split (by path: the
    scored "split" fell back to the whole folder; by content: a val pair copied into the scored split)."""
    from sdmnet.data.pairs import find_pairs, split_dir

    val_dir = split_dir(data, "val")
    if val_dir == data:
        return f"{data} has no 'val' split"
    if val_dir == split_dir(data, split):
        return f"the scored split '{split}' is the tuning split"
    refs = find_pairs(data, "val", fmt, skip_bad=skip_bad).pairs
    if _overlap([str(Path(r.path).resolve()) for r in refs if r.path is not None], scored):
        return f"the scored samples include the val split of {data}"
    record = _tuning_record(data, "val", refs, hashes)
    same = _content_overlap(record["pairs"], scored_by_content())
    if same:
        return f"{len(same)} pairs of the val split of {data} have the pixels of scored samples (e.g. {same[0]})"
    return list(refs), record


def _with_tuning(matcher: SGBMMatcher, tuning: dict) -> SGBMMatcher:
    matcher.config["tuning"] = tuning
    return matcher


def _grid_size() -> int:
    return int(np.prod([len(v) for v in DEFAULT_GRID.values()]))


__all__ = [
    "DEFAULT_GRID",
    "SGBMMatcher",
    "SGBMParams",
    "given_file_tuning",
    "load_params",
    "save_params",
    "search_window",
    "sgbm_for_split",
    "split_record",
    "stored_matches",
    "tune_sgbm",
    "tuning_record",
]

"""OpenCV's StereoSGBM as a baseline method, with parameters tuned on samples that are never scored, stored as JSON.

The matcher itself and its parameters are :mod:`sdmnet.matching`'s (training uses them too); here they are tuned
on a validation split, saved, read back and run over the samples of a split.
"""

from __future__ import annotations

import itertools
import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import fields
from pathlib import Path

import numpy as np
from tqdm import tqdm

from phantom.common.config import ConfigError, from_table, to_dict
from phantom.common.files import atomic_write_json
from sdmnet.evaluation.metrics import disparity_metrics
from sdmnet.matching import SGBMMatcher, SGBMParams, search_window

log = logging.getLogger(__name__)

DEFAULT_GRID: dict[str, tuple] = {
    "block_size": (3, 5, 7, 9, 11, 15),
    "p2_factor": (32, 96, 192),
    "uniqueness": (0, 10),
    "prefilter_sigma_px": (0.0, 1.0, 2.0, 3.0),
}
TUNE_CRITERION = "mean over the validation samples of MAE (px) on all labelled pixels"


# -------------------------------------------------------------------------------------------- tuning
def tune_sgbm(samples: Sequence, grid: Mapping[str, Sequence] | None = None) -> tuple[SGBMParams, list[dict]]:
    """Pick the grid point with the lowest mean MAE on the samples' ``all`` masks.

    Args:
        samples: :class:`sdmnet.data.readers.EvalSample` objects with labels (the validation split).
        grid: ``{SGBMParams field: values}``; default :data:`DEFAULT_GRID`.

    Returns:
        The best parameters and one row per grid point (the parameters and their mean MAE in px).
    """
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
    return from_table(SGBMParams, table.get("params", table), source=str(path), section="params")


class TuningError(ConfigError):
    """A tuning request that would tune on the scored samples, worded as one line."""


def _tuning_record(data: Path, split: str, refs: Sequence) -> dict:
    """Where a tuning set lies and which samples it holds (written into sgbm_params.json and metrics.json)."""
    return {
        "data": str(data),
        "split": split,
        "samples": [ref.name for ref in refs],
        "sample_paths": [str(Path(ref.path).resolve()) for ref in refs if ref.path is not None],
        "criterion": TUNE_CRITERION,
    }


def _overlap(tuning_paths: Sequence[str], scored: set[str]) -> list[str]:
    return sorted(set(tuning_paths) & scored)


def tuning_record(path: str | Path) -> dict:
    """The ``tuned_on`` record of a stored parameter file ({} when it has none or cannot be read)."""
    try:
        record = json.loads(Path(path).read_text()).get("tuned_on") or {}
    except (OSError, ValueError, AttributeError):
        return {}
    return record if isinstance(record, dict) else {}


def _stored_matches(path: Path, record: dict) -> bool:
    """True when a stored parameter file says it was tuned on exactly the samples of ``record``."""
    stored = tuning_record(path)
    return bool(stored) and sorted(stored.get("sample_paths", [])) == sorted(record["sample_paths"])


def _tune_and_store(refs: Sequence, record: dict, target: Path) -> SGBMParams:
    samples = [ref.load() for ref in refs]  # a bad sample stops here, before anything is said or written
    log.info("tuning SGBM on %d samples of %s (%d settings)", len(refs), record["data"], _grid_size())
    params, rows = tune_sgbm(samples)
    grid = {k: list(v) for k, v in DEFAULT_GRID.items()}
    save_params(target, params, tuned_on=record, grid=grid, results=rows)
    log.info("SGBM parameters tuned and stored in %s", target)
    return params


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

    The rule, in order: ``params_file`` is used as given (refused if its record names a scored sample);
    ``tune_data`` is a folder to tune on (its ``val`` split, else the whole folder; refused if it shares a
    sample with the scored split); else ``data``'s own ``val`` split when it has one and it is not the scored
    split (tuned once, the result reused while the val samples are the same); else no tuning at all: the
    documented defaults of :class:`SGBMParams`, with a warning that says so. Tuned parameters go to
    ``out/sgbm_params.json`` (``data/sgbm_params.json`` with ``store_with_data``).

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
        the matcher; ``matcher.config["tuning"]`` records the tuning set (``samples``: names) or why none.

    Raises:
        TuningError: the named parameters or tuning folder hold a scored sample.
    """
    from sdmnet.data.pairs import find_pairs, has_split, split_dir

    data = Path(data)
    scored_refs = find_pairs(data, split, fmt, skip_bad=skip_bad).pairs
    scored = {str(Path(ref.path).resolve()) for ref in scored_refs if ref.path is not None}
    target = (data if store_with_data else Path(out)) / "sgbm_params.json"
    if params_file is not None:
        params = load_params(params_file)
        record = tuning_record(params_file)
        shared = _overlap(record.get("sample_paths", []), scored)
        if shared:
            raise TuningError(
                f"{params_file}: these SGBM parameters were tuned on {len(shared)} of the scored samples "
                f"(e.g. {shared[0]}); tune on samples that are not scored (--tune-data DIR)"
            )
        tuning = {"tuned": bool(record), "params_file": str(params_file), **(record or {})}
        return _with_tuning(SGBMMatcher(params), tuning)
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
        record = _tuning_record(tune_root, tune_split, refs)
        return _with_tuning(SGBMMatcher(_tune_and_store(refs, record, target)), {"tuned": True, **record})
    val_dir = split_dir(data, "val")
    if val_dir == data or val_dir == split_dir(data, split):
        reason = f"{data} has no 'val' split" if val_dir == data else f"the scored split '{split}' is the tuning split"
        log.warning(
            "%s: SGBM is not tuned and uses its documented defaults (SGBMParams); give --tune-data DIR "
            "(samples that are not scored) or --sgbm-params FILE to tune",
            reason,
        )
        return _with_tuning(SGBMMatcher(SGBMParams()), {"tuned": False, "reason": reason, "samples": []})
    refs = find_pairs(data, "val", fmt, skip_bad=skip_bad).pairs
    shared = _overlap([str(Path(r.path).resolve()) for r in refs if r.path is not None], scored)
    if shared:  # the scored "split" fell back to the whole folder, val included
        reason = f"the scored samples include the val split of {data}"
        log.warning("%s: SGBM is not tuned and uses its documented defaults (SGBMParams)", reason)
        return _with_tuning(SGBMMatcher(SGBMParams()), {"tuned": False, "reason": reason, "samples": []})
    record = _tuning_record(data, "val", refs)
    for stored in (data / "sgbm_params.json", Path(out) / "sgbm_params.json"):
        if stored.is_file() and _stored_matches(stored, record):
            log.info("SGBM parameters from %s (tuned on the same %d val samples)", stored, len(refs))
            return _with_tuning(SGBMMatcher(load_params(stored)), {"tuned": True, "params_file": str(stored), **record})
    return _with_tuning(SGBMMatcher(_tune_and_store(refs, record, target)), {"tuned": True, **record})


def _with_tuning(matcher: SGBMMatcher, tuning: dict) -> SGBMMatcher:
    matcher.config["tuning"] = tuning
    return matcher


def _grid_size() -> int:
    return int(np.prod([len(v) for v in DEFAULT_GRID.values()]))


__all__ = [
    "DEFAULT_GRID",
    "SGBMMatcher",
    "SGBMParams",
    "load_params",
    "save_params",
    "search_window",
    "sgbm_for_split",
    "tune_sgbm",
    "tuning_record",
]

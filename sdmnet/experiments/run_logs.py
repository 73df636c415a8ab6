"""The run folders that ``sdmnet experiment time-to-accuracy`` reads back: ``log.jsonl`` and ``config.json``.

A run folder of ``sdmnet train`` holds ``log.jsonl`` (one record per iteration: ``iteration``, ``time_s`` in s since
training started in that process and, on validation iterations, ``val_mae_px`` and, in newer runs,
``val_vessel_mae_px``) and ``config.json`` (``validation.pairs``, ``validation_pairs`` with each pair's content hash
in newer runs, ``val_crop`` [h, w] px, or ``crop`` in older runs). A resumed run restarts ``time_s`` at 0, so the
minutes are cumulative (:func:`cumulative_minutes`). Anything else (a missing key, a value that is not a number, a
line that is not JSON) is one line naming the file, the line and the key.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from phantom.common.config import ConfigError

METRICS = {"all": "val_mae_px", "vessel": "val_vessel_mae_px"}  # metric -> its key in log.jsonl


@dataclass
class RunLog:
    """One run read back: its validation pairs, crop (h, w) px, iterations trained, minutes trained and the curve.

    ``curve`` holds one dict per validation record: ``iteration``, ``minutes`` (cumulative) and the MAE keys of
    :data:`METRICS` (px) that the record has. ``hashes``: each validation pair's content hash (``validation_pairs``
    of config.json), None for a run that predates them.
    """

    label: str
    folder: Path
    pairs: list[str]
    crop: tuple[int, int]
    iterations: int
    minutes: float
    resumes: int
    curve: list[dict[str, float]]
    hashes: dict[str, str] | None = None


def cumulative_minutes(times_s: Sequence[float]) -> tuple[list[float], int]:
    """Cumulative minutes of a log's ``time_s`` values (s) and how many restarts (drops of ``time_s``) it holds."""
    minutes, offset, previous, restarts = [], 0.0, None, 0
    for t in times_s:
        if previous is not None and t < previous:
            offset += previous
            restarts += 1
        minutes.append((offset + t) / 60.0)
        previous = t
    return minutes, restarts


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: not found (not a run folder of sdmnet train)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not JSON ({exc})") from None


def read_run(folder: str | Path, label: str | None = None) -> RunLog:
    """Read ``log.jsonl`` and ``config.json`` of a run folder (see the module docstring)."""
    folder = Path(folder)
    config_path, log_path = folder / "config.json", folder / "log.jsonl"
    config = _read_json(config_path)
    validation = config.get("validation") if isinstance(config, dict) else None
    pairs = validation.get("pairs") if isinstance(validation, dict) else None
    if not isinstance(pairs, list) or not all(isinstance(name, str) for name in pairs):
        raise ConfigError(f"{config_path}: key validation.pairs missing or not a list of names")
    if not pairs:
        raise ConfigError(f"{config_path}: key validation.pairs is empty (the run had no validation)")
    crop = config.get(key := "val_crop" if "val_crop" in config else "crop")  # older runs validated on the crop
    if not (isinstance(crop, list) and len(crop) == 2 and all(isinstance(v, int) and v > 0 for v in crop)):
        raise ConfigError(f"{config_path}: key {key} = {crop!r}; expected [h, w] in px")
    hashes = _pair_hashes(config_path, config.get("validation_pairs"))
    try:
        lines = log_path.read_text().splitlines()
    except FileNotFoundError:
        raise ConfigError(f"{log_path}: not found (not a run folder of sdmnet train)") from None
    records = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{log_path}: line {number}: not JSON ({exc.msg})") from None
        for key in ("iteration", "time_s"):
            if not isinstance(record, dict) or not isinstance(record.get(key), int | float):
                raise ConfigError(f"{log_path}: line {number}: no number under key '{key}'")
        for key in METRICS.values():  # absent or null: no such validation on this line
            value = record.get(key)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
                raise ConfigError(
                    f"{log_path}: line {number}: key '{key}' = {value!r} is not a number; allowed: a number of px"
                )
        records.append(record)
    minutes, restarts = cumulative_minutes([float(r["time_s"]) for r in records])
    curve = []
    for record, minute in zip(records, minutes, strict=True):
        values = {k: float(record[k]) for k in METRICS.values() if isinstance(record.get(k), int | float)}
        values = {k: v for k, v in values.items() if math.isfinite(v)}
        if values:
            curve.append({"iteration": int(record["iteration"]), "minutes": minute, **values})
    if not any(METRICS["all"] in point for point in curve):
        raise ConfigError(f"{log_path}: no record has key '{METRICS['all']}' (no labelled validation in this run)")
    name, done = label or folder.resolve().name, int(records[-1]["iteration"]) + 1  # iterations count from 0
    return RunLog(name, folder, pairs, (crop[0], crop[1]), done, minutes[-1], restarts, curve, hashes)


def _pair_hashes(path: Path, stored: object) -> dict[str, str] | None:
    """``{name: sha256}`` of config.json's ``validation_pairs`` (PairRecord dicts); None where a run has none."""
    if stored is None:
        return None
    entries = stored if isinstance(stored, list) else [None]
    if not all(
        isinstance(e, dict) and isinstance(e.get("name"), str) and isinstance(e.get("sha256"), str) for e in entries
    ):
        raise ConfigError(f"{path}: key validation_pairs is not a list of {{name, split, sha256}} records")
    return {entry["name"]: entry["sha256"] for entry in entries}


__all__ = ["METRICS", "RunLog", "cumulative_minutes", "read_run"]

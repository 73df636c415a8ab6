"""``sdmnet experiment time-to-accuracy``: the validation MAE of training runs against wall-clock minutes, beside SGBM.

A run folder of ``sdmnet train`` holds ``log.jsonl`` (one record per iteration: ``iteration``, ``time_s`` in s since
training started in that process and, on validation iterations, ``val_mae_px`` and, in newer runs,
``val_vessel_mae_px``) and ``config.json`` (``validation.pairs``, ``val_crop`` [h, w] px, or ``crop`` in older runs),
read by :mod:`sdmnet.experiments.run_logs`. A resumed run restarts ``time_s`` at 0, so the minutes are cumulative:
wherever ``time_s`` drops, the previous segment's last value is added to everything after it (training time only;
pauses between segments do not count).

SGBM's level is its MAE on the runs' validation pairs (all runs must have used the same pairs and crop; every pair
must be in the val split of ``--data``: all of it, or the evenly spaced ``train.val_pairs`` of it, and hold the
pixels the run recorded in ``validation_pairs`` where it did), cut to the same
centred crop by :func:`sdmnet.training.validation.load_validation` and pooled as
:func:`sdmnet.training.validation.validate` pools the network's: the sum of |d - label| over the labelled pixels of
every crop divided by their count; vessel pixels likewise. Non-finite SGBM pixels (``fill = false``) are filled as
scoring fills them (:func:`sdmnet.matching.fill_invalid`). A run reaches SGBM at its first validation whose MAE is
at most SGBM's.

Writes ``OUT/time_to_accuracy.png`` (all-pixel and vessel panels), ``.md`` (the table), ``.json`` (figures, curves).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import ConfigError
from phantom.common.files import atomic_write_json, atomic_write_text
from render.formats import write_png
from sdmnet.data.pairs import PairRef, find_pairs
from sdmnet.evaluation.report import fmt_figure
from sdmnet.evaluation.sgbm import load_params, tuning_record
from sdmnet.experiments.run_logs import METRICS, RunLog, cumulative_minutes, read_run
from sdmnet.matching import SGBMMatcher, SGBMParams, fill_invalid
from sdmnet.provenance import PairHasher, pair_hash
from sdmnet.training.validation import load_validation

log = logging.getLogger(__name__)

LEVELS = {"all": "mae_px", "vessel": "vessel_mae_px"}  # metric -> SGBM's key in the document
TITLES = {"all": "all labelled pixels", "vessel": "vessel pixels"}
COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]
COLOURS += [(227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
Matcher = Callable[..., np.ndarray]


def check_pairs(runs: Sequence[RunLog], data: str | Path) -> list[PairRef]:
    """The val-split pairs of ``data`` the runs validated on, in the runs' order; one error if the runs disagree, or
    a pair of ``data`` has other pixels than the run recorded (``validation_pairs``, compared by content hash)."""
    first = runs[0]
    for run in runs[1:]:
        if run.pairs != first.pairs:
            shorter = min(len(first.pairs), len(run.pairs))
            i = next((i for i in range(shorter) if first.pairs[i] != run.pairs[i]), shorter)
            here, there = (repr(p[i]) if i < len(p) else "none" for p in (run.pairs, first.pairs))
            raise ConfigError(
                f"{run.folder / 'config.json'}: key validation.pairs differs from {first.folder / 'config.json'} "
                f"(pair {i + 1}: {here} here, {there} there); compare runs validated on the same pairs"
            )
        if run.crop != first.crop:
            raise ConfigError(
                f"{run.folder / 'config.json'}: key crop = {list(run.crop)} differs from {list(first.crop)} of "
                f"{first.folder / 'config.json'}; compare runs validated on the same crop"
            )
    refs = {ref.name: ref for ref in find_pairs(data, "val", skip_hint=False).pairs}
    missing = [name for name in first.pairs if name not in refs]
    if missing:
        raise ConfigError(
            f"{first.folder / 'config.json'}: validation pair {missing[0]!r} is not in the val split of {data} "
            f"({len(missing)} of {len(first.pairs)} missing); give the --data the runs were validated on"
        )
    hashes = PairHasher()  # by content: a pair of that name with other pixels is another pair
    for run in runs:
        for name, then in (run.hashes or {}).items():
            now = hashes(refs[name]) if name in refs else then
            if now != then:
                raise ConfigError(
                    f"{run.folder / 'config.json'}: validation pair {name!r} has other pixels in the val split of "
                    f"{data} (sha256 {now[:12]}) than the run validated on ({then[:12]}); give the --data the runs "
                    "were validated on"
                )
    return [refs[name] for name in first.pairs]


def sgbm_level(refs: Sequence[PairRef], crop: tuple[int, int], matcher: Matcher) -> dict[str, Any]:
    """SGBM's pooled MAE (px) on the centred crops of ``refs``: ``mae_px``, ``vessel_mae_px`` (None without
    vessel pixels) and the pixel counts ``pixels``, ``vessel_pixels``.

    Args:
        refs: the validation pairs.
        crop: (h, w) of the training crop in px.
        matcher: ``matcher(left, right, calib) -> (h, w)`` disparity in px, run on each crop.
    """
    errors, pixels = np.zeros(2), np.zeros(2, dtype=np.int64)  # all labelled pixels, vessel pixels
    for ref, pair in zip(refs, load_validation(list(refs), crop), strict=True):
        if pair.disp is None:
            continue
        pred = fill_invalid(matcher(pair.left, pair.right, ref.load().calib))
        labelled = np.isfinite(pair.disp)
        error = np.abs(pred - pair.disp)
        vessel = labelled & pair.vessel if pair.vessel is not None else np.zeros_like(labelled)
        for i, mask in enumerate((labelled, vessel)):
            errors[i] += float(error[mask].sum())
            pixels[i] += int(mask.sum())
    if not pixels[0]:
        raise ConfigError(f"{refs[0].path}: the validation crops hold no labelled pixel, so SGBM has no level")
    return {
        "mae_px": float(errors[0] / pixels[0]),
        "vessel_mae_px": float(errors[1] / pixels[1]) if pixels[1] else None,
        "pixels": int(pixels[0]),
        "vessel_pixels": int(pixels[1]),
    }


def summarise(run: RunLog, level: dict[str, Any]) -> dict[str, Any]:
    """A run's table row: best, final and first-reach-SGBM figures per metric (None where the run has none)."""
    row: dict[str, Any] = {"label": run.label, "folder": str(run.folder), "iterations": run.iterations}
    row.update(minutes=run.minutes, resumes=run.resumes)
    for metric, key in METRICS.items():
        points = [p for p in run.curve if key in p]
        if not points:
            row[metric] = None
            continue
        best = min(points, key=lambda p: p[key])  # the first of equal minima
        sgbm = level[LEVELS[metric]]
        reach = next((p for p in points if sgbm is not None and p[key] <= sgbm), None)
        row[metric] = {
            "best_px": best[key],
            "best_minute": best["minutes"],
            "best_iteration": best["iteration"],
            "final_px": points[-1][key],
            "sgbm_minute": None if reach is None else reach["minutes"],
            "sgbm_iteration": None if reach is None else reach["iteration"],
        }
    row["curve"] = run.curve
    return row


def markdown(doc: dict[str, Any]) -> str:
    """The table of :func:`run_time_to_accuracy`'s document, with a line on SGBM's level above it."""
    sgbm, h, w = doc["sgbm"], *doc["crop"]
    lines = [
        f"SGBM ({sgbm['params']}) on the {len(doc['pairs'])} validation pairs, centred {h} x {w} px crops: "
        f"all {fmt_figure(sgbm['mae_px'])} px, vessel {fmt_figure(sgbm['vessel_mae_px'])} px. "
        "Minutes: wall-clock training minutes, cumulative over resumes.",
        "",
        "| run | iterations | minutes | best all px | at min | best vessel px | at min | final all px "
        "| final vessel px | min to SGBM all | min to SGBM vessel |",
        "|---|" + "---:|" * 10,
    ]
    for row in doc["runs"]:
        cells = [row["label"], str(row["iterations"]), fmt_figure(row["minutes"], 2)]
        parts = {m: row[m] or {} for m in METRICS}
        for metric in METRICS:
            cells += [fmt_figure(parts[metric].get("best_px")), fmt_figure(parts[metric].get("best_minute"), 2)]
        cells += [fmt_figure(parts[m].get("final_px")) for m in METRICS]
        cells += [fmt_figure(parts[m].get("sgbm_minute"), 2) for m in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------ figure
def _dashed(img: np.ndarray, x0: int, x1: int, y: int, colour: tuple, dash: int = 8) -> None:
    import cv2

    for x in range(x0, x1, 2 * dash):
        cv2.line(img, (x, y), (min(x + dash, x1), y), colour, 2, cv2.LINE_AA)


def _panel(doc: dict[str, Any], metric: str, x_max: float, size: tuple[int, int] = (560, 400)) -> np.ndarray:
    """One panel: the runs' val MAE (px) of ``metric`` against minutes, SGBM's level dashed."""
    import cv2

    width, height = size
    left, right, top, bottom = 75, 20, 30, 45
    img = np.full((height, width, 3), 255, np.uint8)
    font, black = cv2.FONT_HERSHEY_SIMPLEX, (0, 0, 0)
    key = METRICS[metric]
    level = doc["sgbm"][LEVELS[metric]]
    series = [[(p["minutes"], p[key]) for p in row["curve"] if key in p] for row in doc["runs"]]
    values = [v for points in series for _, v in points] + ([level] if level is not None else [])
    cv2.putText(img, f"validation MAE, {TITLES[metric]}", (left, 20), font, 0.5, black, 1, cv2.LINE_AA)
    if not values:
        cv2.putText(img, "no vessel figures", (left + 20, height // 2), font, 0.5, black, 1, cv2.LINE_AA)
        return img
    lo, hi = min(values), max(values)
    pad = 0.08 * (hi - lo) if hi > lo else max(0.1 * hi, 0.1)
    lo, hi = max(lo - pad, 0.0), hi + pad

    def to_px(x: float, y: float) -> tuple[int, int]:
        return (
            round(left + x / x_max * (width - left - right)),
            round(top + (hi - y) / (hi - lo) * (height - top - bottom)),
        )

    cv2.rectangle(img, (left, top), (width - right, height - bottom), black, 1)
    for tick in np.linspace(lo, hi, 6):
        y = to_px(0.0, tick)[1]
        cv2.line(img, (left + 1, y), (width - right - 1, y), (225, 225, 225), 1)
        cv2.putText(img, f"{tick:.3g}", (left - 45, y + 4), font, 0.4, black, 1, cv2.LINE_AA)
    for tick in np.linspace(0.0, x_max, 6):
        x, text = to_px(tick, lo)[0], f"{tick:.3g}"
        x -= cv2.getTextSize(text, font, 0.4, 1)[0][0] // 2
        cv2.putText(img, text, (x, height - bottom + 16), font, 0.4, black, 1, cv2.LINE_AA)
    cv2.putText(img, "training time (min, cumulative)", (left + 110, height - 8), font, 0.45, black, 1, cv2.LINE_AA)
    label = np.full((20, height - top - bottom, 3), 255, np.uint8)
    cv2.putText(label, "val MAE (px)", (label.shape[1] // 2 - 50, 14), font, 0.45, black, 1, cv2.LINE_AA)
    img[top : height - bottom, 2:22] = np.rot90(label)
    if level is not None:
        y = to_px(0.0, level)[1]
        _dashed(img, left + 1, width - right - 1, y, black)
        cv2.putText(img, f"SGBM {level:.3f}", (width - right - 100, y - 6), font, 0.4, black, 1, cv2.LINE_AA)
    for points, colour in zip(series, COLOURS * len(series), strict=False):
        pts = np.array([to_px(x, y) for x, y in points], dtype=np.int32)
        if len(pts):
            cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        for x, y in pts:
            cv2.circle(img, (int(x), int(y)), 4, colour, -1, cv2.LINE_AA)
    return img


def draw_time_to_accuracy(doc: dict[str, Any], path: str | Path) -> Path:
    """Write the two panels side by side with a legend below (PNG, atomically); returns ``path``."""
    import cv2

    x_max = max([row["minutes"] for row in doc["runs"]] + [1e-6])
    panels = np.concatenate([_panel(doc, metric, x_max) for metric in METRICS], axis=1)
    font, black = cv2.FONT_HERSHEY_SIMPLEX, (0, 0, 0)
    entries = [(row["label"], colour) for row, colour in zip(doc["runs"], COLOURS * len(doc["runs"]), strict=False)]
    rows = max(1, math.ceil((len(entries) + 1) / 4))
    legend = np.full((24 * rows + 8, panels.shape[1], 3), 255, np.uint8)
    for i, (name, colour) in enumerate([*entries, ("SGBM, same crops", None)]):
        x, y = 80 + (i % 4) * 270, 18 + 24 * (i // 4)
        if colour is None:
            _dashed(legend, x, x + 30, y - 4, black, dash=6)
        else:
            cv2.line(legend, (x, y - 4), (x + 30, y - 4), colour, 2, cv2.LINE_AA)
            cv2.circle(legend, (x + 15, y - 4), 4, colour, -1, cv2.LINE_AA)
        cv2.putText(legend, name[:30], (x + 38, y), font, 0.45, black, 1, cv2.LINE_AA)
    return write_png(path, np.concatenate([panels, legend], axis=0))


# ------------------------------------------------------------------------------------------------ run
def tuned_on_pairs(sgbm_params: str | Path, refs: Sequence[PairRef]) -> bool:
    """Whether stored SGBM parameters were tuned on any of ``refs``: by path, or by content (a copy elsewhere)."""
    record, paths = tuning_record(sgbm_params), {str(Path(ref.path).resolve()) for ref in refs}
    hashes = {pair.get("sha256") for pair in record.get("pairs", []) if isinstance(pair, dict)} - {None}
    if paths & set(record.get("sample_paths", [])):
        return True
    return bool(hashes) and any(pair_hash(ref.left, ref.right) in hashes for ref in refs)


def run_time_to_accuracy(
    runs: Sequence[str | Path],
    data: str | Path,
    out: str | Path,
    *,
    labels: Sequence[str] | None = None,
    sgbm_params: str | Path | None = None,
    matcher: Matcher | None = None,
) -> tuple[dict[str, Any], str]:
    """Read the runs, score SGBM on their validation crops, write the figure, table and JSON in ``out``.

    Args:
        runs: run folders of ``sdmnet train``.
        data: the dataset whose val split the runs validated on.
        out: output folder.
        labels: one name per run (default: the folders' names).
        sgbm_params: SGBM parameter JSON (:func:`sdmnet.evaluation.sgbm.load_params`); default :class:`SGBMParams`.
        matcher: ``matcher(left, right, calib) -> disparity px`` instead of SGBM (tests).

    Returns:
        The JSON document and the markdown table.
    """
    if not runs:
        raise ConfigError("time-to-accuracy: give at least one run folder")
    if labels is not None and len(labels) != len(runs):
        raise ConfigError(f"--labels: {len(labels)} labels for {len(runs)} runs; give one per run")
    logs = [read_run(run, None if labels is None else labels[i]) for i, run in enumerate(runs)]
    names = [run.label for run in logs]
    twice = next((name for name in names if names.count(name) > 1), None)
    if twice is not None:
        raise ConfigError(f"{twice!r}: two runs have this label; name them with --labels")
    refs = check_pairs(logs, data)
    params_name = "defaults"
    if matcher is None:
        params = load_params(sgbm_params) if sgbm_params is not None else SGBMParams()
        matcher = SGBMMatcher(params)
        if sgbm_params is not None:
            params_name = str(sgbm_params)
            if tuned_on_pairs(sgbm_params, refs):
                log.warning("%s: tuned on these validation pairs; SGBM's level is optimistic", sgbm_params)
                params_name += ", tuned on these pairs"
    else:
        params_name = getattr(matcher, "name", type(matcher).__name__)
    log.info("SGBM on %d validation crops of %s", len(refs), data)
    level = sgbm_level(refs, logs[0].crop, matcher)
    doc = {
        "data": str(data),
        "pairs": logs[0].pairs,
        "crop": list(logs[0].crop),
        "sgbm": {"params": params_name, "config": getattr(matcher, "config", None), **level},
        "minutes": "wall-clock training minutes, cumulative over resumes (time_s of each segment added up)",
        "runs": [summarise(run, level) for run in logs],
    }
    out = Path(out)
    table = markdown(doc)
    draw_time_to_accuracy(doc, out / "time_to_accuracy.png")
    atomic_write_text(out / "time_to_accuracy.md", "# Time to accuracy\n\n" + table)
    atomic_write_json(out / "time_to_accuracy.json", doc)
    return doc, table


__all__ = [
    "METRICS",
    "RunLog",
    "check_pairs",
    "cumulative_minutes",
    "draw_time_to_accuracy",
    "markdown",
    "read_run",
    "run_time_to_accuracy",
    "sgbm_level",
    "summarise",
]

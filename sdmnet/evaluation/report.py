"""The outputs of an evaluation: ``metrics.json``, ``summary.md``, per-sample maps and the Fig. 9 figure.

Every colour map of one evaluation uses one shared scale (:func:`sdmnet.evaluation.scoring.shared_scale`);
``figure.png`` follows the paper's Fig. 9 layout (top to bottom: left image, label, prediction, error map; one
column per sample).

``metrics.json`` also records what was scored and whether it was held out: each entry of ``samples`` holds the
pair's ``name``, ``split`` (the split folder read, ``""`` for a folder read whole) and ``sha256`` (its content
hash, :mod:`sdmnet.provenance`) beside its figures; ``held_out`` says whether the scored pairs came from a split
folder; a checkpoint method adds ``seen_in_training`` (the scored pairs among its training pairs, None where the
checkpoint predates pair records) and ``seen_pairs``; ``method_config.timing`` says what ``seconds`` measures
(:func:`sdmnet.evaluation.scoring.timing_label`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.files import atomic_write_json, atomic_write_text
from render.formats import write_pfm
from sdmnet.data.masks import MASK_DEFINITIONS, MASK_NAMES
from sdmnet.evaluation.calibration import CALIBRATION_FILE
from sdmnet.evaluation.confidence import CONFIDENCE_DEFINITIONS
from sdmnet.evaluation.confidence_report import (
    MEASURE_UNITS,
    confidence_intervals,
    confidence_markdown,
    measures_of,
    primary_measure,
    uncertainty_scale,
    write_confidence_figures,
)
from sdmnet.evaluation.figures import colorize_disparity, colorize_error, colour_bar, grey_rgb, grid, write_rgb
from sdmnet.evaluation.intervals import (
    INTERVAL_DEFINITIONS,
    Bootstrap,
    flat_map_check,
    flat_map_warning,
    interval_markdown,
    score_intervals,
)
from sdmnet.evaluation.metrics import DEFINITIONS, mean_scores
from sdmnet.evaluation.oracles import ORACLE_TITLES
from sdmnet.evaluation.scoring import Scored, clean, error_map, is_checkpoint_method, seen_pairs, timing_label
from sdmnet.evaluation.uncertainty import measure_definitions
from sdmnet.provenance import PairRecord
from sdmnet.window import WINDOW_DEFINITION

FIGURE_SAMPLES = 6

TILE_MAX_WIDTH = 320


def thumb(rgb: np.ndarray, max_width: int = TILE_MAX_WIDTH) -> np.ndarray:
    """Shrink an RGB tile to ``max_width`` (nearest neighbour, so colours stay on the scale)."""
    import cv2

    if rgb.shape[1] <= max_width:
        return rgb
    scale = max_width / rgb.shape[1]
    return cv2.resize(rgb, (max_width, max(1, round(rgb.shape[0] * scale))), interpolation=cv2.INTER_NEAREST)


def write_sample_maps(result: Scored, folder: Path, scale: dict) -> dict[str, str]:
    """``disp0.pfm`` (the prediction), ``disp0.png`` and ``error0.png`` on the shared scale; per uncertainty
    measure ``unc0_MEASURE.pfm`` and ``unc0_MEASURE.png`` (on the measure's shared scale, ``scale["uncertainty"]``)."""
    lo, hi = scale["disparity_px"]
    write_pfm(folder / "disp0.pfm", result.disp)
    write_rgb(folder / "disp0.png", colorize_disparity(result.disp, lo, hi))
    write_rgb(folder / "error0.png", colorize_error(error_map(result), scale["error_px"][1]))
    files = {"disp0": "disp0.pfm", "disp0_png": "disp0.png", "error0_png": "error0.png"}
    for measure, image in result.uncertainty.items():
        stem = f"unc0_{measure}"
        write_pfm(folder / f"{stem}.pfm", image)
        write_rgb(folder / f"{stem}.png", colorize_error(image, scale.get("uncertainty", {}).get(measure, 1.0)))
        files.update({stem: f"{stem}.pfm", f"{stem}_png": f"{stem}.png"})
    return files


def fig9(results: Sequence[Scored], scale: dict, title: str) -> np.ndarray:
    """The paper's Fig. 9 layout: rows left image / label / prediction / error, one column per sample."""
    lo, hi = scale["disparity_px"]
    shown = list(results[:FIGURE_SAMPLES])
    columns = [
        [
            thumb(grey_rgb(r.sample.left)),
            thumb(
                colorize_disparity(
                    r.sample.disp if r.sample.disp is not None else np.full(r.disp.shape, np.inf), lo, hi
                )
            ),
            thumb(colorize_disparity(r.disp, lo, hi)),
            thumb(colorize_error(error_map(r), scale["error_px"][1])),
        ]
        for r in shown
    ]
    row_titles = ["left image", "label", f"{title}: disparity", f"{title}: |error|"]
    measure = primary_measure(shown)
    unc_max = scale.get("uncertainty", {}).get(measure, 1.0)
    if measure:
        for column, r in zip(columns, shown, strict=True):
            column.append(thumb(colorize_error(r.uncertainty[measure], unc_max)))
        row_titles.append(f"{title}: {measure}")
    rows = [list(row) for row in zip(*columns, strict=True)]
    width = min(sum(t.shape[1] for t in rows[0]), 512)
    footer = [colour_bar(width, lo, hi, "disparity"), colour_bar(width, 0.0, scale["error_px"][1], "error")]
    if measure:
        footer.append(colour_bar(width, 0.0, unc_max, "error", unit=MEASURE_UNITS.get(measure, "")))
    return grid(rows, [r.sample.name for r in shown], row_titles=row_titles, footer=footer)


def mean_seconds(results: Sequence[Scored]) -> float | None:
    """Mean seconds per pair, None when no sample was timed (a prediction folder without a timing file)."""
    times = [r.seconds for r in results if r.seconds is not None]
    return float(np.mean(times)) if times else None


def provenance_entries(method: Any, records: Sequence[PairRecord] | None, held_out: bool | None) -> dict:
    """``held_out`` and, for a checkpoint method, ``seen_in_training`` and ``seen_pairs`` (None where unknown)."""
    entries: dict[str, Any] = {"held_out": held_out}
    if is_checkpoint_method(method) and records is not None:
        seen = seen_pairs(method, records)
        entries["seen_in_training"] = None if seen is None else len(seen)
        entries["seen_pairs"] = None if seen is None else [
            {"name": scored.name, "training_name": trained.name, "training_split": trained.split}
            for scored, trained in seen
        ]  # fmt: skip
    return entries


def metrics_document(
    results: Sequence[Scored],
    *,
    method: Any,
    data: str,
    split: str,
    fmt: str,
    scale: dict,
    boot: Bootstrap | None = None,
    records: Sequence[PairRecord] | None = None,
    held_out: bool | None = None,
    calibration: dict | None = None,
) -> dict:
    """The content of ``metrics.json``, with the bootstrap intervals of ``boot`` (default settings if None).

    ``records`` are the scored pairs' :class:`PairRecord` in scoring order (their ``split`` and ``sha256`` go into
    each sample's entry) and ``held_out`` whether they came from a split folder.
    """
    samples = [{"name": r.sample.name, "path": str(r.sample.path), "seconds": r.seconds, **r.scores} for r in results]
    if records is not None:
        for entry, record in zip(samples, records, strict=True):
            entry.update(split=record.split, sha256=record.sha256)
    used = sorted({m for r in results for m in r.scores["masks"]}, key=MASK_NAMES.index)
    return clean(
        {
            "method": getattr(method, "name", "method"),
            "method_config": {**(getattr(method, "config", {}) or {}), "timing": timing_label(method)},
            "data": data,
            "split": split,
            "format": fmt,
            **provenance_entries(method, records, held_out),
            "definitions": {
                **DEFINITIONS,
                **INTERVAL_DEFINITIONS,
                **CONFIDENCE_DEFINITIONS,
                "window": WINDOW_DEFINITION,
            },
            "masks": {m: MASK_DEFINITIONS[m] for m in used},
            "scales": scale,
            "samples": samples,
            "mean": {
                **mean_scores([r.scores for r in results]),
                "seconds": mean_seconds(results),
            },
            "intervals": score_intervals([r.scores for r in results], boot or Bootstrap(), used),
            "flat_map_check": flat_map_check([[r.scores for r in results]], boot or Bootstrap()),
            "confidence": confidence_entry(results, method, boot or Bootstrap(), used, calibration),
        }
    )


def confidence_entry(
    results: Sequence[Scored], method: Any, boot: Bootstrap, masks: Sequence[str], calibration: dict | None
) -> dict:
    """``metrics.json``'s ``confidence``: the measures scored and their definitions, the calibration (None for a
    method without interval measures), the primary measure (the one in the figure) and the intervals."""
    right_view = any(r.disp_right is not None for r in results)
    defined = measure_definitions(method, right_view)
    scored = measures_of([r.scores for r in results])
    intervals = [m for m in getattr(method, "interval_measures", ()) or () if m in scored]
    return {
        "measures": {m: defined.get(m, "") for m in scored},
        "intervals_of": intervals,
        "primary": primary_measure(results),
        "calibration": calibration if intervals else None,  # nothing to calibrate without an interval map
        "intervals": confidence_intervals([r.scores for r in results], boot, masks),
    }


def fmt_figure(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}"


MASK_COLUMNS = [
    ("pixels", "pixels"),
    ("mae_px", "MAE px"),
    ("rmse_px", "RMSE px"),
    ("bias_px", "bias px"),
    ("bad_0.5_pct", "bad-0.5 %"),
    ("bad_1_pct", "bad-1 %"),
    ("bad_2_pct", "bad-2 %"),
    ("bad_3_pct", "bad-3 %"),
    ("d1_pct", "D1 %"),
    ("depth_mae_mm", "depth MAE mm"),
    ("depth_rmse_mm", "depth RMSE mm"),
]


def window_line(window: dict | None) -> list[str]:
    """The summary's sentence on the search window and the labels outside it (nothing for a method without one)."""
    if not window:
        return []
    return [
        "",
        f"Search window [{window['lo_px']:.0f}, {window['hi_px']:.0f}] px: {fmt_figure(window.get('outside_pct'))} % "
        "of the labelled pixels lie outside it (mean over samples; no method can predict them).",
    ]


TIMING_NOTES = {
    "in-process": ": the first pair's call is the warm-up and is not timed",
    "reported": "",
    "none": "",
}


def timing_kind(label: str) -> str:
    """``in-process``, ``reported`` (by a prediction folder's files) or ``none``, from a timing label."""
    return "in-process" if label.startswith("in-process") else "reported" if label.startswith("reported") else "none"


def seen_cell(doc: dict) -> str:
    """The ``seen in training`` table cell: the count, ``unknown`` (a checkpoint without pair records) or ``-``
    (not a checkpoint)."""
    if "seen_in_training" not in doc:
        return "-"
    return "unknown" if doc["seen_in_training"] is None else str(doc["seen_in_training"])


def provenance_lines(doc: dict) -> list[str]:
    """The summary's sentences on whether the scored pairs were held out and seen in training."""
    n = len(doc["samples"])
    held = doc.get("held_out")
    where = (
        ("from a split folder (held out)" if held else "from a folder read whole (no split folders: not held out)")
        if held is not None
        else "(not recorded whether held out)"
    )
    lines = ["", f"Scored pairs: {n}, {where}."]
    if "seen_in_training" in doc:
        seen = doc["seen_in_training"]
        if seen is None:
            lines[-1] += " Seen in training: unknown (the checkpoint predates pair records)."
        else:
            lines[-1] += f" Seen in training: {seen} of {n} (by content hash, against the checkpoint's training pairs)."
    return lines


def summary_markdown(doc: dict) -> str:
    """``summary.md``: the mean figures per mask, KITTI 2012 and reconstruction scores, then one row per sample."""
    mean = doc["mean"]
    lines = [
        f"# {doc['method']} on {doc['data']} (split {doc['split']}, {doc['format']}, {len(doc['samples'])} samples)",
        "",
        "## Mean over samples",
        "",
        "| mask | " + " | ".join(title for _, title in MASK_COLUMNS) + " |",
        "|---" * (len(MASK_COLUMNS) + 1) + "|",
    ]
    for mask, figures in mean["masks"].items():
        cells = [fmt_figure(figures.get(key), 0 if key == "pixels" else 3) for key, _ in MASK_COLUMNS]
        lines.append(f"| {mask} | " + " | ".join(cells) + " |")
    for group, title in ORACLE_TITLES.items():
        for mask, figures in mean.get(group, {}).items():
            cells = [fmt_figure(figures.get(key)) for key, _ in MASK_COLUMNS]
            lines.append(f"| {mask}: {title} (oracle reference) | " + " | ".join(cells) + " |")
    if doc.get("intervals"):
        lines += [
            "",
            "## Confidence intervals over the samples",
            "",
            *interval_markdown(doc["intervals"], doc["method"]),
        ]
    confidence = doc.get("confidence") or {}
    if confidence.get("intervals"):
        lines += confidence_markdown(
            {doc["method"]: confidence["intervals"]}, list(doc["masks"]), {doc["method"]: confidence["calibration"]}
        )
    warning = flat_map_warning(doc["method"], doc.get("flat_map_check"))
    if warning:
        lines += ["", f"**Warning:** {warning}."]
    k12, rec = mean.get("kitti2012", {}), mean.get("reconstruction", {})
    views = "both views" if doc["method_config"].get("right_view", True) else "left view only"
    timing = doc["method_config"].get("timing", views)
    lines += [
        "",
        f"KITTI 2012: Out-Noc (3 px) {fmt_figure(k12.get('out_noc_3px_pct'))} %, "
        f"Out-All (3 px) {fmt_figure(k12.get('out_all_3px_pct'))} %. "
        f"Reconstruction (section 5.4, {views}): SSIM {fmt_figure(rec.get('ssim'))}, "
        f"L1 {fmt_figure(rec.get('l1'))} (0-255). "
        f"Mean time per pair {fmt_figure(mean.get('seconds'))} s ({timing}{TIMING_NOTES[timing_kind(timing)]}).",
        *window_line(mean.get("window")),
        *provenance_lines(doc),
        "",
        "## Per sample",
        "",
        "| sample | MAE all px | MAE nocc px | MAE vessel px | bad-1 all % | D1 all % | depth MAE all mm | SSIM | L1 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in doc["samples"]:
        m = s["masks"]
        lines.append(
            f"| {s['name']} | "
            + " | ".join(
                [
                    fmt_figure(m.get("all", {}).get("mae_px")),
                    fmt_figure(m.get("nocc", {}).get("mae_px")),
                    fmt_figure(m.get("vessel", {}).get("mae_px")),
                    fmt_figure(m.get("all", {}).get("bad_1_pct")),
                    fmt_figure(m.get("all", {}).get("d1_pct")),
                    fmt_figure(m.get("all", {}).get("depth_mae_mm")),
                    fmt_figure(s["reconstruction"].get("ssim")),
                    fmt_figure(s["reconstruction"].get("l1")),
                ]
            )
            + " |"
        )
    lines += ["", "## Definitions", ""]
    lines += [f"- `{k}`: {v}" for k, v in doc["definitions"].items()]
    lines += [f"- mask `{k}`: {v}" for k, v in doc["masks"].items()]
    return "\n".join(lines) + "\n"


def write_evaluation(
    results: Sequence[Scored],
    method: Any,
    out: str | Path,
    *,
    data: str,
    split: str,
    fmt: str,
    scale: dict,
    boot: Bootstrap | None = None,
    records: Sequence[PairRecord] | None = None,
    held_out: bool | None = None,
    calibration: dict | None = None,
) -> dict:
    """Write ``metrics.json``, ``summary.md``, the per-sample maps, ``figure.png`` and the confidence figures
    (:func:`sdmnet.evaluation.confidence_report.write_confidence_figures`); return the document.

    ``records``, ``held_out`` and ``calibration`` as for :func:`metrics_document`.
    """
    out = Path(out)
    doc = metrics_document(
        results,
        method=method,
        data=data,
        split=split,
        fmt=fmt,
        scale=scale,
        boot=boot,
        records=records,
        held_out=held_out,
        calibration=calibration,
    )
    scale = {**scale, "uncertainty": uncertainty_scale(results)}
    for result, entry in zip(results, doc["samples"], strict=True):
        entry["files"] = {
            k: f"samples/{result.sample.name}/{v}"
            for k, v in write_sample_maps(result, out / "samples" / result.sample.name, scale).items()
        }
    write_rgb(out / "figure.png", fig9(results, scale, doc["method"]))
    doc["confidence"]["figures"] = write_confidence_figures({doc["method"]: results}, out, doc["method"])
    doc["scales"]["uncertainty"] = scale["uncertainty"]
    if (doc["confidence"].get("calibration") or {}).get("fitted"):
        atomic_write_json(out / CALIBRATION_FILE, {"method": doc["method"], **doc["confidence"]["calibration"]})
        doc["confidence"]["figures"]["calibration"] = CALIBRATION_FILE
    atomic_write_json(out / "metrics.json", doc)
    atomic_write_text(out / "summary.md", summary_markdown(doc))
    return doc

"""``sdmnet compare``: several methods on the same split and masks, one table, one figure.

A method is an SDMNet run, SGBM, a folder of a user's predictions (:mod:`sdmnet.evaluation.prediction_folder`) or, from
Python, any callable (:mod:`sdmnet.api`); each is one named entry (``--method NAME=KIND:VALUE``).

The table also holds both oracle references (flat map, least-squares plane), the 95 % bootstrap interval of every
mean, and the paired differences of every method against the first one and against the oracles
(:mod:`sdmnet.evaluation.intervals`); ``comparison.json`` holds the same under ``intervals`` and ``paired``.

Writes ``CMP/comparison.md`` and ``CMP/comparison.json`` (the mean figures of every method, rows = methods),
``CMP/comparison.png`` (rows = samples; columns = left image, label, then each method's disparity and error, all
on one disparity scale and one error scale) and, per method, the full evaluation of :mod:`sdmnet.evaluation.run` in
``CMP/methods/NAME/``.

``comparison.json`` also holds ``samples`` (the scored pairs' name, split and content hash, in scoring order),
``held_out`` and, per method, ``timing`` (what its ``s / pair`` measures: ``in-process, warm, both views`` or
``reported by DIR/timings.json``; :func:`sdmnet.evaluation.scoring.timing_label`) and, per checkpoint method,
``seen_in_training``. A checkpoint that trained on a scored pair, or scores a folder without split folders, stops
the comparison before anything is tuned, scored or written, unless ``allow_seen``
(:func:`sdmnet.evaluation.scoring.check_unseen`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from phantom.common.files import atomic_write_json, atomic_write_text
from sdmnet.data.masks import MASK_NAMES
from sdmnet.evaluation.calibration import calibrate
from sdmnet.evaluation.confidence_report import (
    confidence_markdown,
    paired_confidence,
    paired_confidence_markdown,
    primary_measure,
    uncertainty_scale,
    write_confidence_figures,
)
from sdmnet.evaluation.figures import colorize_disparity, colorize_error, colour_bar, grey_rgb, grid, write_rgb
from sdmnet.evaluation.intervals import (
    Bootstrap,
    flat_map_warnings,
    interval_table,
    paired_differences,
    paired_markdown,
    warnings_markdown,
)
from sdmnet.evaluation.method_specs import check_method_name
from sdmnet.evaluation.methods import EvalError
from sdmnet.evaluation.oracles import ORACLE_TITLES
from sdmnet.evaluation.report import fmt_figure, seen_cell, thumb, timing_kind, write_evaluation
from sdmnet.evaluation.scoring import (
    Scored,
    checked_split,
    clean,
    error_map,
    score_split,
    shared_scale,
)

FIGURE_SAMPLES = 8
TABLE_COLUMNS = [
    ("mae_px", "MAE px"),
    ("bias_px", "bias px"),
    ("bad_1_pct", "bad-1 %"),
    ("bad_3_pct", "bad-3 %"),
    ("d1_pct", "D1 %"),
    ("depth_mae_mm", "depth MAE mm"),
]


def unique_names(names: Sequence[str]) -> list[str]:
    """Method names made unique by a numeric suffix (two runs may share a folder name)."""
    out: list[str] = []
    for name in names:
        candidate, k = name, 2
        while candidate in out:
            candidate, k = f"{name}-{k}", k + 1
        out.append(candidate)
    return out


def comparison_figure(per_method: dict[str, list[Scored]], scale: dict) -> np.ndarray:
    """Rows = samples; columns = left image, label, then each method's disparity, |error| and, for a method with
    uncertainty maps, its primary map (colour scale 0 to its 95th percentile over the samples)."""
    lo, hi = scale["disparity_px"]
    error_max = scale["error_px"][1]
    first = next(iter(per_method.values()))
    measures = [primary_measure(results) for results in per_method.values()]
    tops = {m: t for results in per_method.values() for m, t in uncertainty_scale(results).items()}
    rows = []
    for i, result in enumerate(first[:FIGURE_SAMPLES]):
        label = result.sample.disp if result.sample.disp is not None else np.full(result.disp.shape, np.inf)
        row = [thumb(grey_rgb(result.sample.left)), thumb(colorize_disparity(label, lo, hi))]
        for results, measure in zip(per_method.values(), measures, strict=True):
            row += [
                thumb(colorize_disparity(results[i].disp, lo, hi)),
                thumb(colorize_error(error_map(results[i]), error_max)),
            ]
            if measure:
                row.append(thumb(colorize_error(results[i].uncertainty[measure], tops[measure])))
        rows.append(row)
    titles = ["left image", "label"]
    for name, measure in zip(per_method, measures, strict=True):
        titles += [f"{name}: disparity", f"{name}: |error|"] + ([f"{name}: {measure}"] if measure else [])
    width = min(sum(t.shape[1] for t in rows[0][:2]), 512)
    return grid(
        rows,
        titles,
        row_titles=[r.sample.name for r in first[:FIGURE_SAMPLES]],
        footer=[colour_bar(width, lo, hi, "disparity"), colour_bar(width, 0.0, error_max, "error")],
    )


def comparison_markdown(docs: dict[str, dict], data: str, split: str, paired: dict | None = None) -> str:
    """One table: rows = methods, columns = the key figures on each mask, then reconstruction SSIM and L1.

    With ``paired`` (:func:`paired_rows`), then the intervals of the means and the paired differences.
    """
    masks = [m for m in ("all", "nocc", "vessel") if any(m in d["mean"]["masks"] for d in docs.values())]
    header = ["method"]
    for mask in masks:
        header += [f"{title} ({mask})" for _, title in TABLE_COLUMNS]
    # A prediction folder has the left view only: then every method's reconstruction is shown for the left view.
    both = all(d["mean"].get("reconstruction", {}).get("ssim_right") is not None for d in docs.values())
    rec_keys = ("ssim", "l1") if both else ("ssim_left", "l1_left")
    header += ["SSIM", "L1 (0-255)"] if both else ["SSIM (left view)", "L1 (left view, 0-255)"]
    header += ["s / pair", "seen in training"]
    first_doc = next(iter(docs.values()))
    n = len(first_doc["samples"])
    held = first_doc.get("held_out")
    held_line = {True: "held out: a split folder", False: "not held out: a folder without split folders"}.get(held)
    lines = [
        f"# Comparison on {data} (split {split}, {n} samples{'; ' + held_line if held_line else ''})",
        "",
        "Means over samples; the definitions are in each method's metrics.json.",
        "",
        "| " + " | ".join(header) + " |",
        "|---" * len(header) + "|",
    ]
    for name, doc in docs.items():
        cells = [name]
        for mask in masks:
            figures = doc["mean"]["masks"].get(mask, {})
            cells += [fmt_figure(figures.get(key)) for key, _ in TABLE_COLUMNS]
        rec = doc["mean"].get("reconstruction", {})
        cells += [fmt_figure(rec.get(k)) for k in rec_keys] + [fmt_figure(doc["mean"].get("seconds")), seen_cell(doc)]
        lines.append("| " + " | ".join(cells) + " |")
    for group, title in ORACLE_TITLES.items():
        figures_of = next(iter(docs.values()))["mean"].get(group)
        if not figures_of:
            continue
        cells = [f"{title} (oracle reference)"]
        for mask in masks:
            figures = figures_of.get(mask, {})
            cells += [fmt_figure(figures.get(key)) for key, _ in TABLE_COLUMNS]
        cells += ["-", "-", "-", "-"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += table_notes(docs)
    if paired:
        lines += comparison_interval_markdown(docs, paired, masks)
    rows = {name: (d.get("confidence") or {}).get("intervals") or {} for name, d in docs.items()}
    calibrations = {name: (d.get("confidence") or {}).get("calibration") for name, d in docs.items()}
    lines += confidence_markdown(rows, masks, calibrations)
    if paired and paired.get("confidence"):
        lines += paired_confidence_markdown(paired["confidence"], masks)
    lines += warnings_markdown(flat_map_warnings((name, d.get("flat_map_check")) for name, d in docs.items()))
    return "\n".join(lines) + "\n"


def table_notes(docs: dict[str, dict]) -> list[str]:
    """The notes under the table: what each method's ``s / pair`` measures, and what ``seen in training`` counts."""
    timings = {name: doc["method_config"].get("timing", "in-process") for name, doc in docs.items()}
    lines = ["", "s / pair: " + "; ".join(f"{name}: {label}" for name, label in timings.items()) + "."]
    if any(timing_kind(label) == "in-process" for label in timings.values()):
        lines[-1] += (
            " In-process: the wall time of the method's prediction per pair (both views: the pair and the mirrored "
            "pair, unless said), the first pair's call being the warm-up and not timed."
        )
    if any(timing_kind(label) == "reported" for label in timings.values()):
        lines[-1] += " Reported: the folder's own figures, not measured here, so not comparable with in-process ones."
    if any("seen_in_training" in doc for doc in docs.values()):
        lines += [
            "",
            "seen in training: the scored pairs whose content (SHA-256 of the decoded pixels) is among the "
            "checkpoint's training pairs; unknown: the checkpoint predates pair records; -: not a checkpoint.",
        ]
    return lines


def comparison_interval_markdown(docs: dict[str, dict], paired: dict, masks: Sequence[str]) -> list[str]:
    """The intervals of every method's means, then the paired differences (vs the first method, vs the plane)."""
    boot = paired["bootstrap"]
    first = next(iter(docs.values()))["intervals"]
    rows = {name: doc["intervals"].get("masks", {}) for name, doc in docs.items()}
    rows["flat map (oracle)"] = first.get("reference_flat", {})
    rows["LSQ plane (oracle)"] = first.get("reference_plane", {})
    lines = [
        "",
        f"## Means with {boot['level']:.0%} bootstrap intervals over the samples",
        "",
        f"Percentile bootstrap, {boot['resamples']} resamples of the samples, seed {boot['seed']}.",
        "",
        *interval_table(rows, masks),
    ]
    lines += [
        "",
        "## Paired differences on the same samples",
        "",
        "A - B of the mean figure, with its interval from resampling the per-sample differences; negative: A has "
        "the smaller error; `*`: the interval excludes 0 (a real difference).",
        "",
        *paired_markdown(paired["rows"], masks),
    ]
    return lines


def paired_rows(per_method: dict[str, list[Scored]], boot: Bootstrap, masks: Sequence[str]) -> dict:
    """Paired differences of every method against the first method and against both oracles."""
    scores = {name: [[r.scores for r in results]] for name, results in per_method.items()}
    names = list(scores)
    rows = {}
    for name in names[1:]:
        rows[f"{name} - {names[0]}"] = paired_differences(scores[name], scores[names[0]], boot, masks)
    for name in names:
        for group, title in (("reference_plane", "LSQ plane"), ("reference_flat", "flat map")):
            rows[f"{name} - {title}"] = paired_differences(scores[name], scores[name], boot, masks, group_b=group)
    return {"bootstrap": boot.describe(), "reference": names[0], "rows": rows}


def comparison_entry(doc: dict) -> dict:
    """One method's row of ``comparison.json``: config, means, intervals, timing and, for a checkpoint, its
    ``seen_in_training``."""
    entry = {
        "config": doc["method_config"],
        "mean": doc["mean"],
        "intervals": doc["intervals"],
        "timing": doc["method_config"].get("timing"),
    }
    if "seen_in_training" in doc:
        entry["seen_in_training"] = doc["seen_in_training"]
    entry["confidence"] = {k: v for k, v in (doc.get("confidence") or {}).items() if k != "figures"}
    return entry


def compare(
    data: str | Path,
    split: str,
    methods: Sequence[Callable],
    out: str | Path,
    *,
    fmt: str | None = None,
    error_max: float = 3.0,
    limit: int | None = None,
    skip_bad: bool = False,
    boot: Bootstrap | None = None,
    allow_seen: bool = False,
) -> dict[str, dict]:
    """Score every method on the same samples and write the table, the figure and each method's evaluation.

    Args:
        data: the dataset folder.
        split: the split to score.
        methods: callables ``(left, right, calib) -> (H, W) disparity`` with a ``name``, or prediction folders
            (:func:`sdmnet.api.as_method` makes one of anything).
        out: output folder.
        fmt: the dataset format, or None to detect it.
        error_max: top of the shared error colour scale in px.
        limit: score only the first ``limit`` samples.
        skip_bad: leave out pairs that cannot be read (see :func:`sdmnet.data.pairs.find_pairs`).
        boot: bootstrap settings of the intervals (default :class:`Bootstrap`).
        allow_seen: score checkpoints on pairs they trained on, or on a folder without split folders.

    Returns:
        ``{method name: its metrics.json document}``.

    Raises:
        SeenError: without ``allow_seen``, a checkpoint trained on a scored pair or scores a folder read whole.
    """
    if not methods:
        raise EvalError("nothing to compare: give --method NAME=KIND:VALUE ..., --predictions, --runs and/or --sgbm")
    out = Path(out)
    names = unique_names([check_method_name(getattr(m, "name", "method")) for m in methods])
    scored = checked_split(data, split, fmt, methods, limit=limit, skip_bad=skip_bad, allow_seen=allow_seen)
    fmt, refs, records, held = scored.fmt, scored.refs, scored.records, scored.held_out
    calibrations = {
        name: calibrate(m, str(data), split, records, fmt=fmt, skip_bad=skip_bad)
        for name, m in zip(names, methods, strict=True)
    }
    per_method = {
        name: score_split(refs, m, calibration=calibrations[name]) for name, m in zip(names, methods, strict=True)
    }
    scale = shared_scale(next(iter(per_method.values())), error_max)
    boot = boot or Bootstrap()
    docs = {}
    for (name, results), method in zip(per_method.items(), methods, strict=True):
        docs[name] = write_evaluation(
            results,
            method,
            out / "methods" / name,
            data=str(data),
            split=split,
            fmt=fmt,
            scale=scale,
            boot=boot,
            records=records,
            held_out=held,
            calibration=calibrations[name],
        )
        docs[name]["method"] = name
    masks = [m for m in MASK_NAMES if any(m in d["mean"]["masks"] for d in docs.values())]
    paired = clean(paired_rows(per_method, boot, masks))
    paired["confidence"] = clean(
        paired_confidence({n: [[r.scores for r in rs]] for n, rs in per_method.items()}, boot, masks)
    )
    write_rgb(out / "comparison.png", comparison_figure(per_method, scale))
    figures = write_confidence_figures(per_method, out, "comparison")
    atomic_write_text(out / "comparison.md", comparison_markdown(docs, str(data), split, paired))
    atomic_write_json(
        out / "comparison.json",
        {
            "data": str(data),
            "split": split,
            "format": fmt,
            "scales": scale,
            "held_out": held,
            "samples": [record.as_dict() for record in records],
            "methods": {name: comparison_entry(d) for name, d in docs.items()},
            "paired": paired,
            "confidence_figures": figures,
            "definitions": next(iter(docs.values()))["definitions"],
        },
    )
    return docs


__all__ = [
    "compare",
    "comparison_figure",
    "comparison_markdown",
    "unique_names",
]

"""The confidence figures of an evaluation, a comparison and a pool: intervals, tables and pictures.

Each sample's ``scores["confidence"][measure][mask]`` (:mod:`sdmnet.evaluation.uncertainty`) holds its AUSE,
AURG and, for interval measures, the coverage of the nominal (Gaussian) and calibrated intervals. Here they are
averaged over the samples with percentile-bootstrap intervals (over samples, and over training seeds in a pool:
:func:`sdmnet.evaluation.intervals.bootstrap_interval`), written as Markdown tables, and drawn: the mean
sparsification curves of every measure against their oracles (``sparsification.png``, ``sparsification_vessel.png``)
and the reliability diagram of the interval measures (``reliability.png``: nominal level against observed coverage,
before and after calibration).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sdmnet.evaluation.confidence import RELIABILITY_LEVELS, mean_curves
from sdmnet.evaluation.confidence_figures import reliability_figure, sparsification_figure
from sdmnet.evaluation.figures import write_rgb
from sdmnet.evaluation.intervals import (
    Bootstrap,
    bootstrap_interval,
    fmt_difference,
    fmt_interval,
    paired_interval,
    spread,
)
from sdmnet.evaluation.uncertainty import LEFT_RIGHT

# (column title, path inside scores["confidence"][measure][mask])
CONFIDENCE_COLUMNS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("AUSE px", ("ause_px",)),
    ("AURG px", ("aurg_px",)),
    ("95 % coverage, calibrated %", ("calibrated", "0.95")),
    ("68 % coverage, calibrated %", ("calibrated", "0.68")),
    ("95 % coverage, Gaussian %", ("nominal", "0.95")),
)
FIGURE_MASKS = ("all", "vessel")


def figure_of(scores: Mapping, measure: str, mask: str, path: Sequence[str]) -> float:
    """``scores["confidence"][measure][mask][path...]`` as a float, NaN where missing."""
    value: Any = ((scores.get("confidence") or {}).get(measure) or {}).get(mask)
    for key in path:
        value = (value or {}).get(key) if isinstance(value, Mapping) or value is None else None
    return np.nan if value is None else float(value)


def confidence_matrix(runs: Sequence[Sequence[Mapping]], measure: str, mask: str, path: Sequence[str]) -> np.ndarray:
    """(S, N) figures of S runs (seeds) on the same N samples (:func:`figure_of`)."""
    return np.array([[figure_of(s, measure, mask, path) for s in run] for run in runs], dtype=np.float64)


def measures_of(scores: Sequence[Mapping]) -> list[str]:
    """The confidence measures scored on any sample, in first-seen order."""
    out: list[str] = []
    for item in scores:
        out += [m for m in item.get("confidence") or {} if m not in out]
    return out


def confidence_intervals(scores: Sequence[Mapping], boot: Bootstrap, masks: Sequence[str]) -> dict:
    """``{measure: {mask: {column title: interval}}}`` of one method's samples (bootstrap over the samples)."""
    out: dict = {}
    for measure in measures_of(scores):
        out[measure] = {
            mask: {
                title: bootstrap_interval(confidence_matrix([scores], measure, mask, path)[0], boot)
                for title, path in CONFIDENCE_COLUMNS
            }
            for mask in masks
        }
    return out


def pooled_confidence(runs: Sequence[Sequence[Mapping]], boot: Bootstrap, masks: Sequence[str]) -> dict:
    """``{measure: {mask: {column title: spread}}}`` of one method over K comparisons (seeds) on the same samples
    (:func:`sdmnet.evaluation.intervals.spread`: mean, sd over seeds, two-level bootstrap interval)."""
    measures = measures_of([s for run in runs for s in run])
    return {
        measure: {
            mask: {
                title: spread(confidence_matrix(runs, measure, mask, path), boot) for title, path in CONFIDENCE_COLUMNS
            }
            for mask in masks
        }
        for measure in measures
    }


def confidence_table(rows: Mapping[str, Mapping], masks: Sequence[str], fmt: Any = fmt_interval) -> list[str]:
    """Markdown lines: one table per mask, rows = ``method: measure``, columns :data:`CONFIDENCE_COLUMNS`.

    Args:
        rows: ``{method: {measure: {mask: {column title: interval or spread}}}}``.
        masks: the masks, one table each.
        fmt: writes a cell (:func:`fmt_interval`, or :func:`sdmnet.evaluation.intervals.fmt_spread` for a pool).
    """
    lines: list[str] = []
    titles = [title for title, _ in CONFIDENCE_COLUMNS]
    for mask in masks:
        lines += ["", f"### Confidence on {mask} pixels", ""]
        lines += ["| method: measure | " + " | ".join(titles) + " |", "|---" * (len(titles) + 1) + "|"]
        for method, per_measure in rows.items():
            for measure, per_mask in per_measure.items():
                cells = [fmt((per_mask.get(mask) or {}).get(title)) for title in titles]
                lines.append(f"| {method}: {measure} | " + " | ".join(cells) + " |")
    return lines


def confidence_markdown(
    rows: Mapping[str, Mapping], masks: Sequence[str], calibrations: Mapping[str, Any]
) -> list[str]:
    """The ``## Confidence`` section: what the columns mean, how each method was calibrated, the tables."""
    if not any(rows.values()):
        return []
    lines = [
        "",
        "## Confidence",
        "",
        "Sparsification (Poggi et al., CVPR 2020): pixels are removed from the least to the most confident and the "
        "MAE of the rest is traced; AUSE = its area minus the oracle's (ranked by the true error; lower is "
        "better), AURG = the random order's area minus its own (> 0: better than chance). Coverage: the share of "
        "pixels whose label lies inside the interval d +- s u (interval measures only); calibrated: s fitted on "
        "the same mask of the val pairs (split conformal), Gaussian: s = 1.96 at 95 %. Mean over samples "
        "[bootstrap interval].",
        "",
    ]
    for method, calibration in calibrations.items():
        if calibration is None:
            continue
        if calibration.get("fitted"):
            shown = "; ".join(scale_text(m, calibration) for m in calibration["scales"])
            lines.append(f"- {method}: calibrated on {len(calibration['pairs'])} val pairs ({shown}).")
        else:
            lines.append(f"- {method}: not calibrated ({calibration['why']}).")
    return lines + confidence_table(rows, masks)


def scale_text(measure: str, calibration: Mapping) -> str:
    """``spread s95 = 0.480 (nocc 0.470, vessel 0.238)``: a measure's 95 % scales, all pixels then per mask."""
    s95 = calibration["scales"][measure].get("0.95")
    own = ((calibration.get("mask_scales") or {}).get(measure)) or {}
    masks = ", ".join(f"{mask} {v['0.95']:.3f}" for mask, v in own.items() if v.get("0.95") is not None)
    return f"{measure} s95 = {'-' if s95 is None else f'{s95:.3f}'}" + (f" ({masks})" if masks else "")


def write_confidence_figures(per_method: Mapping[str, Sequence[Any]], out: str | Path, title: str) -> dict[str, str]:
    """``sparsification.png`` (mask all), ``sparsification_vessel.png`` and ``reliability.png`` in ``out``.

    Args:
        per_method: ``{method name: its Scored results}`` (one method for ``eval``).
        out: the folder.
        title: the figures' title.

    Returns:
        ``{figure: file name}`` of the figures written (none without confidence figures).
    """
    out = Path(out)
    written: dict[str, str] = {}
    single = len(per_method) == 1
    for mask in FIGURE_MASKS:
        curves = {}
        for name, results in per_method.items():
            for measure in measures_of([r.scores for r in results]):
                per_sample = [((r.curves.get(measure) or {}).get(mask) or {}) for r in results]
                curve, oracle = mean_curves(per_sample)
                if curve:
                    curves[measure if single else f"{name}: {measure}"] = (curve, oracle)
        if curves:
            file = "sparsification.png" if mask == "all" else f"sparsification_{mask}.png"
            write_rgb(out / file, sparsification_figure(curves, f"{title}: sparsification, {mask} pixels"))
            written[f"sparsification_{mask}"] = file
    series = reliability_series(per_method, single)
    if series:
        write_rgb(out / "reliability.png", reliability_figure(series, f"{title}: interval coverage, all pixels"))
        written["reliability"] = "reliability.png"
    return written


def reliability_series(per_method: Mapping[str, Sequence[Any]], single: bool) -> dict[str, dict[str, float]]:
    """``{label: {level: mean observed coverage %}}`` of every interval measure, nominal and calibrated (mask all)."""
    series: dict[str, dict[str, float]] = {}
    levels = [f"{p:g}" for p in RELIABILITY_LEVELS]
    for name, results in per_method.items():
        scores = [r.scores for r in results]
        for measure in measures_of(scores):
            for kind in ("nominal", "calibrated"):
                values = {}
                for level in levels:
                    row = confidence_matrix([scores], measure, "all", (kind, level))[0]
                    if np.isfinite(row).any():
                        values[level] = float(np.nanmean(row))
                if values:
                    label = f"{measure}, {'Gaussian' if kind == 'nominal' else 'calibrated'}"
                    series[label if single else f"{name}: {label}"] = values
    return series


MEASURE_UNITS = {
    "spread_lr": "px",
    "spread": "px",
    "entropy": "nats",
    "left-right": "px",
    "uncertainty": "",
    "cost": "",
    "checks": "",
}
SCALE_PERCENTILE = 95.0  # top of a map's colour scale: this percentile of its finite values


def primary_measure(results: Sequence[Any]) -> str | None:
    """The measure drawn in the figures: the method's own first map (its interval measure comes first), None for a
    method with no map of its own (``left-right`` alone is scored, not drawn)."""
    own = [m for m in (results[0].uncertainty if results else {}) if m != LEFT_RIGHT]
    return own[0] if own else None


def uncertainty_scale(results: Sequence[Any]) -> dict[str, float]:
    """``{measure: top of its colour scale}``, shared by every sample: the :data:`SCALE_PERCENTILE` percentile of the
    finite values over all samples (1 where there are none)."""
    out: dict[str, float] = {}
    for measure in dict.fromkeys(m for r in results for m in r.uncertainty):
        values = [
            r.uncertainty[measure][np.isfinite(r.uncertainty[measure])] for r in results if measure in r.uncertainty
        ]
        flat = np.concatenate([v.ravel() for v in values]) if values else np.array([])
        top = float(np.percentile(flat, SCALE_PERCENTILE)) if flat.size else 1.0
        out[measure] = top if top > 0 else 1.0
    return out


PAIRED_COLUMN = ("AUSE px", ("ause_px",))


def paired_confidence(runs: Mapping[str, Sequence[Sequence[Mapping]]], boot: Bootstrap, masks: Sequence[str]) -> dict:
    """AUSE differences ``first method: measure - other method: measure`` on the same samples (and seeds), for every
    measure of the first method against every measure of each other method, with paired bootstrap intervals.

    Args:
        runs: ``{method: per seed, the per-sample score documents}``, the first method first.

    Returns:
        ``{"A: m - B: n": {mask: interval with "real"}}`` (:func:`sdmnet.evaluation.intervals.paired_interval`).
    """
    names = list(runs)
    if len(names) < 2:
        return {}
    path = PAIRED_COLUMN[1]
    measures = {name: measures_of([s for run in runs[name] for s in run]) for name in names}
    rows: dict = {}
    for own in measures[names[0]]:
        for other in names[1:]:
            for theirs in measures[other]:
                rows[f"{names[0]}: {own} - {other}: {theirs}"] = {
                    mask: paired_interval(
                        confidence_matrix(runs[names[0]], own, mask, path),
                        confidence_matrix(runs[other], theirs, mask, path),
                        boot,
                    )
                    for mask in masks
                }
    return rows


def paired_confidence_markdown(rows: Mapping[str, Mapping], masks: Sequence[str]) -> list[str]:
    """Markdown lines of the AUSE differences (:func:`paired_confidence`)."""
    if not rows:
        return []
    lines = [
        "",
        "### AUSE differences on the same samples",
        "",
        "A - B of the mean AUSE px [paired bootstrap interval]; negative: A ranks its pixels closer to the oracle; "
        "`*`: the interval excludes 0.",
        "",
        "| difference | " + " | ".join(f"AUSE px ({mask})" for mask in masks) + " |",
        "|---" * (len(masks) + 1) + "|",
    ]
    for label, per_mask in rows.items():
        lines.append(f"| {label} | " + " | ".join(fmt_difference(per_mask.get(mask)) for mask in masks) + " |")
    return lines

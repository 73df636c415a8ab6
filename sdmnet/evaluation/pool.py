"""``sdmnet pool``: several ``sdmnet compare`` folders of the same methods on the same split, taken together.

One comparison scores each SDMNet run once, and a run is one training seed: two seeds of the same configuration
can differ by more than two configurations do (one may end near a flat map, the other not). Pooling K
comparisons, one per training seed, with the same method names and the same test samples in the same order,
gives each method and figure a (K, N) matrix: comparison k, sample j. From it come

- the mean over the comparisons, their spread (sd, min, max of the K means) and the two-level bootstrap interval
  (comparisons and samples resampled, :mod:`sdmnet.evaluation.intervals`);
- the paired differences of every method against the first one and against both oracles (flat map, least-squares
  plane), pairing comparison k, sample j of A with comparison k, sample j of B;
- for methods with uncertainty maps, the same summary of their AUSE, AURG and interval coverage, and the paired
  AUSE differences of the first method's measures against the others' (:mod:`sdmnet.evaluation.confidence_report`).

A method that is the same in every comparison (SGBM, a prediction folder) gives K equal rows; its interval is
then that of the samples alone.

Pooling pairs sample j of one comparison with sample j of another, so they must be the same pair: the samples are
matched by content, the SHA-256 of their decoded pixels that ``comparison.json`` records (``samples``, PairRecord
dicts, :mod:`sdmnet.provenance`), not by name; a re-rendered set under the same names is refused, and so is a
folder written before ``compare`` recorded the hashes. Each checkpoint method must also have run at one precision
(``methods[NAME].config.precision.used``) in every comparison: a bfloat16 run pooled with float32 runs would pass a
precision difference off as a seed difference. Reading the folders and these checks are
:mod:`sdmnet.evaluation.pool_checks`'s.

Writes ``POOL/pooled.md`` (the tables), ``POOL/pooled.json`` (the same figures) and ``POOL/pooled.png`` (per mask,
each method's mean per comparison as a dot and the pooled interval as a bar).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.files import atomic_write_json, atomic_write_text
from sdmnet.data.masks import MASK_NAMES
from sdmnet.evaluation.confidence_report import (
    confidence_table,
    paired_confidence,
    paired_confidence_markdown,
    pooled_confidence,
)
from sdmnet.evaluation.figures import write_rgb
from sdmnet.evaluation.intervals import (
    INTERVAL_DEFINITIONS,
    INTERVAL_KEYS,
    Bootstrap,
    figure_matrix,
    flat_map_check,
    flat_map_warnings,
    fmt_spread,
    paired_differences,
    paired_markdown,
    spread,
    warnings_markdown,
)
from sdmnet.evaluation.oracles import ORACLE_SHORT_TITLES
from sdmnet.evaluation.pool_checks import Comparison, check_poolable
from sdmnet.evaluation.report import fmt_figure

FLAT = "reference_flat"
KEY_TITLES = {"mae_px": "MAE px", "bad_1_pct": "bad-1 %"}


def pool(comparisons: Sequence[Comparison], boot: Bootstrap, methods: Sequence[str] | None = None) -> dict[str, Any]:
    """The pooled figures of :func:`read_comparison` results (see the module docstring).

    Returns:
        ``{"comparisons", "split", "samples", "bootstrap", "masks", "methods": {name: {mask: {key: spread}}},
        "oracles": {group: {mask: {key: spread}}}, "paired": {"A - B": {mask: {key: interval}}},
        "each_against_flat": {"NAME, comparison K - flat map": ...}, "flat_map_checks": {name: [check per
        comparison]}}`` (:func:`sdmnet.evaluation.intervals.flat_map_check`).
    """
    names = check_poolable(comparisons, methods)
    runs = {name: [cmp.scores[name] for cmp in comparisons] for name in names}
    first_runs = runs[names[0]]
    masks = [m for m in MASK_NAMES if np.isfinite(figure_matrix(first_runs, "masks", m, "mae_px")).any()]

    def summary(scores: Sequence[Sequence[Mapping]], group: str) -> dict:
        return {m: {k: spread(figure_matrix(scores, group, m, k), boot) for k in INTERVAL_KEYS} for m in masks}

    paired = {}
    for name in names[1:]:
        paired[f"{name} - {names[0]}"] = paired_differences(runs[name], first_runs, boot, masks)
    for name in names:
        for group, title in ORACLE_SHORT_TITLES.items():
            paired[f"{name} - {title}"] = paired_differences(runs[name], runs[name], boot, masks, group_b=group)
    # Each comparison alone against the flat map: a run that ended near a flat map is not told apart from it.
    against_flat = {
        f"{name}, comparison {k + 1} - flat map": paired_differences([run], [run], boot, masks, group_b=FLAT)
        for name in names
        for k, run in enumerate(runs[name])
    }
    return {
        "comparisons": [str(c.folder) for c in comparisons],
        "split": comparisons[0].split,
        "samples": list(comparisons[0].samples),
        "bootstrap": boot.describe(),
        "masks": masks,
        "methods": {name: summary(runs[name], "masks") for name in names},
        "oracles": {group: summary(first_runs, group) for group in ORACLE_SHORT_TITLES},
        "paired": paired,
        "each_against_flat": against_flat,
        "flat_map_checks": {name: [flat_map_check([run], boot) for run in runs[name]] for name in names},
        "confidence": {name: pooled_confidence(runs[name], boot, masks) for name in names},
        "paired_confidence": paired_confidence(runs, boot, masks),
        "definitions": {
            "pooled": (
                "per method and figure, the (comparisons, samples) matrix: mean over the comparisons of each one's "
                "mean over the samples, sd/min/max of those means, and the two-level bootstrap interval "
                "(comparisons and samples resampled)"
            ),
            **INTERVAL_DEFINITIONS,
        },
    }


def pooled_rows(doc: Mapping) -> dict[str, dict]:
    """The methods' and oracles' spreads by row title, in table order."""
    rows = dict(doc["methods"])
    for group, title in ORACLE_SHORT_TITLES.items():
        rows[f"{title} (oracle)"] = doc["oracles"][group]
    return rows


def pooled_markdown(doc: Mapping) -> str:
    """``pooled.md``: the pooled means, each comparison's means, the paired differences."""
    masks, k = doc["masks"], len(doc["comparisons"])
    boot = doc["bootstrap"]
    lines = [
        f"# {k} comparisons pooled (split {doc['split']}, {len(doc['samples'])} samples each)",
        "",
        *[f"{i + 1}. `{folder}`" for i, folder in enumerate(doc["comparisons"])],
        "",
        f"Mean over the comparisons ± sd of their means [{boot['level']:.0%} two-level bootstrap interval, "
        f"{boot['resamples']} resamples, seed {boot['seed']}].",
        "",
    ]
    header = ["method"] + [f"{KEY_TITLES[key]} ({mask})" for mask in masks for key in INTERVAL_KEYS]
    lines += ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    rows = pooled_rows(doc)
    for name, figures in rows.items():
        cells = [fmt_spread(figures[mask][key]) for mask in masks for key in INTERVAL_KEYS]
        lines.append("| " + " | ".join([name, *cells]) + " |")
    lines += ["", "## MAE px of each comparison", ""]
    header = ["method"] + [f"{i + 1} ({mask})" for mask in masks for i in range(k)]
    lines += ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for name, figures in rows.items():
        cells = [fmt_figure(v) for mask in masks for v in figures[mask]["mae_px"]["per_seed"]]
        lines.append("| " + " | ".join([name, *cells]) + " |")
    lines += [
        "",
        "## Paired differences, comparison k and sample j of A against the same of B",
        "",
        "A - B of the pooled mean; negative: A has the smaller error; `*`: the interval excludes 0.",
        "",
        *paired_markdown(doc["paired"], masks),
        "",
        "## Each comparison against the flat map, paired over its samples",
        "",
        "A run that ended near a flat map (a collapse of self-supervised training) is not told apart from it on "
        "the vessels, where a flat map errs most.",
        "",
        *paired_markdown(doc["each_against_flat"], masks),
    ]
    confidence = {name: rows for name, rows in (doc.get("confidence") or {}).items() if rows}
    if confidence:
        lines += [
            "",
            "## Confidence, pooled",
            "",
            "AUSE, AURG and interval coverage (definitions in each method's metrics.json): mean over the comparisons "
            "± sd of their means [two-level bootstrap interval]; each comparison's intervals were calibrated on val "
            "by its own run.",
            *confidence_table(confidence, masks, fmt_spread),
            *paired_confidence_markdown(doc.get("paired_confidence") or {}, masks),
        ]
    lines += warnings_markdown(pool_warnings(doc))
    return "\n".join(lines) + "\n"


def pool_warnings(doc: Mapping) -> list[str]:
    """One line per method and comparison that is not better than the flat map on the vessels."""
    return flat_map_warnings(
        (f"{name}, comparison {k + 1} ({doc['comparisons'][k]})", check)
        for name, checks in doc["flat_map_checks"].items()
        for k, check in enumerate(checks)
    )


def pooled_figure(doc: Mapping, key: str = "mae_px") -> np.ndarray:
    """Per mask, one line per method and oracle: the pooled interval as a bar, its mean as a tick, and each
    comparison's mean as a dot ((H, W, 3) uint8 RGB)."""
    import cv2

    rows = pooled_rows(doc)
    masks = doc["masks"]
    font, black, grey = cv2.FONT_HERSHEY_SIMPLEX, (0, 0, 0), (200, 200, 200)
    label_w, plot_w, row_h, top, gap = 190, 360, 24, 40, 20
    values = [
        v
        for figures in rows.values()
        for mask in masks
        for v in [*figures[mask][key]["per_seed"], (figures[mask][key]["interval"] or {}).get("hi")]
        if v is not None
    ]
    step = nice_step(max(values, default=1.0) / 4)
    x_max = step * max(1, math.ceil(max(values, default=1.0) / step))
    height = top + row_h * len(rows) + 52
    width = label_w + len(masks) * (plot_w + gap)
    img = np.full((height, width, 3), 255, np.uint8)
    for r, name in enumerate(rows):
        cv2.putText(img, name[:28], (5, top + r * row_h + 16), font, 0.42, black, 1, cv2.LINE_AA)
    for m, mask in enumerate(masks):
        x0 = label_w + m * (plot_w + gap)

        def px(value: float, x0: int = x0) -> int:
            return round(x0 + value / x_max * plot_w)

        cv2.putText(img, f"{KEY_TITLES[key]} ({mask})", (x0, 20), font, 0.5, black, 1, cv2.LINE_AA)
        cv2.rectangle(img, (x0, top - 4), (x0 + plot_w, top + row_h * len(rows)), black, 1)
        bottom = top + row_h * len(rows)
        for tick in np.arange(0.0, x_max + step / 2, step):
            cv2.line(img, (px(tick), bottom), (px(tick), bottom + 4), black, 1)
            cv2.putText(img, f"{tick:g}", (px(tick) - 8, bottom + 18), font, 0.38, black, 1, cv2.LINE_AA)
        for r, figures in enumerate(rows.values()):
            y = top + r * row_h + 10
            figure = figures[mask][key]
            interval = figure["interval"]
            if interval is not None:
                cv2.rectangle(img, (px(interval["lo"]), y - 5), (px(interval["hi"]), y + 5), grey, -1)
                cv2.line(img, (px(interval["mean"]), y - 8), (px(interval["mean"]), y + 8), black, 2)
            for v in figure["per_seed"]:
                if v is not None:
                    cv2.circle(img, (px(v), y), 3, (214, 39, 40), -1, cv2.LINE_AA)
    legend = f"dots: each comparison's mean; grey bar: {doc['bootstrap']['level']:.0%} interval; tick: pooled mean"
    cv2.putText(img, legend, (5, height - 8), font, 0.42, black, 1, cv2.LINE_AA)
    return img


def nice_step(raw: float) -> float:
    """The smallest of 1, 2 or 5 times a power of ten that is at least ``raw`` (> 0) (axis ticks)."""
    raw = max(raw, 1e-9)
    power = 10.0 ** math.floor(math.log10(raw))
    return next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw * (1 - 1e-9))


def write_pooled(doc: Mapping, out: str | Path) -> list[Path]:
    """Write the pooled document of :func:`pool` as ``pooled.json``, ``pooled.md`` and ``pooled.png`` in ``out``.

    Returns:
        The paths of the table and the figure.
    """
    out = Path(out)
    atomic_write_json(out / "pooled.json", doc)
    atomic_write_text(out / "pooled.md", pooled_markdown(doc))
    write_rgb(out / "pooled.png", pooled_figure(doc))
    return [out / "pooled.md", out / "pooled.png"]


__all__ = [
    "pool",
    "pool_warnings",
    "pooled_figure",
    "pooled_markdown",
    "write_pooled",
]

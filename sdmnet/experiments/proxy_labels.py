"""``sdmnet experiment proxy-labels``: how good the proxy labels of a training recipe are, against the labels.

The ``cpu`` recipe trains on SGBM's confident matches (:mod:`sdmnet.training.proxy`); the network can only be
pulled as far towards the truth as those labels lie. For each labelled pair of a split and each SGBM setting
asked for (block and Gaussian pre-filter; the window is the preset's), this computes the left view's proxy as
training does, on the whole image, and scores it against the label map:

- ``kept_pct``: the share of the labelled pixels that get a confident label;
- ``mae_px`` and ``bias_px`` (mean of proxy - label) over those pixels;
- ``border_mae_px`` and ``border_bias_px``: the same over the labelled pixels of the left band
  ``x < min_disp + D`` (the columns the fixed region cut leaves out of the photometric loss, where the proxy is
  the only label the network gets) after the preset's fill (``proxy_fill``).

The document also gives the share of the split's labelled pixels outside the preset's window
(:func:`sdmnet.window.outside_share`): the proxy keeps no match there, so a preset made for another rig (the
``paper`` preset on ``cpu``-rig data) keeps few pixels or none, and the command warns.

The labels are read here only to score; training never reads them. Choose settings on a validation split.
Writes ``OUT/proxy_labels.md`` and ``OUT/proxy_labels.json``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import ConfigError
from phantom.common.files import write_report
from sdmnet.config import load_run_config
from sdmnet.data.pairs import find_pairs
from sdmnet.evaluation.report import fmt_figure
from sdmnet.matching import SGBMMatcher
from sdmnet.training.proxy import confident_disparity, fill_proxy, proxy_params
from sdmnet.window import outside_share

FIGURES = ("kept_pct", "mae_px", "bias_px", "border_mae_px", "border_bias_px")


def score_proxy(proxy: np.ndarray, filled: np.ndarray, label: np.ndarray, margin_px: int) -> dict[str, float | None]:
    """The :data:`FIGURES` of one pair's left-view ``proxy`` (NaN: none), its ``filled`` version and ``label``."""
    labelled = np.isfinite(label)
    kept = labelled & np.isfinite(proxy)
    cols = np.arange(label.shape[1])[None, :]
    band = labelled & (cols < margin_px) & np.isfinite(filled)
    error, filled_error = proxy - label, filled - label
    mean = lambda values: float(values.mean()) if values.size else None  # noqa: E731
    return {
        "kept_pct": 100.0 * float(kept.sum()) / max(int(labelled.sum()), 1),
        "mae_px": mean(np.abs(error[kept])),
        "bias_px": mean(error[kept]),
        "border_mae_px": mean(np.abs(filled_error[band])),
        "border_bias_px": mean(filled_error[band]),
    }


def measure_proxy_labels(
    data: str | Path,
    split: str = "val",
    preset: str | Path = "cpu",
    blocks: Sequence[int] | None = None,
    sigmas: Sequence[float] | None = None,
) -> dict[str, Any]:
    """The document of :mod:`this experiment <sdmnet.experiments.proxy_labels>`.

    Args:
        data: a labelled dataset in any layout ``find_pairs`` reads.
        split: its split to score.
        preset: the training preset whose window, fill and SGBM settings are used.
        blocks, sigmas: SGBM blocks (odd px) and pre-filters (px) to score, every combination; default the
            preset's.

    Raises:
        ConfigError: a block or pre-filter that the preset's keys ``proxy_block`` and ``proxy_sigma_px`` refuse, or
            a pair without a label (one line).
    """
    config = load_run_config(preset)
    loss, model = config.loss, config.model
    variants = []  # the preset's loss with each block and pre-filter, checked as a preset's keys are
    for block in blocks or [loss.proxy_block]:
        for sigma in sigmas or [loss.proxy_sigma_px]:
            try:
                variants.append(replace(loss, proxy_block=block, proxy_sigma_px=sigma))
            except ConfigError as exc:
                raise ConfigError(f"proxy labels: block {block} px, pre-filter {sigma:g} px: {exc}") from None
    lo, hi = float(model.min_disp), float(model.min_disp + model.max_disp)
    samples = []
    for ref in find_pairs(data, split, whole=False, skip_hint=False).pairs:
        sample = ref.load()
        if sample.disp is None:
            raise ConfigError(f"proxy labels: pair {sample.name} of {data} ({split}) has no label")
        samples.append(sample)
    shares = [outside_share(sample.disp, (model.min_disp, model.min_disp + model.max_disp)) for sample in samples]
    labelled, outside = sum(s["labelled"] for s in shares), sum(s["outside"] for s in shares)
    scored = []
    for variant in variants:
        matcher = SGBMMatcher(proxy_params(int(np.ceil(hi)), variant.proxy_block, variant.proxy_sigma_px))
        rows = []
        for sample in samples:
            proxy = confident_disparity(sample.left, sample.right, lo, hi, matcher)
            filled = fill_proxy(proxy, loss.proxy_fill)
            rows.append({"pair": sample.name, **score_proxy(proxy, filled, sample.disp, model.margin_px)})
        mean = {}
        for key in FIGURES:
            values = [r[key] for r in rows if r[key] is not None]
            mean[key] = float(np.mean(values)) if values else None
        scored.append({"block": variant.proxy_block, "sigma_px": variant.proxy_sigma_px, "mean": mean, "pairs": rows})
    return {
        "data": str(data),
        "split": split,
        "preset": str(preset),
        "window_px": [lo, hi],
        "outside_window": {
            "labelled": labelled,
            "outside": outside,
            "outside_pct": 100.0 * outside / labelled if labelled else None,
        },
        "border_px": model.margin_px,
        "fill": loss.proxy_fill,
        "variants": scored,
    }


def markdown(doc: dict[str, Any]) -> str:
    """``proxy_labels.md``: one row per SGBM setting, means over the pairs."""
    lines = [
        f"# Proxy labels on {doc['data']} (split {doc['split']}, preset {doc['preset']})",
        "",
        f"Left view, window [{doc['window_px'][0]:.0f}, {doc['window_px'][1]:.0f}] px; border band x < "
        f"{doc['border_px']} px after the '{doc['fill']}' fill. Means over {len(doc['variants'][0]['pairs'])} pairs.",
        f"{fmt_figure(doc['outside_window']['outside_pct'])} % of the labelled pixels lie outside the window.",
        "",
        "| block px | pre-filter px | kept % | MAE px (kept) | bias px (kept) | MAE px (border) | bias px (border) |",
        "|---|---|---|---|---|---|---|",
    ]
    for v in doc["variants"]:
        cells = [str(v["block"]), f"{v['sigma_px']:g}", *[fmt_figure(v["mean"][key]) for key in FIGURES]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_proxy_labels(data: str | Path, out: str | Path, split: str = "val", **kwargs: Any) -> tuple[dict, str]:
    """Measure, then write ``proxy_labels.md`` and ``.json`` under ``out``; returns (doc, table)."""
    doc = measure_proxy_labels(data, split, **kwargs)
    table = markdown(doc)
    write_report(out, "proxy_labels", table, doc)
    return doc, table


__all__: Sequence[str] = ("markdown", "measure_proxy_labels", "run_proxy_labels", "score_proxy")

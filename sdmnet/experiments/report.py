"""The ablation's figures and reports: spreads over seeds, paired effects, the 2x2 tables and Table 3.

Every figure is the mean over seeds, the spread over seeds (sd, min, max) and a two-level bootstrap interval
(:mod:`sdmnet.evaluation.intervals`); the paired differences (full - baseline, each switch's main effect averaged
over the other switch, their interaction, every variant - the least-squares plane oracle) pair seed i and sample j of
one variant with seed i and sample j of the other. ``ablation.md`` holds the 2x2 tables and the paired differences,
``table3.md`` full against baseline beside the paper's figures.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sdmnet.evaluation.intervals import (
    INTERVAL_KEYS,
    Bootstrap,
    figure_matrix,
    flat_map_warnings,
    fmt_difference,
    fmt_interval,
    fmt_spread,
    paired_interval,
    paired_markdown,
    spread,
    warnings_markdown,
)
from sdmnet.evaluation.report import fmt_figure
from sdmnet.experiments.regions import REGIONS

PAPER_TABLE3 = {
    "full": {"mae_px": 0.45, "ssim": 0.332, "l1": 4.80},
    "baseline": {"mae_px": 1.02, "ssim": 0.254, "l1": 5.25},
}
# Variant name -> (perceptual loss on, region strategy on).
VARIANTS = {
    "full": (True, True),
    "no-region": (True, False),
    "no-perceptual": (False, True),
    "baseline": (False, False),
}


def variant_summary(scores: Sequence[Sequence[Mapping]], boot: Bootstrap, masks: Sequence[str]) -> dict[str, Any]:
    """Per group (``masks``, ``regions``) and mask: MAE and bad-1 as :func:`spread` over the seeds' evaluations."""
    out: dict[str, Any] = {}
    for group, names in (("masks", masks), ("regions", REGIONS)):
        out[group] = {}
        for mask in names:
            out[group][mask] = {}
            for key in INTERVAL_KEYS:
                out[group][mask][key] = spread(figure_matrix(scores, group, mask, key), boot)
    return out


def paired_effects(
    scores: Mapping[str, Sequence[Sequence[Mapping]]], boot: Bootstrap, masks: Sequence[str]
) -> dict[str, dict]:
    """The paired differences of the ablation, per group and mask, each with its bootstrap interval.

    ``full - baseline``; with all four variants, the main effect of each switch (the mean of its two on - off
    differences, one at each setting of the other switch) and their interaction (the perceptual effect with the
    region strategy on minus it with the region strategy off); ``VARIANT - LSQ plane`` for every variant.
    """
    groups = [("masks", m) for m in masks] + [("regions", r) for r in REGIONS]

    def matrices(name: str, group: str, mask: str, key: str) -> np.ndarray:
        return figure_matrix(scores[name], group, mask, key)

    def row(combine) -> dict:
        out: dict[str, dict] = {}
        for group, mask in groups:
            out[mask] = {key: paired_interval(*combine(group, mask, key), boot) for key in INTERVAL_KEYS}
        return out

    rows: dict[str, dict] = {}
    if "full" in scores and "baseline" in scores:
        rows["full - baseline"] = row(lambda g, m, k: (matrices("full", g, m, k), matrices("baseline", g, m, k)))
    if all(name in scores for name in VARIANTS):

        def perceptual_effect(g: str, m: str, k: str) -> tuple[np.ndarray, np.ndarray]:
            on = (matrices("full", g, m, k) + matrices("no-region", g, m, k)) / 2.0
            return on, (matrices("no-perceptual", g, m, k) + matrices("baseline", g, m, k)) / 2.0

        def region_effect(g: str, m: str, k: str) -> tuple[np.ndarray, np.ndarray]:
            on = (matrices("full", g, m, k) + matrices("no-perceptual", g, m, k)) / 2.0
            return on, (matrices("no-region", g, m, k) + matrices("baseline", g, m, k)) / 2.0

        def interaction(g: str, m: str, k: str) -> tuple[np.ndarray, np.ndarray]:
            with_region = matrices("full", g, m, k) - matrices("no-perceptual", g, m, k)
            return with_region, matrices("no-region", g, m, k) - matrices("baseline", g, m, k)

        rows["perceptual on - off (main effect)"] = row(perceptual_effect)
        rows["region on - off (main effect)"] = row(region_effect)
        rows["interaction (perceptual effect, region on - region off)"] = row(interaction)
    for name in scores:
        rows[f"{name} - LSQ plane"] = {
            mask: {
                key: paired_interval(
                    figure_matrix(scores[name], "masks", mask, key),
                    figure_matrix(scores[name], "reference_plane", mask, key),
                    boot,
                )
                for key in INTERVAL_KEYS
            }
            for mask in masks
        }
    return rows


def grid_markdown(doc: dict, group: str, mask: str, key: str, title: str) -> list[str]:
    """One 2x2 table (rows: perceptual on/off; columns: region on/off) of a figure on one mask or region."""
    names = {switches: name for name, switches in VARIANTS.items()}
    lines = [
        f"### {title} ({mask})",
        "",
        "| perceptual loss \\ region strategy | region on | region off |",
        "|---|---|---|",
    ]
    for p_on in (True, False):
        cells = []
        for r_on in (True, False):
            row = doc["variants"].get(names[(p_on, r_on)])
            cells.append(fmt_spread(row["summary"][group][mask][key]) if row else "not run")
        lines.append(f"| {'on' if p_on else 'off'} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def ablation_markdown(doc: dict) -> str:
    """``ablation.md``: the 2x2 tables per mask and region, the oracles, then the paired differences."""
    boot = doc["bootstrap"]
    lines = [
        "# Ablation: perceptual loss x region strategy",
        "",
        f"Data: {doc['data']} (test split, {doc['samples']} samples); preset {doc['preset']}; training seeds "
        f"{doc['seeds']}; {doc['iterations']} iterations each; perceptual weights where on: {doc['perceptual']}.",
        f"Each cell: mean over seeds ± sd over seeds [{boot['level']:.0%} bootstrap interval over seeds and test "
        f"samples, {boot['resamples']} resamples, seed {boot['seed']}].",
        "",
    ]
    masks = doc["masks"]
    for mask in masks:
        lines += grid_markdown(doc, "masks", mask, "mae_px", "MAE px")
    for region in ("border", "rest"):
        lines += grid_markdown(doc, "regions", region, "mae_px", "MAE px by region")
    lines += grid_markdown(doc, "masks", "all", "bad_1_pct", "bad-1 %")
    oracles = doc.get("oracles") or {}
    if oracles:
        lines += ["Oracle references on the same samples (they read the labels), mean MAE with its interval:", ""]
        for name, per_mask in oracles.items():
            lines.append(f"- {name}: MAE " + ", ".join(f"{fmt_interval(v)} px ({m})" for m, v in per_mask.items() if v))
        lines.append("")
    lines += [
        "## Paired differences (seed i and sample j of A against seed i and sample j of B)",
        "",
        "Negative: A has the smaller error; `*`: the interval excludes 0.",
        "",
        *paired_markdown(doc["paired"], [*masks, "border", "rest"]),
        "",
        "Error maps by region (mean |error| over seeds, vessel / border / rest): `error_regions/SAMPLE.png`.",
    ]
    lines += warnings_markdown(ablation_warnings(doc))
    return "\n".join(lines) + "\n"


def ablation_warnings(doc: Mapping) -> list[str]:
    """One line per variant and seed whose run is not better than the flat map on the vessels."""
    return flat_map_warnings(
        (f"{name}, seed {run['seed']}", run.get("flat_map_check"))
        for name, variant in doc["variants"].items()
        for run in variant["runs"]
    )


def table3_markdown(doc: dict) -> str:
    """The Table 3 analogue (full against baseline, means over seeds) beside the paper's figures."""
    rec_source = "hand test split" if doc["hand"] else f"{doc['data']} test split (no --hand data given)"
    lines = [
        "# Table 3 analogue: perceptual loss and region strategy",
        "",
        f"Data: {doc['data']} (test split, {doc['samples']} samples); preset {doc['preset']}; seeds {doc['seeds']} "
        f"(means over seeds); {doc['iterations']} iterations each.",
        f"Perceptual weights of the full run: {doc['perceptual']}.",
        f"SSIM and L1 (0-255 grey scale) of the reconstruction, section 5.4, on the {rec_source}.",
        "",
        "| P-loss and region | simulated MAE px (all) | MAE px (nocc) | MAE px (vessel) | bad-1 % (all) | SSIM | L1 |"
        " paper MAE | paper SSIM | paper L1 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, label in (("full", "Yes"), ("baseline", "No")):
        row = doc["variants"].get(name)
        if row is None:
            continue
        paper = PAPER_TABLE3[name]
        lines.append(
            f"| {label} | {fmt_figure(row['mae_all_px'])} | {fmt_figure(row['mae_nocc_px'])} | "
            f"{fmt_figure(row['mae_vessel_px'])} | {fmt_figure(row['bad_1_all_pct'])} | {fmt_figure(row['ssim'])} | "
            f"{fmt_figure(row['l1'])} | {paper['mae_px']} | {paper['ssim']} | {paper['l1']} |"
        )
    diff = (doc["paired"].get("full - baseline") or {}).get("all", {}).get("mae_px")
    if diff is not None:
        verdict = "real" if diff["real"] else "not separable from seed and scene noise"
        lines += [
            "",
            f"Full - baseline, MAE (all): {fmt_difference(diff)} px ({verdict}); the 2x2 table and the other masks "
            "are in ablation.md.",
        ]
    return "\n".join(lines) + "\n"

"""``sdmnet experiment ablation``: the perceptual loss x region strategy ablation (the paper's Table 3 and more).

All four combinations of the two switches, ``full`` (perceptual on, region on), ``no-region`` (perceptual on,
region off), ``no-perceptual`` (perceptual off, region on) and ``baseline`` (both off: the paper's PSMNet backbone
with the appearance, smoothness and left-right terms only), each trained from the same preset with the same
training seeds and iteration budget, and scored by :mod:`sdmnet.evaluate` on the same test split of ``--data``.
With ``--hand`` the reconstruction SSIM and L1 come from a ``hand`` dataset's test split (the paper's "true
vascular" columns).

Uncertainty (:mod:`sdmnet.intervals`): every figure is given as the mean over seeds, the spread over seeds (sd,
min, max) and a 95 % two-level bootstrap interval (seeds and test samples resampled); the paired differences
(full - baseline, each switch's main effect averaged over the other switch, their interaction, every variant - the
least-squares plane oracle) pair seed i and sample j of one variant with seed i and sample j of the other.

Errors by region: ``vessel`` (labelled vessel pixels), ``border`` (the other labelled pixels in the left margin
``x < min_disp + max_disp`` that the warp cannot fill: what the region strategy leaves out of the loss) and
``rest``; their MAE and bad-1 are scored per sample like the masks, and ``ABL/error_regions/SAMPLE.png`` shows, per
variant, the |error| (mean over seeds) on each region.

Writes ``ABL/runs/VARIANT-seedS/`` (the runs), ``ABL/eval/VARIANT-seedS[-hand]/`` (the evaluations),
``ABL/ablation.md`` (the 2x2 tables, the paired differences), ``ABL/table3.md`` (full against baseline beside the
paper's figures), ``ABL/ablation.json`` and ``ABL/error_regions/``. A second call resumes unfinished runs and
reuses finished ones.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.cli import SEED, HelpFormatter, add_command, int_range
from phantom.common.config import UserError
from phantom.common.files import atomic_write_json, atomic_write_text
from render.formats import read_pfm
from sdmnet.evaluate import evaluate
from sdmnet.figures import colorize_error, colour_bar, grid, write_rgb
from sdmnet.intervals import (
    INTERVAL_DEFINITIONS,
    INTERVAL_KEYS,
    Bootstrap,
    add_bootstrap_arguments,
    bootstrap_from_args,
    bootstrap_interval,
    figure_matrix,
    fmt_difference,
    fmt_interval,
    paired_interval,
    paired_markdown,
)
from sdmnet.methods import load_checkpoint_method
from sdmnet.metrics import MASK_NAMES, disparity_metrics
from sdmnet.pairs import find_pairs
from sdmnet.report import fmt_figure, thumb
from sdmnet.scoring import clean

log = logging.getLogger(__name__)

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
REGIONS = ("vessel", "border", "rest")
REGION_DEFINITIONS = {
    "vessel": "labelled pixels on a vessel (vessel0 > 0)",
    "border": (
        "labelled non-vessel pixels in the left image's margin x < min_disp + max_disp, whose match may lie "
        "outside the right image (the columns the region strategy leaves out of the loss)"
    ),
    "rest": "every other labelled pixel",
}
FIGURE_SAMPLES = 4


def variant_configs(
    preset: str,
    iterations: int | None = None,
    perceptual: str | None = None,
    seed: int | None = None,
    vgg_path: str = "",
) -> dict[str, Any]:
    """The run configs of the four variants: the same preset, seed and budget; only the two switches differ.

    Args:
        preset: ``paper``, ``cpu`` or a TOML file.
        iterations: the budget (None: the preset's).
        perceptual: the perceptual weights where the term is on (``imagenet`` or ``random``; None: the preset's,
            ``imagenet`` if the preset has it off).
        seed: the training seed (None: the preset's).
        vgg_path: path of the VGG16 weights for the perceptual term.

    Returns:
        ``{variant name: RunConfig}`` in the order of :data:`VARIANTS`.
    """
    from sdmnet.config import load_run_config, with_overrides

    base = load_run_config(preset)
    train: dict[str, Any] = {}
    if iterations is not None:
        train["iterations"] = iterations
    if seed is not None:
        train["seed"] = seed
    weights = perceptual or base.loss.perceptual
    if weights == "off":
        weights = "imagenet"
    configs = {}
    for name, (p_on, region) in VARIANTS.items():
        loss: dict[str, Any] = {"perceptual": weights if p_on else "off", "region": region}
        if p_on and vgg_path:
            loss["vgg_path"] = vgg_path
        configs[name] = with_overrides(base, loss=loss, train=train)
    return configs


def train_variant(config, data: Path, run_dir: Path, device: str) -> Path:
    """Train one variant through ``sdmnet.train.Trainer``, resuming a run folder that already has a checkpoint."""
    from sdmnet.train import Trainer

    resume = (run_dir / "ckpt.pt").exists()
    if resume:
        log.info("%s: resuming (or reusing) the existing run", run_dir)
    return Trainer(config, data, run_dir, device=device, resume=resume).train()


def perceptual_note(run_dir: Path) -> str:
    """What the run's perceptual network was (from its config.json)."""
    try:
        return str(json.loads((run_dir / "config.json").read_text()).get("perceptual", "unknown"))
    except (OSError, json.JSONDecodeError):
        return "unknown"


# ------------------------------------------------------------------------------------------ regions
def region_masks(disp_gt: np.ndarray, vessel: np.ndarray | None, margin_px: int) -> dict[str, np.ndarray]:
    """The ``vessel``, ``border`` and ``rest`` masks of one sample (see :data:`REGION_DEFINITIONS`).

    Args:
        disp_gt: (H, W) label in px, non-finite where there is none.
        vessel: (H, W) vessel ids (0 = background) or None (then no vessel region).
        margin_px: the left margin in px (``min_disp + max_disp`` of the run).

    Returns:
        Three (H, W) bool masks, disjoint, inside the labelled pixels.
    """
    labelled = np.isfinite(disp_gt)
    on_vessel = labelled & (np.asarray(vessel) > 0) if vessel is not None else np.zeros_like(labelled)
    cols = np.arange(labelled.shape[1])[None, :]
    border = labelled & ~on_vessel & (cols < margin_px)
    return {"vessel": on_vessel, "border": border, "rest": labelled & ~on_vessel & ~border}


def region_scores(pred: np.ndarray, disp_gt: np.ndarray, regions: Mapping[str, np.ndarray]) -> dict[str, dict]:
    """MAE and bad-1 of one prediction per region (None for an empty region)."""
    return {
        name: {k: disparity_metrics(pred, disp_gt, mask)[k] for k in INTERVAL_KEYS} for name, mask in regions.items()
    }


def abs_error(pred: np.ndarray, disp_gt: np.ndarray) -> np.ndarray:
    """|pred - label| in px, inf where there is no label."""
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(disp_gt), np.abs(pred - disp_gt), np.inf)


# -------------------------------------------------------------------------------------- statistics
def spread(per_seed: Sequence[float | None], matrix: np.ndarray, boot: Bootstrap) -> dict[str, Any]:
    """Mean over seeds of a per-seed mean, its spread over seeds and the two-level bootstrap interval."""
    values = [v for v in per_seed if v is not None]
    return {
        "mean": float(np.mean(values)) if values else None,
        "sd": float(np.std(values, ddof=1)) if len(values) > 1 else None,
        "min": float(min(values)) if values else None,
        "max": float(max(values)) if values else None,
        "per_seed": list(per_seed),
        "interval": bootstrap_interval(matrix, boot),
    }


def fmt_spread(figure: Mapping | None) -> str:
    """``0.291 ± 0.012 [0.250, 0.330]`` (mean over seeds ± sd over seeds [bootstrap interval])."""
    if not figure or figure.get("mean") is None:
        return "-"
    sd = "" if figure.get("sd") is None else f" ± {figure['sd']:.3f}"
    interval = figure.get("interval")
    bounds = "" if interval is None else f" [{interval['lo']:.3f}, {interval['hi']:.3f}]"
    return f"{figure['mean']:.3f}{sd}{bounds}"


def variant_summary(scores: Sequence[Sequence[Mapping]], boot: Bootstrap, masks: Sequence[str]) -> dict[str, Any]:
    """Per group (``masks``, ``regions``) and mask: MAE and bad-1 as :func:`spread` over the seeds' evaluations."""
    out: dict[str, Any] = {}
    for group, names in (("masks", masks), ("regions", REGIONS)):
        out[group] = {}
        for mask in names:
            out[group][mask] = {}
            for key in INTERVAL_KEYS:
                matrix = figure_matrix(scores, group, mask, key)
                per_seed = [float(np.nanmean(row)) if np.isfinite(row).any() else None for row in matrix]
                out[group][mask][key] = spread(per_seed, matrix, boot)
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


# -------------------------------------------------------------------------------------------- tables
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
    return "\n".join(lines) + "\n"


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


# ------------------------------------------------------------------------------------------- figures
def region_figure(name: str, errors: Mapping[str, np.ndarray], regions: Mapping[str, np.ndarray], error_max: float):
    """One sample's figure: rows = variants; columns = |error| on all labels, then on each region only."""
    rows = []
    for err in errors.values():
        tiles = [thumb(colorize_error(err, error_max))]
        tiles += [thumb(colorize_error(np.where(regions[r], err, np.inf), error_max)) for r in REGIONS]
        rows.append(tiles)
    width = min(sum(t.shape[1] for t in rows[0][:2]), 512)
    return grid(
        rows,
        [f"{name}: |error| (all)", *(f"|error| ({r})" for r in REGIONS)],
        row_titles=[f"{v} (mean over seeds)" for v in errors],
        footer=[colour_bar(width, 0.0, error_max, "error")],
    )


# ------------------------------------------------------------------------------------------------ run
def run_ablation(
    data: str | Path,
    out: str | Path,
    *,
    preset: str = "cpu",
    hand: str | Path | None = None,
    iterations: int | None = None,
    perceptual: str | None = None,
    seeds: Sequence[int] | None = None,
    vgg_path: str = "",
    device: str = "cpu",
    variants: Sequence[str] = tuple(VARIANTS),
    boot: Bootstrap | None = None,
    error_max: float = 3.0,
) -> dict:
    """Train the variants for every seed, evaluate them, write the tables, the JSON and the region figures.

    Args:
        data: the simulated dataset (train split to train, test split to score).
        out: the output folder.
        preset: ``paper``, ``cpu`` or a TOML file.
        hand: a hand dataset whose test split gives the SSIM and L1 columns (None: those of ``data``).
        iterations: the budget of every run (None: the preset's).
        perceptual: the perceptual weights where the term is on (None: the preset's).
        seeds: the training seeds (None: the preset's one seed); every variant trains with each.
        vgg_path: the VGG16 weights for the perceptual term.
        device: torch device.
        variants: which of :data:`VARIANTS` to run (default all four).
        boot: bootstrap settings of the intervals (default :class:`Bootstrap`).
        error_max: top of the error colour scale of the region figures, px.

    Returns:
        The ``ablation.json`` document.
    """
    data, out = Path(data), Path(out)
    boot = boot or Bootstrap()
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or not variants:
        raise UserError(f"--variants {' '.join(variants)}: allowed are {', '.join(VARIANTS)}")
    if seeds is not None and len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds {' '.join(map(str, seeds))}: every seed must appear once")
    seed_list = list(seeds) if seeds else [None]
    configs_by_seed = [variant_configs(preset, iterations, perceptual, s, vgg_path) for s in seed_list]
    seed_list = [c["full"].train.seed for c in configs_by_seed]
    first = configs_by_seed[0]["full"]
    for folder in (data, *(() if hand is None else (hand,))):  # refuse unusable data before any training
        find_pairs(folder, "test")
    doc: dict[str, Any] = {
        "data": str(data),
        "hand": None if hand is None else str(hand),
        "preset": preset,
        "seeds": seed_list,
        "iterations": first.train.iterations,
        "bootstrap": boot.describe(),
        "definitions": {**INTERVAL_DEFINITIONS, **{f"region {k}": v for k, v in REGION_DEFINITIONS.items()}},
        "variants": {},
    }
    samples = [ref.load() for ref in find_pairs(data, "test").pairs]
    unlabelled = [s.name for s in samples if s.disp is None]
    if not samples or unlabelled:
        raise UserError(f"{data}/test: the ablation needs labelled test samples (none or unlabelled: {unlabelled})")
    scores: dict[str, list[list[dict]]] = {}
    mean_errors: dict[str, list[np.ndarray]] = {}
    for name in variants:
        scores[name], evals, hand_evals = [], [], []
        errors = [np.zeros(s.disp.shape) for s in samples]
        for seed, configs in zip(seed_list, configs_by_seed, strict=True):
            config = configs[name]
            run_dir = out / "runs" / f"{name}-seed{seed}"
            method = load_checkpoint_method(train_variant(config, data, run_dir, device), device, name=name)
            eval_dir = out / "eval" / f"{name}-seed{seed}"
            ev = evaluate(data, "test", method, eval_dir, boot=boot)
            margin = config.model.margin_px
            for sample, entry, err in zip(samples, ev["samples"], errors, strict=True):
                pred = read_pfm(eval_dir / entry["files"]["disp0"])
                regions = region_masks(sample.disp, sample.vessel, margin)
                entry["regions"] = clean(region_scores(pred, sample.disp, regions))
                err += abs_error(pred, sample.disp) / len(seed_list)
            scores[name].append(ev["samples"])
            evals.append({"seed": seed, "run": str(run_dir), "eval": str(eval_dir), "mean": ev["mean"]})
            if hand is not None:
                ev_hand = evaluate(hand, "test", method, out / "eval" / f"{name}-seed{seed}-hand", boot=boot)
                hand_evals.append(ev_hand["mean"]["reconstruction"])
        mean_errors[name] = errors
        doc["masks"] = [m for m in MASK_NAMES if m in evals[0]["mean"]["masks"]]
        summary = variant_summary(scores[name], boot, doc["masks"])
        recon = hand_evals or [e["mean"]["reconstruction"] for e in evals]
        p_on, r_on = VARIANTS[name]
        run0 = out / "runs" / f"{name}-seed{seed_list[0]}"
        doc["variants"][name] = {
            "switches": {"perceptual": p_on, "region": r_on},
            "loss": {
                "perceptual": configs_by_seed[0][name].loss.perceptual,
                "region": configs_by_seed[0][name].loss.region,
                "w_p": configs_by_seed[0][name].loss.w_p,
            },
            "perceptual_network": perceptual_note(run0),
            "runs": evals,
            "summary": summary,
            "mae_all_px": summary["masks"]["all"]["mae_px"]["mean"],
            "mae_nocc_px": (summary["masks"].get("nocc") or {}).get("mae_px", {}).get("mean"),
            "mae_vessel_px": (summary["masks"].get("vessel") or {}).get("mae_px", {}).get("mean"),
            "bad_1_all_pct": summary["masks"]["all"]["bad_1_pct"]["mean"],
            "ssim": _mean([r.get("ssim") for r in recon]),
            "l1": _mean([r.get("l1") for r in recon]),
        }
    doc["samples"] = len(samples)
    any_scores = next(iter(scores.values()))[:1]
    doc["oracles"] = {
        title: {m: bootstrap_interval(figure_matrix(any_scores, group, m, "mae_px"), boot) for m in doc["masks"]}
        for group, title in (("reference_plane", "LSQ plane"), ("reference_flat", "flat map"))
    }
    on = [v for v in variants if VARIANTS[v][0]]
    doc["perceptual"] = doc["variants"][on[0]]["perceptual_network"] if on else "off in every variant"
    doc["paired"] = paired_effects(scores, boot, doc["masks"])
    doc["paper"] = PAPER_TABLE3
    doc = clean(doc)
    for sample, i in zip(samples[:FIGURE_SAMPLES], range(FIGURE_SAMPLES), strict=False):
        errors = {name: mean_errors[name][i] for name in variants}
        regions = region_masks(sample.disp, sample.vessel, first.model.margin_px)
        write_rgb(out / "error_regions" / f"{sample.name}.png", region_figure(sample.name, errors, regions, error_max))
    atomic_write_json(out / "ablation.json", doc)
    atomic_write_text(out / "ablation.md", ablation_markdown(doc))
    atomic_write_text(out / "table3.md", table3_markdown(doc))
    return doc


def _mean(values: Sequence[float | None]) -> float | None:
    kept = [v for v in values if v is not None]
    return float(np.mean(kept)) if kept else None


def ablation_command(args: argparse.Namespace) -> int:
    """``sdmnet experiment ablation``."""
    seeds = args.seeds if args.seeds else ([args.seed] if args.seed is not None else None)
    run_ablation(
        args.data,
        args.out,
        preset=args.preset,
        hand=args.hand,
        iterations=args.iterations,
        perceptual=args.perceptual,
        seeds=seeds,
        vgg_path=args.vgg,
        device=args.device,
        variants=args.variants,
        boot=bootstrap_from_args(args),
    )
    print(Path(args.out) / "ablation.md")
    print(Path(args.out) / "table3.md")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet experiment`` with its ``ablation`` subcommand."""
    example = "sdmnet experiment ablation --data data/acrylic-cpu --preset cpu --seeds 0 1 --out runs/ablation"
    group = subparsers.add_parser(
        "experiment",
        help="experiments of the paper (ablation)",
        description="experiments of the paper (ablation)",
        epilog=f"example:\n  {example}",
        formatter_class=HelpFormatter,
    )
    inner = group.add_subparsers(title="experiments", metavar="EXPERIMENT")
    parser = add_command(
        inner,
        "ablation",
        ablation_command,
        help="perceptual loss x region strategy (2x2, same seeds and budget), scored with intervals",
        example=example,
        keeps_partial_output=True,
    )
    parser.add_argument("--data", required=True, help="simulated dataset (train split to train, test to score)")
    parser.add_argument("--preset", default="cpu", help="training preset (paper, cpu or a TOML file)")
    parser.add_argument("--hand", help="a hand dataset whose test split gives the SSIM and L1 columns")
    parser.add_argument(
        "--iterations", type=int_range(1, 100_000_000), help="override the preset's budget (the same for every run)"
    )
    parser.add_argument(
        "--perceptual",
        choices=("imagenet", "random"),
        help="perceptual weights where the term is on (default: preset's)",
    )
    seeds = parser.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=SEED, nargs="+", help="training seeds; every variant trains once per seed")
    seeds.add_argument("--seed", type=SEED, help="one training seed (same as --seeds S)")
    parser.add_argument(
        "--variants",
        nargs="+",
        default=list(VARIANTS),
        metavar="VARIANT",
        help=f"which variants to run ({', '.join(VARIANTS)}; default all four; --variants full --seeds 0 1 2 is a "
        "seed study of one config)",
    )
    parser.add_argument("--vgg", default="", help="path of vgg16-397923af.pth for the perceptual term")
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    add_bootstrap_arguments(parser)
    parser.add_argument("--out", required=True, help="output folder")


__all__ = [
    "PAPER_TABLE3",
    "REGIONS",
    "VARIANTS",
    "ablation_markdown",
    "paired_effects",
    "region_masks",
    "register",
    "run_ablation",
    "table3_markdown",
    "variant_configs",
]

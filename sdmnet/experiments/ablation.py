"""``sdmnet experiment ablation``: the perceptual loss x region strategy ablation (the paper's Table 3 and more).

All four combinations of the two switches, ``full`` (perceptual on, region on), ``no-region`` (perceptual on,
region off), ``no-perceptual`` (perceptual off, region on) and ``baseline`` (both off: the paper's PSMNet backbone
with the appearance, smoothness and left-right terms only), each trained from the same preset with the same
training seeds and iteration budget, and scored by :mod:`sdmnet.evaluation.run` on the same test split of ``--data``.
With ``--hand`` the reconstruction SSIM and L1 come from a ``hand`` dataset's test split (the paper's "true
vascular" columns).

Uncertainty (:mod:`sdmnet.evaluation.intervals`): every figure is given as the mean over seeds, the spread over
seeds (sd, min, max) and a 95 % two-level bootstrap interval (seeds and test samples resampled); the paired differences
(full - baseline, each switch's main effect averaged over the other switch, their interaction, every variant - the
least-squares plane oracle) pair seed i and sample j of one variant with seed i and sample j of the other.

Errors by region: ``vessel`` (labelled vessel pixels), ``border`` (the other labelled pixels in the left margin
``x < min_disp + max_disp`` that the warp cannot fill: what the region strategy leaves out of the loss) and
``rest``; their MAE and bad-1 are scored per sample like the masks, and ``ABL/error_regions/SAMPLE.png`` shows, per
variant, the |error| (mean over seeds) on each region.

Writes ``ABL/runs/VARIANT-seedS/`` (the runs), ``ABL/eval/VARIANT-seedS[-hand]/`` (the evaluations),
``ABL/ablation.md`` (the 2x2 tables, the paired differences), ``ABL/table3.md`` (full against baseline beside the
paper's figures), ``ABL/ablation.json``, ``ABL/error_regions/`` and the record of the folder (what the other commands
write too, so that they refuse it); an ``ABL`` that holds anything else (another command's results, a training run,
the user's files) is refused before anything trains. A second call resumes unfinished runs and
reuses finished ones, but only a run whose ``config.json`` records this call's config (the budget may grow, the
logging intervals and ``recompute`` may change, ``precision = "auto"`` keeps the run's) and, in ``training_pairs``
and ``validation_pairs``, the pairs ``--data`` gives now (its training split after the same validation hold-out),
by content and in order, as a resume checks them. Any other run is stale: the call stops, before it trains or
writes anything, with one line naming the run and what differs; ``--overwrite`` discards the stale runs (and their
evaluations) and trains them again (those checks are :mod:`sdmnet.experiments.reuse`'s).

This module trains, scores and writes; the spreads, paired effects and markdown are :mod:`sdmnet.experiments.report`'s,
the region masks and error maps :mod:`sdmnet.experiments.regions`'s.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from phantom.common.config import UserError
from phantom.common.files import atomic_write_json, atomic_write_text
from render.formats import read_pfm
from sdmnet.data.masks import MASK_NAMES
from sdmnet.data.pairs import find_pairs
from sdmnet.evaluation.figures import write_rgb
from sdmnet.evaluation.intervals import (
    INTERVAL_DEFINITIONS,
    Bootstrap,
    bootstrap_interval,
    figure_matrix,
)
from sdmnet.evaluation.methods import load_checkpoint_method
from sdmnet.evaluation.run import evaluate
from sdmnet.evaluation.scoring import clean
from sdmnet.experiments.regions import (
    REGION_DEFINITIONS,
    REGIONS,
    abs_error,
    region_figure,
    region_masks,
    region_scores,
)
from sdmnet.experiments.report import (
    PAPER_TABLE3,
    VARIANTS,
    ablation_markdown,
    paired_effects,
    table3_markdown,
    variant_summary,
)
from sdmnet.experiments.reuse import check_held_out, check_out, record_out, refuse_or_discard_stale
from sdmnet.provenance import PairHasher

if TYPE_CHECKING:
    from sdmnet.config import RunConfig

log = logging.getLogger(__name__)

FIGURE_SAMPLES = 4


def variant_configs(
    preset: str,
    iterations: int | None = None,
    perceptual: str | None = None,
    seed: int | None = None,
    vgg_path: str = "",
    precision: str | None = None,
) -> dict[str, Any]:
    """The run configs of the four variants: the same preset, seed and budget; only the two switches differ.

    Args:
        preset: ``paper``, ``cpu`` or a TOML file.
        iterations: the budget (None: the preset's).
        perceptual: the perceptual weights where the term is on (``imagenet`` or ``random``; None: the preset's,
            ``imagenet`` if the preset has it off).
        seed: the training seed (None: the preset's).
        vgg_path: path of the VGG16 weights for the perceptual term.
        precision: the training autocast (``auto``, ``float32``, ``bfloat16``; None: the preset's).

    Returns:
        ``{variant name: RunConfig}`` in the order of :data:`VARIANTS`.
    """
    from sdmnet.config import load_run_config, with_overrides

    base = load_run_config(preset)
    train: dict[str, Any] = {}
    model: dict[str, Any] = {} if precision is None else {"precision": precision}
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
        configs[name] = with_overrides(base, model=model, loss=loss, train=train)
    return configs


def train_variant(config: RunConfig, data: Path, run_dir: Path, device: str) -> Path:
    """Train one variant through :class:`sdmnet.training.train.Trainer`, resuming a run folder that has a checkpoint."""
    from sdmnet.training.train import Trainer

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
    precision: str | None = None,
    overwrite: bool = False,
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
        precision: the training autocast of every run (None: the preset's); each run's config.json records what
            was used, and scoring runs at the checkpoint's precision.
        overwrite: discard stale runs (another config, or trained on other pairs; see the module docstring) and
            train them again, instead of stopping.

    Returns:
        The ``ablation.json`` document.

    Raises:
        sdmnet.experiments.reuse.StaleRunError: a run folder to reuse is stale and ``overwrite`` is off (nothing
            is written).
    """
    data, out = Path(data), Path(out)
    boot = boot or Bootstrap()
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or not variants:
        raise UserError(f"--variants {' '.join(variants)}: allowed are {', '.join(VARIANTS)}")
    if len(set(variants)) != len(variants):  # a variant twice would be one run scored as two
        raise UserError(f"--variants {' '.join(variants)}: every variant must appear once")
    if seeds is not None and len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds {' '.join(map(str, seeds))}: every seed must appear once")
    check_out(out)
    seed_list = list(seeds) if seeds else [None]
    configs_by_seed = [variant_configs(preset, iterations, perceptual, s, vgg_path, precision) for s in seed_list]
    seed_list = [c["full"].train.seed for c in configs_by_seed]
    first = configs_by_seed[0]["full"]
    weights = [configs_by_seed[0][v].loss.perceptual for v in variants if VARIANTS[v][0]]  # where the term is on
    if vgg_path and "imagenet" not in weights:
        has = f"--perceptual {weights[0]}" if weights else "the perceptual term off in every variant of --variants"
        raise UserError(f"--vgg {vgg_path}: ImageNet VGG16 weights, which only --perceptual imagenet loads ({has})")
    for folder in (data, *(() if hand is None else (hand,))):  # refuse unusable data before any training
        find_pairs(folder, "test", skip_hint=False)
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
    samples = [ref.load() for ref in find_pairs(data, "test", skip_hint=False).pairs]
    unlabelled = [s.name for s in samples if s.disp is None]
    if not samples or unlabelled:
        raise UserError(f"{data}/test: the ablation needs labelled test samples (none or unlabelled: {unlabelled})")
    plan = [
        (out / "runs" / f"{name}-seed{seed}", configs[name])
        for name in variants
        for seed, configs in zip(seed_list, configs_by_seed, strict=True)
    ]
    hashes = PairHasher()
    check_held_out(plan, data, None if hand is None else Path(hand), hashes)
    refuse_or_discard_stale(plan, data, out, overwrite, hashes)
    record_out(out)  # from here on the folder is an ablation's, resumable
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
            evals.append(
                {
                    "seed": seed,
                    "run": str(run_dir),
                    "eval": str(eval_dir),
                    "mean": ev["mean"],
                    "flat_map_check": ev.get("flat_map_check"),
                }
            )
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
    figures = {f"{sample.name}.png" for sample in samples[:FIGURE_SAMPLES]}
    for old in sorted((out / "error_regions").glob("*.png")):  # figures of test samples this call does not have
        if old.name not in figures:
            old.unlink()
    for sample, i in zip(samples[:FIGURE_SAMPLES], range(FIGURE_SAMPLES), strict=False):
        errors = {name: mean_errors[name][i] for name in variants}
        regions = region_masks(sample.disp, sample.vessel, first.model.margin_px)
        write_rgb(out / "error_regions" / f"{sample.name}.png", region_figure(sample.name, errors, regions, error_max))
    atomic_write_json(out / "ablation.json", doc)
    atomic_write_text(out / "ablation.md", ablation_markdown(doc))
    atomic_write_text(out / "table3.md", table3_markdown(doc))
    record_out(out)
    return doc


def _mean(values: Sequence[float | None]) -> float | None:
    kept = [v for v in values if v is not None]
    return float(np.mean(kept)) if kept else None


__all__ = [
    "PAPER_TABLE3",
    "REGIONS",
    "VARIANTS",
    "ablation_markdown",
    "paired_effects",
    "region_masks",
    "run_ablation",
    "table3_markdown",
    "variant_configs",
]

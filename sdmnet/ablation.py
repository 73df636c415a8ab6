"""``sdmnet experiment ablation``: the paper's Table 3 on our data, the full loss against the baseline.

Two SDMNet runs from the same preset, seed and iteration budget: ``full`` (perceptual loss and region strategy,
as the preset sets them) and ``baseline`` (``perceptual = "off"``, ``region = false``: the paper's PSMNet
backbone with the appearance, smoothness and left-right terms only). Both are evaluated by
:mod:`sdmnet.evaluate` on the test split of ``--data`` (the simulated MAE of Table 3) and, with ``--hand``, on
the test split of a ``hand`` dataset for the reconstruction SSIM and L1 (the paper's "true vascular" columns,
measured there on real hands without labels). Without ``--hand`` the SSIM and L1 of ``--data`` are reported and
the table says so.

Writes ``ABL/{full,baseline}/`` (the runs), ``ABL/eval/{full,baseline}[-hand]/`` (the evaluations),
``ABL/table3.md`` and ``ABL/ablation.json``, including which perceptual weights the full run used. A second
call resumes unfinished runs and reuses finished ones.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from phantom.common.cli import HelpFormatter, add_command
from phantom.common.files import atomic_write_json, atomic_write_text
from sdmnet.evaluate import evaluate
from sdmnet.methods import load_checkpoint_method
from sdmnet.report import fmt_figure

log = logging.getLogger(__name__)

PAPER_TABLE3 = {
    "full": {"mae_px": 0.45, "ssim": 0.332, "l1": 4.80},
    "baseline": {"mae_px": 1.02, "ssim": 0.254, "l1": 5.25},
}


def variant_configs(
    preset: str,
    iterations: int | None = None,
    perceptual: str | None = None,
    seed: int | None = None,
    vgg_path: str = "",
):
    """The ``full`` and ``baseline`` run configs: the same preset, seed and budget; only the two switches differ."""
    from sdmnet.config import load_run_config, with_overrides

    base = load_run_config(preset)
    train: dict[str, Any] = {}
    if iterations is not None:
        train["iterations"] = iterations
    if seed is not None:
        train["seed"] = seed
    full_loss: dict[str, Any] = {"region": True}
    if perceptual is not None:
        full_loss["perceptual"] = perceptual
    if (perceptual or base.loss.perceptual) == "off":
        full_loss["perceptual"] = "imagenet"
    if vgg_path:
        full_loss["vgg_path"] = vgg_path
    full = with_overrides(base, loss=full_loss, train=train)
    baseline = with_overrides(base, loss={"perceptual": "off", "region": False}, train=train)
    return {"full": full, "baseline": baseline}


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


def table3_markdown(doc: dict) -> str:
    """The Table 3 analogue beside the paper's figures."""
    rec_source = "hand test split" if doc["hand"] else f"{doc['data']} test split (no --hand data given)"
    lines = [
        "# Table 3 analogue: perceptual loss and region strategy",
        "",
        f"Data: {doc['data']} (test split, {doc['samples']} samples); preset {doc['preset']}; seed {doc['seed']}; "
        f"{doc['iterations']} iterations each.",
        f"Perceptual weights of the full run: {doc['perceptual']}.",
        f"SSIM and L1 (0-255 grey scale) of the reconstruction, section 5.4, on the {rec_source}.",
        "",
        "| P-loss and region | simulated MAE px (all) | MAE px (nocc) | MAE px (vessel) | bad-1 % (all) | SSIM | L1 |"
        " paper MAE | paper SSIM | paper L1 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, label in (("full", "Yes"), ("baseline", "No")):
        row = doc["variants"][name]
        paper = PAPER_TABLE3[name]
        lines.append(
            f"| {label} | {fmt_figure(row['mae_all_px'])} | {fmt_figure(row['mae_nocc_px'])} | "
            f"{fmt_figure(row['mae_vessel_px'])} | {fmt_figure(row['bad_1_all_pct'])} | {fmt_figure(row['ssim'])} | "
            f"{fmt_figure(row['l1'])} | {paper['mae_px']} | {paper['ssim']} | {paper['l1']} |"
        )
    flat = doc.get("reference_flat") or {}
    if flat:
        lines += [
            "",
            "Oracle reference, not a method: a flat map at each sample's label median scores MAE "
            + ", ".join(f"{fmt_figure(v.get('mae_px'))} px ({k})" for k, v in flat.items())
            + "; a method below that has resolved the scene's relief.",
        ]
    full, base = doc["variants"]["full"], doc["variants"]["baseline"]
    if full["mae_all_px"] is not None and base["mae_all_px"] is not None:
        verdict = "beats" if full["mae_all_px"] < base["mae_all_px"] else "does NOT beat"
        lines += ["", f"The full loss {verdict} the baseline on simulated MAE (all labelled pixels)."]
    return "\n".join(lines) + "\n"


def run_ablation(
    data: str | Path,
    out: str | Path,
    *,
    preset: str = "cpu",
    hand: str | Path | None = None,
    iterations: int | None = None,
    perceptual: str | None = None,
    seed: int | None = None,
    vgg_path: str = "",
    device: str = "cpu",
) -> dict:
    """Train both variants, evaluate them, write ``table3.md`` and ``ablation.json``; return the document."""
    data, out = Path(data), Path(out)
    configs = variant_configs(preset, iterations, perceptual, seed, vgg_path)
    doc: dict[str, Any] = {
        "data": str(data),
        "hand": None if hand is None else str(hand),
        "preset": preset,
        "seed": configs["full"].train.seed,
        "iterations": configs["full"].train.iterations,
        "variants": {},
    }
    for name, config in configs.items():
        run_dir = out / name
        ckpt = train_variant(config, data, run_dir, device)
        method = load_checkpoint_method(ckpt, device, name=name)
        ev = evaluate(data, "test", method, out / "eval" / name)
        masks = ev["mean"]["masks"]
        row = {
            "run": str(run_dir),
            "loss": {"perceptual": config.loss.perceptual, "region": config.loss.region, "w_p": config.loss.w_p},
            "perceptual_network": perceptual_note(run_dir),
            "mae_all_px": masks.get("all", {}).get("mae_px"),
            "mae_nocc_px": masks.get("nocc", {}).get("mae_px"),
            "mae_vessel_px": masks.get("vessel", {}).get("mae_px"),
            "bad_1_all_pct": masks.get("all", {}).get("bad_1_pct"),
            "ssim": ev["mean"]["reconstruction"].get("ssim"),
            "l1": ev["mean"]["reconstruction"].get("l1"),
        }
        doc["samples"] = len(ev["samples"])
        doc["reference_flat"] = ev["mean"].get("reference_flat")
        if hand is not None:
            ev_hand = evaluate(hand, "test", method, out / "eval" / f"{name}-hand")
            row.update(
                ssim=ev_hand["mean"]["reconstruction"].get("ssim"), l1=ev_hand["mean"]["reconstruction"].get("l1")
            )
        doc["variants"][name] = row
    doc["perceptual"] = doc["variants"]["full"]["perceptual_network"]
    doc["paper"] = PAPER_TABLE3
    atomic_write_json(out / "ablation.json", doc)
    atomic_write_text(out / "table3.md", table3_markdown(doc))
    return doc


def ablation_command(args: argparse.Namespace) -> int:
    """``sdmnet experiment ablation``."""
    run_ablation(
        args.data,
        args.out,
        preset=args.preset,
        hand=args.hand,
        iterations=args.iterations,
        perceptual=args.perceptual,
        seed=args.seed,
        vgg_path=args.vgg,
        device=args.device,
    )
    print(Path(args.out) / "table3.md")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet experiment`` with its ``ablation`` subcommand."""
    group = subparsers.add_parser(
        "experiment",
        help="experiments of the paper (ablation)",
        description="experiments of the paper (ablation)",
        epilog="example:\n  sdmnet experiment ablation --data data/acrylic-cpu --preset cpu --out runs/ablation",
        formatter_class=HelpFormatter,
    )
    inner = group.add_subparsers(title="experiments", metavar="EXPERIMENT")
    parser = add_command(
        inner,
        "ablation",
        ablation_command,
        help="Table 3: train with and without perceptual loss + region strategy (same seed and budget), evaluate",
        example="sdmnet experiment ablation --data data/acrylic-cpu --preset cpu --out runs/ablation",
    )
    parser.add_argument("--data", required=True, help="simulated dataset (train split to train, test to score)")
    parser.add_argument("--preset", default="cpu", help="training preset (paper, cpu or a TOML file)")
    parser.add_argument("--hand", help="a hand dataset whose test split gives the SSIM and L1 columns")
    parser.add_argument("--iterations", type=int, help="override the preset's budget (the same for both runs)")
    parser.add_argument(
        "--perceptual", choices=("imagenet", "random"), help="perceptual weights of the full run (default: preset's)"
    )
    parser.add_argument("--seed", type=int, help="override the preset's seed (the same for both runs)")
    parser.add_argument("--vgg", default="", help="path of vgg16-397923af.pth for the full run's perceptual term")
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    parser.add_argument("--out", required=True, help="output folder")


__all__ = ["PAPER_TABLE3", "register", "run_ablation", "table3_markdown", "variant_configs"]

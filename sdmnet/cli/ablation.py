"""``sdmnet experiment ablation``: declares the arguments; calls :func:`sdmnet.experiments.ablation.run_ablation`."""

from __future__ import annotations

import argparse
from pathlib import Path

from phantom.common.cli import SEED, HelpFormatter, add_command, add_subcommands, int_range, path_arguments
from sdmnet.cli.options import (
    add_bootstrap_arguments,
    add_perceptual_argument,
    add_preset_argument,
    add_vgg_argument,
    bootstrap_from_args,
)
from sdmnet.config import PRECISION_CHOICES, TRAIN_PRECISION_HELP
from sdmnet.experiments.ablation import run_ablation
from sdmnet.experiments.report import VARIANTS


def ablation_command(args: argparse.Namespace) -> int:
    """``sdmnet experiment ablation``: train and score the variants, print where the tables are."""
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
        precision=args.precision,
        overwrite=args.overwrite,
    )
    print(Path(args.out) / "ablation.md")
    print(Path(args.out) / "table3.md")
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """Register ``sdmnet experiment`` with its ``ablation`` subcommand; returns the group's subcommands."""
    example = "sdmnet experiment ablation --data data/acrylic-cpu --preset cpu_paper --seeds 0 1 --out runs/ablation"
    group = subparsers.add_parser(
        "experiment",
        help="experiments: the paper's ablation, time to accuracy, photometric offset, proxy labels",
        description="experiments: the paper's ablation (ablation), validation MAE against minutes (time-to-accuracy), "
        "how far the images' evidence sits from the labels (photometric-offset), how good a recipe's proxy labels "
        "are (proxy-labels)",
        epilog=f"example:\n  {example}",
        formatter_class=HelpFormatter,
    )
    inner = add_subcommands(group, "experiments", "EXPERIMENT")
    parser = add_command(
        inner,
        "ablation",
        ablation_command,
        help="perceptual loss x region strategy (2x2, same seeds and budget), scored with intervals",
        example=example,
        keeps_partial_output=True,
    )
    parser.add_argument("--data", required=True, help="simulated dataset (train split to train, test to score)")
    add_preset_argument(
        parser,
        "training preset (the paper's 2x2 needs a perceptual term: cpu_paper, paper or a TOML file)",
        default="cpu_paper",
    )
    parser.add_argument("--hand", help="a hand dataset whose test split gives the SSIM and L1 columns")
    path_arguments(parser, data="a dataset folder", hand="a dataset folder")
    parser.add_argument(
        "--iterations", type=int_range(1, 100_000_000), help="override the preset's budget (the same for every run)"
    )
    add_perceptual_argument(
        parser, ("imagenet", "random"), "perceptual weights where the term is on (default: preset's)"
    )
    seeds = parser.add_mutually_exclusive_group()
    seeds.add_argument(
        "--seeds",
        type=SEED,
        nargs="+",
        help="training seeds; every variant trains once per seed (default: the preset's seed)",
    )
    seeds.add_argument("--seed", type=SEED, help="one training seed (same as --seeds S)")
    parser.add_argument(
        "--variants",
        nargs="+",
        default=list(VARIANTS),
        metavar="VARIANT",
        help=f"which variants to run ({', '.join(VARIANTS)}; default all four; --variants full --seeds 0 1 2 is a "
        "seed study of one config)",
    )
    add_vgg_argument(parser, "path of vgg16-397923af.pth for the perceptual term")
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    parser.add_argument("--precision", choices=PRECISION_CHOICES, help=f"every run's training {TRAIN_PRECISION_HELP}")
    add_bootstrap_arguments(parser)
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="discard the runs under OUT/runs (and their evaluations) trained with another config or on other "
        "training pairs, and train them again (default: stop with one line naming the run)",
    )
    return inner

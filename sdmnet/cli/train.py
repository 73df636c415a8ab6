"""``sdmnet train``: the thin command over :class:`sdmnet.training.train.Trainer` (torch is imported when it runs)."""

from __future__ import annotations

import argparse
import logging

from phantom.common.cli import SEED, add_command, float_range, int_range, path_arguments
from phantom.common.config import UserError
from sdmnet.cli.options import add_perceptual_argument, add_preset_argument, add_vgg_argument
from sdmnet.config import PRECISION_CHOICES, RECOMPUTE_CHOICES, TRAIN_PRECISION_HELP

log = logging.getLogger("veinstereo.sdmnet")


def _perceptual_source(args: argparse.Namespace) -> str:
    """Where the run's perceptual setting came from, as a refusal names it."""
    if args.no_perceptual:
        return "--no-perceptual"
    return "--perceptual" if args.perceptual else f"the preset's loss.perceptual ({args.preset})"


def train_command(args: argparse.Namespace) -> int:
    """Build the run config from the preset and the overrides, then train."""
    from sdmnet.config import load_run_config, with_overrides
    from sdmnet.training.train import Trainer

    config = load_run_config(args.preset)
    loss: dict = {}
    train: dict = {}
    model: dict = {}
    augment: dict = {"enabled": True} if args.augment else {}
    if args.prefilter_sigma is not None:
        model["prefilter_sigma_px"] = args.prefilter_sigma
    if args.precision is not None:
        model["precision"] = args.precision
    if args.recompute is not None:
        model["recompute"] = args.recompute
    if args.val_every is not None:
        train["val_every"] = args.val_every
    if args.perceptual:
        loss["perceptual"] = args.perceptual
    if args.no_perceptual:
        loss["perceptual"] = "off"
    if args.no_region:
        loss["region"] = False
    if args.vgg:
        loss["vgg_path"] = args.vgg
    if args.iterations is not None:
        train["iterations"] = args.iterations
    if args.seed is not None:
        train["seed"] = args.seed
    config = with_overrides(config, loss=loss, train=train, model=model, augment=augment)
    if args.vgg and config.loss.perceptual != "imagenet":  # the file would be ignored
        raise UserError(
            f"--vgg {args.vgg}: ImageNet VGG16 weights, which only --perceptual imagenet loads "
            f"({_perceptual_source(args)}: {config.loss.perceptual!r})"
        )
    trainer = Trainer(
        config,
        args.data,
        args.out,
        device=args.device,
        resume=args.resume,
        progress=True,
        val_dir=args.val,
        left=args.left,
        right=args.right,
        skip_bad=args.skip_bad,
        loader=args.loader,
        workers=args.workers,
        cache_pairs=args.cache_pairs,
    )
    log.info(
        "%d training pairs (%d left out), validation: %s",
        len(trainer.data),
        len(trainer.skipped),
        trainer.split.source,
    )
    ckpt = trainer.train()
    last = trainer.records[-1] if trainer.records else {}
    log.info("trained to iteration %d, last loss %.4f", trainer.iteration, last.get("total", float("nan")))
    if trainer.best is not None:
        log.info(
            "best validation loss %.4f at iteration %d: %s",
            trainer.best["val_total"],
            trainer.best["iteration"],
            trainer.best_path,
        )
    print(ckpt)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet train``."""
    parser = add_command(
        subparsers,
        "train",
        train_command,
        help="train SDMNet self-supervised on the left/right images of a dataset (labels are never read)",
        example="sdmnet train --data data/acrylic-cpu --preset cpu --out runs/sdmnet-cpu\n"
        "  sdmnet train --left rig/left --right rig/right --preset cpu --augment --out runs/rig",
        keeps_partial_output=True,
    )
    parser.add_argument(
        "--data",
        help="dataset folder, any layout: ours (DIR/train/NNNNN/), DIR/left + DIR/right, KITTI 2012/2015, "
        "KITTI raw (DATE/DRIVE_sync/image_02/data), Middlebury 2014 scene folders",
    )
    parser.add_argument("--left", help="folder of left images, matched by file name with --right")
    parser.add_argument("--right", help="folder of right images")
    parser.add_argument(
        "--val", help="folder of validation pairs (any layout); default: the data's val split, else held-out pairs"
    )
    parser.add_argument(
        "--val-every",
        type=int_range(0),
        default=None,
        help="validate every N iterations (0 = never; default: the preset's)",
    )
    parser.add_argument("--skip-bad", action="store_true", help="leave out unreadable/unmatched pairs (logged)")
    parser.add_argument("--augment", action="store_true", help="photometric augmentation (the preset's [augment])")
    parser.add_argument(
        "--prefilter-sigma",
        type=float_range(0.0, 16.0),
        default=None,
        help="Gaussian pre-filter of the inputs in px, paper 5.4 (default: the preset's)",
    )
    parser.add_argument("--precision", choices=PRECISION_CHOICES, default=None, help=TRAIN_PRECISION_HELP)
    parser.add_argument(
        "--loader",
        choices=["auto", "stream", "memory"],
        default="auto",
        help="read pairs on demand (stream), or all up front (memory); auto: memory when the pairs' float32 size "
        "is under 2 GiB (from the image headers), else stream",
    )
    parser.add_argument("--workers", type=int_range(0, 64), default=2, help="worker processes of the streaming loader")
    parser.add_argument(
        "--cache-pairs", type=int_range(1, 100_000), default=4, help="decoded pairs each loader process keeps"
    )
    add_preset_argument(parser, "'paper', 'cpu' (our recipe), 'cpu_paper' or a TOML file with [model] [loss] [train]")
    parser.add_argument("--out", required=True, help="run folder: ckpt.pt, config.json, log.jsonl, loss_curve.png")
    images = "a folder of images"
    path_arguments(parser, data="a dataset folder", left=images, right=images, val="a folder of validation pairs")
    parser.add_argument("--no-perceptual", action="store_true", help="ablation: drop the perceptual term")
    parser.add_argument("--no-region", action="store_true", help="ablation: constrain all pixels (no region strategy)")
    add_perceptual_argument(
        parser,
        ("imagenet", "random", "off"),
        "VGG16 of the perceptual term (default: the preset's). 'imagenet' reads vgg16-397923af.pth from --vgg, "
        "else $VEINSTEREO_VGG16, else torch.hub.get_dir()/checkpoints/; 'random' is a seeded random VGG16",
    )
    add_vgg_argument(parser, "path of vgg16-397923af.pth (else $VEINSTEREO_VGG16, hub cache)")
    parser.add_argument(
        "--iterations", type=int_range(1, 100_000_000), default=None, help="override the preset's iteration budget"
    )
    parser.add_argument("--seed", type=SEED, default=None, help="override the preset's seed")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its ckpt.pt")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    parser.add_argument(
        "--recompute",
        choices=list(RECOMPUTE_CHOICES),
        default=None,
        help="activation checkpointing (default: the preset's): 'volume' recomputes the cost volume and the 3D "
        "stages in the backward pass instead of keeping their activations, 'all' also the 2D feature stages, "
        "trading time for memory with the same gradients to float rounding; a resume may switch it",
    )

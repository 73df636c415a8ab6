"""``sdmnet train``: the thin command over :class:`sdmnet.train.Trainer` (torch is imported when it runs)."""

from __future__ import annotations

import argparse
import logging

from phantom.common.cli import add_command

log = logging.getLogger("veinstereo.sdmnet")


def train_command(args: argparse.Namespace) -> int:
    """Build the run config from the preset and the overrides, then train."""
    from sdmnet.config import load_run_config, with_overrides
    from sdmnet.train import Trainer

    config = load_run_config(args.preset)
    loss: dict = {}
    train: dict = {}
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
    config = with_overrides(config, loss=loss, train=train)
    trainer = Trainer(config, args.data, args.out, device=args.device, resume=args.resume, progress=True)
    ckpt = trainer.train()
    last = trainer.records[-1] if trainer.records else {}
    log.info("trained to iteration %d, last loss %.4f", trainer.iteration, last.get("total", float("nan")))
    print(ckpt)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet train``."""
    parser = add_command(
        subparsers,
        "train",
        train_command,
        help="train SDMNet self-supervised on the left/right images of a dataset (labels are never read)",
        example="sdmnet train --data data/acrylic-cpu --preset cpu --out runs/sdmnet-cpu",
    )
    parser.add_argument("--data", required=True, help="dataset folder (DIR/train/NNNNN/ or a folder of samples)")
    parser.add_argument("--preset", default="cpu", help="'paper', 'cpu' or a TOML file with [model] [loss] [train]")
    parser.add_argument("--out", required=True, help="run folder: ckpt.pt, config.json, log.jsonl, loss_curve.png")
    parser.add_argument("--no-perceptual", action="store_true", help="ablation: drop the perceptual term")
    parser.add_argument("--no-region", action="store_true", help="ablation: constrain all pixels (no region strategy)")
    parser.add_argument(
        "--perceptual",
        choices=["imagenet", "random", "off"],
        default=None,
        help="VGG16 of the perceptual term (default: the preset's). 'imagenet' reads vgg16-397923af.pth from --vgg, "
        "else $VEINSTEREO_VGG16, else torch.hub.get_dir()/checkpoints/; 'random' is a seeded random VGG16",
    )
    parser.add_argument("--vgg", default="", help="path of vgg16-397923af.pth (else $VEINSTEREO_VGG16, hub cache)")
    parser.add_argument("--iterations", type=int, default=None, help="override the preset's iteration budget")
    parser.add_argument("--seed", type=int, default=None, help="override the preset's seed")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its ckpt.pt")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")

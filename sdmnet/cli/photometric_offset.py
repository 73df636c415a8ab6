"""``sdmnet experiment photometric-offset``: declares the arguments; calls
:func:`sdmnet.experiments.photometric_offset.run_photometric_offset`."""

from __future__ import annotations

import argparse
from pathlib import Path

from phantom.common.cli import add_command, float_range, path_arguments
from sdmnet.cli.options import CHECKPOINT
from sdmnet.experiments.photometric_offset import run_photometric_offset


def photometric_offset_command(args: argparse.Namespace) -> int:
    """``sdmnet experiment photometric-offset``: write the table, JSON and figure, print the table and the paths."""
    _, table = run_photometric_offset(
        args.data,
        args.out,
        args.split,
        reach_px=args.reach,
        step_px=args.step,
        sigma_px=args.sigma,
        checkpoint=args.checkpoint,
    )
    print(table, end="")
    for name in ("photometric_offset.md", "photometric_offset.png", "photometric_offset.json"):
        print(Path(args.out) / name)
    return 0


def register(inner: argparse._SubParsersAction) -> None:
    """Register ``photometric-offset`` among the ``sdmnet experiment`` subcommands."""
    parser = add_command(
        inner,
        "photometric-offset",
        photometric_offset_command,
        help="per labelled pair, the shift of the label map at which the warped images match best (the images' "
        "own evidence against the labels)",
        example="sdmnet experiment photometric-offset --data data/acrylic-cpu --split val --out runs/offset",
    )
    parser.add_argument("--data", required=True, metavar="DATA", help="a labelled dataset (any layout sdmnet reads)")
    parser.add_argument("--split", default="val", help="its split to measure")
    parser.add_argument("--reach", type=float, default=3.0, metavar="PX", help="offsets span [-PX, +PX]")
    parser.add_argument("--step", type=float, default=0.125, metavar="PX", help="spacing of the offsets")
    parser.add_argument(
        "--sigma", type=float_range(0.0, 64.0), default=2.0, metavar="PX", help="the low-pass cost's Gaussian blur"
    )
    parser.add_argument(
        "--checkpoint", metavar="RUN", help="also score this SDMNet run's maps with both costs, against the labels'"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    path_arguments(parser, data="a dataset folder", checkpoint=CHECKPOINT)

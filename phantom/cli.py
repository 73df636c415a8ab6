"""``vein-factory phantom``: declares the command's arguments and calls :func:`phantom.generate.write_phantom`."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from phantom.common.cli import SEED, add_command

log = logging.getLogger("veinstereo")


def phantom_command(args: argparse.Namespace) -> int:
    """``vein-factory phantom``: generate a phantom and write its metadata and meshes."""
    from phantom.generate import load_phantom_config, write_phantom

    config = load_phantom_config(args.scene)
    out = write_phantom(config, seed=args.seed, out_dir=Path(args.out))
    log.info("phantom written to %s", out)
    print(out)
    return 0


def register_phantom(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``phantom`` subcommand."""
    parser = add_command(
        subparsers,
        "phantom",
        phantom_command,
        help="build a vein phantom (vessels, background, slab or tissue) and write phantom.json and PLY meshes",
        example="vein-factory phantom --scene scenes/acrylic.toml --seed 7 --out runs/phantom7",
    )
    parser.add_argument("--scene", required=True, help="scene preset (a TOML file or a name in scenes/)")
    parser.add_argument("--seed", type=SEED, default=0, help="random seed of the phantom")
    parser.add_argument("--out", required=True, help="output folder")

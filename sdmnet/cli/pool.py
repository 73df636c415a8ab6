"""``sdmnet pool``: declares the command's arguments and calls :func:`sdmnet.evaluation.pool.pool`."""

from __future__ import annotations

import argparse
import logging

from phantom.common.cli import add_command, path_arguments
from sdmnet.cli.options import add_bootstrap_arguments, bootstrap_from_args
from sdmnet.evaluation.pool import pool, pool_warnings, write_pooled
from sdmnet.evaluation.pool_checks import read_comparison

log = logging.getLogger("sdmnet.evaluation.pool")


def pool_command(args: argparse.Namespace) -> int:
    """``sdmnet pool``: pool the comparison folders, warn of runs no better than a flat map, print the outputs."""
    comparisons = [read_comparison(folder) for folder in args.comparisons]
    doc = pool(comparisons, bootstrap_from_args(args), args.methods)
    written = write_pooled(doc, args.out)
    for warning in pool_warnings(doc):
        log.warning("%s", warning)
    for path in written:
        print(path)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet pool``."""
    parser = add_command(
        subparsers,
        "pool",
        pool_command,
        help="pool several `sdmnet compare` folders (one per training seed, same methods and split): means over "
        "seeds and samples with two-level intervals, paired differences (pooled.md, pooled.json, pooled.png)",
        example="sdmnet pool runs/cmp-seed0 runs/cmp-seed1 runs/cmp-seed2 --out runs/pooled",
    )
    parser.add_argument("comparisons", nargs="+", metavar="CMP", help="folders written by sdmnet compare")
    parser.add_argument(
        "--methods",
        nargs="+",
        metavar="NAME",
        help="pool only these methods, in this order (default: all of the "
        "first comparison's; the first is the reference of the paired differences)",
    )
    add_bootstrap_arguments(parser)
    parser.add_argument("--out", required=True, help="output folder")
    path_arguments(parser, comparisons="a folder written by sdmnet compare")

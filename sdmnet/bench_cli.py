"""``sdmnet bench``: declares the command's arguments and calls :func:`sdmnet.bench.run_bench`."""

from __future__ import annotations

import argparse

from phantom.common.cli import add_command
from sdmnet.bench import SHAPES, report, run_bench
from sdmnet.config import RECOMPUTE_CHOICES


def bench_command(args: argparse.Namespace) -> int:
    """``sdmnet bench``: measure and print the table (and write it as JSON with ``--out``)."""
    rows = run_bench(
        args.presets,
        args.precision,
        args.recompute,
        steps=args.steps,
        perceptual=args.perceptual,
        threads=args.threads,
    )
    report(rows, args.perceptual, args.out or None)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet bench``."""
    parser = add_command(
        subparsers,
        "bench",
        bench_command,
        help="time a training step and an inference, and measure peak memory and parameters, at paper and cpu shapes",
        example="sdmnet bench --presets paper cpu --precision float32 bfloat16",
    )
    parser.add_argument("--presets", nargs="+", default=["paper", "cpu"], choices=sorted(SHAPES))
    parser.add_argument(
        "--precision", nargs="+", default=["bfloat16"], choices=["float32", "bfloat16"], help="autocast dtype"
    )
    parser.add_argument(
        "--recompute",
        nargs="+",
        default=["preset"],
        choices=["preset", *RECOMPUTE_CHOICES],
        help="activation checkpointing in training ('preset': the preset's own setting)",
    )
    parser.add_argument("--steps", type=int, default=0, help="timed steps (0: 1 at paper shape, 2 at cpu shape)")
    parser.add_argument("--perceptual", default="random", choices=["random", "off"], help="perceptual network")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--out", default="", help="also write the figures as JSON here")

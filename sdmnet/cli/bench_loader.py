"""``sdmnet bench-loader``: declares the command's arguments and calls :func:`sdmnet.bench.loader.bench_loaders`."""

from __future__ import annotations

import argparse
from pathlib import Path

from phantom.common.cli import add_command, int_range, path_arguments
from phantom.common.files import OutputPathError, check_output_path, dataset_holding, json_with_keys
from sdmnet.bench.loader import RESULT_KEYS, bench_loaders
from sdmnet.cli.options import add_preset_argument


def check_work_folder(work: str | None) -> None:
    """Refuse, before anything is generated, a ``--work`` the pairs cannot go to, as an ``--out`` is refused.

    The pairs go to ``WORK/pairsN/left`` and ``right``: a file in the way failed as ``WORK/pairs2/left: Not a
    directory`` once measuring began, and a dataset's root, split or sample folder was filled with generated pairs
    among its own files (a dataset's pairs are never what this command measures: it generates its own).

    Raises:
        OutputPathError: one line naming ``--work``, the path and what is allowed.
    """
    if work is None:  # an empty one never reaches here: run_main refuses it (path_arguments)
        return
    check_output_path(work, "--work", kind="folder")
    root = dataset_holding(work)
    if root is not None:
        raise OutputPathError(
            f"--work {work}: is inside {root}, a dataset (manifest.json); choose another --work, outside the dataset, "
            "so that the generated pairs are not written among its files"
        )


def bench_loader_command(args: argparse.Namespace) -> int:
    """``sdmnet bench-loader``: measure and print the figures (and write them as JSON with ``--json``)."""
    check_work_folder(args.work)
    if args.json:  # before the measurement, not after it; only an earlier --json of this command is replaced
        check_output_path(args.json, "--json", kind="file", earlier=json_with_keys(*RESULT_KEYS))
    results = bench_loaders(
        Path(args.work) if args.work is not None else None,
        args.pairs,
        height=args.height,
        width=args.width,
        crop=(args.crop[0], args.crop[1]),
        workers=args.workers,
        batches=args.batches,
        preset=args.preset,
        iterations=args.iterations,
        rounds=args.rounds,
    )
    if args.json:
        from phantom.common.files import atomic_write_json

        atomic_write_json(args.json, results)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet bench-loader``."""
    parser = add_command(
        subparsers,
        "bench-loader",
        bench_loader_command,
        help="peak memory of the streaming and in-memory training loaders for N generated pairs, and their "
        "training speed side by side",
        example="sdmnet bench-loader --pairs 100 1000 --work /tmp/bench-pairs",
    )
    parser.add_argument(
        "--pairs", type=int_range(1, 1_000_000), nargs="+", default=[100, 1000], help="pair counts to measure"
    )
    parser.add_argument(
        "--height", type=int_range(16, 16384), default=375, help="generated image height in px (KITTI: 375)"
    )
    parser.add_argument(
        "--width", type=int_range(16, 16384), default=1242, help="generated image width in px (KITTI: 1242)"
    )
    parser.add_argument(
        "--crop", type=int_range(8, 16384), nargs=2, default=[128, 256], help="crop height and width of a batch"
    )
    parser.add_argument("--workers", type=int_range(0, 64), default=2, help="worker processes of the streaming loader")
    parser.add_argument(
        "--batches", type=int_range(1, 1_000_000), default=50, help="batches read in the memory measurement"
    )
    add_preset_argument(parser, "training preset of the speed measurement")
    parser.add_argument(
        "--iterations", type=int_range(1, 100_000), default=5, help="timed training iterations per round"
    )
    parser.add_argument("--rounds", type=int_range(1, 1000), default=2, help="rounds per loader (alternating)")
    parser.add_argument("--work", help="folder for the generated pairs (kept; default: a new temporary folder)")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    path_arguments(parser, work="a folder for the generated pairs", json="a JSON file to write")

"""``sdmnet``: train, benchmark, evaluate and measure with the self-supervised stereo network."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from phantom.common.cli import CommandParser, HelpFormatter, run_main


def build_parser() -> argparse.ArgumentParser:
    """The ``sdmnet`` parser with every subcommand registered (torch is imported when one runs)."""
    parser = CommandParser(
        prog="sdmnet",
        description="Self-supervised stereo matching (SDMNet): train, bench, eval, compare, pool, predict, measure.",
        epilog="example:\n  sdmnet train --data data/acrylic --preset cpu --out runs/sdmnet-cpu",
        formatter_class=HelpFormatter,
    )
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND")
    from sdmnet.bench import loader as loader_bench
    from sdmnet.cli import bench as bench_cli
    from sdmnet.cli import train as train_cli

    train_cli.register(subparsers)
    bench_cli.register(subparsers)
    loader_bench.register(subparsers)
    from sdmnet.cli import eval as eval_cli
    from sdmnet.evaluation import compare, pool
    from sdmnet.experiments import ablation
    from sdmnet.reconstruction import measure, predict

    eval_cli.register(subparsers)
    compare.register(subparsers)
    pool.register(subparsers)
    ablation.register(subparsers)
    predict.register(subparsers)
    measure.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sdmnet`` console script."""
    return run_main(build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())

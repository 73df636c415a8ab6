"""``sdmnet``: the command line of the self-supervised stereo network: train, bench, eval, compare, pool, predict.

This package owns every argument parser of ``sdmnet``: one module per command (``train``, ``bench``,
``bench_loader``, ``eval``, ``compare``, ``pool``, ``ablation``, ``time_to_accuracy``, ``photometric_offset``,
``proxy_labels``, ``predict``, ``measure``), each with a ``register(subparsers)`` that declares the command's
options and a ``*_command(args)`` that calls the library with the parsed values, and :mod:`sdmnet.cli.options`
for the options several commands share. It may import every sdmnet subpackage and ``phantom.common.cli`` (the
shared CLI plumbing); nothing outside it imports it, so the library modules take typed arguments and never see an
``argparse.Namespace``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from phantom.common.cli import CommandParser, HelpFormatter, add_subcommands, run_main


def build_parser() -> argparse.ArgumentParser:
    """The ``sdmnet`` parser with every subcommand registered (torch is imported when one runs)."""
    parser = CommandParser(
        prog="sdmnet",
        description="Self-supervised stereo matching (SDMNet): train, bench, eval, compare, pool, predict, measure.",
        epilog="example:\n  sdmnet train --data data/acrylic --preset cpu --out runs/sdmnet-cpu",
        formatter_class=HelpFormatter,
    )
    subparsers = add_subcommands(parser, "commands", "COMMAND")
    from sdmnet.cli import (
        ablation,
        bench,
        bench_loader,
        compare,
        measure,
        photometric_offset,
        pool,
        predict,
        proxy_labels,
        time_to_accuracy,
        train,
    )
    from sdmnet.cli import eval as eval_cli

    train.register(subparsers)
    bench.register(subparsers)
    bench_loader.register(subparsers)
    eval_cli.register(subparsers)
    compare.register(subparsers)
    pool.register(subparsers)
    experiments = ablation.register(subparsers)  # ``sdmnet experiment``
    time_to_accuracy.register(experiments)
    photometric_offset.register(experiments)
    proxy_labels.register(experiments)
    predict.register(subparsers)
    measure.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sdmnet`` console script."""
    return run_main(build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())

"""``vein-factory``: the data factory's command line (phantom, render, dataset, preview, validate, stats, bench).

Argument parsing lives here and only here (with ``phantom.cli`` for ``phantom``): ``render`` (one sample and
``bench render``), ``dataset`` (``dataset``, ``preview``, ``validate``, ``stats``, ``bench dataset``), ``optics``
(``bench optics``), and ``options``, the options several commands share (``--scene``, ``--rig``, ``--quality``,
``--threads``), declared once. Each command parses its arguments and calls one library function with typed
arguments; the library is imported when a command runs, so ``--help`` stays fast. These modules may import
anything in ``phantom`` and ``render``; no library module imports them.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from phantom.cli import register_phantom
from phantom.common.cli import CommandParser, HelpFormatter, add_subcommands, run_main


def build_parser() -> argparse.ArgumentParser:
    """The ``vein-factory`` parser with every subcommand registered (heavy imports happen when one runs)."""
    parser = CommandParser(
        prog="vein-factory",
        description="Simulated NIR stereo datasets of vein phantoms with exact disparity labels.",
        epilog="example:\n  vein-factory phantom --scene scenes/acrylic.toml --seed 7 --out runs/phantom7",
        formatter_class=HelpFormatter,
    )
    subparsers = add_subcommands(parser, "commands", "COMMAND")
    register_phantom(subparsers)
    bench = subparsers.add_parser(
        "bench",
        help="benchmarks that print figures (render, optics, dataset)",
        description="benchmarks that print figures (render, optics, dataset)",
        epilog="example:\n  vein-factory bench render --scene scenes/acrylic.toml --rig paper",
        formatter_class=HelpFormatter,
    )
    bench_targets = add_subcommands(bench, "targets", "TARGET")
    from render.cli import dataset as dataset_cli
    from render.cli import optics as optics_cli
    from render.cli import render as render_cli

    render_cli.register(subparsers, bench_targets)
    optics_cli.register(bench_targets)

    dataset_cli.register(subparsers, bench_targets)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vein-factory`` console script."""
    return run_main(build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())

"""Command-line plumbing shared by ``vein-factory`` and ``sdmnet``, and the ``phantom`` subcommand."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from phantom.config import UserError

log = logging.getLogger("veinstereo")


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keeps the example block of the epilog as written and shows defaults."""


def add_command(
    subparsers: argparse._SubParsersAction,
    name: str,
    func: Callable[[argparse.Namespace], int | None],
    help: str,
    example: str,
) -> argparse.ArgumentParser:
    """Add a subcommand whose ``--help`` ends with a real example and which runs ``func(args)``."""
    parser = subparsers.add_parser(
        name, help=help, description=help, epilog=f"example:\n  {example}", formatter_class=HelpFormatter
    )
    parser.set_defaults(func=func)
    # Also accepted after the subcommand; SUPPRESS keeps the top-level value when it is not given here.
    parser.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
    return parser


def run_main(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand.

    Bad input (:class:`UserError`), a missing file or a full disk prints one line and exits non-zero; the
    traceback is shown only with ``--debug``.
    """
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.debug else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        code = args.func(args)
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted", file=sys.stderr)
        return 130
    except (UserError, OSError) as exc:
        if args.debug:
            raise
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, UserError) else 1
    return int(code or 0)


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
    parser.add_argument("--seed", type=int, default=0, help="random seed of the phantom")
    parser.add_argument("--out", required=True, help="output folder")

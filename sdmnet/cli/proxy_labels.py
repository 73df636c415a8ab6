"""``sdmnet experiment proxy-labels``: declares the arguments; calls
:func:`sdmnet.experiments.proxy_labels.run_proxy_labels`."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from phantom.common.cli import add_command, path_arguments
from sdmnet.cli.options import PRESET
from sdmnet.evaluation.report import fmt_figure
from sdmnet.experiments.proxy_labels import run_proxy_labels

log = logging.getLogger("sdmnet.experiments.proxy_labels")


def proxy_labels_command(args: argparse.Namespace) -> int:
    """``sdmnet experiment proxy-labels``: write the table and JSON, print the table and the paths."""
    doc, table = run_proxy_labels(
        args.data, args.out, args.split, preset=args.preset, blocks=args.block, sigmas=args.sigma
    )
    outside = doc["outside_window"]["outside_pct"]
    if outside:
        lo, hi = doc["window_px"]
        log.warning(
            "%s %% of the labelled pixels of %s lie outside preset %s's window [%.0f, %.0f] px, where the proxy "
            "keeps no match: is the preset made for this dataset's rig?",
            fmt_figure(outside),
            args.data,
            args.preset,
            lo,
            hi,
        )
    print(table, end="")
    for name in ("proxy_labels.md", "proxy_labels.json"):
        print(Path(args.out) / name)
    return 0


def register(inner: argparse._SubParsersAction) -> None:
    """Register ``proxy-labels`` among the ``sdmnet experiment`` subcommands."""
    parser = add_command(
        inner,
        "proxy-labels",
        proxy_labels_command,
        help="score a recipe's SGBM proxy labels against the labels of a split (coverage, MAE, bias, border band)",
        example="sdmnet experiment proxy-labels --data data/acrylic-cpu --split val --sigma 1.5 3 --out runs/proxy",
    )
    parser.add_argument("--data", required=True, metavar="DATA", help="a labelled dataset (any layout sdmnet reads)")
    parser.add_argument("--split", default="val", help="its split to score")
    parser.add_argument("--preset", default="cpu", help="the training preset whose window, fill and SGBM are used")
    parser.add_argument("--block", type=int, nargs="+", metavar="PX", help="SGBM blocks to score (default: preset's)")
    parser.add_argument(
        "--sigma", type=float, nargs="+", metavar="PX", help="pre-filters to score (default: the preset's)"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    path_arguments(parser, data="a dataset folder", preset=PRESET)

"""``sdmnet compare``: declares the command's arguments and calls :func:`sdmnet.evaluation.compare.compare`."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from phantom.common.cli import add_command, path_arguments
from sdmnet.cli.options import (
    add_bootstrap_arguments,
    add_data_arguments,
    add_device_arguments,
    add_tuning_arguments,
    bootstrap_from_args,
    inference_options,
)
from sdmnet.evaluation.compare import compare
from sdmnet.evaluation.intervals import flat_map_warnings
from sdmnet.evaluation.method_specs import comparison_methods, predictions_spec

log = logging.getLogger("sdmnet.evaluation.compare")


def compare_command(args: argparse.Namespace) -> int:
    """``sdmnet compare``: build the methods, score them on one split, print where the table and figure are."""
    boot = bootstrap_from_args(args)  # a bad value stops before SGBM tunes and stores anything
    methods = comparison_methods(
        args.data,
        args.split,
        args.out,
        runs=args.runs,
        sgbm=args.sgbm,
        specs=args.method_specs,
        fmt=args.format,
        device=args.device,
        inference=inference_options(args),
        sgbm_params=args.sgbm_params,
        tune_data=args.tune_data,
        store_with_data=args.store_tuning,
        skip_bad=args.skip_bad,
        limit=args.limit,
        allow_seen=args.allow_seen,
    )
    docs = compare(
        args.data,
        args.split,
        methods,
        args.out,
        fmt=args.format,
        error_max=args.error_max,
        limit=args.limit,
        skip_bad=args.skip_bad,
        boot=boot,
        allow_seen=args.allow_seen,
    )
    for warning in flat_map_warnings((name, doc.get("flat_map_check")) for name, doc in docs.items()):
        log.warning("%s", warning)
    print(Path(args.out) / "comparison.md")
    print(Path(args.out) / "comparison.png")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet compare``."""
    parser = add_command(
        subparsers,
        "compare",
        compare_command,
        help="score SDMNet runs, SGBM and prediction folders on one split: one table (comparison.md), one figure",
        example="sdmnet compare --data data/acrylic-cpu --method sdmnet=ckpt:runs/full --method sgbm "
        "--method bm=predictions:runs/bm-preds --out runs/compare",
    )
    add_data_arguments(parser)
    add_bootstrap_arguments(parser)
    parser.add_argument(
        "--method",
        dest="method_specs",
        action="append",
        default=[],
        metavar="[NAME=]KIND[:VALUE]",
        help="a named method, repeatable, shown in the order given: NAME=ckpt:RUN (or "
        "NAME=ckpt:RUN,KEY=VALUE,... with its own precision, border_fill or view_fusion over the command's), "
        "NAME=sgbm (tuned on DATA/val, never on --split), NAME=sgbm:PARAMS.json, "
        "NAME=predictions:DIR (a folder of disparities, see sdmnet eval --predictions)",
    )
    parser.add_argument(
        "--predictions",
        dest="method_specs",
        action="append",
        type=predictions_spec,
        metavar="NAME=DIR",
        help="a folder of predictions as a method, repeatable (same as --method NAME=predictions:DIR)",
    )
    parser.add_argument(
        "--runs", nargs="*", default=[], help="run folders (RUN/ckpt.pt) or checkpoint files, listed first"
    )
    parser.add_argument(
        "--sgbm", action="store_true", help="add OpenCV SGBM (tuned on DATA/val, never on --split), after --runs"
    )
    add_tuning_arguments(parser)
    add_device_arguments(parser, "the checkpoints")
    parser.add_argument("--out", required=True, help="output folder")
    path_arguments(parser, runs="a run folder or checkpoint file")

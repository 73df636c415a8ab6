"""``sdmnet eval``: declares the command's arguments and calls :func:`sdmnet.evaluation.run.evaluate`."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from phantom.common.cli import add_command, path_arguments
from sdmnet.cli.options import (
    add_bootstrap_arguments,
    add_data_arguments,
    add_method_arguments,
    add_tuning_arguments,
    bootstrap_from_args,
    inference_options,
)
from sdmnet.evaluation.intervals import flat_map_warning
from sdmnet.evaluation.methods import EvalError, load_method
from sdmnet.evaluation.prediction_folder import PredictionFolder
from sdmnet.evaluation.report import fmt_figure
from sdmnet.evaluation.run import evaluate

log = logging.getLogger("sdmnet.evaluation.run")


def eval_command(args: argparse.Namespace) -> int:
    """``sdmnet eval``."""
    boot = bootstrap_from_args(args)
    if args.predictions is not None:
        method = PredictionFolder(args.predictions, args.name, args.timings)
    elif args.timings is not None:
        raise EvalError("--timings only goes with --predictions DIR")
    else:
        method = load_method(
            checkpoint=args.checkpoint,
            method=args.method,
            data=args.data,
            fmt=args.format,
            sgbm_params=args.sgbm_params,
            out=args.out,
            device=args.device,
            inference=inference_options(args),
            split=args.split,
            tune_data=args.tune_data,
            store_with_data=args.store_tuning,
            skip_bad=args.skip_bad,
        )
        if args.name:
            method.name = args.name
    doc = evaluate(
        args.data,
        args.split,
        method,
        args.out,
        fmt=args.format,
        error_max=args.error_max,
        limit=args.limit,
        skip_bad=args.skip_bad,
        boot=boot,
        allow_seen=args.allow_seen,
    )
    window = doc["mean"].get("window")
    if window:
        report = log.warning if (window.get("outside_pct") or 0.0) > 0 else log.info
        report(
            "%s of the labelled pixels lie outside the search window [%d, %d] px",
            f"{fmt_figure(window.get('outside_pct'))} %",
            window["lo_px"],
            window["hi_px"],
        )
    mean = doc["mean"]["masks"]
    for mask, figures in mean.items():
        log.info(
            "%s %s: MAE %s px, bad-1 %s %%, D1 %s %%",
            doc["method"],
            mask,
            fmt_figure(figures.get("mae_px")),
            fmt_figure(figures.get("bad_1_pct")),
            fmt_figure(figures.get("d1_pct")),
        )
    if "seen_in_training" in doc:
        seen = doc["seen_in_training"]
        log.info(
            "%s: %s of %d scored pairs seen in training%s",
            doc["method"],
            "unknown" if seen is None else seen,
            len(doc["samples"]),
            "" if doc.get("held_out") else " (a folder without split folders: not held out)",
        )
    warning = flat_map_warning(doc["method"], doc.get("flat_map_check"))
    if warning:
        log.warning("%s", warning)
    print(Path(args.out) / "summary.md")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet eval``."""
    parser = add_command(
        subparsers,
        "eval",
        eval_command,
        help="score a checkpoint, SGBM or a folder of predictions against the labels of a split "
        "(metrics.json, summary.md, maps; uncertainty scored where the method gives it)",
        example="sdmnet eval --data data/acrylic-cpu --split test --checkpoint runs/sdmnet-cpu/ckpt.pt --out runs/eval",
    )
    add_data_arguments(parser)
    group = add_method_arguments(parser)
    group.add_argument(
        "--predictions",
        metavar="DIR",
        help="score a folder of your own left-view disparities, one per sample of the split, by name: "
        "DIR/NAME/disp0.pfm, DIR/NAME.pfm, DIR/NAME.png (KITTI uint16 / 256, 0 = none) or DIR/NAME.npy",
    )
    parser.add_argument(
        "--timings",
        metavar="FILE",
        help='with --predictions: JSON {"NAME": seconds} (default DIR/timings.json, or Middlebury DIR/NAME/time*.txt)',
    )
    parser.add_argument("--name", help="the method's name in the outputs (default: run folder, sgbm, DIR's name)")
    add_tuning_arguments(parser)
    add_bootstrap_arguments(parser)
    parser.add_argument("--out", required=True, help="output folder")
    path_arguments(parser, predictions="a folder of predicted disparities", timings="a JSON file")

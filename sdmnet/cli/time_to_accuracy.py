"""``sdmnet experiment time-to-accuracy``: declares the arguments; calls
:func:`sdmnet.experiments.time_to_accuracy.run_time_to_accuracy`."""

from __future__ import annotations

import argparse
from pathlib import Path

from phantom.common.cli import add_command, path_arguments
from sdmnet.cli.options import SGBM_PARAMS
from sdmnet.experiments.time_to_accuracy import run_time_to_accuracy


def time_to_accuracy_command(args: argparse.Namespace) -> int:
    """``sdmnet experiment time-to-accuracy``: write the figure, table and JSON, print the table and the paths."""
    _, table = run_time_to_accuracy(args.runs, args.data, args.out, labels=args.labels, sgbm_params=args.sgbm_params)
    print(table, end="")
    for name in ("time_to_accuracy.md", "time_to_accuracy.png", "time_to_accuracy.json"):
        print(Path(args.out) / name)
    return 0


def register(inner: argparse._SubParsersAction) -> None:
    """Register ``time-to-accuracy`` among the ``sdmnet experiment`` subcommands (from :mod:`sdmnet.cli.ablation`)."""
    example = (
        "sdmnet experiment time-to-accuracy runs/sdmnet-cpu runs/sdmnet-paper --data data/acrylic-cpu "
        "--labels ours paper --out runs/time-to-accuracy"
    )
    parser = add_command(
        inner,
        "time-to-accuracy",
        time_to_accuracy_command,
        help="validation MAE (all and vessel pixels) of training runs against wall-clock minutes, beside SGBM's level",
        example=example,
    )
    parser.add_argument("runs", nargs="+", metavar="RUN", help="run folders of sdmnet train (log.jsonl, config.json)")
    parser.add_argument(
        "--data", required=True, metavar="DATA", help="the dataset whose val split the runs validated on"
    )
    parser.add_argument(
        "--labels", nargs="+", metavar="NAME", help="one name per run, in order (else the folder names)"
    )
    parser.add_argument(
        "--sgbm-params", metavar="FILE", help="SGBM parameter JSON (else SGBM's defaults, each pair with its calib)"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    path_arguments(parser, runs="a run folder of sdmnet train", data="a dataset folder", sgbm_params=SGBM_PARAMS)

"""``sdmnet measure``: declares the arguments; calls :func:`sdmnet.reconstruction.measure.measure_sample`."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from phantom.common.cli import add_command
from sdmnet.cli.options import add_device_arguments
from sdmnet.reconstruction.measure import measure_sample, sample_disparity

log = logging.getLogger("sdmnet.reconstruction.measure")


def measure_command(args: argparse.Namespace) -> int:
    """``sdmnet measure``: get the disparity to measure, measure it, log each vessel, print the table's path."""
    sample_dir = Path(args.sample)
    disp, method, config = sample_disparity(
        sample_dir,
        checkpoint=args.checkpoint,
        method=args.method,
        disparity=args.disparity,
        label=args.label,
        sgbm_params=args.sgbm_params,
        device=args.device,
        precision=args.precision,
    )
    doc = measure_sample(sample_dir, np.asarray(disp, dtype=np.float64), args.out, method, config)
    for v in doc["vessels"]:
        log.info(
            "vessel %d: mean %s mm, p95 %s mm over %d px",
            v["id"],
            v["mean_abs_mm"],
            v["p95_abs_mm"],
            v["scored_pixels"],
        )
    print(Path(args.out) / "measure.md")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet measure``."""
    parser = add_command(
        subparsers,
        "measure",
        measure_command,
        help="depth error (mean, p95, mm) of the reconstructed vessels of a simulated sample against its phantom",
        example="sdmnet measure --sample data/acrylic-cpu/test/00046 --checkpoint runs/sdmnet-cpu/ckpt.pt "
        "--out runs/measure",
    )
    parser.add_argument("--sample", required=True, help="a simulated sample folder (with phantom.json, vessel0.png)")
    parser.add_argument("--checkpoint", help="SDMNet checkpoint (RUN/ckpt.pt or the run folder)")
    parser.add_argument("--method", choices=("sgbm",), help="a classical matcher instead of a checkpoint")
    parser.add_argument("--disparity", help="a predicted left-view disparity PFM (e.g. from sdmnet predict)")
    parser.add_argument("--label", action="store_true", help="measure the sample's own label (the floor)")
    parser.add_argument(
        "--sgbm-params",
        help="SGBM parameter JSON, used as given (default: the dataset's sgbm_params.json where it was tuned on "
        "the dataset's val split as it is now, by content hash; else SGBM's documented defaults)",
    )
    add_device_arguments(parser)
    parser.add_argument("--out", required=True, help="output folder")

"""``sdmnet measure``: declares the arguments; calls :func:`sdmnet.reconstruction.measure.measure_sample`."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from phantom.common.cli import add_command, path_arguments
from sdmnet.cli.options import CHECKPOINT, SGBM_PARAMS, add_device_arguments, inference_options
from sdmnet.reconstruction.intervals import sample_scale
from sdmnet.reconstruction.measure import MeasureError, measure_sample
from sdmnet.reconstruction.sources import sample_prediction

log = logging.getLogger("sdmnet.reconstruction.measure")


def measure_command(args: argparse.Namespace) -> int:
    """``sdmnet measure``: get the disparity to measure (and its spread), the interval's scale, measure it, log each
    vessel, print the table's path."""
    sample_dir = Path(args.sample)
    if args.calibration is not None and args.method == "sgbm":
        raise MeasureError(f"--calibration {args.calibration}: SGBM gives no spread in px to scale; drop it")
    if args.calibration is not None and args.uncertainty is None and (args.disparity or args.label):
        raise MeasureError(f"--calibration {args.calibration}: scales a spread map; give --uncertainty FILE.pfm too")
    measured = sample_prediction(
        sample_dir,
        checkpoint=args.checkpoint,
        method=args.method,
        disparity=args.disparity,
        label=args.label,
        uncertainty=args.uncertainty,
        sgbm_params=args.sgbm_params,
        inference={"device": args.device, **inference_options(args)},
        phantom=True,
    )
    interval = None
    if measured.spread is not None:
        interval = sample_scale(sample_dir, measured.method, measured.measure, args.calibration)
    elif args.calibration is not None:
        raise MeasureError(f"--calibration {args.calibration}: {measured.name} gives no spread in px to scale")
    disp = np.asarray(measured.disp, dtype=np.float64)
    doc = measure_sample(
        sample_dir, disp, args.out, measured.name, measured.config, spread=measured.spread, interval=interval
    )
    for v in doc["vessels"]:
        log.info(
            "vessel %d: mean %s mm, p95 %s mm over %d px",
            v["id"],
            v["mean_abs_mm"],
            v["p95_abs_mm"],
            v["scored_pixels"],
        )
        if interval is not None:
            log.info(
                "vessel %d: depth %s mm in [%s, %s] (95 %%), coverage %s %%",
                v["id"],
                v["depth_mm"],
                v["depth_lo_mm"],
                v["depth_hi_mm"],
                v["coverage_pct"],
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
        "--uncertainty",
        help="with --disparity or --label: a spread map PFM in px (e.g. sdmnet predict's unc0_spread.pfm) for the "
        "95 %% depth intervals",
    )
    parser.add_argument(
        "--calibration",
        help="calibration.json of sdmnet eval/compare: its 95 %% scale of the spread (default: fitted on the "
        "dataset's val split with the checkpoint, else the Gaussian 1.96)",
    )
    parser.add_argument(
        "--sgbm-params",
        help="SGBM parameter JSON, used as given (default: the dataset's sgbm_params.json where it was tuned on "
        "the dataset's val split as it is now, by content hash; else SGBM's documented defaults)",
    )
    add_device_arguments(parser)
    parser.add_argument("--out", required=True, help="output folder")
    path_arguments(
        parser,
        sample="a sample folder of a simulated dataset",
        checkpoint=CHECKPOINT,
        disparity="a PFM file",
        uncertainty="a PFM file",
        calibration="a calibration.json of sdmnet eval or compare",
        sgbm_params=SGBM_PARAMS,
    )

"""``sdmnet predict``: declares the command's arguments and calls :func:`sdmnet.reconstruction.predict.predict_all`."""

from __future__ import annotations

import argparse
from pathlib import Path

from phantom.common.cli import add_command, path_arguments
from sdmnet.cli.options import SGBM_PARAMS, add_method_arguments, inference_options
from sdmnet.evaluation.methods import load_method
from sdmnet.reconstruction.jobs import prediction_jobs
from sdmnet.reconstruction.predict import predict_all


def predict_command(args: argparse.Namespace) -> int:
    """``sdmnet predict``: list the pairs, load the method, predict each pair and print its output folder."""
    out = Path(args.out)
    jobs = prediction_jobs(
        out,
        input=args.input,
        left=args.left,
        right=args.right,
        calib=args.calib,
        split=args.split,
        skip_bad=args.skip_bad,
    )
    method = load_method(
        checkpoint=args.checkpoint,
        method=args.method,
        sgbm_params=args.sgbm_params,
        device=args.device,
        inference=inference_options(args),
    )
    for target in predict_all(method, jobs, args.vessel_mask, args.calibration, skip_bad=args.skip_bad):
        print(target)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet predict``."""
    parser = add_command(
        subparsers,
        "predict",
        predict_command,
        help="disparity, depth (mm) and PLY point clouds of a pair or a folder of pairs, and of its veins",
        example="sdmnet predict --left im0.png --right im1.png --calib calib.txt --checkpoint runs/sdmnet-cpu/ckpt.pt "
        "--out runs/predict\n  sdmnet predict --input rig --checkpoint runs/rig/best.pt --out runs/rig-predict",
    )
    parser.add_argument("--left", help="left image, or a folder of left images matched by name with --right")
    parser.add_argument("--right", help="right image, or a folder of right images")
    parser.add_argument(
        "--calib", help="calib.txt (Middlebury) of the pair, or of every pair; without one: disparity only"
    )
    parser.add_argument(
        "--input", help="a folder of pairs in any layout (ours, left/ + right/, KITTI, KITTI raw, Middlebury)"
    )
    parser.add_argument("--split", default="", help="with --input: only this split (train, val, test; default: all)")
    parser.add_argument("--skip-bad", action="store_true", help="leave out unreadable or unmatched pairs (logged)")
    parser.add_argument("--vessel-mask", help="vessel mask PNG (nonzero = vessel); default: segmented (Sato + Otsu)")
    add_method_arguments(parser)
    parser.add_argument(
        "--calibration",
        help="calibration.json of sdmnet eval/compare: its 95 %% scale of the spread makes the depth intervals "
        "(depth0_lo/hi.pfm, z_lo/z_hi in the PLY files; default: the Gaussian 1.96, not calibrated)",
    )
    parser.add_argument("--sgbm-params", help="SGBM parameter JSON (default: SGBMParams defaults)")
    parser.add_argument("--out", required=True, help="output folder")
    path_arguments(
        parser,
        left="an image or a folder of images",
        right="an image or a folder of images",
        calib="a calib.txt file",
        input="a folder of pairs",
        vessel_mask="a PNG file",
        calibration="a calibration.json of sdmnet eval or compare",
        sgbm_params=SGBM_PARAMS,
    )

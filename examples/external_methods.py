"""Two methods that are not ours, scored and compared beside SDMNet and SGBM (docs/benchmark.md's example).

1. OpenCV's StereoBM run "elsewhere": its disparities are written as a KITTI-style prediction folder
   (``NAME.png``, uint16 = disparity * 256, 0 = no match) with a ``timings.json``, the way a user hands over the
   output of their own network or a vendor's SDK, then scored with ``sdmnet eval/compare --predictions``.
2. A numpy block matcher passed as a Python callable ``predict(left, right, calib) -> disparity`` to
   :func:`sdmnet.api.compare`.

Usage::

    python examples/external_methods.py --data runs/d6 --checkpoint runs/d6-sdmnet --out runs/d6-compare

The StereoBM folder is written beside ``--out``, as ``OUT-bm-predictions/``; the comparison goes to ``OUT``.
Bad input (a split the data lacks, a missing checkpoint) is one line on stderr and exit code 2, before StereoBM
runs or anything is written.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import uniform_filter

from phantom.common.config import UserError
from render.formats import Calib, write_png
from render.formats.kitti import disparity_to_kitti
from sdmnet.api import compare
from sdmnet.data.pairs import find_pairs
from sdmnet.evaluation.methods import checkpoint_file


def search_range(calib: Calib | None, default: int = 64) -> int:
    """The calib's ``ndisp`` rounded up to a multiple of 16 (StereoBM's rule), ``default`` without one."""
    ndisp = calib.ndisp if calib is not None and calib.ndisp > 0 else default
    return int(16 * np.ceil(ndisp / 16))


def stereo_bm(left: np.ndarray, right: np.ndarray, calib: Calib | None, block: int = 11) -> np.ndarray:
    """OpenCV StereoBM on (H, W) images in [0, 1]; (H, W) float32 px, inf where it found no match."""
    import cv2

    to8 = [np.clip(np.rint(im * 255.0), 0, 255).astype(np.uint8) for im in (left, right)]
    matcher = cv2.StereoBM_create(numDisparities=search_range(calib), blockSize=block)
    raw = matcher.compute(to8[0], to8[1]).astype(np.float32) / 16.0  # fixed point, 4 fractional bits
    return np.where(raw >= 0, raw, np.inf).astype(np.float32)


def write_bm_folder(data: Path, split: str, folder: Path) -> Path:
    """StereoBM on every pair of ``DATA/SPLIT``: ``FOLDER/NAME.png`` (KITTI uint16 / 256) and ``timings.json``.

    The pairs are found as every command finds them (:func:`sdmnet.data.pairs.find_pairs`), so a split the
    folder lacks is the same one-line error.
    """
    timings = {}
    for ref in find_pairs(data, split, whole=False).pairs:
        sample = ref.load()
        start = time.perf_counter()
        disp = stereo_bm(sample.left, sample.right, sample.calib)
        timings[ref.name] = time.perf_counter() - start
        write_png(folder / f"{ref.name}.png", disparity_to_kitti(disp))
    (folder / "timings.json").write_text(json.dumps(timings, indent=1))
    return folder


def sad_block_match(left: np.ndarray, right: np.ndarray, calib: Calib | None) -> np.ndarray:
    """Winner-take-all block matching in numpy: 9x9 sum of absolute differences, parabola sub-pixel step.

    Args:
        left, right: (H, W) float32 images in [0, 1].
        calib: the pair's calibration (its ``ndisp`` sets the search range) or None.

    Returns:
        (H, W) float32 left-view disparity in px (near the left edge only ``d <= x`` is searched).
    """
    height, width = left.shape
    num = search_range(calib)
    cost = np.full((num, height, width), np.inf)
    for d in range(num):
        diff = np.abs(left[:, d:] - right[:, : width - d])
        cost[d, :, d:] = uniform_filter(diff, size=9, mode="nearest")
    best = np.argmin(cost, axis=0)
    inner = (best > 0) & (best < num - 1)
    rows, cols = np.nonzero(inner)
    c0, c1, c2 = (cost[best[rows, cols] + k, rows, cols] for k in (-1, 0, 1))
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = c0 - 2.0 * c1 + c2
        step = np.where(np.isfinite(denom) & (denom > 0), 0.5 * (c0 - c2) / denom, 0.0)
    disp = best.astype(np.float64)
    disp[rows, cols] += np.clip(step, -0.5, 0.5)
    return disp.astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, type=Path)
    parser.add_argument("--split", default="test")
    parser.add_argument("--checkpoint", required=True, help="an SDMNet run folder or ckpt.pt")
    parser.add_argument("--out", required=True, type=Path)
    args = parser.parse_args()
    try:
        run(args)
    except UserError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def run(args: argparse.Namespace) -> None:
    """Write the StereoBM folder, compare the four methods and print the table."""
    checkpoint_file(args.checkpoint)  # a missing checkpoint stops here, not after StereoBM has run
    find_pairs(args.data, args.split, whole=False)  # and so does a split the data lacks (or mixes)
    folder = write_bm_folder(args.data, args.split, args.out.parent / f"{args.out.name}-bm-predictions")
    methods = {
        "sdmnet": f"ckpt:{args.checkpoint}",
        "sgbm": "sgbm",
        "stereobm-folder": folder,
        "sad-callable": sad_block_match,
    }
    compare(args.data, methods, args.out, split=args.split)
    print((args.out / "comparison.md").read_text())


if __name__ == "__main__":
    main()

"""Export samples in the KITTI 2015 stereo layout, so code written for KITTI reads them unchanged.

The disparity PNG codec itself is :mod:`render.formats.kitti`; this module lays the files out.

For a split folder ``ROOT`` and sample number ``k``::

    ROOT/image_2/{k:06d}_10.png      left image (8-bit, grey replicated to RGB, as KITTI's colour cameras)
    ROOT/image_3/{k:06d}_10.png      right image
    ROOT/disp_occ_0/{k:06d}_10.png   uint16 disparity * 256 of every labelled left pixel, 0 = no label
    ROOT/disp_noc_0/{k:06d}_10.png   the same, only where the pixel is visible in both views
    ROOT/calib_cam_to_cam/{k:06d}.txt  P_rect_02 / P_rect_03 (KITTI's 3x4 rectified projections, baseline in m)

With ``grey=True`` the images go to ``image_0`` / ``image_1`` (KITTI's grey cameras) at their own bit depth
and the projections are named P_rect_00 / P_rect_01. KITTI reads a disparity as ``png / 256`` where
``png > 0``; a disparity in [0, 1/256) is written as 1 (so it stays a label), which keeps every value within
1/256 px of the float label.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phantom.common.config import DatasetError, is_count
from phantom.common.files import atomic_write_text, given_path
from render.formats import read_calib, read_manifest, read_pfm, read_png, write_png
from render.formats.kitti import DISP_SCALE, disparity_from_kitti, disparity_to_kitti


def _to_8bit(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return image
    return np.clip(np.rint(image.astype(np.float64) / 257.0), 0, 255).astype(np.uint8)


def _projection_text(name: str, k: np.ndarray, tx_m: float) -> str:
    p = np.zeros((3, 4))
    p[:, :3] = k
    p[0, 3] = -k[0, 0] * tx_m
    return f"{name}: " + " ".join(f"{v:.12e}" for v in p.ravel())


def export_sample(sample_dir: str | Path, root: str | Path, number: int, *, grey: bool = False) -> list[Path]:
    """Write one Middlebury-layout sample into the KITTI 2015 layout under ``root`` (atomically, file by file).

    Args:
        sample_dir: the sample folder (im0.png, im1.png, disp0.pfm, mask0nocc.png, calib.txt).
        root: the KITTI split folder (``image_2/``, ``disp_occ_0/``, ... are made below it).
        number: the sample's number inside the split, used in the file names ``{number:06d}_10.png``.
        grey: write ``image_0`` / ``image_1`` (grey, own bit depth) instead of ``image_2`` / ``image_3`` (RGB 8-bit).

    Returns:
        the files written.

    Raises:
        DatasetError: ``number`` is not an integer >= 0, before anything is written.
    """
    if not is_count(number, 0):  # -1 was written as -00001_10.png
        raise DatasetError(f"number = {number!r}: allowed: an integer >= 0 (the sample's number inside its split)")
    sample_dir = given_path(sample_dir, "sample_dir", "a sample folder's path")
    root = given_path(root, "root", "a KITTI split folder's path")
    name = f"{number:06d}_10.png"
    im0, im1 = read_png(sample_dir / "im0.png"), read_png(sample_dir / "im1.png")
    disp0 = read_pfm(sample_dir / "disp0.pfm")
    nocc = read_png(sample_dir / "mask0nocc.png") == 255
    calib = read_calib(sample_dir / "calib.txt")
    if grey:
        left, right, cams = "image_0", "image_1", ("P_rect_00", "P_rect_01")
        images = (im0, im1)
    else:
        left, right, cams = "image_2", "image_3", ("P_rect_02", "P_rect_03")
        images = tuple(
            np.repeat(_to_8bit(im)[..., None], 3, axis=2) if im.ndim == 2 else _to_8bit(im) for im in (im0, im1)
        )
    written = [
        write_png(root / left / name, images[0]),
        write_png(root / right / name, images[1]),
        write_png(root / "disp_occ_0" / name, disparity_to_kitti(disp0)),
        write_png(root / "disp_noc_0" / name, disparity_to_kitti(disp0, nocc)),
    ]
    # KITTI's P_rect_0i = K_i [I | -t_i] with the right camera at +baseline along x, in metres.
    lines = [
        _projection_text(cams[0], calib.cam0, 0.0),
        _projection_text(cams[1], calib.cam1, calib.baseline_mm / 1000.0),
        f"S_rect_{cams[0][-2:]}: {calib.width:.6e} {calib.height:.6e}",
        f"S_rect_{cams[1][-2:]}: {calib.width:.6e} {calib.height:.6e}",
    ]
    written.append(atomic_write_text(root / "calib_cam_to_cam" / f"{number:06d}.txt", "\n".join(lines) + "\n"))
    return written


def export_dataset(dataset_dir: str | Path, *, grey: bool = False) -> list[Path]:
    """Export every finished sample of a dataset folder into ``DIR/kitti/{train,val,test}/``."""
    dataset_dir = given_path(dataset_dir, "dataset_dir", "a dataset folder's path")
    manifest = read_manifest(dataset_dir / "manifest.json")
    written: list[Path] = []
    for entry in manifest["samples"]:
        if entry.get("status") == "done":
            written += export_sample(
                dataset_dir / entry["path"], dataset_dir / "kitti" / entry["split"], entry["split_index"], grey=grey
            )
    return written


__all__ = ["DISP_SCALE", "disparity_from_kitti", "disparity_to_kitti", "export_dataset", "export_sample"]

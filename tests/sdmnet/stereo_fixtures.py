"""Synthetic stereo pairs with an exactly known disparity, written in our, KITTI and Middlebury layouts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter, map_coordinates

from render.formats import Calib, write_calib, write_pfm, write_png

FOCAL_PX = 200.0
BASELINE_MM = 50.0
DOFFS = 10.0


def textured_pair(
    height: int = 48, width: int = 96, d0: float = 6.0, slope: float = 0.05, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A left/right pair of one smooth random texture seen with disparity ``d(y) = d0 + slope * y`` px.

    ``left(x, y) = B(x + 8, y)`` and ``right(x, y) = B(x + 8 + d(y), y)``, so ``x_right = x_left - d`` exactly.

    Returns:
        left, right: (H, W) float64 in [0, 1]; disp: (H, W) float64 px.
    """
    rng = np.random.default_rng(seed)
    base = gaussian_filter(rng.uniform(0.0, 1.0, size=(height, width + 64)), 1.2)
    base = 0.1 + 0.8 * (base - base.min()) / (base.max() - base.min())
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    disp = d0 + slope * yy
    left = map_coordinates(base, [yy, xx + 8.0], order=3, mode="nearest")
    right = map_coordinates(base, [yy, xx + 8.0 + disp], order=3, mode="nearest")
    return np.clip(left, 0, 1), np.clip(right, 0, 1), disp


def calib_for(width: int, height: int, ndisp: int = 16) -> Calib:
    """A rectified calib with focal 200 px, baseline 50 mm, doffs 10 px."""
    k0 = np.array([[FOCAL_PX, 0, (width - 1) / 2], [0, FOCAL_PX, (height - 1) / 2], [0, 0, 1]])
    k1 = k0.copy()
    k1[0, 2] += DOFFS
    return Calib(k0, k1, DOFFS, BASELINE_MM, width, height, ndisp)


def to16(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image * 65535.0), 0, 65535).astype(np.uint16)


def write_ours_sample(folder: Path, seed: int = 0, height: int = 48, width: int = 96) -> np.ndarray:
    """One sample in our layout; the label is inf in the top-left 2x3 corner; a vessel stripe at rows 20-27."""
    left, right, disp = textured_pair(height, width, seed=seed)
    label = disp.copy()
    label[:2, :3] = np.inf
    nocc = np.full(label.shape, 255, np.uint8)
    nocc[:, :8] = 0  # out of the right view's frame
    nocc[:2, :3] = 0
    vessel = np.zeros(label.shape, np.uint8)
    vessel[20:28, 30:70] = 1
    write_png(folder / "im0.png", to16(left))
    write_png(folder / "im1.png", to16(right))
    write_pfm(folder / "disp0.pfm", label)
    write_png(folder / "mask0nocc.png", nocc)
    write_png(folder / "vessel0.png", vessel)
    write_calib(folder / "calib.txt", calib_for(width, height))
    (folder / "meta.json").write_text(json.dumps({"seed": seed}))
    return label


def write_ours_dataset(root: Path, counts: tuple[int, int, int] = (0, 2, 2)) -> None:
    """``root/{train,val,test}/NNNNN/`` samples and a manifest.json."""
    index = 0
    for split, count in zip(("train", "val", "test"), counts, strict=True):
        for _ in range(count):
            write_ours_sample(root / split / f"{index:05d}", seed=index)
            index += 1
    (root / "manifest.json").write_text(json.dumps({"format_version": 1}))


def write_kitti(root: Path, year: int, frames: int = 2) -> list[np.ndarray]:
    """A KITTI 2012 or 2015 training folder: 8-bit images, uint16 disparity * 256 (0 = none)."""
    left_dir, right_dir = ("image_2", "image_3") if year == 2015 else ("colored_0", "colored_1")
    occ_dir, noc_dir = ("disp_occ_0", "disp_noc_0") if year == 2015 else ("disp_occ", "disp_noc")
    labels = []
    for k in range(frames):
        left, right, disp = textured_pair(seed=10 + k)
        name = f"{k:06d}_10.png"
        rgb = [np.repeat(np.rint(im * 255).astype(np.uint8)[..., None], 3, axis=2) for im in (left, right)]
        write_png(root / left_dir / name, rgb[0])
        write_png(root / right_dir / name, rgb[1])
        # The second frame of KITTI's pairs must be ignored.
        write_png(root / left_dir / f"{k:06d}_11.png", rgb[1])
        occ = np.rint(disp * 256).astype(np.uint16)
        occ[:4, :] = 0  # no label in the first rows
        noc = occ.copy()
        noc[:, :8] = 0  # occluded / out of frame
        write_png(root / occ_dir / name, occ)
        write_png(root / noc_dir / name, noc)
        labels.append(np.where(occ > 0, occ / 256.0, np.inf))
    return labels


def write_middlebury(root: Path, scenes: int = 2) -> list[np.ndarray]:
    """MiddEval3-like scene folders: colour im0/im1, disp0GT.pfm (inf = none), mask0nocc.png, calib.txt."""
    labels = []
    for k in range(scenes):
        folder = root / f"Scene{k}"
        left, right, disp = textured_pair(seed=20 + k)
        label = disp.copy()
        label[-3:, :] = np.inf
        rgb = [np.repeat(np.rint(im * 255).astype(np.uint8)[..., None], 3, axis=2) for im in (left, right)]
        write_png(folder / "im0.png", rgb[0])
        write_png(folder / "im1.png", rgb[1])
        write_pfm(folder / "disp0GT.pfm", label)
        mask = np.full(label.shape, 255, np.uint8)
        mask[:, :8] = 128
        mask[-3:, :] = 0
        write_png(folder / "mask0nocc.png", mask)
        write_calib(folder / "calib.txt", calib_for(left.shape[1], left.shape[0]))
        labels.append(label)
    return labels

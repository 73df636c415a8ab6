"""Tiny synthetic Middlebury-layout stereo samples with a known disparity, for the SDMNet tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter, map_coordinates

from render.formats import Calib, write_calib, write_pfm, write_png


def texture(height: int, width: int, rng: np.random.Generator, blur: float = 1.5) -> np.ndarray:
    """A smooth random texture in [0.1, 0.9], (H, W) float64."""
    base = gaussian_filter(rng.uniform(size=(height, width)), blur)
    return 0.1 + 0.8 * (base - base.min()) / (base.max() - base.min())


def shifted_pair(
    height: int, width: int, d0: float, slope: float, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """left(x, y) = B(x, y), right(x, y) = B(x + d(y), y) with d(y) = d0 + slope * y: ``x_right = x_left - d``."""
    rng = np.random.default_rng(seed)
    pad = int(np.ceil(d0 + abs(slope) * height)) + 4
    base = texture(height, width + pad, rng)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    disp = d0 + slope * ys
    left = base[:, :width]
    right = map_coordinates(base, [ys, xs + disp], order=3, mode="nearest")
    return left, np.clip(right, 0, 1), disp


def write_sample(folder: Path, left: np.ndarray, right: np.ndarray, disp: np.ndarray, doffs: float = 45.0) -> Path:
    """Write im0/im1 (16-bit), disp0.pfm and calib.txt of one sample."""
    folder.mkdir(parents=True, exist_ok=True)
    h, w = left.shape
    cam = np.array([[300.0, 0, w / 2], [0, 300.0, h / 2], [0, 0, 1]])
    cam1 = cam.copy()
    cam1[0, 2] += doffs
    write_png(folder / "im0.png", np.round(left * 65535).astype(np.uint16))
    write_png(folder / "im1.png", np.round(right * 65535).astype(np.uint16))
    write_pfm(folder / "disp0.pfm", disp.astype(np.float32))
    calib = Calib(
        cam0=cam, cam1=cam1, doffs=doffs, baseline_mm=40.0, width=w, height=h, ndisp=48, vmax=float(disp.max())
    )
    write_calib(folder / "calib.txt", calib)
    return folder


def write_dataset(
    root: Path, n: int = 2, height: int = 32, width: int = 64, d0: float = 6.0, slope: float = 0.05
) -> Path:
    """A dataset ``root/train/0000k`` of ``n`` shifted pairs (seeds 0..n-1)."""
    for k in range(n):
        left, right, disp = shifted_pair(height, width, d0 + k, slope, seed=k)
        write_sample(root / "train" / f"{k:05d}", left, right, disp)
    return root

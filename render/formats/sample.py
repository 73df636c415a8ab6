"""The on-disk dataset format: one Middlebury 2014-layout folder per stereo sample.

This module reads and writes one sample folder; the file types are in :mod:`render.formats.images` and
:mod:`render.formats.calib`.

A sample folder holds::

    im0.png, im1.png          left and right image, 8- or 16-bit grey
    disp0.pfm, disp1.pfm      disparity of the left / right view in px (inf = no label)
    depth0.pfm, depth1.pfm    Z in mm in each camera's frame (inf = nothing hit)
    vessel0.png, vessel1.png  0 = background, k = vessel id in phantom.json
    mask0nocc.png, ...        255 visible in both views, 128 occluded in the other view, 0 no label
    calib.txt                 Middlebury 2014 calibration
    meta.json, phantom.json   seed, resolved configuration, software versions, timings; the phantom

Disparity is positive, measured from the left view: ``x_right = x_left - disp0``; ``disp1`` is the right
view's, with ``x_left = x_right + disp1``. Depth and disparity are related through calib by
``Z = focal_px * baseline_mm / (d + doffs)``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import UserError
from phantom.common.files import given_path
from render.formats.calib import Calib, check_calib_size, read_calib, write_calib
from render.formats.images import (
    FormatError,
    check_bit_depths,
    image_to_float,
    read_pfm,
    read_png,
    write_pfm,
    write_png,
)

# -------------------------------------------------------------------------------------------- sample
SAMPLE_IMAGES = ("im0.png", "im1.png")
SAMPLE_LABELS = (
    "disp0.pfm",
    "disp1.pfm",
    "depth0.pfm",
    "depth1.pfm",
    "vessel0.png",
    "vessel1.png",
    "mask0nocc.png",
    "mask1nocc.png",
)


@dataclass
class Sample:
    """One stereo sample as numpy arrays. Images are float32 (H, W) in [0, 1]; labels may be ``None``."""

    path: Path
    im0: np.ndarray
    im1: np.ndarray
    calib: Calib
    disp0: np.ndarray | None = None
    disp1: np.ndarray | None = None
    depth0: np.ndarray | None = None
    depth1: np.ndarray | None = None
    vessel0: np.ndarray | None = None
    vessel1: np.ndarray | None = None
    mask0nocc: np.ndarray | None = None
    mask1nocc: np.ndarray | None = None
    disp0_vessel: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)


def load_sample(path: str | Path, *, labels: bool = True) -> Sample:
    """Read one Middlebury-layout sample folder.

    Args:
        path: the sample folder.
        labels: also read the label files that exist (disparity, depth, vessel and occlusion masks).

    Every file read is checked (one channel, the images' size) and so are the values the format defines: the
    calib's width x height and ``ndisp`` against the images (:func:`check_calib_size`), labels without NaN or
    -inf, disparities narrower than the image, depths > 0 mm where finite (:func:`check_depth`), masks of 0, 128
    and 255 only (:func:`check_mask`): a mask of 0/1 scored ``nocc`` on no pixel without a word.

    Raises:
        FormatError: a missing image or calib file, a corrupt file or one of the values above, in one line.
        PathTypeError: ``path`` is not a path (None, a number); EmptyPathError: it is ``""``.
    """
    path = given_path(path, "sample folder", "a sample folder's path")
    if not path.is_dir():
        raise FormatError(f"{path}: not a sample folder")
    raw0 = check_plane(read_png(path / "im0.png"), path / "im0.png")
    raw1 = check_plane(read_png(path / "im1.png"), path / "im1.png")
    if raw0.shape != raw1.shape:
        raise FormatError(f"{path}: im0.png {raw0.shape} and im1.png {raw1.shape} differ in size")
    check_bit_depths(raw0, raw1, path, ("im0.png", "im1.png"))
    im0, im1 = image_to_float(raw0, path / "im0.png"), image_to_float(raw1, path / "im1.png")
    sample = Sample(path=path, im0=im0, im1=im1, calib=read_calib(path / "calib.txt"))
    check_calib_size(sample.calib, im0.shape, path / "calib.txt")
    if labels:
        for name in (*SAMPLE_LABELS, "disp0_vessel.pfm"):
            file = path / name
            if file.exists():
                value = check_label(read_pfm(file), file) if name.endswith(".pfm") else read_png(file)
                check_plane(value, file, im0.shape)
                if name.startswith("disp"):
                    check_disparity_span(value, file)
                if name.startswith("depth"):
                    check_depth(value, file)
                if name.startswith("mask"):
                    check_mask(value, file)
                setattr(sample, name.split(".")[0], value)
    meta = path / "meta.json"
    if meta.exists():
        try:
            sample.meta = json.loads(meta.read_text())
        except ValueError as exc:
            raise FormatError(f"{meta}: not JSON ({exc})") from None
    return sample


def check_plane(values: np.ndarray, path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Return a one-channel (H, W) image or map unchanged, or refuse other channels or another size in one line.

    Args:
        values: the array read from ``path``.
        path: the file (named in the message).
        shape: the (H, W) it must have (that of ``im0.png``), or None for any size.

    Raises:
        FormatError: a colour or multi-channel file (the format's images, labels and masks are one channel), or
            one of another size than ``shape``.
    """
    if values.ndim != 2:
        channels = values.shape[2] if values.ndim == 3 else values.shape
        raise FormatError(f"{path}: {channels} channels; allowed: one channel (grey image, label or mask)")
    if shape is not None and values.shape != tuple(shape):
        h, w = values.shape
        raise FormatError(f"{path}: {w} x {h} px but im0.png is {shape[1]} x {shape[0]}; allowed: the images' size")
    return values


def first_bad(bad: np.ndarray) -> tuple[int, int, int] | None:
    """``(count, row, col)`` of the True pixels of an (H, W) mask and the first of them in row order; None if none:
    what a one-line refusal of a map names."""
    if not bad.any():
        return None
    row, col = (int(v) for v in np.argwhere(bad)[0])
    return int(bad.sum()), row, col


def check_label(values: np.ndarray, path: str | Path) -> np.ndarray:
    """Return a disparity or depth label unchanged, or refuse NaN and -inf in one line (+inf = no label).

    Args:
        values: (H, W) float label.
        path: the file it came from (named in the message).

    Raises:
        FormatError: NaN or -inf values, with their count and the first pixel.
    """
    bad = first_bad(np.isnan(values) | np.isneginf(values))
    if bad:
        count, row, col = bad
        raise FormatError(
            f"{path}: {count} pixels are NaN or -inf (first at row {row}, col {col}); "
            "allowed: finite values, or +inf for no label"
        )
    return values


MASK_VALUES = (0, 128, 255)
"""The values of ``mask0nocc.png`` / ``mask1nocc.png``: no label or out of frame, occluded in the other view,
visible in both views."""


def check_mask(mask: np.ndarray, path: str | Path) -> np.ndarray:
    """Return an occlusion mask unchanged, or refuse in one line one that is not 8-bit or holds values other than
    :data:`MASK_VALUES` (naming them): ``nocc`` is ``mask == 255``, so a 0/1 or 16-bit mask selects no pixel."""
    allowed = "allowed: 8-bit values 255 (visible in both views), 128 (occluded in the other view), 0 (no label)"
    if mask.dtype != np.uint8:
        raise FormatError(f"{path}: {mask.dtype} pixels; {allowed}")
    odd = np.setdiff1d(np.unique(mask), MASK_VALUES)
    if odd.size:
        shown = ", ".join(str(v) for v in odd[:8].tolist()) + (", ..." if odd.size > 8 else "")
        raise FormatError(f"{path}: values {shown} found in {int(np.isin(mask, odd).sum())} pixels; {allowed}")
    return mask


def check_depth(depth: np.ndarray, path: str | Path) -> np.ndarray:
    """Return a depth label unchanged, or refuse in one line a finite depth <= 0 mm: Z is a distance in front of
    the camera, and +inf marks a pixel where nothing was hit (NaN and -inf are :func:`check_label`'s)."""
    bad = first_bad(np.isfinite(depth) & (depth <= 0))
    if bad:
        count, row, col = bad
        raise FormatError(
            f"{path}: {count} pixels with depth <= 0 mm (first at row {row}, col {col}: {float(depth[row, col]):g}); "
            "allowed: depth > 0 mm, or +inf where nothing was hit"
        )
    return depth


def check_disparity_span(
    disp: np.ndarray,
    path: str | Path,
    *,
    unset: str = "or +inf for no label",
    error: type[UserError] = FormatError,
    hint: str = "",
) -> np.ndarray:
    """Return an (H, W) disparity label unchanged, or refuse in one line a finite value of W px or more either way:
    its match would lie outside the other image, so the file cannot be a disparity of these images (a label
    scaled wrongly, or written in another unit, scores an MAE of that size without a word).

    The same rule holds for a method's predictions (``sdmnet.evaluation.methods.check_span``), which name what
    marks no value (``unset``), raise their own ``error`` and add a ``hint``.

    Raises:
        FormatError: the count of such pixels, the first one and its value, and the allowed span.
    """
    width = disp.shape[1]
    bad = first_bad(np.isfinite(disp) & (np.abs(disp) >= width))
    if bad:
        count, row, col = bad
        raise error(
            f"{path}: {count} pixels with |disparity| >= {width} px, the image width (first at row {row}, "
            f"col {col}: {float(disp[row, col]):g}); allowed: |d| < {width} px, {unset}{'; ' + hint if hint else ''}"
        )
    return disp


def write_sample(
    out: str | Path,
    images: Sequence[np.ndarray],
    labels: Mapping[str, np.ndarray | None],
    calib: Calib,
    *,
    clean: Sequence[np.ndarray] | None = None,
) -> Path:
    """Write the images, labels and calib of one sample folder (each file atomically); the folder is created.

    Args:
        out: the sample folder.
        images: the left and right image, uint8 or uint16 (H, W).
        labels: ``disp0``, ``disp1``, ``depth0``, ``depth1`` (float32 (H, W), px / mm), ``vessel0``, ``vessel1``,
            ``mask0nocc``, ``mask1nocc`` (uint8 (H, W)) and optionally ``disp0_vessel`` (None: not written).
        calib: the pair's calibration.
        clean: optional float32 (H, W) noise-free images, written as ``im{view}_clean.pfm``.

    Returns:
        the folder.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for view in (0, 1):
        write_png(out / SAMPLE_IMAGES[view], images[view])
        if clean is not None:
            write_pfm(out / f"im{view}_clean.pfm", clean[view])
    for name in SAMPLE_LABELS:
        stem, suffix = name.split(".")
        (write_pfm if suffix == "pfm" else write_png)(out / name, labels[stem])
    if labels.get("disp0_vessel") is not None:
        write_pfm(out / "disp0_vessel.pfm", labels["disp0_vessel"])
    write_calib(out / "calib.txt", calib)
    return out

"""The on-disk dataset format: one Middlebury 2014-layout folder per stereo sample.

This module owns reading and writing of that format and imports nothing heavier than numpy at import time
(OpenCV is imported inside the PNG helpers), so that ``sdmnet`` reads datasets without Mitsuba.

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
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import UserError
from phantom.common.files import atomic_path, atomic_write_bytes, atomic_write_text


class FormatError(UserError, ValueError):
    """A file that does not follow the dataset format, worded as one line naming the file."""


# ----------------------------------------------------------------------------------------------- PFM
def write_pfm(path: str | Path, image: np.ndarray) -> Path:
    """Write a float image as PFM the way Middlebury does: little-endian, rows from bottom to top.

    Args:
        path: output file (written atomically).
        image: (H, W) grey or (H, W, 3) colour; converted to float32. inf marks pixels with no label.
    """
    data = np.asarray(image, dtype=np.float32)
    if data.ndim == 2:
        kind = "Pf"
    elif data.ndim == 3 and data.shape[2] == 3:
        kind = "PF"
    else:
        raise FormatError(f"{path}: PFM needs an (H, W) or (H, W, 3) array, got shape {data.shape}")
    height, width = data.shape[:2]
    header = f"{kind}\n{width} {height}\n-1.0\n".encode("ascii")
    body = np.ascontiguousarray(np.flipud(data)).astype("<f4").tobytes()
    return atomic_write_bytes(path, header + body)


def read_pfm(path: str | Path) -> np.ndarray:
    """Read a PFM file (either byte order) as float32, rows from top to bottom."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    match = re.match(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", raw)
    if match is None:
        raise FormatError(f"{path}: not a PFM file (bad header)")
    kind, width, height, scale = (
        match.group(1),
        int(match.group(2)),
        int(match.group(3)),
        float(match.group(4)),
    )
    channels = 3 if kind == b"PF" else 1
    count = width * height * channels
    body = raw[match.end() :]
    if len(body) != 4 * count:
        raise FormatError(f"{path}: PFM body has {len(body)} bytes, header promises {4 * count}")
    dtype = "<f4" if scale < 0 else ">f4"
    data = np.frombuffer(body, dtype=dtype, count=count).astype(np.float32)
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.flipud(data.reshape(shape)).copy()


# ----------------------------------------------------------------------------------------------- PNG
def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write a uint8 or uint16 image as PNG atomically (grey (H, W) or colour (H, W, 3) in RGB order)."""
    import cv2

    data = np.asarray(image)
    if data.dtype not in (np.uint8, np.uint16):
        raise FormatError(f"{path}: PNG needs uint8 or uint16 data, got {data.dtype}")
    if data.ndim == 3:
        data = cv2.cvtColor(data, cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", data)
    if not ok:
        raise FormatError(f"{path}: OpenCV could not encode the image")
    return atomic_write_bytes(path, encoded.tobytes())


def read_png(path: str | Path) -> np.ndarray:
    """Read a PNG unchanged (uint8 or uint16; colour comes back in RGB order)."""
    import cv2

    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: file not found")
    data = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if data is None:
        raise FormatError(f"{path}: not a readable image")
    if data.ndim == 3:
        data = cv2.cvtColor(data, cv2.COLOR_BGR2RGB)
    return data


def image_to_float(image: np.ndarray) -> np.ndarray:
    """An 8- or 16-bit image as float32 in [0, 1]."""
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    if image.dtype == np.uint16:
        return image.astype(np.float32) / 65535.0
    return image.astype(np.float32)


# --------------------------------------------------------------------------------------------- calib
@dataclass(frozen=True)
class Calib:
    """Middlebury 2014 calibration of a rectified pair (intrinsics in px, baseline in mm).

    ``cam0`` and ``cam1`` are the 3x3 intrinsic matrices; pixel (i, j) has its centre at (i, j).
    ``doffs = cx1 - cx0``, so ``Z = focal_px * baseline_mm / (d + doffs)``. ``dyavg`` and ``dymax`` are the mean
    and largest vertical offset in px between corresponding points (non-zero only where a refracting plate bends
    the rays slightly out of the epipolar plane).
    """

    cam0: np.ndarray
    cam1: np.ndarray
    doffs: float
    baseline_mm: float
    width: int
    height: int
    ndisp: int
    vmin: float = 0.0
    vmax: float = 0.0
    isint: int = 0
    dyavg: float = 0.0
    dymax: float = 0.0
    extra: dict[str, str] = field(default_factory=dict)

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (fx of the left camera)."""
        return float(self.cam0[0, 0])

    def depth_from_disparity(self, disparity: np.ndarray) -> np.ndarray:
        """Z in mm for a disparity map in px; inf where the disparity is not finite or ``d + doffs <= 0``."""
        disparity = np.asarray(disparity, dtype=np.float64)
        denom = disparity + self.doffs
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(np.isfinite(denom) & (denom > 0), self.focal_px * self.baseline_mm / denom, np.inf)
        return depth

    def disparity_from_depth(self, depth_mm: np.ndarray) -> np.ndarray:
        """Disparity in px for Z in mm; inf where Z is not finite or not positive."""
        depth_mm = np.asarray(depth_mm, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            disp = np.where(
                np.isfinite(depth_mm) & (depth_mm > 0),
                self.focal_px * self.baseline_mm / depth_mm - self.doffs,
                np.inf,
            )
        return disp


def _matrix_text(matrix: np.ndarray) -> str:
    rows = ["{:.6f} {:.6f} {:.6f}".format(*row) for row in np.asarray(matrix, dtype=float)]
    return "[" + "; ".join(rows) + "]"


def write_calib(path: str | Path, calib: Calib) -> Path:
    """Write ``calib.txt`` with every Middlebury 2014 field (plus any ``extra`` key=value lines)."""
    lines = [
        f"cam0={_matrix_text(calib.cam0)}",
        f"cam1={_matrix_text(calib.cam1)}",
        f"doffs={calib.doffs:.6f}",
        f"baseline={calib.baseline_mm:.6f}",
        f"width={calib.width}",
        f"height={calib.height}",
        f"ndisp={calib.ndisp}",
        f"isint={calib.isint}",
        f"vmin={calib.vmin:.6f}",
        f"vmax={calib.vmax:.6f}",
        f"dyavg={calib.dyavg:.6f}",
        f"dymax={calib.dymax:.6f}",
    ]
    lines += [f"{key}={value}" for key, value in calib.extra.items()]
    return atomic_write_text(path, "\n".join(lines) + "\n")


def read_calib(path: str | Path) -> Calib:
    """Read a Middlebury 2014 ``calib.txt``; a missing required field is a one-line :class:`FormatError`."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: file not found")
    values: dict[str, str] = {}
    for line in path.read_text().splitlines():
        if "=" in line:
            key, value = line.split("=", 1)
            values[key.strip()] = value.strip()
    required = ("cam0", "cam1", "doffs", "baseline", "width", "height")
    for key in required:
        if key not in values:
            raise FormatError(f"{path}: missing field '{key}' (Middlebury calib.txt needs {', '.join(required)})")

    def matrix(key: str) -> np.ndarray:
        text = values[key].strip("[]")
        try:
            rows = [[float(v) for v in row.split()] for row in text.split(";")]
            out = np.array(rows, dtype=np.float64)
        except ValueError:
            raise FormatError(f"{path}: field '{key}' is not a 3x3 matrix: {values[key]}") from None
        if out.shape != (3, 3):
            raise FormatError(f"{path}: field '{key}' is not a 3x3 matrix: {values[key]}")
        return out

    def number(key: str, default: float = 0.0) -> float:
        try:
            return float(values.get(key, default))
        except ValueError:
            raise FormatError(f"{path}: field '{key}' is not a number: {values[key]}") from None

    known = {*required, "ndisp", "vmin", "vmax", "isint", "dyavg", "dymax"}
    return Calib(
        cam0=matrix("cam0"),
        cam1=matrix("cam1"),
        doffs=number("doffs"),
        baseline_mm=number("baseline"),
        width=int(number("width")),
        height=int(number("height")),
        ndisp=int(number("ndisp", 0)),
        vmin=number("vmin"),
        vmax=number("vmax"),
        isint=int(number("isint", 0)),
        dyavg=number("dyavg"),
        dymax=number("dymax"),
        extra={k: v for k, v in values.items() if k not in known},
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

    Raises:
        FormatError: a missing image or calib file, or a corrupt file, named in one line.
    """
    path = Path(path)
    if not path.is_dir():
        raise FormatError(f"{path}: not a sample folder")
    im0 = image_to_float(read_png(path / "im0.png"))
    im1 = image_to_float(read_png(path / "im1.png"))
    if im0.shape != im1.shape:
        raise FormatError(f"{path}: im0.png {im0.shape} and im1.png {im1.shape} differ in size")
    sample = Sample(path=path, im0=im0, im1=im1, calib=read_calib(path / "calib.txt"))
    if labels:
        for name in (*SAMPLE_LABELS, "disp0_vessel.pfm"):
            file = path / name
            if file.exists():
                value = read_pfm(file) if name.endswith(".pfm") else read_png(file)
                setattr(sample, name.split(".")[0], value)
    meta = path / "meta.json"
    if meta.exists():
        sample.meta = json.loads(meta.read_text())
    return sample


__all__ = [
    "SAMPLE_IMAGES",
    "SAMPLE_LABELS",
    "Calib",
    "FormatError",
    "Sample",
    "atomic_path",
    "image_to_float",
    "load_sample",
    "read_calib",
    "read_pfm",
    "read_png",
    "write_calib",
    "write_pfm",
    "write_png",
]

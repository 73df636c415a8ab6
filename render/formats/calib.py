"""Middlebury 2014 ``calib.txt``: the :class:`Calib` of a rectified pair, read and written."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phantom.common.files import atomic_write_text
from render.formats.images import FormatError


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

"""A simulated sample around a straight tube whose top surface is solved in closed form (ray-cylinder): the
measure tests' fixture."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from stereo_fixtures import FOCAL_PX, calib_for

from render.formats import write_calib, write_pfm, write_png

H, W = 48, 96
# A tube along x at y = 5 mm, z = 500 mm, radius 3 mm, x in [-200, 200] mm (wider than the view).
Y0, Z0, R = 5.0, 500.0, 3.0


def cylinder_depth() -> np.ndarray:
    """Z of the first hit of each pixel's ray on the infinite cylinder (y - Y0)^2 + (z - Z0)^2 = R^2 (inf: miss)."""
    calib = calib_for(W, H)
    rows = np.mgrid[0:H, 0:W][0].astype(np.float64)
    vy, vz = (rows - calib.cam0[1, 2]) / FOCAL_PX, np.ones((H, W))
    # Along the unscaled ray p = t (vx, vy, 1): (t vy - Y0)^2 + (t - Z0)^2 = R^2, z = t.
    a = vy**2 + vz**2
    b = -2.0 * (vy * Y0 + vz * Z0)
    c = Y0**2 + Z0**2 - R**2
    disc = b**2 - 4 * a * c
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    z = np.where(disc >= 0, t * vz, np.inf)
    return z


def write_sample(folder: Path, disp: np.ndarray, vessel: np.ndarray) -> None:
    write_png(folder / "im0.png", np.full((H, W), 128, np.uint8))
    write_png(folder / "im1.png", np.full((H, W), 128, np.uint8))
    write_calib(folder / "calib.txt", calib_for(W, H))
    write_png(folder / "vessel0.png", vessel)
    write_pfm(folder / "disp0.pfm", disp)
    tube = {"id": 1, "diameter_mm": 2 * R, "centerline_mm": [[-200.0, Y0, Z0], [0.0, Y0, Z0], [200.0, Y0, Z0]]}
    (folder / "phantom.json").write_text(json.dumps({"units": "mm", "vessels": [tube]}))

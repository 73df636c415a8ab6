"""Measurements of one straight vessel in a rendered view: contrast, apparent width (FWHM), edge rise.

The optics benchmark (:mod:`render.optics.bench`) renders a single straight vessel running along the image's
columns (the y axis), so each image column is one position ``x`` across the vessel and a band of rows averages
into one profile. On that profile:

- contrast ``C = 1 - I_vessel / I_background``: medians over the vessel's central half (``|x - x0| < D / 4``)
  and over a band beside it on both sides (``band_mm`` from the vessel's axis), as in the photon Monte Carlo's
  table (docs/rendering.md);
- apparent width: the full width at half of the dip ``I_background - I(x)`` at the vessel's centre (mm),
  crossings interpolated linearly on the profile smoothed by a [1, 2, 1] / 4 kernel (less noise, the same
  operator for every image compared);
- edge rise: the 10-90 % rise of the equivalent step, ``step / steepest slope`` on each edge with the step
  ``I_background - I_vessel`` (the 10-90 % distance of a linear ramp, 0.98 of it for a Gaussian-blurred step),
  mean of both edges, in pixels of the view and in mm. Unlike a 10 %-level crossing it is not pulled out by a
  broad shoulder beside the vessel (the tube's shadow on the acrylic phantom's background).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BAND_MM = (6.0, 12.0)  # background band, distance from the vessel's axis (the reference MC's band)


@dataclass(frozen=True)
class VesselMeasure:
    """What one profile says about its vessel."""

    contrast: float
    fwhm_mm: float
    rise_px: float
    rise_mm: float
    background: float

    def as_dict(self) -> dict[str, float]:
        """Plain floats for JSON."""
        return {k: float(v) for k, v in self.__dict__.items()}


def column_x_mm(width: int, cx: float, focal_px: float, camera_x_mm: float, z_mm: float) -> np.ndarray:
    """x (mm, the rig's frame) of each image column's centre at depth ``z_mm`` for a pinhole view.

    Args:
        width: image width, px; cx, focal_px: the view's principal point and focal length, px;
        camera_x_mm: the view's camera centre x; z_mm: depth of the plane the profile is read on.

    Returns:
        (width,) float64 x positions, mm.
    """
    return camera_x_mm + (np.arange(width, dtype=np.float64) - cx) * z_mm / focal_px


def _crossing(x: np.ndarray, y: np.ndarray, level: float, start: int, step: int) -> float:
    """x where ``y`` first falls below ``level`` walking from index ``start`` by ``step`` (linear interpolation)."""
    i = start
    while 0 <= i + step < len(y):
        j = i + step
        if y[j] < level <= y[i]:
            t = (y[i] - level) / (y[i] - y[j])
            return float(x[i] + t * (x[j] - x[i]))
        i = j
    return float("nan")


def covers_vessel(x_mm: np.ndarray, x0_mm: float, diameter_mm: float, band_mm: tuple[float, float] = BAND_MM) -> bool:
    """Whether columns at ``x_mm`` hold the vessel's centre (within a quarter diameter of ``x0_mm``) and at least
    two columns of the background band, as :func:`measure_profile` needs."""
    distance = np.abs(np.asarray(x_mm, np.float64) - x0_mm)
    band = (distance >= band_mm[0]) & (distance <= band_mm[1])
    return bool((distance < 0.25 * diameter_mm).any() and band.sum() >= 2)


def measure_profile(
    profile: np.ndarray,
    x_mm: np.ndarray,
    x0_mm: float,
    diameter_mm: float,
    *,
    band_mm: tuple[float, float] = BAND_MM,
) -> VesselMeasure:
    """Contrast, FWHM and 10-90 % edge rise of a vessel at ``x0_mm`` in a profile across it.

    Args:
        profile: (W,) radiance per column (rows already averaged).
        x_mm: (W,) x of each column at the vessel's depth, mm, increasing or decreasing.
        x0_mm: the vessel's axis, mm; diameter_mm: its true diameter.
        band_mm: (near, far) distance of the background band from the axis, mm.

    Returns:
        :class:`VesselMeasure` (NaN width or rise where the dip never falls to the level on a side).
    """
    profile = np.asarray(profile, np.float64)
    offset = np.asarray(x_mm, np.float64) - x0_mm
    distance = np.abs(offset)
    centre = distance < 0.25 * diameter_mm
    band = (distance >= band_mm[0]) & (distance <= band_mm[1])
    if not covers_vessel(x_mm, x0_mm, diameter_mm, band_mm):
        raise ValueError("the profile does not cover the vessel's centre and its background band")
    background = float(np.median(profile[band]))
    vessel = float(np.median(profile[centre]))
    contrast = 1.0 - vessel / background
    step_height = background * contrast
    smooth = np.convolve(np.pad(profile, 1, mode="edge"), [0.25, 0.5, 0.25], mode="valid")
    dip = (background - smooth) / step_height if contrast > 0 else np.zeros_like(profile)
    middle = int(np.argmin(distance))
    pitch_mm = float(np.median(np.abs(np.diff(x_mm))))
    slope = np.abs(np.gradient(profile, offset))
    widths, edges = [], []
    for side in (-1, 1):
        widths.append(abs(_crossing(offset, dip, 0.5, middle, side)))
        # the steepest slope between the central half and the background band on this side
        near = (side * offset > 0.25 * diameter_mm) & (side * offset < band_mm[0])
        steepest = float(slope[near].max()) if near.any() else float("nan")
        edges.append(abs(step_height) / steepest if steepest > 0 else float("nan"))
    fwhm = float(sum(widths))
    rise_mm = float(np.mean(edges))
    return VesselMeasure(contrast, fwhm, rise_mm / pitch_mm, rise_mm, background)

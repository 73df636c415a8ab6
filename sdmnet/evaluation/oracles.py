"""Trivial references that read the labels: a flat map at the label median and a least-squares plane.

They are oracles, not methods (both see the sample's labels), and they are the floor a stereo method must beat:
the flat map knows the scene's mean distance, the plane also knows its tilt, so beating the plane means that a
method has resolved relief beyond a plane (the phantom's vessels, the skin's curvature). Every evaluation scores
both per mask beside the methods (``reference_flat`` and ``reference_plane`` in ``metrics.json``).
"""

from __future__ import annotations

import numpy as np

REFERENCES = ("flat", "plane")
# The score group of each oracle in metrics.json and its title in the tables.
ORACLE_TITLES = {
    "reference_flat": "flat map at the label median",
    "reference_plane": "least-squares plane of the labels",
}
# The same oracles' names in table rows and paired differences ("SDMNet - flat map").
ORACLE_SHORT_TITLES = {"reference_flat": "flat map", "reference_plane": "LSQ plane"}

REFERENCE_DEFINITIONS = {
    "reference_flat": (
        "MAE and bad-1 of a flat map d = median of the sample's labels, per mask (an oracle reference, not a "
        "method: a method that does not beat it has not resolved the scene's relief)"
    ),
    "reference_plane": (
        "MAE and bad-1 of the least-squares plane d = a*x + b*y + c fitted to all of the sample's finite labels "
        "(x, y = pixel column, row), per mask (an oracle reference: a method that does not beat it has resolved no "
        "more than the scene's distance and tilt)"
    ),
}


def fit_plane(disp_gt: np.ndarray, mask: np.ndarray | None = None) -> tuple[float, float, float]:
    """Least-squares plane ``d = a*x + b*y + c`` through the labels of one sample.

    The fit runs on coordinates centred on the labelled pixels (better conditioned than raw columns and rows)
    and is converted back, so the coefficients equal ``np.linalg.lstsq`` on ``[x, y, 1]``.

    Args:
        disp_gt: (H, W) disparity label in px, non-finite where there is no label.
        mask: (H, W) bool, the pixels to fit (default: every finite label); non-finite labels are always left out.

    Returns:
        ``(a, b, c)``: px per column, px per row, px at pixel (0, 0). Fewer than 3 labelled pixels or collinear
        ones give the flat fit ``(0, 0, mean)`` (NaN if there is no label at all).
    """
    disp_gt = np.asarray(disp_gt, dtype=np.float64)
    use = np.isfinite(disp_gt)
    if mask is not None:
        use &= np.asarray(mask, dtype=bool)
    rows, cols = np.nonzero(use)
    values = disp_gt[use]
    if values.size == 0:
        return 0.0, 0.0, float("nan")
    x0, y0, v0 = cols.mean(), rows.mean(), values.mean()
    design = np.stack([cols - x0, rows - y0], axis=1)
    if values.size < 3 or np.linalg.matrix_rank(design) < 2:
        return 0.0, 0.0, float(v0)
    (a, b), *_ = np.linalg.lstsq(design, values - v0, rcond=None)
    return float(a), float(b), float(v0 - a * x0 - b * y0)


def plane_map(disp_gt: np.ndarray) -> np.ndarray:
    """The plane of :func:`fit_plane` evaluated on every pixel: (H, W) float64 disparity in px."""
    a, b, c = fit_plane(disp_gt)
    height, width = np.shape(disp_gt)
    rows, cols = np.mgrid[0:height, 0:width]
    return a * cols + b * rows + c


def flat_map(disp_gt: np.ndarray) -> np.ndarray:
    """A constant (H, W) map at the median of the finite labels (px)."""
    disp_gt = np.asarray(disp_gt, dtype=np.float64)
    return np.full(disp_gt.shape, float(np.median(disp_gt[np.isfinite(disp_gt)])))


def reference_maps(disp_gt: np.ndarray) -> dict[str, np.ndarray]:
    """``{"flat": ..., "plane": ...}``, the two oracle maps of one sample; empty when it has no finite label."""
    if not np.isfinite(np.asarray(disp_gt, dtype=np.float64)).any():
        return {}
    return {"flat": flat_map(disp_gt), "plane": plane_map(disp_gt)}


__all__ = [
    "ORACLE_SHORT_TITLES",
    "ORACLE_TITLES",
    "REFERENCES",
    "REFERENCE_DEFINITIONS",
    "fit_plane",
    "flat_map",
    "plane_map",
    "reference_maps",
]

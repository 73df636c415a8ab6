"""The ablation's error regions: ``vessel``, ``border`` (the left margin the region strategy leaves out) and ``rest``.

The masks of one sample, MAE and bad-1 of a prediction on each, the |error| map and the per-sample figure
``ABL/error_regions/SAMPLE.png`` (rows: variants; columns: |error| on all labels, then on each region only).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from sdmnet.evaluation.figures import colorize_error, colour_bar, grid
from sdmnet.evaluation.intervals import INTERVAL_KEYS
from sdmnet.evaluation.metrics import disparity_metrics
from sdmnet.evaluation.report import thumb

REGIONS = ("vessel", "border", "rest")
REGION_DEFINITIONS = {
    "vessel": "labelled pixels on a vessel (vessel0 > 0)",
    "border": (
        "labelled non-vessel pixels in the left image's margin x < min_disp + max_disp, whose match may lie "
        "outside the right image (the columns the region strategy leaves out of the loss)"
    ),
    "rest": "every other labelled pixel",
}


def region_masks(disp_gt: np.ndarray, vessel: np.ndarray | None, margin_px: int) -> dict[str, np.ndarray]:
    """The ``vessel``, ``border`` and ``rest`` masks of one sample (see :data:`REGION_DEFINITIONS`).

    Args:
        disp_gt: (H, W) label in px, non-finite where there is none.
        vessel: (H, W) vessel ids (0 = background) or None (then no vessel region).
        margin_px: the left margin in px (``min_disp + max_disp`` of the run).

    Returns:
        Three (H, W) bool masks, disjoint, inside the labelled pixels.
    """
    labelled = np.isfinite(disp_gt)
    on_vessel = labelled & (np.asarray(vessel) > 0) if vessel is not None else np.zeros_like(labelled)
    cols = np.arange(labelled.shape[1])[None, :]
    border = labelled & ~on_vessel & (cols < margin_px)
    return {"vessel": on_vessel, "border": border, "rest": labelled & ~on_vessel & ~border}


def region_scores(pred: np.ndarray, disp_gt: np.ndarray, regions: Mapping[str, np.ndarray]) -> dict[str, dict]:
    """MAE and bad-1 of one prediction per region (None for an empty region)."""
    return {
        name: {k: disparity_metrics(pred, disp_gt, mask)[k] for k in INTERVAL_KEYS} for name, mask in regions.items()
    }


def abs_error(pred: np.ndarray, disp_gt: np.ndarray) -> np.ndarray:
    """|pred - label| in px, inf where there is no label."""
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(disp_gt), np.abs(pred - disp_gt), np.inf)


def region_figure(
    name: str, errors: Mapping[str, np.ndarray], regions: Mapping[str, np.ndarray], error_max: float
) -> np.ndarray:
    """One sample's figure: rows = variants; columns = |error| on all labels, then on each region only."""
    rows = []
    for err in errors.values():
        tiles = [thumb(colorize_error(err, error_max))]
        tiles += [thumb(colorize_error(np.where(regions[r], err, np.inf), error_max)) for r in REGIONS]
        rows.append(tiles)
    width = min(sum(t.shape[1] for t in rows[0][:2]), 512)
    return grid(
        rows,
        [f"{name}: |error| (all)", *(f"|error| ({r})" for r in REGIONS)],
        row_titles=[f"{v} (mean over seeds)" for v in errors],
        footer=[colour_bar(width, 0.0, error_max, "error")],
    )

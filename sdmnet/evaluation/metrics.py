"""Disparity, depth and reconstruction metrics of a predicted disparity map against exact labels (numpy only).

Every figure is defined once in :data:`DEFINITIONS`; the evaluation writes those strings into ``metrics.json``
beside the numbers, so a reader never has to guess what "bad-1" or "D1" meant.

Conventions: disparity is positive px from the left view (``x_right = x_left - d``); a label is valid where it is
finite (our format and Middlebury use inf for "no label"; the KITTI reader turns its 0 into inf). Pixel centres
lie at integer coordinates.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence

import numpy as np

from sdmnet.data.masks import label_masks
from sdmnet.evaluation.errors import EvalError
from sdmnet.evaluation.oracles import REFERENCE_DEFINITIONS, reference_maps
from sdmnet.matching import fill_invalid

BAD_THRESHOLDS_PX = (0.5, 1.0, 2.0, 3.0)
KITTI_ABS_PX = 3.0
KITTI_REL = 0.05

DEFINITIONS = {
    "mae_px": "MAE (paper eq. 7) = EPE = mean over the mask of |d_pred - d_gt| in px",
    "rmse_px": "RMSE = sqrt(mean over the mask of (d_pred - d_gt)^2) in px",
    "bias_px": "mean over the mask of d_pred - d_gt in px (signed: positive = the prediction is nearer to the cameras "
    "than the labels); an MAE close to |bias| is a systematic offset, not noise",
    **{
        f"bad_{t:g}_pct": f"bad-{t:g} = 100 * fraction of mask pixels with |d_pred - d_gt| > {t:g} px"
        for t in BAD_THRESHOLDS_PX
    },
    "d1_pct": (
        "KITTI 2015 D1 = 100 * fraction of mask pixels with |d_pred - d_gt| > 3 px AND |d_pred - d_gt| > 0.05 * |d_gt|"
    ),
    "depth_mae_mm": (
        "mean over the mask of |Z_pred - Z_gt| in mm, Z = focal_px * baseline_mm / (d + doffs) from calib.txt for "
        "both maps; pixels whose predicted d + doffs <= 0 (no finite depth) are left out and counted in "
        "depth_valid_pct"
    ),
    "depth_rmse_mm": "sqrt(mean over the mask of (Z_pred - Z_gt)^2) in mm, same pixels as depth_mae_mm",
    "depth_valid_pct": "100 * fraction of mask pixels where the predicted disparity gives a finite positive depth",
    "pixels": "number of pixels in the mask",
    "density_pct": (
        "100 * fraction of mask pixels with a finite prediction; non-finite predictions are filled before "
        "scoring by KITTI's background interpolation (each row's gap takes the smaller of its valid neighbours)"
    ),
    "out_noc_3px_pct": "KITTI 2012 Out-Noc = 100 * fraction of nocc pixels with |d_pred - d_gt| > 3 px",
    "out_all_3px_pct": "KITTI 2012 Out-All = 100 * fraction of all labelled pixels with |d_pred - d_gt| > 3 px",
    "ssim": (
        "reconstruction SSIM (paper section 5.4, no labels needed): skimage structural_similarity on the 0-255 "
        "grey scale (7x7 uniform window, data_range 255) between a view and the other view warped by the "
        "predicted disparity (left: I_r(x - d_left); right: I_l(x + d_right), linear along x), averaged over "
        "pixels whose whole 7x7 window samples inside the other image, then over both views (higher is better)"
    ),
    "l1": (
        "reconstruction L1 (paper section 5.4): mean |I - I'| on the 0-255 grey scale over the pixels whose "
        "warp samples inside the other image, averaged over both views (lower is better)"
    ),
    **REFERENCE_DEFINITIONS,
    "mean": "mean over samples of each per-sample figure; samples where a mask is empty are left out (count n)",
}


# -------------------------------------------------------------------------------------- disparity
def check_depth_terms(focal_baseline: float | None, doffs: float) -> None:
    """Refuse, in one :class:`EvalError` line, a ``focal_baseline`` that is not a finite number > 0 (None: no depth
    figures) or a ``doffs`` that is not finite: ``Z = f b / (d + doffs)`` of a negative or NaN product gives depth
    figures (or a depth_valid_pct of 0) that read as real."""
    real = lambda v: isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)  # noqa: E731
    if focal_baseline is not None and not (real(focal_baseline) and focal_baseline > 0):
        raise EvalError(
            f"focal_baseline = {focal_baseline!r}: allowed: focal_px * baseline_mm, a finite number > 0, or None "
            "(no depth figures)"
        )
    if not real(doffs):
        raise EvalError(f"doffs = {doffs!r}: allowed: a finite number of px (cx_right - cx_left)")


def disparity_metrics(
    disp_pred: np.ndarray,
    disp_gt: np.ndarray,
    mask: np.ndarray,
    *,
    focal_baseline: float | None = None,
    doffs: float = 0.0,
) -> dict[str, float | int | None]:
    """Disparity (and, with calib, depth) errors on one mask.

    Args:
        disp_pred: (H, W) predicted disparity in px; non-finite values are filled by :func:`fill_invalid`.
        disp_gt: (H, W) label in px (finite inside ``mask``).
        mask: (H, W) bool, the pixels to score.
        focal_baseline: ``focal_px * baseline_mm`` of the rig; None skips the depth figures.
        doffs: ``cx_right - cx_left`` in px.

    Returns:
        The figures of :data:`DEFINITIONS` (keys ``mae_px`` ... ``depth_rmse_mm``); all None for an empty mask.
    """
    disp_pred = np.asarray(disp_pred, dtype=np.float64)
    disp_gt = np.asarray(disp_gt, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if disp_pred.shape != disp_gt.shape or mask.shape != disp_gt.shape:
        raise EvalError(
            f"shapes differ: prediction {disp_pred.shape}, label {disp_gt.shape}, mask {mask.shape}; allowed: one shape"
        )
    unlabelled = mask & ~np.isfinite(disp_gt)
    if unlabelled.any():
        first = tuple(int(v) for v in np.argwhere(unlabelled)[0])
        raise EvalError(
            f"the mask holds {int(unlabelled.sum())} pixels without a finite label (first at {first}: "
            f"{disp_gt[first]}); allowed: a mask inside the finite labels (label_masks gives such masks)"
        )
    check_depth_terms(focal_baseline, doffs)
    bad = [f"bad_{t:g}_pct" for t in BAD_THRESHOLDS_PX]
    keys = ["pixels", "density_pct", "mae_px", "rmse_px", "bias_px", *bad, "d1_pct"]
    n = int(mask.sum())
    if n == 0:
        out: dict[str, float | int | None] = dict.fromkeys(keys)
        out["pixels"] = 0
        if focal_baseline is not None:
            out.update(depth_mae_mm=None, depth_rmse_mm=None, depth_valid_pct=None)
        return out
    density = 100.0 * float(np.isfinite(disp_pred[mask]).mean())
    pred = fill_invalid(disp_pred).astype(np.float64)[mask]
    gt = disp_gt[mask]
    signed = pred - gt
    err = np.abs(signed)
    out = {
        "pixels": n,
        "density_pct": density,
        "mae_px": float(err.mean()),
        "rmse_px": float(np.sqrt((err**2).mean())),
        "bias_px": float(signed.mean()),
    }
    for t in BAD_THRESHOLDS_PX:
        out[f"bad_{t:g}_pct"] = 100.0 * float((err > t).mean())
    out["d1_pct"] = 100.0 * float(((err > KITTI_ABS_PX) & (err > KITTI_REL * np.abs(gt))).mean())
    if focal_baseline is not None:
        out.update(depth_metrics(pred, gt, focal_baseline, doffs))
    return out


def depth_metrics(pred: np.ndarray, gt: np.ndarray, focal_baseline: float, doffs: float) -> dict[str, float | None]:
    """Depth errors in mm of flat arrays of predicted and true disparities (px), through ``Z = f b / (d + doffs)``
    (``focal_baseline`` and ``doffs`` checked by :func:`check_depth_terms`)."""
    check_depth_terms(focal_baseline, doffs)
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    ok = (pred + doffs > 0) & (gt + doffs > 0)
    if not ok.any():
        return {"depth_mae_mm": None, "depth_rmse_mm": None, "depth_valid_pct": 0.0}
    z_pred = focal_baseline / (pred[ok] + doffs)
    z_gt = focal_baseline / (gt[ok] + doffs)
    err = np.abs(z_pred - z_gt)
    return {
        "depth_mae_mm": float(err.mean()),
        "depth_rmse_mm": float(np.sqrt((err**2).mean())),
        "depth_valid_pct": 100.0 * float(ok.mean()),
    }


# --------------------------------------------------------------------------------- reconstruction
def check_views(left: np.ndarray, right: np.ndarray, disp_left: np.ndarray, disp_right: np.ndarray | None) -> None:
    """One :class:`EvalError` line unless both images are (H, W) grey and both disparities (H, W) of that size:
    a colour image or a prediction of another size failed deep in the warp (a ValueError, an IndexError)."""
    shapes = {"left": np.shape(left), "right": np.shape(right), "disparity": np.shape(disp_left)}
    if disp_right is not None:
        shapes["right disparity"] = np.shape(disp_right)
    if len(shapes["left"]) != 2 or len(set(shapes.values())) > 1:
        given = ", ".join(f"{name} {shape}" for name, shape in shapes.items())
        raise EvalError(f"reconstruction scores: {given}; allowed: (H, W) grey images and disparities of one size")


def warp_x(image: np.ndarray, shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample ``image`` at ``(x + shift(x, y), y)`` with linear interpolation along x.

    Args:
        image: (H, W) float image.
        shift: (H, W) float shift in px (``-d_left`` reconstructs the left view from the right image).

    Returns:
        The warped (H, W) float64 image and an (H, W) bool mask of pixels that sampled inside the image.
    """
    image, shift = np.asarray(image, dtype=np.float64), np.asarray(shift, dtype=np.float64)
    if image.ndim != 2 or shift.shape != image.shape:
        raise EvalError(f"warp_x: image {image.shape} and shift {shift.shape}; allowed: one (H, W) shape, grey image")
    height, width = image.shape
    x = np.arange(width, dtype=np.float64)[None, :] + shift
    inside = np.isfinite(x) & (x >= 0.0) & (x <= width - 1)
    xc = np.clip(np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0), 0.0, width - 1)
    x0 = np.minimum(np.floor(xc).astype(np.int64), width - 2) if width > 1 else np.zeros_like(xc, dtype=np.int64)
    frac = xc - x0
    rows = np.arange(height)[:, None]
    x1 = np.minimum(x0 + 1, width - 1)
    warped = (1.0 - frac) * image[rows, x0] + frac * image[rows, x1]
    return warped, inside


def _ssim_map(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from skimage.metrics import structural_similarity

    _, full = structural_similarity(a, b, win_size=7, data_range=255.0, full=True)
    return full


def reconstruction_scores(
    left: np.ndarray,
    right: np.ndarray,
    disp_left: np.ndarray,
    disp_right: np.ndarray | None = None,
) -> dict[str, float | None]:
    """SSIM and L1 between each view and the other view warped by the predicted disparity (section 5.4).

    Args:
        left, right: (H, W) images in [0, 1] (scored on the 0-255 scale like the paper).
        disp_left: (H, W) left-view disparity in px; ``I_l'(x) = I_r(x - d_l(x))``.
        disp_right: (H, W) right-view disparity in px; ``I_r'(x) = I_l(x + d_r(x))``; None scores the left only.

    Returns:
        ``ssim_left, l1_left, ssim_right, l1_right`` (None when not computed) and their means ``ssim``, ``l1``.
    """
    from scipy.ndimage import binary_erosion

    check_views(left, right, disp_left, disp_right)
    left255 = np.asarray(left, dtype=np.float64) * 255.0
    right255 = np.asarray(right, dtype=np.float64) * 255.0
    out: dict[str, float | None] = {}
    pairs = [("left", left255, right255, -fill_invalid(disp_left))]
    if disp_right is not None:
        pairs.append(("right", right255, left255, fill_invalid(disp_right)))
    for name, ref, other, shift in pairs:
        warped, inside = warp_x(other, shift)
        if not inside.any():
            out[f"ssim_{name}"] = out[f"l1_{name}"] = None
            continue
        # SSIM only where the whole 7x7 window lies inside the valid warp, so the margins never leak in.
        core = binary_erosion(inside, structure=np.ones((7, 7), dtype=bool), border_value=0)
        out[f"ssim_{name}"] = float(_ssim_map(ref, warped)[core].mean()) if core.any() else None
        out[f"l1_{name}"] = float(np.abs(ref - warped)[inside].mean())
    for key in ("ssim", "l1"):
        values = [out.get(f"{key}_{v}") for v in ("left", "right")]
        values = [v for v in values if v is not None]
        out[key] = float(np.mean(values)) if values else None
    out.setdefault("ssim_right", None)
    out.setdefault("l1_right", None)
    return out


# ------------------------------------------------------------------------------------------ sample
def score_sample(
    disp_pred: np.ndarray,
    disp_gt: np.ndarray | None,
    masks: Mapping[str, np.ndarray] | None = None,
    *,
    focal_baseline: float | None = None,
    doffs: float = 0.0,
    left: np.ndarray | None = None,
    right: np.ndarray | None = None,
    disp_right_pred: np.ndarray | None = None,
) -> dict:
    """Every figure of one sample: per mask, KITTI 2012 Out-Noc/Out-All, and the reconstruction scores.

    Args:
        disp_pred: (H, W) predicted left disparity in px.
        disp_gt: (H, W) label (inf = none), or None when the sample has no labels.
        masks: the masks of :func:`sdmnet.data.masks.label_masks`; default: only ``all``.
        focal_baseline, doffs: the calib's ``focal_px * baseline_mm`` and doffs (None: no depth figures).
        left, right: (H, W) images in [0, 1] for the reconstruction scores (None skips them).
        disp_right_pred: (H, W) predicted right-view disparity for the right view's reconstruction.

    Returns:
        ``{"masks": {name: figures}, "kitti2012": {...}, "reconstruction": {...}, "reference_flat": {...},
        "reference_plane": {...}}``.
    """
    result: dict = {"masks": {}, "kitti2012": {}, "reconstruction": {}}
    if disp_gt is not None:
        disp_gt = np.asarray(disp_gt, dtype=np.float64)
        disp_gt = np.where(np.isfinite(disp_gt), disp_gt, np.inf)
        if masks is None:
            masks = label_masks(disp_gt)
        if not isinstance(masks, Mapping) or "all" not in masks:
            given = sorted(masks) if isinstance(masks, Mapping) else type(masks).__name__
            raise EvalError(
                f"masks = {given}: no 'all' mask (every labelled pixel), on which KITTI 2012 Out-All is scored; "
                "allowed: a mapping {name: (H, W) bool} holding 'all' (sdmnet.data.masks.label_masks gives it)"
            )
        for name, mask in masks.items():
            result["masks"][name] = disparity_metrics(
                disp_pred, disp_gt, mask, focal_baseline=focal_baseline, doffs=doffs
            )
        # What the oracles score (flat map, plane): the relief a method must resolve to beat them.
        for ref, ref_map in reference_maps(disp_gt).items():
            result[f"reference_{ref}"] = {
                name: {k: disparity_metrics(ref_map, disp_gt, mask)[k] for k in ("mae_px", "bad_1_pct")}
                for name, mask in masks.items()
            }
        result["kitti2012"]["out_all_3px_pct"] = result["masks"]["all"]["bad_3_pct"]
        if "nocc" in result["masks"]:
            result["kitti2012"]["out_noc_3px_pct"] = result["masks"]["nocc"]["bad_3_pct"]
    if left is not None and right is not None:
        result["reconstruction"] = reconstruction_scores(left, right, disp_pred, disp_right_pred)
    return result


def mean_scores(samples: Sequence[Mapping]) -> dict:
    """Mean of each figure over the samples that have it (not None); ``n`` counts them per group."""

    def merge(items: list[Mapping]) -> dict:
        keys: list[str] = []
        for item in items:
            keys += [k for k in item if k not in keys]
        out: dict = {}
        for key in keys:
            values = [item.get(key) for item in items]
            if any(isinstance(v, Mapping) for v in values):
                out[key] = merge([v for v in values if isinstance(v, Mapping)])
                continue
            values = [v for v in values if v is not None]
            out[key] = float(np.mean(values)) if values else None
        counted = [item for item in items if item.get("mae_px", item.get("ssim")) is not None]
        if any("mae_px" in item or "ssim" in item for item in items):
            out["n"] = len(counted)
        return out

    return merge(list(samples))


__all__ = [
    "BAD_THRESHOLDS_PX",
    "DEFINITIONS",
    "check_depth_terms",
    "check_views",
    "depth_metrics",
    "disparity_metrics",
    "fill_invalid",
    "mean_scores",
    "reconstruction_scores",
    "score_sample",
    "warp_x",
]

"""Per-pixel confidence of stereo matchers: left-right consistency and SGBM's own matching cost and checks.

An *uncertainty map* is an (H, W) float32 array, larger = less trustworthy, +inf the least trusted. Ranking a
method's pixels by it (most trusted first) and scoring the kept fraction gives a sparsification curve.

Measures here:

- :func:`left_right_difference`: ``|d_L(x, y) - d_R(x - d_L(x, y), y)|`` for any method that gives both views
  (Hu and Mordohai 2012, "LRC").
- :func:`sgbm_cost_uncertainty`: the matching-cost peak ratio at the disparity SGBM chose (in the spirit of Hu and
  Mordohai's PKR), from a block cost recomputed on the images SGBM matched, over SGBM's own search window
  (OpenCV's StereoSGBM does not expose its cost volume).
- :func:`sgbm_rejected`: the pixels SGBM's own checks (left-right ``disp12MaxDiff``, uniqueness ratio, speckle
  filter) rejected and that :func:`sdmnet.matching.fill_invalid` then filled.

:class:`ConfidentSGBM` is an :class:`sdmnet.matching.SGBMMatcher` (same name, config, params, disparity) that also
answers :meth:`ConfidentSGBM.predict_uncertain`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import ClassVar

import numpy as np

from render.formats import Calib
from sdmnet.matching import SGBMMatcher, SGBMParams, fill_invalid, search_window, to_uint8

# Added to both terms of the peak ratio, in grey levels of mean block cost: a flat zero-cost region gives 1.
RATIO_EPS = 1e-3
# A per-pixel cost is at most 2 * preFilterCap + 255 / 4 <= 189.75 grey levels, so a finite peak ratio is at most
# (189.75 + RATIO_EPS) / RATIO_EPS < 2e5: this offset puts every rejected pixel behind every finite accepted one.
REJECTED_OFFSET = 1e6


def left_right_difference(d_left: np.ndarray, d_right: np.ndarray) -> np.ndarray:
    """Left-right consistency: ``|d_L(x, y) - d_R(x - d_L(x, y), y)|`` in px (Hu and Mordohai's LRC).

    ``d_R`` is sampled by linear interpolation along x between its two neighbouring columns.

    Args:
        d_left: (H, W) disparity of the left view in px (``x_right = x_left - d_L``).
        d_right: (H, W) disparity of the right view in px (``x_left = x_right + d_R``).

    Returns:
        (H, W) float32; +inf where ``x - d_L`` falls outside ``[0, W - 1]``, where ``d_L`` is not finite, or where
        a ``d_R`` value the interpolation uses (with a non-zero weight) is not finite.
    """
    d_left = np.asarray(d_left, dtype=np.float64)
    d_right = np.asarray(d_right, dtype=np.float64)
    if d_left.shape != d_right.shape or d_left.ndim != 2:
        raise ValueError(f"need two (H, W) disparity maps of one size, got {d_left.shape} and {d_right.shape}")
    height, width = d_left.shape
    with np.errstate(invalid="ignore"):
        xr = np.arange(width, dtype=np.float64)[None, :] - d_left
        inside = np.isfinite(xr) & (xr >= 0) & (xr <= width - 1)
    xr = np.where(inside, xr, 0.0)
    x0 = np.floor(xr).astype(np.intp)
    x1 = np.minimum(x0 + 1, width - 1)
    w = xr - x0
    rows = np.arange(height)[:, None]
    v0, v1 = d_right[rows, x0], d_right[rows, x1]
    ok = inside & np.isfinite(v0) & ((w == 0) | np.isfinite(v1))
    with np.errstate(invalid="ignore"):
        sampled = v0 + w * np.where(w == 0, 0.0, v1 - v0)
        out = np.abs(d_left - sampled)
    return np.where(ok, out, np.inf).astype(np.float32)


def _matched_images(left: np.ndarray, right: np.ndarray, params: SGBMParams) -> tuple[np.ndarray, np.ndarray]:
    """The two uint8 images SGBM matches (its Gaussian pre-filter, then 8 bits), as :class:`SGBMMatcher` does."""
    import cv2

    if params.prefilter_sigma_px > 0:
        left, right = (
            cv2.GaussianBlur(np.asarray(im, np.float32), (0, 0), params.prefilter_sigma_px) for im in (left, right)
        )
    return to_uint8(left), to_uint8(right)


def _channels(image: np.ndarray, cap: int) -> tuple[np.ndarray, np.ndarray]:
    """SGBM's two data channels of a uint8 image: the x-Sobel clipped to ``[-cap, cap]`` and the grey value.

    As OpenCV computes them (``calcPixelCostBT``): rows replicated at the top and bottom; the left border is
    replicated too (SGBMMatcher pads that side by replication); the last column has a zero gradient.
    """
    import cv2

    sobel = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    sobel[:, -1] = 0.0
    return np.clip(sobel, -cap, cap), image.astype(np.float32)


def sgbm_matching_costs(
    left: np.ndarray, right: np.ndarray, params: SGBMParams, calib: Calib | None = None
) -> Iterator[tuple[int, np.ndarray]]:
    """The block matching cost ``C(x, y, d)`` of each integer ``d`` of SGBM's search window, one (H, W) at a time.

    The cost is SGBM's own data term without its smoothness term: per pixel ``|S_L(x) - S_R(x - d)| +
    |I_L(x) - I_R(x - d)| / 4`` (S: x-Sobel clipped at ``pre_filter_cap``, I: grey level, both of the images SGBM
    matched), averaged over a ``block_size`` box window. That is OpenCV's pixel cost with plain absolute
    differences in place of Birchfield-Tomasi's sampling-insensitive ones. A sum of absolute differences on these
    channels (rather than a census cost) was chosen so that the measure judges SGBM's choice by the cost SGBM
    itself minimised: a ratio >= 1 then says that SGBM's own data term prefers another disparity. The window
    averages over its pixels inside both images (so border windows are not penalised for their size); ``C`` is
    +inf where ``x - d`` leaves the right image.

    Yields:
        ``(d, C_d)`` for ``d`` in ``[d_min, d_min + num)`` of :func:`sdmnet.matching.search_window`, ``C_d``
        (H, W) float32 in grey levels.
    """
    import cv2

    if left.shape != right.shape or np.ndim(left) != 2:
        raise ValueError(f"need two (H, W) images of one size, got {np.shape(left)} and {np.shape(right)}")
    a, b = _matched_images(left, right, params)
    (sl, il), (sr, ir) = _channels(a, params.pre_filter_cap), _channels(b, params.pre_filter_cap)
    height, width = a.shape
    k = (params.block_size, params.block_size)
    d_min, num = search_window(params, calib)
    for d in range(d_min, d_min + num):
        lo, hi = max(d, 0), min(width, width + d)  # columns x with 0 <= x - d <= W - 1
        cost = np.full((height, width), np.inf, np.float32)
        if lo >= hi:
            yield d, cost
            continue
        diff = np.zeros((height, width), np.float32)
        valid = np.zeros((height, width), np.float32)
        diff[:, lo:hi] = np.abs(sl[:, lo:hi] - sr[:, lo - d : hi - d]) + 0.25 * np.abs(
            il[:, lo:hi] - ir[:, lo - d : hi - d]
        )
        valid[:, lo:hi] = 1.0
        total = cv2.boxFilter(diff, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
        count = cv2.boxFilter(valid, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
        cost[:, lo:hi] = total[:, lo:hi] / count[:, lo:hi]
        yield d, cost


def sgbm_cost_uncertainty(
    left: np.ndarray, right: np.ndarray, d_left: np.ndarray, params: SGBMParams, calib: Calib | None = None
) -> np.ndarray:
    """Matching-cost peak ratio at the disparity SGBM chose: ``C(d*) / min_{|d - d*| >= 2} C(d)``.

    ``C`` is :func:`sgbm_matching_costs`'s cost, ``d* = round(d_left)``. Below 1: the chosen disparity matches the
    images better than any disparity 2 px or more away (smaller = a more distinct minimum); >= 1: another disparity
    matches better. :data:`RATIO_EPS` is added to both terms (a flat zero-cost region gives 1). The costs are
    streamed over ``d`` (no cost volume is held).

    Args:
        left, right: (H, W) float images in [0, 1], as given to SGBM.
        d_left: (H, W) left-view disparity in px (SGBM's, or any other to be judged by this cost).
        params: the SGBM parameters (pre-filter, block size, pre-filter cap, search window).
        calib: the pair's calibration (its ``ndisp`` sets the window) or None.

    Returns:
        (H, W) float32: +inf where ``d*`` is not finite, lies outside the search window or ``x - d*`` leaves the
        right image; 1 where no alternative ``|d - d*| >= 2`` has a finite cost (nothing to compare with).
    """
    d_left = np.asarray(d_left, dtype=np.float64)
    if d_left.shape != np.shape(left):
        raise ValueError(f"disparity {d_left.shape} and images {np.shape(left)} differ in size")
    finite = np.isfinite(d_left)
    dstar = np.where(finite, np.rint(np.where(finite, d_left, 0.0)), np.nan)
    chosen = np.full(d_left.shape, np.inf, np.float32)
    other = np.full(d_left.shape, np.inf, np.float32)
    with np.errstate(invalid="ignore"):
        for d, cost in sgbm_matching_costs(left, right, params, calib):
            chosen = np.where(dstar == d, cost, chosen)
            other = np.where(np.abs(dstar - d) >= 2, np.minimum(other, cost), other)
        ratio = (chosen + RATIO_EPS) / (other + RATIO_EPS)
    ratio = np.where(np.isfinite(chosen) & ~np.isfinite(other), 1.0, ratio)
    return np.where(np.isfinite(chosen), ratio, np.inf).astype(np.float32)


def sgbm_rejected(left: np.ndarray, right: np.ndarray, params: SGBMParams, calib: Calib | None = None) -> np.ndarray:
    """(H, W) bool: the pixels SGBM's own checks left invalid (its run with ``fill=False`` gives them non-finite)."""
    raw = SGBMMatcher(dataclasses.replace(params, fill=False))(left, right, calib)
    return ~np.isfinite(raw)


class ConfidentSGBM(SGBMMatcher):
    """An :class:`SGBMMatcher` (same ``name``, ``config``, ``params`` and disparity) with uncertainty maps."""

    uncertainty_measures: ClassVar[dict[str, str]] = {
        "cost": (
            "matching-cost peak ratio C(d*) / min over |d - d*| >= 2 of C(d) at SGBM's rounded disparity d*, C the "
            "box-window absolute difference of SGBM's clipped x-Sobel and grey-level channels over its search "
            "window (>= 1: another disparity matches better; inf: d* has no match in the right view)"
        ),
        "checks": (
            f"the pixels SGBM's own checks (left-right, uniqueness, speckle) rejected first, then by the cost "
            f"measure: cost + {REJECTED_OFFSET:g} on rejected pixels"
        ),
    }
    interval_measures: ClassVar[tuple[str, ...]] = ()  # rankings only, not spreads in px

    def predict_uncertain(
        self,
        left: np.ndarray,
        right: np.ndarray,
        calib: Calib | None = None,
        right_disparity: np.ndarray | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """SGBM's disparity (exactly ``SGBMMatcher(params)(left, right, calib)``) and its uncertainty maps
        (``right_disparity`` is not needed for them and is ignored).

        Returns:
            ``(disparity, {"cost": ..., "checks": ...})``: the (H, W) float32 disparity and (H, W) float32 maps
            (see :attr:`uncertainty_measures`).
        """
        # One unfilled run gives both the rejections and, filled as SGBMMatcher fills it, the disparity.
        raw = SGBMMatcher(dataclasses.replace(self.params, fill=False))(left, right, calib)
        rejected = ~np.isfinite(raw)
        disp = fill_invalid(raw).astype(np.float32) if self.params.fill else raw
        cost = sgbm_cost_uncertainty(left, right, disp, self.params, calib)
        checks = (cost + np.float32(REJECTED_OFFSET) * rejected).astype(np.float32)
        return disp, {"cost": cost, "checks": checks}


__all__ = [
    "REJECTED_OFFSET",
    "ConfidentSGBM",
    "left_right_difference",
    "sgbm_cost_uncertainty",
    "sgbm_matching_costs",
    "sgbm_rejected",
]

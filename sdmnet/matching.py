"""Classical matching shared by training and scoring: OpenCV's StereoSGBM and KITTI's filling of invalid pixels.

Scoring uses SGBM as a baseline (:mod:`sdmnet.evaluation.sgbm` tunes and runs it on splits); training may use its
most confident matches as proxy labels (:mod:`sdmnet.training.proxy`). Neither sees ground truth here.

The search window is ``[d_min, d_min + ndisp)`` px: ``d_min`` is ``SGBMParams.min_disparity`` (OpenCV's
``minDisparity``; 0 for our rigs, whose doffs already moves every label into ``[0, ndisp)``), ``ndisp`` is the
calib's, rounded up to OpenCV's multiple of 16. Both images are padded on the left by the window so that the
first columns get a match too; pixels SGBM leaves invalid are filled by KITTI's background interpolation
(``fill = true``) or marked inf (``fill = false``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phantom.common.config import ConfigError, UserError, param, to_dict, validate
from render.formats import Calib, first_bad
from render.formats.images import IMAGE_TOLERANCE


class MatchError(UserError, ValueError):
    """Input that a matcher cannot match (images not float in [0, 1], of two sizes, a calibration of another type),
    worded as one line."""


def _described(image: np.ndarray) -> str:
    """``dtype lo..hi`` of a non-empty array: what a refusal says was given."""
    lo, hi = image.min(), image.max()
    return f"{image.dtype} {lo:g}..{hi:g}" if image.dtype.kind == "f" else f"{image.dtype} {lo}..{hi}"


def check_images(left: object, right: object, calib: object = None) -> None:
    """Refuse, in one :class:`MatchError` line, what SGBM would turn into a meaningless map without a word.

    SGBM matches 8-bit copies made by scaling [0, 1] to 0..255, so a uint16 or 0..255 image saturates (an int64
    one matched as all zero), a NaN becomes an arbitrary grey and a bool image two levels; two sizes, colour and
    empty images, a list or a calibration of another type otherwise fail deep in numpy or OpenCV.

    Args:
        left, right: what was given as the two views: allowed (H, W) float arrays of one size, finite, within
            [0, 1] (to :data:`IMAGE_TOLERANCE`).
        calib: a :class:`render.formats.Calib` or None.
    """
    for name, image in (("left", left), ("right", right)):
        if not isinstance(image, np.ndarray):
            raise MatchError(f"{name} image = {type(image).__name__}: allowed: an (H, W) numpy array, float in [0, 1]")
        if image.ndim != 2 or image.size == 0:
            raise MatchError(
                f"{name} image of shape {image.shape}: allowed: a non-empty (H, W) grey image (convert colour to grey)"
            )
        if image.dtype.kind != "f":
            raise MatchError(f"images must be float in [0, 1]; got {name} {_described(image)}")
        bad = first_bad(~np.isfinite(image))
        if bad:
            count, row, col = bad
            raise MatchError(
                f"images must be finite, float in [0, 1]; got {name} with {count} NaN or inf pixels (first at row "
                f"{row}, col {col})"
            )
        if image.min() < -IMAGE_TOLERANCE or image.max() > 1.0 + IMAGE_TOLERANCE:
            raise MatchError(f"images must be float in [0, 1]; got {name} {_described(image)}")
    if left.shape != right.shape:
        raise MatchError(f"images of two sizes: left {left.shape}, right {right.shape}; allowed: one (H, W) size")
    if calib is not None and not isinstance(calib, Calib):
        raise MatchError(f"calib = {type(calib).__name__}: allowed: a render.formats.Calib or None")


def fill_invalid(disparity: np.ndarray) -> np.ndarray:
    """Fill non-finite predictions the way KITTI's devkit does (background interpolation along each row).

    Each gap in a row takes the smaller of the valid disparities at its two ends (the background); a gap at a row
    end takes its one neighbour; a row with no valid pixel takes the image's smallest valid value (0 if none).

    Args:
        disparity: (H, W) predicted disparity in px, non-finite where the method gave none (an array of another
            shape only where it is finite everywhere, returned as it is).

    Returns:
        (H, W) float64, finite everywhere.

    Raises:
        MatchError: None, values that are no numbers, or non-finite values in an array that is not (H, W).
    """
    try:
        disp = np.array(disparity, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MatchError(f"fill_invalid: the disparity must be an (H, W) map of numbers ({exc})") from None
    if disparity is None:
        raise MatchError("fill_invalid: the disparity must be an (H, W) map, got None")
    valid = np.isfinite(disp)
    if valid.all():  # nothing to fill: flat arrays of finite figures pass too (the metrics take them)
        return disp
    if disp.ndim != 2:
        raise MatchError(f"fill_invalid: the disparity must be an (H, W) map to fill its rows, got shape {disp.shape}")
    fallback = float(disp[valid].min()) if valid.any() else 0.0
    width = disp.shape[1]
    cols = np.arange(width)
    for row, ok in zip(disp, valid, strict=True):
        if ok.all():
            continue
        if not ok.any():
            row[:] = fallback
            continue
        # Index of the nearest valid pixel on the left and on the right of every column.
        left = np.maximum.accumulate(np.where(ok, cols, -1))
        right = np.minimum.accumulate(np.where(ok, cols, width)[::-1])[::-1]
        left_val = np.where(left >= 0, row[np.clip(left, 0, width - 1)], np.inf)
        right_val = np.where(right < width, row[np.clip(right, 0, width - 1)], np.inf)
        row[~ok] = np.minimum(left_val, right_val)[~ok]
    return disp


MODES = {"sgbm": 0, "hh": 1, "sgbm_3way": 2, "hh4": 3}


@dataclass(frozen=True)
class SGBMParams:
    """StereoSGBM settings (P1 = p1_factor * block_size^2, P2 = p2_factor * block_size^2, grey input)."""

    block_size: int = param(5, ge=1, le=31, help="matched block size in px (odd)")
    p1_factor: int = param(8, ge=0, le=10_000, help="P1 = p1_factor * block_size^2: penalty of a 1 px disparity change")
    p2_factor: int = param(32, ge=0, le=10_000, help="P2 = p2_factor * block_size^2: penalty of a larger change (> P1)")
    uniqueness: int = param(5, ge=0, le=100, help="uniquenessRatio in %")
    speckle_window: int = param(100, ge=0, le=1_000_000, help="speckleWindowSize in px (0 = no speckle filter)")
    speckle_range: int = param(2, ge=0, le=16384, help="speckleRange in px")
    disp12_max_diff: int = param(1, ge=-1, le=16384, help="left-right check tolerance in px (-1 = off)")
    pre_filter_cap: int = param(63, ge=1, le=63, help="preFilterCap")
    mode: str = param("sgbm_3way", choices=tuple(MODES), help="OpenCV mode")
    min_disparity: int = param(0, ge=-16384, le=16384, help="d_min: start of the search window in px")
    ndisp_default: int = param(128, ge=16, le=16384, help="search width in px where the calib gives none (KITTI)")
    fill: bool = param(True, help="fill invalid pixels (KITTI background interpolation) instead of inf")
    prefilter_sigma_px: float = param(
        0.0, ge=0.0, le=16.0, help="Gaussian pre-filter of both images (paper 5.4); 0 = off"
    )

    def __post_init__(self) -> None:
        validate(self)
        if self.block_size % 2 == 0:
            raise ConfigError(f"sgbm: key 'block_size' = {self.block_size} must be odd")
        if self.p2_factor <= self.p1_factor:
            raise ConfigError(f"sgbm: key 'p2_factor' = {self.p2_factor} must exceed p1_factor = {self.p1_factor}")


def search_window(params: SGBMParams, calib: Calib | None) -> tuple[int, int]:
    """``(d_min, num)``: the window ``[d_min, d_min + num)`` in px, ``num`` a multiple of 16."""
    ndisp = calib.ndisp if calib is not None and calib.ndisp > 0 else params.ndisp_default
    return params.min_disparity, int(16 * np.ceil(ndisp / 16))


def to_uint8(image: np.ndarray) -> np.ndarray:
    """An (H, W) float image in [0, 1] as uint8 (SGBM matches 8-bit images)."""
    return np.clip(np.rint(np.asarray(image, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)


class SGBMMatcher:
    """Callable ``matcher(left, right, calib) -> (H, W) float32`` left-view disparity in px."""

    name = "sgbm"

    def __init__(self, params: SGBMParams | None = None) -> None:
        self.params = params or SGBMParams()
        self.config = {"method": "sgbm", **to_dict(self.params)}

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: Calib | None = None) -> np.ndarray:
        """Match one rectified pair.

        Args:
            left, right: (H, W) float images in [0, 1] of the same size.
            calib: the pair's calibration (its ``ndisp`` sets the search width) or None.

        Returns:
            (H, W) float32 disparity of the left view in px (filled, or inf where invalid if ``fill`` is off).

        Raises:
            MatchError: images or calib of another kind (:func:`check_images`).
        """
        import cv2

        check_images(left, right, calib)
        p = self.params
        d_min, num = search_window(p, calib)
        pad = max(num + max(d_min, 0), 0)
        if p.prefilter_sigma_px > 0:
            left, right = (
                cv2.GaussianBlur(np.asarray(im, np.float32), (0, 0), p.prefilter_sigma_px) for im in (left, right)
            )
        a = cv2.copyMakeBorder(to_uint8(left), 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        b = cv2.copyMakeBorder(to_uint8(right), 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        matcher = cv2.StereoSGBM_create(
            minDisparity=d_min,
            numDisparities=num,
            blockSize=p.block_size,
            P1=p.p1_factor * p.block_size**2,
            P2=p.p2_factor * p.block_size**2,
            disp12MaxDiff=p.disp12_max_diff,
            preFilterCap=p.pre_filter_cap,
            uniquenessRatio=p.uniqueness,
            speckleWindowSize=p.speckle_window,
            speckleRange=p.speckle_range,
            mode=MODES[p.mode],
        )
        raw = matcher.compute(a, b)[:, pad:]
        disp = raw.astype(np.float32) / 16.0
        disp[raw < d_min * 16] = np.nan
        return fill_invalid(disp).astype(np.float32) if p.fill else np.where(np.isnan(disp), np.inf, disp)

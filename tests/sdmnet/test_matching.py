"""What the SGBM matcher and KITTI's fill take: float images in [0, 1] of one size, a Calib or None, (H, W) maps;
anything else is one line saying what was given, instead of a meaningless map or an error deep in numpy."""

from __future__ import annotations

import re

import numpy as np
import pytest
from stereo_fixtures import calib_for, textured_pair

from phantom.common.config import UserError
from sdmnet.matching import MatchError, SGBMMatcher, fill_invalid

LEFT, RIGHT, DISP = textured_pair(48, 96, d0=6.0, slope=0.05, seed=3)


def refused(left: object, right: object, calib: object = None) -> str:
    with pytest.raises(MatchError) as caught:
        SGBMMatcher()(left, right, calib)
    assert isinstance(caught.value, UserError) and "\n" not in str(caught.value)
    return str(caught.value)


def test_images_out_of_the_float_unit_range_are_refused_saying_what_was_given() -> None:
    as16 = np.rint(LEFT * 65535).astype(np.uint16)
    assert refused(as16, as16) == f"images must be float in [0, 1]; got left uint16 {as16.min()}..{as16.max()}"
    as8 = np.rint(RIGHT * 255).astype(np.uint8)
    assert refused(LEFT, as8) == f"images must be float in [0, 1]; got right uint8 {as8.min()}..{as8.max()}"
    lo, hi = LEFT.min() * 255, LEFT.max() * 255
    assert refused(LEFT * 255, RIGHT * 255) == f"images must be float in [0, 1]; got left float64 {lo:g}..{hi:g}"
    assert refused(LEFT > 0.5, RIGHT > 0.5) == "images must be float in [0, 1]; got left bool False..True"
    assert refused(np.zeros((4, 4), np.int64), np.zeros((4, 4), np.int64)) == (
        "images must be float in [0, 1]; got left int64 0..0"
    )
    holed = LEFT.copy()
    holed[5, 7] = holed[9, 2] = np.nan
    assert refused(holed, RIGHT) == (
        "images must be finite, float in [0, 1]; got left with 2 NaN or inf pixels (first at row 5, col 7)"
    )
    assert refused(LEFT - LEFT.min() - 0.01, RIGHT).startswith(
        "images must be float in [0, 1]; got left float64 -0.01.."
    )


def test_images_of_another_form_or_size_and_a_foreign_calib_are_one_line() -> None:
    assert refused(LEFT, RIGHT[:, :90]) == (
        "images of two sizes: left (48, 96), right (48, 90); allowed: one (H, W) size"
    )
    colour = np.repeat(LEFT[..., None], 3, axis=2)
    assert refused(colour, colour).startswith("left image of shape (48, 96, 3): allowed: a non-empty (H, W) grey")
    assert refused(np.zeros((0, 5)), np.zeros((0, 5))).startswith("left image of shape (0, 5): allowed: a non-empty")
    assert refused(LEFT.tolist(), RIGHT) == "left image = list: allowed: an (H, W) numpy array, float in [0, 1]"
    assert refused(LEFT, None) == "right image = NoneType: allowed: an (H, W) numpy array, float in [0, 1]"
    assert refused(LEFT, RIGHT, {"ndisp": 16}) == "calib = dict: allowed: a render.formats.Calib or None"
    assert refused(LEFT, RIGHT, "calib.txt") == "calib = str: allowed: a render.formats.Calib or None"


def test_images_within_the_tolerance_match_as_clipped_ones() -> None:
    """Resampling may stray 1e-7 outside [0, 1]: such images match exactly as their clipped copies."""
    calib = calib_for(96, 48, ndisp=16)
    nudged = LEFT.astype(np.float32)
    nudged[0, :4] = [-1e-7, 1.0 + 1e-7, -5e-7, 1.0 + 5e-7]
    clipped = np.clip(nudged, 0.0, 1.0)
    np.testing.assert_array_equal(SGBMMatcher()(nudged, RIGHT, calib), SGBMMatcher()(clipped, RIGHT, calib))
    assert np.abs(SGBMMatcher()(LEFT, RIGHT, calib) - DISP)[:, 10:].mean() < 0.35


def test_fill_invalid_takes_maps_only() -> None:
    with pytest.raises(MatchError, match=re.escape("fill_invalid: the disparity must be an (H, W) map, got None")):
        fill_invalid(None)
    for given in (np.array([1.0, np.nan]), np.full((2, 3, 4), np.inf)):
        message = f"fill_invalid: the disparity must be an (H, W) map to fill its rows, got shape {given.shape}"
        with pytest.raises(MatchError, match=re.escape(message)):
            fill_invalid(given)
    np.testing.assert_array_equal(fill_invalid(np.arange(5.0)), np.arange(5.0))  # nothing to fill
    with pytest.raises(MatchError, match=r"fill_invalid: the disparity must be an \(H, W\) map of numbers"):
        fill_invalid([["a", "b"]])
    row = np.array([[np.inf, 4.0, np.nan, np.nan, 2.0, np.inf]])
    np.testing.assert_array_equal(fill_invalid(row), [[4.0, 4.0, 2.0, 2.0, 2.0, 2.0]])
    assert np.isinf(row[0, 0])  # the input is left as it was

"""The row fill of the unmatched border band (``border_fill = "row"``): by hand, and where the model applies it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from tiny_model import TINY_MODEL, as_map, inference_twins, random_pair

from phantom.common.config import ConfigError
from sdmnet.config import ModelConfig
from sdmnet.nn.model import fill_unmatched, fill_unmatched_right


def test_unmatched_pixels_take_the_first_matched_pixel_of_their_row() -> None:
    disp = as_map(
        [
            [3.0, 2.5, 2.2, 2.9, 1.0, 0.5],  # x >= d first at x = 3 (3 >= 2.9): columns 0-2 take 2.9
            [0.0, 5.0, 5.0, 5.0, 5.0, 5.0],  # x = 0 already matches (0 >= 0): nothing moves
            [7.0, 7.0, 7.0, 7.0, 7.0, 7.0],  # no pixel's match inside the image: the row stays
            [1.5, 1.5, 1.9, 4.0, 9.0, 4.5],  # first at x = 2 (2 >= 1.9); x = 3, 4 lie right of it and stay
        ]
    )
    expected = as_map(
        [
            [2.9, 2.9, 2.9, 2.9, 1.0, 0.5],
            [0.0, 5.0, 5.0, 5.0, 5.0, 5.0],
            [7.0, 7.0, 7.0, 7.0, 7.0, 7.0],
            [1.9, 1.9, 1.9, 4.0, 9.0, 4.5],
        ]
    )
    torch.testing.assert_close(fill_unmatched(disp), expected, atol=0, rtol=0)


def test_right_view_fill_works_from_the_right_edge() -> None:
    # right view: the match x + d must be <= W - 1 = 4; the last pixel with it is x = 2 (2 + 2 = 4)
    disp = as_map([[0.5, 1.0, 2.0, 3.0, 6.0]])
    torch.testing.assert_close(fill_unmatched_right(disp), as_map([[0.5, 1.0, 2.0, 2.0, 2.0]]), atol=0, rtol=0)


def test_fill_matches_a_numpy_loop_on_random_maps() -> None:
    gen = np.random.default_rng(3)
    disp = gen.uniform(0.0, 12.0, size=(2, 1, 7, 20)).astype(np.float32)
    out = fill_unmatched(torch.from_numpy(disp)).numpy()
    for b in range(2):
        for r in range(7):
            row = disp[b, 0, r]
            inside = [x for x in range(20) if x >= row[x]]
            want = row.copy()
            if inside:
                want[: inside[0]] = row[inside[0]]
            np.testing.assert_array_equal(out[b, 0, r], want)


@pytest.mark.parametrize("mirror", ["images", "features"])
def test_model_fills_in_eval_mode_only(mirror: str) -> None:
    # training sees the network's own band (checked by the twins)
    plain, filled = inference_twins(dataclasses.replace(TINY_MODEL, mirror=mirror), border_fill="row")
    left, right = random_pair()
    with torch.no_grad():
        raw_l, raw_r = plain(left, right, both=True)
        got_l, got_r = filled(left, right, both=True)
        torch.testing.assert_close(got_l, fill_unmatched(raw_l), atol=0, rtol=0)
        torch.testing.assert_close(got_r, fill_unmatched_right(raw_r), atol=0, rtol=0)
        torch.testing.assert_close(filled(left, right), fill_unmatched(plain(left, right)), atol=0, rtol=0)
        mean = filled.distribution(left, right)["mean"]
        torch.testing.assert_close(mean, fill_unmatched(plain.distribution(left, right)["mean"]), atol=0, rtol=0)
    # the tiny random network guesses disparities up to 16 px: some band was filled, so the test saw a change
    assert not torch.equal(got_l, raw_l)


def test_unknown_border_fill_is_refused() -> None:
    with pytest.raises(ConfigError, match="border_fill"):
        ModelConfig(border_fill="linear")

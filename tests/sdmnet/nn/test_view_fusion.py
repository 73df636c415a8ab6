"""The fusion of the two views' disparities (``view_fusion = "mean"``): by hand, and where the model applies it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from tiny_model import TINY_MODEL, as_map, inference_twins, random_pair

from phantom.common.config import ConfigError
from sdmnet.config import ModelConfig
from sdmnet.nn.model import fuse_views


def test_each_pixel_is_averaged_with_the_right_view_at_its_match() -> None:
    d_left = as_map([[0.0, 2.0, 1.5, 3.0, 5.0]])
    d_right = as_map([[1.0, 3.0, 2.0, 4.0, 6.0]])
    # x = 0: match 0 -> d_R(0) = 1, mean 0.5; x = 1: match -1, outside, stays 2;
    # x = 2: match 0.5 -> d_R = (1 + 3) / 2 = 2, mean 1.75; x = 3: match 0 -> 1, mean 2; x = 4: match -1, stays 5
    torch.testing.assert_close(fuse_views(d_left, d_right), as_map([[0.5, 2.0, 1.75, 2.0, 5.0]]), atol=1e-6, rtol=0)


def test_fusion_matches_a_numpy_loop_on_random_maps() -> None:
    gen = np.random.default_rng(4)
    d_left = gen.uniform(0.0, 9.0, size=(2, 1, 5, 16)).astype(np.float32)
    d_right = gen.uniform(0.0, 9.0, size=(2, 1, 5, 16)).astype(np.float32)
    out = fuse_views(torch.from_numpy(d_left), torch.from_numpy(d_right)).numpy()
    want = d_left.copy()
    for b, r, x in np.ndindex(2, 5, 16):
        m = x - float(d_left[b, 0, r, x])
        if 0.0 <= m <= 15.0:
            x0 = int(np.floor(m))
            x1 = min(x0 + 1, 15)
            at = (1 - (m - x0)) * d_right[b, 0, r, x0] + (m - x0) * d_right[b, 0, r, x1]
            want[b, 0, r, x] = 0.5 * (d_left[b, 0, r, x] + at)
    np.testing.assert_allclose(out, want, atol=1e-5, rtol=0)


@pytest.mark.parametrize("mirror", ["images", "features"])
def test_model_fuses_in_eval_mode_only(mirror: str) -> None:
    # training sees each view on its own (checked by the twins)
    config = dataclasses.replace(TINY_MODEL, mirror=mirror, border_fill="row")
    plain, fused = inference_twins(config, view_fusion="mean")
    left, right = random_pair()
    with torch.no_grad():
        # each view from its own pass, as inference matches it (the right view on the mirrored pair), filled
        raw_l, raw_r = plain(left, right), plain(right.flip(-1), left.flip(-1)).flip(-1)
        got_l, got_r = fused(left, right, both=True)
        torch.testing.assert_close(got_l, fuse_views(raw_l, raw_r), atol=0, rtol=0)
        torch.testing.assert_close(got_r, fuse_views(raw_r.flip(-1), raw_l.flip(-1)).flip(-1), atol=0, rtol=0)
        torch.testing.assert_close(fused(left, right), got_l, atol=0, rtol=0)
        torch.testing.assert_close(fused.distribution(left, right)["mean"], got_l, atol=1e-4, rtol=0)
    assert not torch.equal(got_l, raw_l)


def test_unknown_view_fusion_is_refused() -> None:
    with pytest.raises(ConfigError, match="view_fusion"):
        ModelConfig(view_fusion="median")

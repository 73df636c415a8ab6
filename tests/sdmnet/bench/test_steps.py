"""The steps ``sdmnet bench`` times (:mod:`sdmnet.bench.steps`): which exist per mode, what a row says it ran,
and PSMNet's search range."""

from __future__ import annotations

import pytest

from sdmnet.bench.steps import NETWORKS, build_steps, reference_max_disp


def test_reference_window_is_the_rigs_search_range() -> None:
    assert reference_max_disp("paper", 168) == 160
    assert reference_max_disp("cpu", 44) == 48
    assert reference_max_disp("", 42) == 44


def test_each_mode_builds_both_networks_and_the_part_they_share() -> None:
    steps, info = build_steps("cpu", "infer", "float32", (32, 64), "off", "preset", 0)
    assert sorted(steps) == sorted([*NETWORKS, "features"])
    assert info["mode"] == "infer" and info["shape"] == [1, 1, 32, 64]
    assert info["recompute"] == info["mirror"] == info["perceptual"] == "-"  # training settings: not an inference's
    assert info["sdmnet_window"] == [8, 44] and info["psmnet_window"] == [0, 48]  # the cpu rig's ndisp, rounded
    for step in steps.values():
        step()

    steps, info = build_steps("cpu", "train", "float32", (32, 64), "off", "off", 20, mirror="features")
    # perceptual off: no perceptual term to time alone; the features of the images the step encodes
    assert sorted(steps) == sorted([*NETWORKS, "features_train"])
    assert (info["recompute"], info["mirror"], info["perceptual"]) == ("off", "features", "off")
    assert (
        info["psmnet_window"] == [0, 20] and info["encoded_images"] == 2
    )  # mirroring the features encodes each view once
    assert info["device"] == info["device_name"] == "cpu" and set(info["params"]) == set(NETWORKS)


def test_an_unknown_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="mode 'eval'"):
        build_steps("cpu", "eval", "float32", (32, 64), "off", "preset", 0)

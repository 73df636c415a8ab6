"""The inference API used by eval/predict: values equal the network's, bad checkpoints are one line."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from sdm_synthetic import shifted_pair, write_dataset
from tiny_model import tiny_config

from render.formats import Calib
from sdmnet.evaluation.inference import InputError, load_predictor
from sdmnet.nn.checkpoint import CHECKPOINT_FORMAT, CheckpointError
from sdmnet.training.train import Trainer


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Trainer:
    tmp = tmp_path_factory.mktemp("inference")
    data = write_dataset(tmp / "data", n=1, height=32, width=64)
    trainer = Trainer(tiny_config(iterations=2), data, tmp / "run", progress=False)
    trainer.train()
    return trainer


@pytest.mark.slow
def test_predictor_returns_the_left_view_disparity_of_the_network(run: Trainer) -> None:
    predictor = load_predictor(run.ckpt_path)
    left, right, _ = shifted_pair(27, 45, 6.0, 0.0, seed=2)
    disp = predictor(left, right)
    run.model.eval()
    with torch.no_grad():
        expected = run.model(torch.from_numpy(left[None, None]).float(), torch.from_numpy(right[None, None]).float())
    assert disp.shape == (27, 45) and disp.dtype == np.float32
    np.testing.assert_allclose(disp, expected[0, 0].numpy(), atol=1e-4)
    assert predictor.config["train"]["iterations"] == 2 and predictor.config["loss"]["perceptual"] == "off"


def test_bad_inputs_are_one_line(run: Trainer) -> None:
    predictor = load_predictor(run.ckpt_path)
    with pytest.raises(InputError, match="one size"):
        predictor(np.zeros((8, 8), np.float32), np.zeros((8, 9), np.float32))
    calib = Calib(cam0=np.eye(3), cam1=np.eye(3), doffs=0.0, baseline_mm=1.0, width=10, height=8, ndisp=16)
    with pytest.raises(InputError) as sizes:
        predictor(np.zeros((8, 9), np.float32), np.zeros((8, 9), np.float32), calib)
    assert re.findall(r"\d+x\d+", str(sizes.value)) == ["10x8", "9x8"]  # the calib's size, then the images'


def test_checkpoints_of_another_config_or_format_are_one_line(run: Trainer, tmp_path: Path) -> None:
    ckpt = torch.load(run.ckpt_path, weights_only=False)
    ckpt["config"]["model"]["volume_channels"] = 8
    torch.save(ckpt, tmp_path / "other.pt")
    with pytest.raises(CheckpointError) as misfit:
        load_predictor(tmp_path / "other.pt")
    # the file, and the first tensor whose stored shape differs from the config's (from torch's own message)
    assert str(tmp_path / "other.pt") in str(misfit.value) and "size mismatch for aggregation." in str(misfit.value)
    ckpt["config"]["model"]["old_key"] = 1
    torch.save(ckpt, tmp_path / "older.pt")
    with pytest.raises(CheckpointError) as older:
        load_predictor(tmp_path / "older.pt")
    assert str(tmp_path / "older.pt") in str(older.value) and "'model.old_key'" in str(older.value)
    torch.save({"state_dict": {}}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError) as foreign:
        load_predictor(tmp_path / "foreign.pt")
    assert str(tmp_path / "foreign.pt") in str(foreign.value) and f"'{CHECKPOINT_FORMAT}'" in str(foreign.value)
    with pytest.raises(CheckpointError) as missing:
        load_predictor(tmp_path / "missing.pt")
    assert str(tmp_path / "missing.pt") in str(missing.value) and "not found" in str(missing.value)


def test_border_fill_override_fills_any_checkpoint_and_is_recorded(run: Trainer) -> None:
    from sdmnet.nn.model import fill_unmatched

    left, right, _ = shifted_pair(27, 45, 6.0, 0.0, seed=2)
    plain = load_predictor(run.ckpt_path)
    filled = load_predictor(run.ckpt_path, border_fill="row")
    assert plain.config["model"]["border_fill"] == "off" and filled.config["model"]["border_fill"] == "row"
    expected = fill_unmatched(torch.from_numpy(plain(left, right))[None, None])[0, 0].numpy()
    np.testing.assert_array_equal(filled(left, right), expected)
    with pytest.raises(CheckpointError, match="border_fill 'linear': allowed checkpoint, off, row"):
        load_predictor(run.ckpt_path, border_fill="linear")


def test_view_fusion_override_fuses_any_checkpoint_and_is_recorded(run: Trainer) -> None:
    from sdmnet.nn.model import fuse_views

    left, right, _ = shifted_pair(27, 45, 6.0, 0.0, seed=2)
    plain = load_predictor(run.ckpt_path)
    fused = load_predictor(run.ckpt_path, view_fusion="mean")
    assert plain.config["model"]["view_fusion"] == "off" and fused.config["model"]["view_fusion"] == "mean"
    as_t = lambda a: torch.from_numpy(np.ascontiguousarray(a))[None, None]  # noqa: E731
    d_right = plain(right[:, ::-1], left[:, ::-1])[:, ::-1]  # the right view, matched on the mirrored pair
    expected = fuse_views(as_t(plain(left, right)), as_t(d_right))[0, 0].numpy()
    np.testing.assert_allclose(fused(left, right), expected, atol=1e-5, rtol=0)
    disp, _ = fused.predict_uncertain(left, right)
    np.testing.assert_allclose(disp, expected, atol=1e-4, rtol=0)
    with pytest.raises(CheckpointError, match="view_fusion 'median': allowed checkpoint, off, mean"):
        load_predictor(run.ckpt_path, view_fusion="median")


@pytest.mark.parametrize("view_fusion", ["off", "mean"])
def test_both_views_at_once_are_the_two_calls(run: Trainer, view_fusion: str) -> None:
    """``predict_both_views`` gives, bit for bit, the left view of a call and the right view of the call on the
    mirrored pair, with the view fusion or without."""
    from sdmnet.evaluation.methods import predict_both

    predictor = load_predictor(run.ckpt_path, border_fill="row", view_fusion=view_fusion)
    left, right, _ = shifted_pair(27, 45, 6.0, 0.0, seed=3)
    d_left, d_right = predictor.predict_both_views(left, right)
    np.testing.assert_array_equal(d_left, predictor(left, right))
    np.testing.assert_array_equal(d_right, predictor(right[:, ::-1].copy(), left[:, ::-1].copy())[:, ::-1])
    for got, want in zip(predict_both(predictor, left, right, None), (d_left, d_right), strict=True):
        np.testing.assert_array_equal(got, want)  # the scoring's both views come from the one call


@pytest.mark.parametrize("view_fusion", ["off", "mean"])
def test_uncertainty_without_the_right_view_takes_two_passes(
    run: Trainer, view_fusion: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``predict_uncertain`` without the right view's map gives the maps it gives when handed the right view of the
    call on the mirrored pair, from two passes of the 2D features with the view fusion or without."""
    predictor = load_predictor(run.ckpt_path, border_fill="row", view_fusion=view_fusion)
    left, right, _ = shifted_pair(27, 45, 6.0, 0.0, seed=4)
    d_right = predictor(right[:, ::-1].copy(), left[:, ::-1].copy())[:, ::-1]
    given, given_maps = predictor.predict_uncertain(left, right, right_disparity=d_right)
    passes = []
    features_of = predictor.model.features_of
    monkeypatch.setattr(predictor.model, "features_of", lambda images: passes.append(1) or features_of(images))
    disp, maps = predictor.predict_uncertain(left, right)
    assert len(passes) == 2
    np.testing.assert_allclose(disp, given, atol=1e-5, rtol=0)
    assert list(maps) == list(given_maps)
    for key in maps:
        np.testing.assert_allclose(maps[key], given_maps[key], atol=1e-4, rtol=0)

"""SGBM wrapper: known shifts, the search window, tuning and stored parameters."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from stereo_fixtures import calib_for, textured_pair, write_middlebury, write_ours_dataset

from phantom.common.config import ConfigError
from render.formats import load_sample
from sdmnet.cli import main
from sdmnet.data.pairs import find_pairs
from sdmnet.data.readers import ReaderError, read_ours
from sdmnet.evaluation import sgbm
from sdmnet.evaluation.sgbm import SGBMMatcher, SGBMParams, search_window, tune_sgbm


def test_known_slanted_shift() -> None:
    left, right, disp = textured_pair(48, 96, d0=6.0, slope=0.05, seed=3)
    pred = SGBMMatcher()(left, right, calib_for(96, 48, ndisp=16))
    assert pred.shape == disp.shape and np.isfinite(pred).all()
    err = np.abs(pred - disp)[:, 10:]  # the first columns have no match in the right view
    assert err.mean() < 0.35
    assert np.median(err) < 0.25


def test_search_window_from_calib_and_min_disparity() -> None:
    assert search_window(SGBMParams(), calib_for(96, 48, ndisp=40)) == (0, 48)  # OpenCV wants multiples of 16
    assert search_window(SGBMParams(min_disparity=4), None) == (4, 128)
    left, right, disp = textured_pair(48, 128, d0=10.0, slope=0.0, seed=4)
    shifted = SGBMMatcher(SGBMParams(min_disparity=4))(left, right, calib_for(128, 48, ndisp=16))
    assert np.abs(shifted - disp)[:, 24:].mean() < 0.35
    # Unfilled, the same window keeps almost every matched pixel, each within a small error of the truth.
    raw = SGBMMatcher(SGBMParams(min_disparity=4, fill=False))(left, right, calib_for(128, 48, ndisp=16))
    valid = np.isfinite(raw)[:, 24:]
    assert valid.mean() > 0.9  # 1.0 on this pair
    assert np.abs(raw[:, 24:] - disp[:, 24:])[valid].mean() < 0.1  # 0.007 px on this pair
    # A window [12, 28) cannot hold the true 10 px: SGBM still answers on most pixels (72 % on this pair), and
    # every answer lies inside the window, so none is within 2 px of the truth.
    outside = SGBMMatcher(SGBMParams(min_disparity=12, fill=False))(left, right, calib_for(128, 48, ndisp=16))
    finite = outside[np.isfinite(outside)]
    assert finite.size > 0.5 * outside.size
    assert finite.min() >= 12 and finite.max() < 28


def test_unfilled_marks_invalid_as_inf() -> None:
    left, right, _ = textured_pair(32, 64, seed=5)
    raw = SGBMMatcher(SGBMParams(fill=False, uniqueness=30))(left, right, calib_for(64, 32))
    assert np.isinf(raw).any()
    assert not np.isnan(raw).any()


def test_tuning_picks_the_grid_minimum_and_stores_it(tmp_path: Path) -> None:
    write_ours_dataset(tmp_path, (0, 2, 1))
    samples = [ref.load() for ref in find_pairs(tmp_path, "val").pairs]
    best, rows = tune_sgbm(samples, {"block_size": (3, 7), "uniqueness": (0, 10)})
    assert [(r["block_size"], r["uniqueness"]) for r in rows] == [(3, 0), (3, 10), (7, 0), (7, 10)]
    for row in rows:  # each row's MAE by hand: the matcher's map against the labels, over the labelled pixels
        matcher = SGBMMatcher(SGBMParams(block_size=row["block_size"], uniqueness=row["uniqueness"]))
        maes = []
        for s in samples:
            scored = s.masks["all"] & np.isfinite(s.disp)
            error = np.abs(matcher(s.left, s.right, s.calib).astype(np.float64) - s.disp.astype(np.float64))
            maes.append(error[scored].mean())
        assert row["mae_px"] == pytest.approx(np.mean(maes), rel=1e-9)
    assert len({r["mae_px"] for r in rows}) > 1  # the grid's points differ, so the minimum is a choice
    low = min(rows, key=lambda r: r["mae_px"])
    assert (best.block_size, best.uniqueness) == (low["block_size"], low["uniqueness"])
    assert sgbm.load_params(sgbm.save_params(tmp_path / "tuned.json", best, tuned_on="val")) == best


def test_a_parameter_file_that_names_no_parameter_is_refused(tmp_path: Path) -> None:
    """``{}`` and ``{"params": {}}`` read as every default, which no one chose: refused; one key is enough."""
    for text in ("{}", '{"params": {}}'):
        (tmp_path / "p.json").write_text(text)
        with pytest.raises(ConfigError, match=f"^{tmp_path / 'p.json'}: names no SGBM parameter; allowed: 'params'"):
            sgbm.load_params(tmp_path / "p.json")
    (tmp_path / "p.json").write_text('{"params": {"block_size": 7}}')
    assert sgbm.load_params(tmp_path / "p.json") == SGBMParams(block_size=7)


def test_bad_parameters() -> None:
    with pytest.raises(ConfigError, match="block_size"):
        SGBMParams(block_size=4)
    with pytest.raises(ConfigError, match="p2_factor"):
        SGBMParams(p1_factor=32, p2_factor=8)
    with pytest.raises(ConfigError, match="unknown key 'blocksize'"):
        tune_sgbm([], {"blocksize": (3,)})


def test_gaussian_prefilter_helps_on_noisy_images() -> None:
    left, right, disp = textured_pair(48, 96, d0=6.0, slope=0.0, seed=6)
    rng = np.random.default_rng(7)
    noisy = [np.clip(im + rng.normal(0, 0.12, im.shape), 0, 1) for im in (left, right)]
    calib = calib_for(96, 48)
    raw = SGBMMatcher(SGBMParams(block_size=5))(*noisy, calib)
    smooth = SGBMMatcher(SGBMParams(block_size=5, prefilter_sigma_px=1.5))(*noisy, calib)
    assert np.abs(smooth - disp)[:, 10:].mean() < 0.8 * np.abs(raw - disp)[:, 10:].mean()


@pytest.fixture
def tuner_log(monkeypatch: pytest.MonkeyPatch) -> list[list[Path]]:
    """Records the sample folders each SGBM tuning saw (and tunes on a 2-point grid to stay fast)."""
    seen: list[list[Path]] = []
    original = sgbm.tune_sgbm

    def spy(samples, grid=None):
        seen.append([Path(s.path).resolve() for s in samples])
        return original(samples, {"block_size": (3, 5)})

    monkeypatch.setattr(sgbm, "tune_sgbm", spy)
    return seen


def method_config(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())["method_config"]


def test_eval_without_val_never_tunes_on_the_scored_samples(tmp_path, tuner_log, caplog) -> None:
    data = tmp_path / "midd"
    write_middlebury(data, scenes=2)  # no val split: the scored samples are the whole folder
    out = tmp_path / "eval"
    assert main(["eval", "--data", str(data), "--method", "sgbm", "--out", str(out)]) == 0
    assert tuner_log == []  # nothing tuned at all
    tuning = method_config(out)["tuning"]
    assert tuning["tuned"] is False and "no 'val' split" in tuning["reason"] and tuning["samples"] == []
    assert method_config(out)["block_size"] == SGBMParams().block_size  # the documented defaults
    assert "SGBM is not tuned" in caplog.text
    assert not (data / "sgbm_params.json").exists()
    # Tuning on a folder the user names: exactly its samples, recorded by name in metrics.json. (Its Scene0 and
    # Scene1 would have the pixels of the scored Scene0 and Scene1, which is refused by content: left out.)
    other = tmp_path / "tune"
    write_middlebury(other, scenes=5)
    for k in (0, 1):
        shutil.rmtree(other / f"Scene{k}")
    out2 = tmp_path / "eval2"
    argv = ["eval", "--data", str(data), "--method", "sgbm", "--tune-data", str(other), "--out", str(out2)]
    assert main(argv) == 0
    assert tuner_log == [sorted((other / f"Scene{k}").resolve() for k in range(2, 5))]
    assert method_config(out2)["tuning"]["samples"] == ["Scene2", "Scene3", "Scene4"]
    assert (out2 / "sgbm_params.json").is_file() and not (other / "sgbm_params.json").exists()


def test_tune_data_or_params_that_hold_a_scored_sample_are_refused(tmp_path, tuner_log, capsys) -> None:
    data = tmp_path / "midd"
    write_middlebury(data, scenes=2)
    out = tmp_path / "eval"
    assert main(["eval", "--data", str(data), "--method", "sgbm", "--tune-data", str(data), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tune-data" in err[0] and "2 of its 2 samples are scored too" in err[0]
    assert tuner_log == [] and not out.exists()
    # A parameter file tuned on the test split of a dataset cannot score that split.
    ours = tmp_path / "ours"
    write_ours_dataset(ours, (0, 1, 2))
    assert main(["eval", "--data", str(ours), "--split", "val", "--method", "sgbm", "--out", str(out)]) == 0
    assert (
        main(
            [
                "eval",
                "--data",
                str(ours),
                "--split",
                "test",
                "--method",
                "sgbm",
                "--tune-data",
                str(ours / "test"),
                "--out",
                str(tmp_path / "t"),
            ]
        )
        == 2
    )
    capsys.readouterr()
    tuned_on_test = tmp_path / "t2"
    argv = ["eval", "--data", str(ours), "--split", "val", "--method", "sgbm", "--tune-data", str(ours / "test")]
    assert main([*argv, "--out", str(tuned_on_test)]) == 0
    capsys.readouterr()
    argv = ["eval", "--data", str(ours), "--method", "sgbm", "--sgbm-params", str(tuned_on_test / "sgbm_params.json")]
    assert main([*argv, "--out", str(tmp_path / "e3")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "tuned on 2 of the scored samples" in err[0]


def test_eval_and_compare_tune_on_val_only_and_store_in_out(tmp_path, tuner_log) -> None:
    data = tmp_path / "ours"
    write_ours_dataset(data, (0, 2, 2))
    val = sorted((data / "val").iterdir())
    out = tmp_path / "eval"
    assert main(["eval", "--data", str(data), "--split", "test", "--method", "sgbm", "--out", str(out)]) == 0
    assert tuner_log == [[p.resolve() for p in val]]
    stored = json.loads((out / "sgbm_params.json").read_text())
    assert stored["tuned_on"]["samples"] == [p.name for p in val] and stored["tuned_on"]["split"] == "val"
    assert method_config(out)["tuning"]["samples"] == [p.name for p in val]
    assert not (data / "sgbm_params.json").exists()  # the data folder is left alone
    # Scoring val itself: val cannot tune; the defaults are used and nothing is tuned.
    assert main(["eval", "--data", str(data), "--split", "val", "--method", "sgbm", "--out", str(tmp_path / "v")]) == 0
    assert len(tuner_log) == 1 and method_config(tmp_path / "v")["tuning"]["tuned"] is False
    # --store-tuning keeps the result with the data; a later compare reuses it (same val samples, no new tuning).
    argv = ["eval", "--data", str(data), "--method", "sgbm", "--store-tuning", "--out", str(tmp_path / "e2")]
    assert main(argv) == 0 and (data / "sgbm_params.json").is_file() and len(tuner_log) == 2
    cmp_out = tmp_path / "cmp"
    assert main(["compare", "--data", str(data), "--sgbm", "--out", str(cmp_out)]) == 0
    assert len(tuner_log) == 2
    doc = json.loads((cmp_out / "comparison.json").read_text())
    assert doc["methods"]["sgbm"]["config"]["tuning"]["samples"] == [p.name for p in val]


def test_tuning_on_anything_but_eval_samples_is_one_line(tmp_path: Path) -> None:
    """A ``render.formats.Sample`` (views ``im0``/``im1``, label ``disp0``) failed with AttributeError 'disp'."""
    write_ours_dataset(tmp_path, (0, 2, 1))
    folder = find_pairs(tmp_path, "val").pairs[1].folder
    loaded = [find_pairs(tmp_path, "val").pairs[0].load(), load_sample(folder)]
    message = (
        "sgbm tuning: samples[1] is a render.formats.sample.Sample; allowed: sdmnet.data.readers.EvalSample, as "
        "find_pairs(data, 'val').pairs[k].load() or sdmnet.data.readers.read_ours(folder) give it"
    )
    with pytest.raises(ReaderError, match=re.escape(message)):
        tune_sgbm(loaded, {"block_size": (3,)})
    for given in (None, "val", loaded[0]):
        with pytest.raises(ReaderError, match=re.escape(f"sgbm tuning: samples = {given!r}: allowed: a sequence")):
            tune_sgbm(given, {"block_size": (3,)})
    best, rows = tune_sgbm((s for s in [loaded[0], read_ours(folder)]), {"block_size": (3,)})
    assert best.block_size == 3 and len(rows) == 1 and 0 < rows[0]["mae_px"] < 2.0

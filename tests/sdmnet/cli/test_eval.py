"""``sdmnet eval/predict --checkpoint`` with a tiny SDMNet checkpoint, and a checkpoint of another config."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from stereo_fixtures import write_ours_dataset

from render.formats import load_sample, read_pfm
from sdmnet.cli import main

TINY_MODEL = {
    "max_disp": 16,
    "min_disp": 0,
    "feature_channels": 8,
    "feature_blocks": (1, 1, 1, 1),
    "aggregation": "basic",
    "volume_channels": 8,
    "basic_blocks": 1,
}


def write_checkpoint(path: Path, stored_model: dict, weights_model: dict) -> None:
    """A checkpoint in the trainer's format whose weights come from ``weights_model`` (seeded init)."""
    import torch

    from sdmnet.config import ModelConfig, RunConfig, to_dict
    from sdmnet.nn.checkpoint import CHECKPOINT_FORMAT
    from sdmnet.nn.model import SDMNet

    torch.manual_seed(0)
    model = SDMNet(ModelConfig(**weights_model))
    config = to_dict(RunConfig(model=ModelConfig(**stored_model)))
    torch.save({"format": CHECKPOINT_FORMAT, "iteration": 0, "model": model.state_dict(), "config": config}, path)


def error_lines(capsys: pytest.CaptureFixture) -> list[str]:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.replace("\r", "\n").splitlines() if line.startswith("sdmnet: error")]


def test_checkpoint_eval_passes_images_unchanged(tmp_path: Path, one_thread: None) -> None:
    from sdmnet.evaluation.inference import load_predictor

    write_ours_dataset(tmp_path / "data", (0, 0, 1))
    write_checkpoint(tmp_path / "ckpt.pt", TINY_MODEL, TINY_MODEL)
    assert (
        main(["eval", "--data", str(tmp_path / "data"), "--checkpoint", str(tmp_path), "--out", str(tmp_path / "e")])
        == 0
    )
    doc = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert doc["method_config"]["model"]["feature_channels"] == 8
    sample = load_sample(tmp_path / "data" / "test" / "00000")
    direct = load_predictor(tmp_path / "ckpt.pt")(sample.im0, sample.im1, sample.calib)
    written = read_pfm(tmp_path / "e" / "samples" / "00000" / "disp0.pfm")
    np.testing.assert_allclose(written, direct, atol=1e-5)
    err = np.abs(direct - sample.disp0)[np.isfinite(sample.disp0)]
    assert doc["mean"]["masks"]["all"]["mae_px"] == pytest.approx(float(err.mean()), rel=1e-5)


def test_checkpoint_of_another_config_one_line(tmp_path: Path, capsys: pytest.CaptureFixture, one_thread: None) -> None:
    write_ours_dataset(tmp_path / "data", (0, 0, 1))
    write_checkpoint(tmp_path / "ckpt.pt", {**TINY_MODEL, "feature_channels": 16}, TINY_MODEL)
    args = ["--checkpoint", str(tmp_path / "ckpt.pt"), "--out", str(tmp_path / "o")]
    assert main(["eval", "--data", str(tmp_path / "data"), *args]) == 2
    lines = error_lines(capsys)
    assert len(lines) == 1 and "do not fit" in lines[0]
    sample = tmp_path / "data" / "test" / "00000"
    assert main(["predict", "--input", str(sample), *args]) == 2
    assert len(error_lines(capsys)) == 1


def test_a_checkpoint_without_its_config_or_with_nan_weights_is_one_line(tmp_path: Path, capsys, one_thread) -> None:
    """Without a config it was a KeyError traceback; with NaN weights, all-NaN maps scored as the method's output."""
    import torch

    write_ours_dataset(tmp_path / "data", (0, 0, 1))
    write_checkpoint(tmp_path / "ckpt.pt", TINY_MODEL, TINY_MODEL)
    good = torch.load(tmp_path / "ckpt.pt", weights_only=False)
    name = next(k for k, v in good["model"].items() if v.is_floating_point())
    broken = {
        "nocfg.pt": ({k: v for k, v in good.items() if k != "config"}, "no 'config' table"),
        "nan.pt": (
            {**good, "model": {**good["model"], name: good["model"][name] * np.nan}},
            f"model weight {name} has",
        ),
    }
    for file, (state, words) in broken.items():
        torch.save(state, tmp_path / file)
        args = ["--checkpoint", str(tmp_path / file), "--out", str(tmp_path / "o")]
        assert main(["eval", "--data", str(tmp_path / "data"), *args]) == 2
        lines = error_lines(capsys)
        assert len(lines) == 1 and f"{tmp_path / file}: {words}" in lines[0], lines
        assert not (tmp_path / "o").exists()


def test_precision_runs_a_bfloat16_checkpoint_in_float32(tmp_path: Path, one_thread: None, monkeypatch) -> None:
    """``--precision float32`` gives the disparities of a plain float32 network with the checkpoint's weights."""
    import torch

    from sdmnet.config import ModelConfig
    from sdmnet.evaluation.inference import load_predictor
    from sdmnet.nn import precision
    from sdmnet.nn.checkpoint import CheckpointError
    from sdmnet.nn.model import SDMNet

    monkeypatch.setattr(precision, "cpu_bfloat16_units", lambda: ())  # a CPU without bfloat16 units
    bf16 = {**TINY_MODEL, "precision": "bfloat16"}
    write_ours_dataset(tmp_path / "data", (0, 0, 1))
    ckpt = tmp_path / "ckpt.pt"
    write_checkpoint(ckpt, bf16, bf16)
    saved = torch.load(ckpt)
    saved["model"]["aggregation.classifier.2.weight"] *= 3000  # peaked scores: disparities that follow the images
    torch.save(saved, ckpt)
    sample = load_sample(tmp_path / "data" / "test" / "00000")
    plain = SDMNet(ModelConfig(**TINY_MODEL)).eval()  # batch norms unfolded, default layout: an independent path
    plain.load_state_dict(torch.load(ckpt)["model"])
    left, right = (torch.from_numpy(im)[None, None] for im in (sample.im0, sample.im1))
    with torch.no_grad():
        want = plain(left, right)[0, 0].numpy()

    as_float = load_predictor(ckpt, precision="float32")
    assert as_float.config["precision"] == {"trained": "bfloat16", "used": "float32"}
    np.testing.assert_allclose(as_float(sample.im0, sample.im1), want, atol=1e-4)
    assert load_predictor(ckpt, precision="auto").config["precision"]["used"] == "float32"
    own = load_predictor(ckpt)
    assert own.config["precision"] == {"trained": "bfloat16", "used": "bfloat16"}
    assert np.abs(own(sample.im0, sample.im1) - want).max() > 1e-3  # bfloat16 does differ: the check can fail
    monkeypatch.setattr(precision, "cpu_bfloat16_units", lambda: ("AMX",))
    assert load_predictor(ckpt, precision="auto").config["precision"]["used"] == "bfloat16"
    with pytest.raises(CheckpointError, match="float16"):
        load_predictor(ckpt, precision="float16")

    out = tmp_path / "e"
    args = ["eval", "--data", str(tmp_path / "data"), "--checkpoint", str(ckpt), "--out", str(out)]
    assert main([*args, "--precision", "float32"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["method_config"]["precision"] == {"trained": "bfloat16", "used": "float32"}
    np.testing.assert_allclose(read_pfm(out / "samples" / "00000" / "disp0.pfm"), want, atol=1e-4)


def test_bfloat16_without_units_warns_and_names_the_way_out(tmp_path: Path, one_thread: None, monkeypatch, caplog):
    from sdmnet.evaluation.inference import load_predictor
    from sdmnet.nn import precision

    monkeypatch.setattr(precision, "cpu_bfloat16_units", lambda: ())
    ckpt = tmp_path / "ckpt.pt"
    write_checkpoint(ckpt, TINY_MODEL, TINY_MODEL)
    with caplog.at_level("WARNING", logger="veinstereo.sdmnet"):
        load_predictor(ckpt)  # float32: nothing to say
        assert not caplog.records
        load_predictor(ckpt, precision="bfloat16")
    assert len(caplog.records) == 1
    assert "runs in bfloat16 (trained in float32)" in caplog.text and "--precision float32" in caplog.text


def test_precision_reaches_compare_and_the_python_api(tmp_path: Path, one_thread: None) -> None:
    from sdmnet import api

    bf16 = {**TINY_MODEL, "precision": "bfloat16"}
    write_ours_dataset(tmp_path / "data", (0, 0, 1))
    ckpt = tmp_path / "run" / "ckpt.pt"
    ckpt.parent.mkdir()
    write_checkpoint(ckpt, bf16, bf16)
    data, out = str(tmp_path / "data"), tmp_path / "c"
    args = ["compare", "--data", data, "--runs", str(ckpt), "--method", f"b=ckpt:{ckpt}", "--out", str(out)]
    assert main([*args, "--precision", "float32"]) == 0
    methods = json.loads((out / "comparison.json").read_text())["methods"]
    assert [m["config"]["precision"]["used"] for m in methods.values()] == ["float32", "float32"]
    doc = api.evaluate(data, f"ckpt:{ckpt}", tmp_path / "a", precision="auto")
    assert doc["method_config"]["precision"]["trained"] == "bfloat16"
    assert api.evaluate(data, f"ckpt:{ckpt}", tmp_path / "k")["method_config"]["precision"]["used"] == "bfloat16"


# the inference-only model settings a scoring command can set for any checkpoint: flag, key, the setting that is
# not the tiny checkpoint's, a value outside the choices, the choices as argparse lists them
INFERENCE_FLAGS = [
    ("--border-fill", "border_fill", "row", "linear", "'checkpoint', 'off', 'row'"),
    ("--view-fusion", "view_fusion", "mean", "median", "'checkpoint', 'off', 'mean'"),
]


@pytest.mark.parametrize(("flag", "key", "on", "bad", "choices"), INFERENCE_FLAGS)
def test_inference_flag_applies_to_any_checkpoint_and_is_recorded(
    tmp_path: Path,
    one_thread: None,
    capsys: pytest.CaptureFixture,
    flag: str,
    key: str,
    on: str,
    bad: str,
    choices: str,
) -> None:
    """``eval FLAG ON`` and ``predict FLAG ON`` write the map that ``load_predictor(..., KEY=ON)`` gives of a
    checkpoint trained with the setting off, ``eval`` and ``compare`` record the setting per method, and a bad value
    stops at the parser in one line; the Python API's ``evaluate`` and ``compare`` take the setting by its key."""
    from sdmnet import api
    from sdmnet.evaluation.inference import load_predictor

    write_ours_dataset(tmp_path / "data", (0, 0, 1))
    write_checkpoint(tmp_path / "ckpt.pt", TINY_MODEL, TINY_MODEL)
    data = str(tmp_path / "data")
    assert main(["eval", "--data", data, "--checkpoint", str(tmp_path), flag, on, "--out", str(tmp_path / "e")]) == 0
    assert json.loads((tmp_path / "e" / "metrics.json").read_text())["method_config"]["model"][key] == on
    sample = load_sample(tmp_path / "data" / "test" / "00000")
    switched = load_predictor(tmp_path / "ckpt.pt", **{key: on})(sample.im0, sample.im1, sample.calib)
    plain = load_predictor(tmp_path / "ckpt.pt")(sample.im0, sample.im1, sample.calib)
    assert np.abs(switched - plain).max() > 0.0  # the tiny network's two views leave something to fill or fuse
    np.testing.assert_allclose(read_pfm(tmp_path / "e" / "samples" / "00000" / "disp0.pfm"), switched, atol=1e-5)
    pair = str(tmp_path / "data" / "test" / "00000")
    assert (
        main(["predict", "--input", pair, "--checkpoint", str(tmp_path), flag, on, "--out", str(tmp_path / "p")]) == 0
    )
    np.testing.assert_allclose(read_pfm(tmp_path / "p" / "disp0.pfm"), switched, atol=1e-5)
    for value in (on, "off"):
        out = tmp_path / f"c-{value}"
        assert main(["compare", "--data", data, "--runs", str(tmp_path), flag, value, "--out", str(out)]) == 0
        methods = json.loads((out / "comparison.json").read_text())["methods"]
        assert [m["config"]["model"][key] for m in methods.values()] == [value]
    # the Python API takes the same setting by its key
    doc = api.evaluate(data, f"ckpt:{tmp_path}", tmp_path / "a", **{key: on})
    assert doc["method_config"]["model"][key] == on
    np.testing.assert_allclose(read_pfm(tmp_path / "a" / "samples" / "00000" / "disp0.pfm"), switched, atol=1e-5)
    docs = api.compare(data, {"plain": f"ckpt:{tmp_path}"}, tmp_path / "ac", **{key: on})
    assert docs["plain"]["method_config"]["model"][key] == on
    capsys.readouterr()
    assert main(["eval", "--data", data, "--checkpoint", str(tmp_path), flag, bad]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{flag}: invalid choice: '{bad}' (choose from {choices})" in err[0]


@pytest.mark.parametrize("setting", INFERENCE_FLAGS, ids=[row[1] for row in INFERENCE_FLAGS])
def test_a_checkpoint_spec_sets_its_own_inference_option(
    tmp_path: Path, one_thread: None, capsys: pytest.CaptureFixture, setting: tuple[str, ...]
) -> None:
    """``--method NAME=ckpt:RUN,KEY=VALUE`` scores one checkpoint with its own setting beside the same run with the
    command's, in one comparison: each method writes the map ``load_predictor(..., KEY=VALUE)`` gives and records its
    setting; the spec's option wins over the command's flag; an unknown key or a bad value is one line."""
    from sdmnet.evaluation.inference import load_predictor

    flag, key, on, bad, _ = setting
    write_ours_dataset(tmp_path / "data", (0, 0, 1))
    write_checkpoint(tmp_path / "ckpt.pt", TINY_MODEL, TINY_MODEL)
    data, run, out = str(tmp_path / "data"), str(tmp_path), tmp_path / "c"
    args = ["compare", "--data", data, "--out", str(out), flag, on]
    assert main([*args, "--method", f"cmd=ckpt:{run}", "--method", f"own=ckpt:{run},{key}=off"]) == 0
    methods = json.loads((out / "comparison.json").read_text())["methods"]
    assert {name: m["config"]["model"][key] for name, m in methods.items()} == {"cmd": on, "own": "off"}
    sample = load_sample(tmp_path / "data" / "test" / "00000")
    for name, value in (("cmd", on), ("own", "off")):
        expected = load_predictor(tmp_path / "ckpt.pt", **{key: value})(sample.im0, sample.im1, sample.calib)
        written = read_pfm(out / "methods" / name / "samples" / "00000" / "disp0.pfm")
        np.testing.assert_allclose(written, expected, atol=1e-5)
    cmd, own = (read_pfm(out / "methods" / n / "samples" / "00000" / "disp0.pfm") for n in ("cmd", "own"))
    assert np.abs(cmd - own).max() > 0.0  # the two settings give two maps here
    capsys.readouterr()
    for spec, says in (
        (f"ckpt:{run},{key}", f"'{key}' is no checkpoint option; allowed, each once: precision=VALUE"),
        (f"ckpt:{run},colour=red", "'colour=red' is no checkpoint option"),
        (f"ckpt:{run},{key}=off,{key}=off", f"'{key}=off' is no checkpoint option; allowed, each once"),
        (f"ckpt:{run},{key}={bad}", f"{key} '{bad}': allowed checkpoint, off, "),
    ):
        assert main(["compare", "--data", data, "--out", str(tmp_path / "x"), "--method", spec]) == 2
        lines = error_lines(capsys)
        assert len(lines) == 1 and says in lines[0], lines
    assert not (tmp_path / "x" / "comparison.json").exists()

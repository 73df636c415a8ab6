"""A user's predictions scored: prediction folders (``eval --predictions``), ``sdmnet.api``, ``compare --method``."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from stereo_fixtures import BASELINE_MM, DOFFS, FOCAL_PX, write_kitti, write_ours_dataset

from phantom.common.config import UserError
from render.formats import read_pfm, read_png, write_pfm, write_png
from sdmnet.api import CallableMethod, compare, evaluate, parse_spec
from sdmnet.cli import main
from sdmnet.evaluation.inference import load_predictor
from sdmnet.evaluation.method_specs import checkpoint_spec
from sdmnet.evaluation.methods import EvalError
from sdmnet.evaluation.prediction_folder import PredictionFolder, read_prediction
from sdmnet.evaluation.sgbm import SGBMParams, save_params

TEST_NAMES = ("00001", "00002")  # write_ours_dataset(root, (0, 1, 2)): val 00000, test 00001 and 00002


def analytic(shape: tuple[int, int], offset: float) -> np.ndarray:
    """The fixtures' true disparity ``6 + 0.05 y`` plus ``offset`` (finite everywhere, also where no label is)."""
    yy = np.mgrid[0 : shape[0], 0 : shape[1]][0]
    return (6.0 + 0.05 * yy + offset).astype(np.float32)


def label_plus(data: Path, name: str, offset: float) -> np.ndarray:
    """The stored label of test sample ``name`` plus ``offset``, 0 where there is no label (never scored)."""
    label = read_pfm(data / "test" / name / "disp0.pfm")
    return np.where(np.isfinite(label), label + np.float32(offset), 0.0).astype(np.float32)


def error_lines(capsys: pytest.CaptureFixture) -> list[str]:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.replace("\r", "\n").splitlines() if line.startswith("sdmnet: error")]


@pytest.fixture
def data(tmp_path: Path) -> Path:
    write_ours_dataset(tmp_path / "data", (0, 1, 2))
    return tmp_path / "data"


def test_label_plus_offset_scores_that_mae_on_every_mask(data: Path, tmp_path: Path) -> None:
    preds = tmp_path / "preds"
    # Two forms in one folder: a Middlebury-style sample folder and a .npy (float64, cast like any input).
    write_pfm(preds / "00001" / "disp0.pfm", label_plus(data, "00001", 0.75))
    np.save(preds / "00002.npy", label_plus(data, "00002", 0.75).astype(np.float64))
    doc = evaluate(data, preds, tmp_path / "eval")
    assert doc["method"] == "preds" and doc["method_config"]["right_view"] is False
    for sample in doc["samples"]:
        assert set(sample["masks"]) == {"all", "nocc", "vessel"}
        for figures in sample["masks"].values():
            assert figures["mae_px"] == pytest.approx(0.75, abs=1e-6)
            assert figures["rmse_px"] == pytest.approx(0.75, abs=1e-6)
            assert figures["bad_0.5_pct"] == 100.0 and figures["bad_1_pct"] == 0.0
        assert sample["seconds"] is None and sample["reconstruction"]["ssim_right"] is None
    # Depth MAE by hand on the vessel stripe (rows 20-27 of the fixture): Z = f b / (d + doffs).
    d = 6.0 + 0.05 * np.arange(20, 28, dtype=np.float64)
    expected = np.mean(np.abs(FOCAL_PX * BASELINE_MM * (1 / (d + 0.75 + DOFFS) - 1 / (d + DOFFS))))
    assert doc["samples"][0]["masks"]["vessel"]["depth_mae_mm"] == pytest.approx(expected, rel=1e-5)
    assert doc["mean"]["seconds"] is None
    summary = (tmp_path / "eval" / "summary.md").read_text()
    assert "left view only" in summary and "| all | " in summary
    # The error map: 0.75 px of the default 3 px scale is OpenCV's inferno at index rint(255 / 4) = 64 on every
    # labelled pixel, and grey where there is no label.
    error_map = read_png(tmp_path / "eval" / "samples" / "00002" / "error0.png")
    label = read_pfm(data / "test" / "00002" / "disp0.pfm")
    assert error_map.shape == (*label.shape, 3)
    inferno = cv2.applyColorMap(np.array([[64]], np.uint8), cv2.COLORMAP_INFERNO)[0, 0, ::-1]
    assert (error_map[np.isfinite(label)] == inferno).all()
    assert (error_map[~np.isfinite(label)] == 96).all() and (~np.isfinite(label)).any()


def test_kitti_png_predictions_round_trip_within_a_256th(tmp_path: Path) -> None:
    labels = write_kitti(tmp_path / "kitti", 2015)
    preds = tmp_path / "kitti-preds"
    truth = []
    for k, label in enumerate(labels):
        pred = analytic(label.shape, 0.3).astype(np.float64)
        truth.append(pred)
        # Written with plain rounding here, decoded by the folder's reader: the codec is not checked against itself.
        write_png(preds / f"{k:06d}_10.png", np.rint(pred * 256.0).astype(np.uint16))
    for k, pred in enumerate(truth):
        back = read_prediction(preds / f"{k:06d}_10.png")
        assert np.abs(back - pred).max() <= 1 / 512 + 1e-6
    doc = evaluate(tmp_path / "kitti", preds, tmp_path / "eval", split="test")
    assert [s["name"] for s in doc["samples"]] == ["000000_10", "000001_10"]
    for sample in doc["samples"]:
        for figures in sample["masks"].values():
            assert abs(figures["mae_px"] - 0.3) <= 1 / 256


def test_timing_files(data: Path, tmp_path: Path) -> None:
    preds = tmp_path / "preds"
    for name in TEST_NAMES:
        write_pfm(preds / name / "disp0MINE.pfm", label_plus(data, name, 0.0))
        (preds / name / "timeMINE.txt").write_text("0.25\n" if name == "00001" else "0.75\n")
    folder = PredictionFolder(preds)
    assert folder.timings == {"00001": 0.25, "00002": 0.75}
    doc = evaluate(data, folder, tmp_path / "eval")
    assert doc["mean"]["seconds"] == pytest.approx(0.5)
    assert doc["mean"]["masks"]["all"]["mae_px"] == pytest.approx(0.0, abs=1e-6)
    (preds / "timings.json").write_text(json.dumps({"00001": 1.0, "00002": 3.0}))
    assert PredictionFolder(preds).timings == {"00001": 1.0, "00002": 3.0}


def bad_folders(data: Path, root: Path) -> dict[str, tuple[Path, str]]:
    """One broken prediction folder per problem, with the words its error line must hold."""
    cases: dict[str, tuple[Path, str]] = {}

    def good(name: str) -> Path:
        folder = root / name
        for sample in TEST_NAMES:
            write_pfm(folder / f"{sample}.pfm", label_plus(data, sample, 0.0))
        return folder

    folder = good("missing")
    (folder / "00002.pfm").unlink()
    cases["missing"] = (folder, "no prediction for sample 00002")
    folder = good("extra")
    write_pfm(folder / "00000.pfm", label_plus(data, "00001", 0.0))  # the val sample, not in the test split
    cases["extra"] = (folder, "00000.pfm: extra prediction, '00000' is not a sample of the split")
    folder = good("unreadable")
    (folder / "00002.pfm").write_bytes(b"PF\nnot a pfm at all")
    cases["unreadable"] = (folder, "00002.pfm: not a PFM file")
    folder = good("truncated-npy")
    (folder / "00002.pfm").unlink()
    (folder / "00002.npy").write_bytes(b"\x93NUMPY garbage")
    cases["truncated-npy"] = (folder, "00002.npy: unreadable prediction")
    folder = good("size")
    (folder / "00002.pfm").unlink()
    np.save(folder / "00002.npy", np.zeros((40, 96), np.float32))
    cases["size"] = (folder, "00002.npy: prediction is 96x40 px but sample 00002's images are 96x48")
    folder = good("colour-png")
    (folder / "00002.pfm").unlink()
    write_png(folder / "00002.png", np.zeros((48, 96, 3), np.uint8))
    cases["colour-png"] = (folder, "KITTI disparity must be a 16-bit grey PNG")
    folder = good("two-forms")
    np.save(folder / "00001.npy", np.zeros((48, 96), np.float32))
    cases["two-forms"] = (folder, "sample 00001 has two predictions")
    folder = good("timings")
    (folder / "timings.json").write_text(json.dumps({"00001": 0.1}))
    cases["timings"] = (folder, "timings.json: no time for sample 00002")
    cases["no-folder"] = (root / "nope", "nope: prediction folder not found")

    def with_spread(name: str, spread: dict[str, float]) -> Path:  # NAME/disp0.pfm, and NAME/unc0.pfm where given
        folder = root / name
        for sample in TEST_NAMES:
            write_pfm(folder / sample / "disp0.pfm", label_plus(data, sample, 0.0))
            if sample in spread:
                write_pfm(folder / sample / "unc0.pfm", np.full((48, 96), spread[sample], np.float32))
        return folder

    cases["spread-missing"] = (
        with_spread("spread-missing", {TEST_NAMES[0]: 1.0}),
        f"unc0.pfm for 1 of the 2 scored samples, none for {TEST_NAMES[1]}",
    )
    both = dict.fromkeys(TEST_NAMES, 1.0)
    cases["spread-negative"] = (
        with_spread("spread-negative", {**both, TEST_NAMES[1]: -1.0}),
        f"{TEST_NAMES[1]}/unc0.pfm: 4608 pixels of the uncertainty map are NaN, infinite or negative",
    )
    cases["spread-nan"] = (
        with_spread("spread-nan", {**both, TEST_NAMES[0]: np.nan}),
        f"{TEST_NAMES[0]}/unc0.pfm: no pixel of the uncertainty map is finite",
    )
    return cases


def test_each_bad_folder_gives_one_line(data: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    for case, (folder, words) in bad_folders(data, tmp_path / "bad").items():
        out = tmp_path / "out" / case
        assert main(["eval", "--data", str(data), "--predictions", str(folder), "--out", str(out)]) == 2, case
        lines = error_lines(capsys)
        assert len(lines) == 1 and words in lines[0], (case, lines)
        assert not out.exists(), case  # nothing half-written


def test_api_and_command_write_identical_metrics(data: Path, tmp_path: Path) -> None:
    preds = tmp_path / "preds"
    for name in TEST_NAMES:
        write_pfm(preds / f"{name}.pfm", analytic((48, 96), 0.4))
    assert main(["eval", "--data", str(data), "--predictions", str(preds), "--out", str(tmp_path / "cli")]) == 0
    evaluate(data, preds, tmp_path / "api")
    cli = json.loads((tmp_path / "cli" / "metrics.json").read_text())
    api = json.loads((tmp_path / "api" / "metrics.json").read_text())
    assert api == cli
    for name in ("summary.md",):
        assert (tmp_path / "api" / name).read_text() == (tmp_path / "cli" / name).read_text()

    # A Python callable giving the same maps, run once per pair, scores the same (timings and its name aside).
    def shifted(left: np.ndarray, right: np.ndarray, calib: object) -> np.ndarray:
        return analytic(left.shape, 0.4)

    doc = evaluate(data, shifted, tmp_path / "callable", right_view=False)
    assert doc["method"] == "shifted" and doc["mean"]["seconds"] > 0

    def strip(d: dict) -> dict:
        d = {k: v for k, v in d.items() if k not in ("method", "method_config")}
        d["mean"] = {k: v for k, v in d["mean"].items() if k != "seconds"}
        d["samples"] = [{k: v for k, v in s.items() if k != "seconds"} for s in d["samples"]]
        return d

    assert strip(json.loads((tmp_path / "callable" / "metrics.json").read_text())) == strip(cli)


def test_compare_mixes_named_methods(data: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "b").mkdir()
    for name in TEST_NAMES:
        write_pfm(tmp_path / "a" / name / "disp0.pfm", analytic((48, 96), 0.5))
        np.save(tmp_path / "b" / f"{name}.npy", analytic((48, 96), -1.25))
    save_params(tmp_path / "sgbm.json", SGBMParams())
    args = ["compare", "--data", str(data), "--out", str(tmp_path / "cmp")]
    args += ["--method", f"mine=predictions:{tmp_path / 'a'}", "--predictions", f"theirs={tmp_path / 'b'}"]
    args += ["--method", f"sgbm-default=sgbm:{tmp_path / 'sgbm.json'}"]
    assert main(args) == 0
    doc = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert list(doc["methods"]) == ["mine", "theirs", "sgbm-default"]
    assert doc["methods"]["mine"]["mean"]["masks"]["vessel"]["mae_px"] == pytest.approx(0.5, abs=1e-6)
    assert doc["methods"]["theirs"]["mean"]["masks"]["nocc"]["mae_px"] == pytest.approx(1.25, abs=1e-6)
    assert doc["methods"]["sgbm-default"]["mean"]["masks"]["nocc"]["mae_px"] < 1.0
    table = (tmp_path / "cmp" / "comparison.md").read_text()
    assert "SSIM (left view)" in table and "| mine | 0.500 |" in table and "| theirs | 1.250 |" in table
    # The same from Python, a callable among them; the folder's and the callable's figures agree.
    docs = compare(
        data,
        {"mine": str(tmp_path / "a"), "fn": lambda left, right, calib: analytic(left.shape, 0.5)},
        tmp_path / "cmp-api",
    )
    assert docs["fn"]["mean"]["masks"] == docs["mine"]["mean"]["masks"]
    assert docs["fn"]["mean"]["reconstruction"]["ssim_right"] is not None
    # A bad spec is one line.
    assert main(["compare", "--data", str(data), "--out", str(tmp_path / "x"), "--method", "mine=nope:1"]) == 2
    lines = error_lines(capsys)
    assert len(lines) == 1 and "expected [NAME=]ckpt:RUN" in lines[0]


def test_parse_spec(tmp_path: Path) -> None:
    assert CallableMethod(lambda left, right, calib: left).name == "callable"  # not "<lambda>"
    assert parse_spec("a=ckpt:runs/x") == ("a", "ckpt", "runs/x")
    assert parse_spec("sgbm") == (None, "sgbm", None)
    assert parse_spec("predictions:p") == (None, "predictions", "p")
    # a name holds no ':', so an option's '=' is not read as the name's
    assert parse_spec("ckpt:runs/x,view_fusion=off") == (None, "ckpt", "runs/x,view_fusion=off")
    assert parse_spec("a=ckpt:runs/x,view_fusion=off") == ("a", "ckpt", "runs/x,view_fusion=off")
    assert checkpoint_spec("runs/x,view_fusion=off,precision=float32") == (
        "runs/x",
        {"view_fusion": "off", "precision": "float32"},
    )
    assert checkpoint_spec("runs/x") == ("runs/x", {})
    odd = tmp_path / "run,view_fusion=off"  # an existing path is taken whole, commas and all
    odd.mkdir()
    assert checkpoint_spec(str(odd)) == (str(odd), {})
    for bad in ("=sgbm", "a=ckpt", "tool:x", "a=predictions:"):
        with pytest.raises(EvalError):
            parse_spec(bad)
    for bad in ("../../out=sgbm", "a/b=sgbm", "..=sgbm", "a|b=predictions:p", " =sgbm"):
        with pytest.raises(EvalError, match="cannot name a folder under OUT/methods/"):
            parse_spec(bad)


def test_a_method_name_that_would_write_outside_out_is_refused_before_anything_is_written(tmp_path, capsys) -> None:
    data = tmp_path / "data"
    write_ours_dataset(data)
    out = tmp_path / "cmp" / "out"
    assert main(["compare", "--data", str(data), "--out", str(out), "--method", "../escaped=sgbm"]) == 2
    assert "method name '../escaped' cannot name a folder" in error_lines(capsys)[0]
    with pytest.raises(EvalError, match="method name 'a/b' cannot name a folder"):
        compare(data, {"a/b": lambda left, right, calib: left}, out)
    with pytest.raises(EvalError, match="method name 'x|y' cannot name a folder"):
        compare(data, [CallableMethod(lambda left, right, calib: left, name="x|y")], out)
    assert not (tmp_path / "cmp").exists()


def test_the_python_calls_refuse_what_the_command_line_refuses_before_writing(tmp_path: Path) -> None:
    data = tmp_path / "data"
    write_ours_dataset(data)
    sample = next((data / "test").iterdir())
    (sample / "checksums.json").write_text("{}")  # the factory's sample record (these fixtures write none)
    before = sorted(str(p.relative_to(data)) for p in data.rglob("*"))
    flat = CallableMethod(lambda left, right, calib: np.full(left.shape, 7.0), name="flat")
    bad = [
        ({"out": sample}, "is a sample of a dataset (checksums.json); choose another out"),
        ({"out": data}, "is a dataset's root (manifest.json); choose another out"),
        ({"out": tmp_path / "o", "split": Path("test")}, "split = PosixPath('test'): allowed: a split name"),
        ({"out": tmp_path / "o", "limit": 0}, "limit = 0: allowed: None (every sample) or an integer >= 1"),
        ({"out": tmp_path / "o", "error_max": float("nan")}, "error_max = nan: allowed: a finite number of px > 0"),
        ({"out": tmp_path / "o", "name": "a/b"}, "method name 'a/b' cannot name a folder"),
        ({"out": 5}, "out = 5: allowed: a folder path"),
        # "no" is truthy: it would have scored a checkpoint on the pairs it trained on
        ({"out": tmp_path / "o", "allow_seen": "no"}, "allow_seen = 'no': allowed: True or False"),
        ({"out": tmp_path / "o", "right_view": 0}, "right_view = 0: allowed: True or False"),
    ]
    for kwargs, message in bad:
        with pytest.raises(UserError, match=re.escape(message)):
            evaluate(data, flat, **kwargs)
    with pytest.raises(UserError, match=re.escape("device = 5: allowed: cpu, cuda, cuda:N (a str)")):
        evaluate(data, "sgbm", out=tmp_path / "o", device=5)
    with pytest.raises(UserError, match=re.escape("checkpoint = None: allowed: a checkpoint file's path")):
        load_predictor(None)
    for methods, message in ((None, "methods = None"), ("sgbm", "methods = 'sgbm'"), ({1: "sgbm"}, "key 1 is not")):
        with pytest.raises(EvalError, match=re.escape(message)):
            compare(data, methods, tmp_path / "o")
    assert sorted(str(p.relative_to(data)) for p in data.rglob("*")) == before and not (tmp_path / "o").exists()


def test_a_callable_of_the_wrong_form_or_output_type_is_one_line_and_writes_nothing(tmp_path: Path) -> None:
    data = tmp_path / "data"
    write_ours_dataset(data)
    with pytest.raises(
        EvalError, match=re.escape("predict(left, right) cannot be called as predict(left, right, calib)")
    ):
        CallableMethod(lambda left, right: left)
    assert CallableMethod(lambda left, right, calib=None: left).name == "callable"
    outputs = {
        "text": lambda left, right, calib: np.full(left.shape, "a"),
        "complex": lambda left, right, calib: left.astype(complex),  # the imaginary part would be dropped
        "bool": lambda left, right, calib: left > 0.5,  # would read as 0 and 1 px
        "object": lambda left, right, calib: object(),
    }
    for name, predict in outputs.items():
        with pytest.raises(EvalError, match=rf"{name} returned a disparity of dtype \S+; allowed: real numbers"):
            evaluate(data, predict, tmp_path / name, name=name)
        assert not (tmp_path / name).exists()
    as_list = evaluate(data, lambda left, right, calib: np.full(left.shape, 7.0).tolist(), tmp_path / "list")
    labels = [read_pfm(folder / "disp0.pfm") for folder in sorted((data / "test").iterdir())]
    by_hand = np.mean([np.abs(7.0 - label[np.isfinite(label)]).mean() for label in labels])  # a list reads as an array
    assert as_list["mean"]["masks"]["all"]["mae_px"] == pytest.approx(by_hand, rel=1e-6)


def test_an_uncertainty_map_with_no_usable_pixel_leaves_the_intervals_uncalibrated(tmp_path: Path) -> None:
    data = tmp_path / "data"
    write_ours_dataset(data)

    # A spread of 0 everywhere is a valid map that scales nothing (NaN or negative maps are refused: see
    # tests/sdmnet/evaluation/test_uncertainty_scoring.py).
    def predict(left, right, calib):
        return np.full(left.shape, 7.0), np.zeros(left.shape)

    doc = evaluate(data, predict, tmp_path / "zero", name="zero")
    calibration = doc["confidence"]["calibration"]
    assert calibration["fitted"] is False and "finite and > 0 on" in calibration["why"], calibration


def test_the_examples_stereobm_folder_names_the_pairs_and_refuses_a_missing_split(tmp_path: Path) -> None:
    import importlib.util

    path = Path(__file__).parents[3] / "examples" / "external_methods.py"
    spec = importlib.util.spec_from_file_location("external_methods", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    data = tmp_path / "data"
    write_ours_dataset(data)
    folder = example.write_bm_folder(data, "test", tmp_path / "bm")
    names = sorted(p.name for p in (data / "test").iterdir())
    assert sorted(p.stem for p in folder.glob("*.png")) == names
    assert sorted(json.loads((folder / "timings.json").read_text())) == names
    with pytest.raises(UserError, match=re.escape(f"{data}: no 'nope' folder")):
        example.write_bm_folder(data, "nope", tmp_path / "bm2")
    args = argparse.Namespace(data=data, split="test", checkpoint=tmp_path / "no-run", out=tmp_path / "cmp")
    with pytest.raises(UserError, match=re.escape(f"{tmp_path / 'no-run'}: checkpoint not found")):
        example.run(args)
    assert not (tmp_path / "cmp-bm-predictions").exists() and not (tmp_path / "cmp").exists()  # StereoBM never ran


@pytest.mark.parametrize(
    "sample, removed, words",
    [
        ("00002", "mask0nocc.png", "00002: no nocc mask, which 00001 has"),
        ("00002", "disp0.pfm", "00002: no disparity label, nocc mask, vessel mask, which 00001 has"),
        ("00001", "mask0nocc.png", "00002: a nocc mask, which 00001 has not"),
    ],
)
def test_samples_with_other_labels_than_the_first_are_one_line(data, tmp_path, capsys, sample, removed, words):
    """A sample without disp0.pfm or mask0nocc.png was left out of that mean while the summary counted it."""
    (data / "test" / sample / removed).unlink()
    out = tmp_path / "out"
    assert main(["eval", "--data", str(data), "--method", "sgbm", "--out", str(out)]) == 2
    lines = error_lines(capsys)
    assert len(lines) == 1 and f"{data / 'test'}/{words}; allowed: the same labels" in lines[0], lines
    assert not out.exists()


def test_the_python_calls_fill_their_out_afresh_as_the_commands_do(data: Path, tmp_path: Path) -> None:
    """evaluate(limit=1) after a full evaluate kept the other sample's maps beside the new metrics."""
    from phantom.common.files import OutputPathError
    from sdmnet.api import compare, evaluate

    def flat(left, right, calib):
        return np.full(left.shape, 7.0, np.float32)

    out = tmp_path / "flat"
    evaluate(data, flat, out, name="flat")
    assert sorted(p.name for p in (out / "samples").iterdir()) == list(TEST_NAMES)
    evaluate(data, flat, out, name="flat", limit=1)
    assert sorted(p.name for p in (out / "samples").iterdir()) == [TEST_NAMES[0]]
    with pytest.raises(OutputPathError, match=re.escape(f"out {out}: holds files that no earlier run")):
        compare(data, {"flat": flat}, out)  # another command's results are not replaced
    assert sorted(p.name for p in (out / "samples").iterdir()) == [TEST_NAMES[0]]


def test_evaluate_without_out_keeps_its_tuning_in_its_own_folder(data: Path, tmp_path: Path, monkeypatch) -> None:
    """It wrote SGBM's tuned parameters over ./sgbm_params.json, the user's own file."""
    from sdmnet.api import evaluate

    monkeypatch.chdir(tmp_path)
    (tmp_path / "sgbm_params.json").write_text('{"mine": 1}')
    evaluate(data, "sgbm", limit=1)
    assert (tmp_path / "sgbm_params.json").read_text() == '{"mine": 1}'
    assert (tmp_path / "runs" / "eval-sgbm" / "sgbm_params.json").is_file()
    assert (tmp_path / "runs" / "eval-sgbm" / "metrics.json").is_file()

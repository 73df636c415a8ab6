"""What :mod:`sdmnet.api` refuses or protects before scoring: predictions in fixed point instead of px, callables
that change their input arrays, methods given in a form that names something else."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from stereo_fixtures import write_ours_dataset

from render.formats import read_pfm, write_pfm
from sdmnet.api import compare, evaluate
from sdmnet.evaluation.methods import EvalError
from sdmnet.evaluation.prediction_folder import read_prediction

SHAPE = (48, 96)  # the fixtures' images, H x W


def truth(shape: tuple[int, int] = SHAPE) -> np.ndarray:
    """The fixtures' true disparity ``6 + 0.05 y`` (write_ours_dataset)."""
    return (6.0 + 0.05 * np.mgrid[0 : shape[0], 0 : shape[1]][0]).astype(np.float32)


@pytest.fixture
def data(tmp_path: Path) -> Path:
    write_ours_dataset(tmp_path / "data", (0, 1, 2))  # val 00000, test 00001 and 00002
    return tmp_path / "data"


def test_a_callable_in_opencv_fixed_point_is_refused_naming_the_pair_and_pixel(data: Path, tmp_path: Path) -> None:
    """OpenCV's int16 x 16 output read as px scored MAE 317 px at 100 % density; the width check refuses it on the
    first pair run (val's, where the intervals are calibrated), at its first pixel of d >= 96."""

    def x16(left: np.ndarray, right: np.ndarray, calib: object) -> np.ndarray:
        return np.rint(truth(left.shape) * 16).astype(np.int16)  # row 0: 96, the width

    with pytest.raises(EvalError) as caught:
        evaluate(data, x16, tmp_path / "out")
    message = str(caught.value)
    assert message.startswith(f"{data / 'val' / '00000'}: disparity of x16 (int16): 4608 pixels with |disparity| >= ")
    assert "96 px, the image width (first at row 0, col 0: 96); allowed: |d| < 96 px" in message
    assert "x 16 (divide by 16.0" in message and "\n" not in message
    assert not (tmp_path / "out").exists()
    write_ours_dataset(tmp_path / "no_val", (0, 0, 2))  # no intervals to calibrate: the scored pair is named
    with pytest.raises(EvalError, match=re.escape(f"{tmp_path / 'no_val' / 'test' / '00000'}: disparity of x16")):
        evaluate(tmp_path / "no_val", x16, tmp_path / "out", right_view=False)

    def opencv(left: np.ndarray, right: np.ndarray, calib: object) -> np.ndarray:
        matcher = cv2.StereoSGBM_create(minDisparity=0, numDisparities=16, blockSize=5)
        return matcher.compute(np.uint8(left * 255), np.uint8(right * 255))

    with pytest.raises(EvalError, match=r"val/00000: disparity of opencv \(int16\): \d+ pixels with \|disparity\|"):
        evaluate(data, opencv, tmp_path / "out")


def test_integer_disparities_in_px_are_scored(data: Path, tmp_path: Path) -> None:
    """An integer map within the width is a disparity like any other: only the range is checked, not the dtype."""
    doc = evaluate(data, lambda left, right, calib: np.rint(truth(left.shape)).astype(np.int64), tmp_path / "out")
    labels = [read_pfm(data / "test" / name / "disp0.pfm") for name in ("00001", "00002")]
    by_hand = np.mean([np.abs(np.rint(truth()) - label)[np.isfinite(label)].mean() for label in labels])
    assert doc["mean"]["masks"]["all"]["mae_px"] == pytest.approx(by_hand, rel=1e-6)


def test_a_prediction_folder_in_other_units_is_refused_naming_the_file(data: Path, tmp_path: Path) -> None:
    """A 6400-px PFM (scored MAE 6373.8 px before) is one line naming the file, its count and first pixel."""
    preds = tmp_path / "preds"
    preds.mkdir()
    write_pfm(preds / "00001.pfm", truth())
    wide = truth()
    wide[3, 5] = 6400.0
    wide[7, 1] = -96.0  # |d| >= W either way
    write_pfm(preds / "00002.pfm", wide)
    expected = (
        f"{preds / '00002.pfm'}: 2 pixels with |disparity| >= 96 px, the image width (first at row 3, col 5: 6400); "
        "allowed: |d| < 96 px, inf or nan for no prediction"
    )
    with pytest.raises(EvalError, match=re.escape(expected)):
        evaluate(data, preds, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    wide[wide.shape[0] - 1, 0] = np.inf  # no prediction: not a value
    wide[3, 5], wide[7, 1] = 95.5, -95.5
    np.testing.assert_array_equal(read_prediction(_written(preds / "00002.pfm", wide)), wide)
    unc = np.full(SHAPE, 500.0, np.float32)  # an uncertainty map is a spread, not a disparity: no width check
    np.testing.assert_array_equal(read_prediction(_written(preds / "unc.pfm", unc), disparity=False), unc)


def _written(path: Path, values: np.ndarray) -> Path:
    write_pfm(path, values)
    return path


def test_a_callable_that_changes_its_inputs_in_place_scores_as_a_clean_one(data: Path, tmp_path: Path) -> None:
    """The scorer reads the pair's images (SSIM, L1) and calibration (depth) after the call: the callable works on
    copies, so normalising them in place changes no figure."""

    def clean(left: np.ndarray, right: np.ndarray, calib: object) -> np.ndarray:
        return truth(left.shape) + 0.25

    def in_place(left: np.ndarray, right: np.ndarray, calib: object) -> np.ndarray:
        for image in (left, right):
            image -= image.mean()
            image /= image.std()
        calib.cam0[0, 0] *= 2.0  # a frozen Calib still holds writable matrices
        return truth(left.shape) + 0.25

    want = evaluate(data, clean, tmp_path / "clean")["mean"]
    got = evaluate(data, in_place, tmp_path / "in_place")["mean"]
    for key in ("ssim", "l1", "ssim_left", "ssim_right", "l1_left", "l1_right"):
        assert got["reconstruction"][key] == want["reconstruction"][key], key
    assert got["masks"]["all"]["depth_mae_mm"] == want["masks"]["all"]["depth_mae_mm"]
    assert want["masks"]["all"]["mae_px"] == pytest.approx(0.25, abs=1e-5)
    assert 0.5 < want["reconstruction"]["ssim"] <= 1.0


def test_a_checkpoint_or_run_folder_given_as_predictions_says_to_give_ckpt(data: Path, tmp_path: Path) -> None:
    """A Path is read as a prediction folder: an existing ckpt.pt was "not found", a run folder's loss curve an
    "extra prediction"; both now say to give ``ckpt:RUN``. A file of another suffix says which ones are read."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "ckpt.pt").write_bytes(b"not read")
    (run / "loss_curve.png").write_bytes(b"not read")
    checkpoint = f"{run / 'ckpt.pt'}: is a file, not a prediction folder; to score the checkpoint give "
    cases = [
        (
            run / "ckpt.pt",
            checkpoint + f"'ckpt:{run / 'ckpt.pt'}' (a method of sdmnet compare or of the Python API; "
            f"sdmnet eval --checkpoint {run / 'ckpt.pt'}); allowed: a folder of NAME/disp0.pfm",
        ),
        (str(run / "ckpt.pt"), checkpoint + f"'ckpt:{run / 'ckpt.pt'}'"),
        (run, f"{run}: holds ckpt.pt, a training run's folder, not a prediction folder; to score its checkpoint "),
        (str(run), f"give 'ckpt:{run}'"),
        (f"predictions:{run}", f"give 'ckpt:{run}'"),
    ]
    for method, message in cases:
        with pytest.raises(EvalError, match=re.escape(message)):
            evaluate(data, method, tmp_path / "out")
        assert not (tmp_path / "out").exists()
    (tmp_path / "x.txt").write_text("1 2 3\n")
    message = f"{tmp_path / 'x.txt'}: '.txt' is not a prediction format; allowed: .pfm (px), .png (KITTI uint16, "
    with pytest.raises(EvalError, match=re.escape(message)):
        read_prediction(tmp_path / "x.txt")
    with pytest.raises(EvalError, match=re.escape("'no suffix' is not a prediction format")):
        read_prediction(tmp_path / "x")


def test_inference_options_are_checked_for_every_method(data: Path, tmp_path: Path) -> None:
    """``precision='fp16'``, ``border_fill='yes'`` and ``device='gpu'`` were checked only where a checkpoint loads,
    so a callable alone took them without a word; they are refused for any method, before anything is written."""

    def flat(left: np.ndarray, right: np.ndarray, calib: object) -> np.ndarray:
        return np.full(left.shape, 7.0, np.float32)

    cases = [
        ({"precision": "fp16"}, "precision = 'fp16': allowed: checkpoint, float32, bfloat16, auto"),
        ({"border_fill": "yes"}, "border_fill = 'yes': allowed: checkpoint, off, row"),
        ({"view_fusion": True}, "view_fusion = True: allowed: checkpoint, off, mean"),
        ({"device": "gpu"}, "device = 'gpu': allowed: cpu, cuda, cuda:N (a str)"),
        ({"device": "cuda:x"}, "device = 'cuda:x': allowed: cpu, cuda, cuda:N (a str)"),
    ]
    for kwargs, message in cases:
        with pytest.raises(EvalError, match=re.escape(message)):
            evaluate(data, flat, tmp_path / "out", **kwargs)
        with pytest.raises(EvalError, match=re.escape(message)):
            compare(data, {"flat": flat}, tmp_path / "out", **kwargs)
        assert not (tmp_path / "out").exists()
    doc = evaluate(data, flat, tmp_path / "out", precision="float32", border_fill="row", view_fusion="off")
    assert doc["mean"]["masks"]["all"]["bias_px"] == pytest.approx(7.0 - float(np.mean(_test_labels(data))), rel=1e-6)


def _test_labels(data: Path) -> np.ndarray:
    """Every finite label of the test split, one flat array (the split's two samples are of one size)."""
    labels = [read_pfm(data / "test" / name / "disp0.pfm") for name in ("00001", "00002")]
    return np.concatenate([label[np.isfinite(label)] for label in labels])

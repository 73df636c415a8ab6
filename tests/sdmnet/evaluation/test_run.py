"""``sdmnet eval`` end to end on folders the test writes: values, files, formats and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from stereo_fixtures import write_kitti, write_middlebury, write_ours_dataset

from render.formats import read_pfm, read_png, write_png
from sdmnet.cli import main
from sdmnet.evaluation.run import evaluate


class Oracle:
    """The fixtures' exact disparity d(y) = 6 + 0.05 y (both views), plus an offset."""

    def __init__(self, offset: float = 0.0) -> None:
        self.offset = offset
        self.name = f"oracle+{offset:g}"
        self.config = {"offset": offset}

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: object = None) -> np.ndarray:
        yy = np.mgrid[0 : left.shape[0], 0 : left.shape[1]][0]
        return (6.0 + 0.05 * yy + self.offset).astype(np.float32)


def test_perfect_and_offset_on_our_dataset(tmp_path: Path) -> None:
    write_ours_dataset(tmp_path / "data", (0, 1, 2))
    doc = evaluate(tmp_path / "data", "test", Oracle(), tmp_path / "eval")
    assert [s["name"] for s in doc["samples"]] == ["00001", "00002"]
    for mask in ("all", "nocc", "vessel"):
        mean = doc["mean"]["masks"][mask]
        assert mean["mae_px"] == pytest.approx(0.0, abs=1e-5) and mean["n"] == 2
        assert mean["bad_0.5_pct"] == 0.0 and mean["d1_pct"] == 0.0
        assert mean["depth_mae_mm"] == pytest.approx(0.0, abs=1e-3)
    # The oracle reconstructs each view from the other up to linear-vs-cubic interpolation of the texture.
    assert doc["mean"]["reconstruction"]["l1"] < 2.0
    assert doc["mean"]["reconstruction"]["ssim"] > 0.95
    saved = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert set(saved["masks"]) == {"all", "nocc", "vessel"} and "mae_px" in saved["definitions"]
    pred = read_pfm(tmp_path / "eval" / "samples" / "00001" / "disp0.pfm")
    np.testing.assert_allclose(pred, Oracle()(pred, pred))
    error_png = read_png(tmp_path / "eval" / "samples" / "00001" / "error0.png")
    assert error_png.shape == (48, 96, 3)
    assert (error_png[:2, :3] == 96).all()  # no label: grey
    assert len(np.unique(error_png[10:, 10:].reshape(-1, 3), axis=0)) == 1  # zero error everywhere: one colour
    assert (tmp_path / "eval" / "figure.png").exists()
    assert "| all |" in (tmp_path / "eval" / "summary.md").read_text()

    off = evaluate(tmp_path / "data", "test", Oracle(1.5), tmp_path / "eval-off")
    for mask in ("all", "nocc", "vessel"):
        assert off["mean"]["masks"][mask]["mae_px"] == pytest.approx(1.5, abs=1e-5)
        assert off["mean"]["masks"][mask]["bad_1_pct"] == 100.0
    # Z = 200 * 50 / (d + 10) by hand over the labelled pixels (all but the top-left 2x3 corner).
    d = np.repeat((6.0 + 0.05 * np.arange(48))[:, None], 96, axis=1)
    dz = np.abs(1e4 / (d + 10.0) - 1e4 / (d + 11.5))
    dz[:2, :3] = np.nan
    assert off["mean"]["masks"]["all"]["depth_mae_mm"] == pytest.approx(np.nanmean(dz), rel=1e-4)
    assert off["mean"]["reconstruction"]["l1"] > 3 * doc["mean"]["reconstruction"]["l1"]
    assert off["mean"]["reconstruction"]["ssim"] < doc["mean"]["reconstruction"]["ssim"] - 0.1
    assert off["scales"] == doc["scales"]  # the colour scale comes from the labels, not the method


@pytest.mark.parametrize("year", [2012, 2015])
def test_kitti_folder_read_and_scored(tmp_path: Path, year: int) -> None:
    write_kitti(tmp_path / "training", year, frames=2)
    doc = evaluate(tmp_path, "train", Oracle(), tmp_path / "eval")
    assert doc["format"] == f"kitti{year}"
    assert doc["mean"]["masks"]["all"]["mae_px"] < 1 / 512 + 1e-6  # only the uint16 / 256 quantisation
    assert doc["mean"]["kitti2012"]["out_noc_3px_pct"] == 0.0
    off = evaluate(tmp_path, "train", Oracle(4.0), tmp_path / "eval4")
    # d = 6 ... 8.35 px: a 4 px error is over 3 px and over 5 %, so every labelled pixel is a D1 outlier.
    assert off["mean"]["masks"]["all"]["d1_pct"] == 100.0
    assert off["mean"]["masks"]["nocc"]["pixels"] == (48 - 4) * (96 - 8)


def test_middlebury_folder_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_middlebury(tmp_path / "mb", scenes=2)
    code = main(["eval", "--data", str(tmp_path / "mb"), "--method", "sgbm", "--out", str(tmp_path / "eval")])
    assert code == 0
    doc = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert doc["format"] == "middlebury2014" and doc["method"] == "sgbm"
    assert doc["mean"]["masks"]["nocc"]["mae_px"] < 0.5
    # No val split: SGBM keeps its defaults (it never tunes on the scored scenes) and the data folder is untouched.
    assert doc["method_config"]["tuning"]["tuned"] is False and not (tmp_path / "mb" / "sgbm_params.json").exists()
    assert str(tmp_path / "eval" / "summary.md") in capsys.readouterr().out


def error_lines(capsys: pytest.CaptureFixture) -> list[str]:
    """The error lines on stderr (progress bars aside); never a traceback."""
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.replace("\r", "\n").splitlines() if line.startswith("sdmnet: error")]


def test_bad_input_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_ours_dataset(tmp_path / "data", (0, 1, 1))
    write_png(tmp_path / "data" / "test" / "00001" / "im1.png", np.zeros((40, 96), np.uint16))
    args = ["eval", "--data", str(tmp_path / "data"), "--method", "sgbm", "--out", str(tmp_path / "e")]
    assert main(args) == 2
    err = error_lines(capsys)
    assert len(err) == 1 and "differ in size" in err[0]
    assert (
        main(["eval", "--data", str(tmp_path / "data"), "--checkpoint", str(tmp_path / "nope.pt"), "--out", "x"]) == 2
    )
    err = error_lines(capsys)
    assert len(err) == 1 and "checkpoint not found" in err[0]

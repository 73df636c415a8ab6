"""Bad input to the depth intervals, refused in one line with exit code 2 and nothing written: a given spread map
(``measure --uncertainty``) that is all NaN, or NaN, infinite or negative where the disparity is finite, and a
``calibration.json`` with entries of the wrong type (``measure`` and ``predict --calibration``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cylinder_sample import H, W, cylinder_depth, write_sample
from stereo_fixtures import BASELINE_MM, DOFFS, FOCAL_PX

from render.formats import write_pfm
from sdmnet.cli import main

FB = FOCAL_PX * BASELINE_MM


def error_lines(capsys: pytest.CaptureFixture) -> list[str]:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.splitlines() if line.startswith("sdmnet: error")]


def label_sample(folder: Path) -> np.ndarray:
    """The cylinder sample with a constant label of 15 px, no label (+inf) in the top-left 2 x 3 corner."""
    disp = np.full((H, W), 15.0, np.float32)
    disp[:2, :3] = np.inf
    vessel = np.isfinite(cylinder_depth()).astype(np.uint8)
    write_sample(folder, disp, vessel)
    return disp


ALLOWED = "allowed: a spread in px, finite and >= 0 wherever the disparity is finite"
NONE_FINITE = f"no pixel of the uncertainty map is finite (all NaN or inf); {ALLOWED}"


def spread_map(problem: str) -> tuple[np.ndarray, str]:
    """A damaged spread map and the message it gets (after the file name)."""
    if problem == "all-nan":
        return np.full((H, W), np.nan, np.float32), NONE_FINITE
    if problem == "3-channel":  # was "uncertainty map W x H but the disparity is W x H"
        return np.full((H, W, 3), 0.3, np.float32), "3 channels; allowed: one channel (grey image, label or mask)"
    spread = np.full((H, W), 0.3, np.float32)
    spread[5, 7] = {"nan": np.nan, "inf": np.inf, "negative": -0.5}[problem]
    spread[30, 40] = -np.inf
    first = {"nan": "nan", "inf": "inf", "negative": "-0.5"}[problem]
    what = "2 pixels of the uncertainty map are NaN, infinite or negative where the disparity is finite"
    return spread, f"{what} (first at row 5, col 7: {first}); {ALLOWED}"


@pytest.mark.parametrize("problem", ["all-nan", "nan", "inf", "negative", "3-channel"])
@pytest.mark.parametrize("source", ["--label", "--disparity"])
def test_bad_spread_map_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture, problem: str, source: str) -> None:
    sample = tmp_path / "s"
    label_sample(sample)
    spread, expected = spread_map(problem)
    write_pfm(tmp_path / "spread.pfm", spread)
    given = ["--label"] if source == "--label" else ["--disparity", str(sample / "disp0.pfm")]
    args = ["measure", "--sample", str(sample), *given, "--uncertainty", str(tmp_path / "spread.pfm")]
    assert main([*args, "--out", str(tmp_path / "m")]) == 2
    lines = error_lines(capsys)
    assert lines == [f"sdmnet: error: {tmp_path / 'spread.pfm'}: {expected}"]
    assert not (tmp_path / "m").exists()  # nothing half-written


def test_spread_is_not_read_where_there_is_no_disparity(tmp_path: Path) -> None:
    """NaN, inf and negative spreads where the label is +inf (no label) are left alone: nothing is measured there."""
    sample = tmp_path / "s"
    label_sample(sample)
    spread = np.full((H, W), 0.3, np.float32)
    spread[0, 0], spread[0, 1], spread[1, 2] = np.nan, np.inf, -1.0
    write_pfm(tmp_path / "spread.pfm", spread)
    args = ["measure", "--sample", str(sample), "--label", "--uncertainty", str(tmp_path / "spread.pfm")]
    assert main([*args, "--out", str(tmp_path / "m")]) == 0
    doc = json.loads((tmp_path / "m" / "measure.json").read_text())
    # h = 1.96 * 0.3 px around d = 15 px on every vessel pixel: a bounded interval of that width.
    h = 1.959963984540054 * np.float32(0.3)
    assert doc["vessels"][0]["depth_lo_mm"] == pytest.approx(FB / (15.0 + h + DOFFS), rel=1e-6)
    assert doc["vessels"][0]["depth_hi_mm"] == pytest.approx(FB / (15.0 - h + DOFFS), rel=1e-6)


def damaged_calibration(path: Path, problem: str, measure: str) -> str:
    """A calibration.json as eval writes it, with one entry damaged; returns its key path in the message."""
    levels = {"0.5": 1.0, "0.95": 2.0, "0.99": None}
    doc = {
        "method": "run",
        "fitted": True,
        "split": "val",
        "scales": {measure: dict(levels)},
        "mask_scales": {measure: {"vessel": dict(levels)}},
    }
    if problem == "mask-scales-int":
        doc["mask_scales"] = 5
        expected = "mask_scales is 5; allowed: an object {measure: {mask: {level: scale}}}"
    elif problem == "level-string":
        doc["scales"][measure]["0.95"] = "x"
        expected = f'scales["{measure}"]["0.95"] is "x"; allowed: a number >= 0, or null (too few val pixels)'
    elif problem == "level-list":
        doc["scales"][measure]["0.95"] = [1]
        expected = f'scales["{measure}"]["0.95"] is [1]; allowed: a number >= 0, or null (too few val pixels)'
    else:  # a negative vessel scale
        doc["mask_scales"][measure]["vessel"]["0.95"] = -1.0
        expected = f'mask_scales["{measure}"]["vessel"]["0.95"] is -1.0; allowed: a number >= 0, or null'
    path.write_text(json.dumps(doc))
    return f"sdmnet: error: {path}: {expected}"


PROBLEMS = ["mask-scales-int", "level-string", "level-list", "vessel-negative"]


@pytest.mark.parametrize("problem", PROBLEMS)
def test_measure_bad_calibration_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture, problem: str) -> None:
    sample = tmp_path / "s"
    label_sample(sample)
    write_pfm(tmp_path / "spread.pfm", np.full((H, W), 0.3, np.float32))
    expected = damaged_calibration(tmp_path / "cal.json", problem, "spread")
    args = ["measure", "--sample", str(sample), "--label", "--uncertainty", str(tmp_path / "spread.pfm")]
    assert main([*args, "--calibration", str(tmp_path / "cal.json"), "--out", str(tmp_path / "m")]) == 2
    lines = error_lines(capsys)
    assert len(lines) == 1 and lines[0].startswith(expected), lines
    assert not (tmp_path / "m").exists()


def write_checkpoint(path: Path) -> str:
    """An untrained (seeded) tiny SDMNet in the trainer's checkpoint format; returns its interval measure."""
    import torch
    from tiny_model import TINY_MODEL

    from sdmnet.config import RunConfig, to_dict
    from sdmnet.nn.checkpoint import CHECKPOINT_FORMAT
    from sdmnet.nn.model import SDMNet

    torch.manual_seed(0)
    model = SDMNet(TINY_MODEL)
    config = to_dict(RunConfig(model=TINY_MODEL))
    torch.save({"format": CHECKPOINT_FORMAT, "iteration": 0, "model": model.state_dict(), "config": config}, path)
    return "spread_lr"


@pytest.mark.parametrize("problem", PROBLEMS)
def test_predict_bad_calibration_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture, one_thread: None, problem: str
) -> None:
    from stereo_fixtures import write_ours_sample

    write_ours_sample(tmp_path / "pair")
    measure = write_checkpoint(tmp_path / "ckpt.pt")
    expected = damaged_calibration(tmp_path / "cal.json", problem, measure)
    args = ["predict", "--input", str(tmp_path / "pair"), "--checkpoint", str(tmp_path / "ckpt.pt")]
    assert main([*args, "--calibration", str(tmp_path / "cal.json"), "--out", str(tmp_path / "p")]) == 2
    lines = error_lines(capsys)
    assert len(lines) == 1 and lines[0].startswith(expected), lines
    assert not (tmp_path / "p").exists()

"""``sdmnet compare``: one table and one figure for several methods on the same split."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from stereo_fixtures import write_ours_dataset

from render.formats import read_png
from sdmnet.cli import main
from sdmnet.evaluation.compare import compare, unique_names
from sdmnet.evaluation.intervals import Bootstrap


class Oracle:
    def __init__(self, offset: float, name: str) -> None:
        self.offset, self.name, self.config = offset, name, {"offset": offset}

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: object = None) -> np.ndarray:
        yy = np.mgrid[0 : left.shape[0], 0 : left.shape[1]][0]
        return (6.0 + 0.05 * yy + self.offset).astype(np.float32)


def test_table_and_figure(tmp_path: Path) -> None:
    write_ours_dataset(tmp_path / "data", (0, 1, 3))
    docs = compare(tmp_path / "data", "test", [Oracle(0.0, "exact"), Oracle(2.0, "exact")], tmp_path / "cmp")
    assert list(docs) == ["exact", "exact-2"]
    saved = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert saved["methods"]["exact"]["mean"]["masks"]["vessel"]["mae_px"] == pytest.approx(0.0, abs=1e-5)
    assert saved["methods"]["exact-2"]["mean"]["masks"]["nocc"]["mae_px"] == pytest.approx(2.0, abs=1e-5)
    table = (tmp_path / "cmp" / "comparison.md").read_text()
    assert "| exact | 0.000 |" in table and "| exact-2 | 2.000 |" in table
    figure = read_png(tmp_path / "cmp" / "comparison.png")
    # Columns: left, label, 2 x (disparity, error) of 96 px with 4 px gaps; rows: 3 samples of 48 px.
    assert figure.shape[1] == 6 * 96 + 7 * 4
    assert figure.shape[0] > 3 * 48
    assert (tmp_path / "cmp" / "methods" / "exact-2" / "metrics.json").exists()


def test_cli_with_sgbm(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_ours_dataset(tmp_path / "data", (0, 1, 1))
    assert main(["compare", "--data", str(tmp_path / "data"), "--sgbm", "--out", str(tmp_path / "cmp")]) == 0
    doc = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert doc["methods"]["sgbm"]["mean"]["masks"]["nocc"]["mae_px"] < 0.5
    assert main(["compare", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "nothing to compare" in err, err
    assert all(option in err for option in ("--method", "--predictions", "--runs", "--sgbm")), err


def test_unique_names() -> None:
    assert unique_names(["a", "b", "a", "a"]) == ["a", "b", "a-2", "a-3"]


class Noisy:
    """The exact label plus a per-sample offset (the sample's index times ``step``)."""

    def __init__(self, step: float, name: str) -> None:
        self.step, self.name, self.config, self.calls = step, name, {}, 0

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: object = None) -> np.ndarray:
        yy = np.mgrid[0 : left.shape[0], 0 : left.shape[1]][0]
        offset = self.step * (self.calls // 2)  # both views of a pair share the offset
        self.calls += 1
        return (6.0 + 0.05 * yy + offset).astype(np.float32)


def test_intervals_and_paired_differences(tmp_path: Path) -> None:
    write_ours_dataset(tmp_path / "data", (0, 1, 4))
    methods = [Oracle(0.0, "exact"), Oracle(0.5, "shifted"), Noisy(0.2, "noisy")]
    compare(tmp_path / "data", "test", methods, tmp_path / "cmp", boot=Bootstrap(resamples=300, seed=4))
    saved = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    rows = saved["paired"]["rows"]
    assert saved["paired"]["reference"] == "exact"
    # A constant offset is an exact, real difference; the vessel mask pairs like the others.
    shifted = rows["shifted - exact"]["vessel"]["mae_px"]
    assert (shifted["mean"], shifted["lo"], shifted["hi"]) == pytest.approx((0.5, 0.5, 0.5), abs=1e-5)
    assert shifted["real"]
    # Offsets 0, 0.2, 0.4, 0.6 over the 4 samples: mean 0.3, the interval inside their range and around it.
    noisy = rows["noisy - exact"]["all"]["mae_px"]
    assert noisy["mean"] == pytest.approx(0.3, abs=1e-5) and 0.0 <= noisy["lo"] < 0.3 < noisy["hi"] <= 0.6 + 1e-5
    # The fixture's labels are a plane: the plane oracle is exact, so "exact - LSQ plane" is not a real difference.
    assert not rows["exact - LSQ plane"]["all"]["mae_px"]["real"]
    plane = saved["methods"]["exact"]["intervals"]["reference_plane"]["all"]["mae_px"]
    assert plane["hi"] == pytest.approx(0.0, abs=1e-5)  # float32 labels
    interval = saved["methods"]["noisy"]["intervals"]["masks"]["all"]["mae_px"]
    assert (
        interval
        == json.loads((tmp_path / "cmp" / "methods" / "noisy" / "metrics.json").read_text())["intervals"]["masks"][
            "all"
        ]["mae_px"]
    )
    table = (tmp_path / "cmp" / "comparison.md").read_text()
    assert "| shifted - exact | +0.500 [+0.500, +0.500] * |" in table
    assert "least-squares plane of the labels (oracle reference)" in table and "LSQ plane (oracle)" in table


def test_bad_bootstrap_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_ours_dataset(tmp_path / "data", (0, 1, 1))
    args = ["compare", "--data", str(tmp_path / "data"), "--sgbm", "--bootstrap", "0", "--out", str(tmp_path / "c")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--bootstrap 0" in err and ">= 1" in err, err


class Constant:
    """A constant disparity map at ``value`` px (what a collapsed self-supervised run predicts)."""

    def __init__(self, value: float, name: str) -> None:
        self.value, self.name, self.config = value, name, {"value": value}

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: object = None) -> np.ndarray:
        return np.full(left.shape[:2], self.value, np.float32)


def test_a_method_no_better_than_the_flat_map_is_warned_of(tmp_path: Path) -> None:
    write_ours_dataset(tmp_path / "data", (0, 1, 3))
    # Every fixture label is the plane 6 + 0.05 y px; the flat map is its median, so this constant is the flat map.
    label = 6.0 + 0.05 * np.mgrid[0:48, 0:96][0]
    label[:2, :3] = np.inf
    median = float(np.median(label[np.isfinite(label)]))
    docs = compare(tmp_path / "data", "test", [Oracle(0.0, "exact"), Constant(median, "collapsed")], tmp_path / "c")
    check = docs["collapsed"]["flat_map_check"]
    assert check["near_flat"] and check["mae_minus_flat_px"]["mean"] == pytest.approx(0.0, abs=1e-5)
    assert not docs["exact"]["flat_map_check"]["near_flat"]
    table = (tmp_path / "c" / "comparison.md").read_text()
    assert "## Warnings" in table and "- collapsed is not better than a flat map on the vessels" in table
    assert "exact is not better" not in table
    summary = (tmp_path / "c" / "methods" / "collapsed" / "summary.md").read_text()
    assert "**Warning:** collapsed is not better than a flat map on the vessels" in summary
    assert "Warning" not in (tmp_path / "c" / "methods" / "exact" / "summary.md").read_text()


def table_cell(table: str, row_start: str, column: str) -> str:
    """The cell of a markdown table's row (the first line starting with ``row_start``) under header ``column``."""
    lines = [line for line in table.splitlines() if line.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    row = next(line for line in lines if line.startswith(row_start))
    return [c.strip() for c in row.strip("|").split("|")][header.index(column)]


def test_oracle_rows_sit_under_their_own_columns(tmp_path: Path) -> None:
    """The oracles have MAE and bad-1 only: those land under their headers, every other figure is '-'."""
    write_ours_dataset(tmp_path / "data", (0, 1, 2))
    compare(tmp_path / "data", "test", [Oracle(0.5, "shifted")], tmp_path / "cmp", boot=Bootstrap(resamples=50))
    flat = json.loads((tmp_path / "cmp" / "methods" / "shifted" / "metrics.json").read_text())["mean"]
    flat = flat["reference_flat"]["all"]
    table = (tmp_path / "cmp" / "comparison.md").read_text()
    row = "| flat map at the label median (oracle reference)"
    assert table_cell(table, row, "MAE px (all)") == f"{flat['mae_px']:.3f}"
    assert table_cell(table, row, "bad-1 % (all)") == f"{flat['bad_1_pct']:.3f}"
    assert table_cell(table, row, "bias px (all)") == "-"
    summary = (tmp_path / "cmp" / "methods" / "shifted" / "summary.md").read_text()
    section = summary.split("## Mean over samples")[1].split("\n## ")[0]
    row = "| all: flat map at the label median (oracle reference)"
    assert table_cell(section, row, "MAE px") == f"{flat['mae_px']:.3f}"
    assert table_cell(section, row, "bad-1 %") == f"{flat['bad_1_pct']:.3f}"
    assert table_cell(section, row, "bias px") == "-" and table_cell(section, row, "bad-0.5 %") == "-"

"""Calibrations the readers refuse in one line: KITTI projections out of range, a calib of another image size.

``sdmnet eval`` (through the readers) and ``sdmnet predict`` refuse the same calib with the same line, exit 2
and write nothing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_errors import check_one_line_error
from stereo_fixtures import calib_for, textured_pair, to16, write_kitti, write_middlebury, write_ours_dataset

from render.formats import FormatError, write_calib, write_png
from sdmnet.cli import main
from sdmnet.data.pairs import find_pairs
from sdmnet.data.readers import read_any_calib, read_kitti_calib

F, CX, CY = 721.5377, 609.5593, 172.854


def kitti_text(p2: list[float], p3: list[float]) -> str:
    return (
        "calib_time: 09-Jan-2012 13:57:47\n"
        + f"P_rect_02: {' '.join(map(str, p2))}\n"
        + f"P_rect_03: {' '.join(map(str, p3))}\n"
    )


def projections(f: float = F, tx3: float = -F * 0.54) -> tuple[list[float], list[float]]:
    p2 = [f, 0, CX, 0.0, 0, f, CY, 0, 0, 0, 1, 0]
    p3 = [f, 0, CX, tx3, 0, f, CY, 0, 0, 0, 1, 0]
    return p2, p3


def damage(path: Path, key: str, value: str) -> Path:
    """Replace one ``key=value`` line of a Middlebury ``calib.txt``."""
    lines = [f"{key}={value}" if line.split("=", 1)[0] == key else line for line in path.read_text().splitlines()]
    path.write_text("\n".join(lines) + "\n")
    return path


def one_line(exc: pytest.ExceptionInfo) -> str:
    message = str(exc.value)
    assert "\n" not in message, message
    return message


# ------------------------------------------------------------------------------------------- KITTI
def test_good_kitti_calib_reads(tmp_path: Path) -> None:
    path = tmp_path / "000000.txt"
    path.write_text(kitti_text(*projections()))
    calib = read_kitti_calib(path, 1242, 375)
    assert calib.focal_px == pytest.approx(F) and calib.baseline_mm == pytest.approx(540.0)


@pytest.mark.parametrize(
    ("p2_focal", "tx3", "facts"),
    [
        (float("nan"), -F * 0.54, ("P_rect_02 = nan 0", "not a finite number")),
        (0.0, -F * 0.54, ("field 'P_rect_02' fx = 0 is out of range", "allowed: > 0")),
        (-F, -F * 0.54, ("field 'P_rect_02' fx = -721.538 is out of range",)),
        (F, float("inf"), ("P_rect_03 = ", "not a finite number")),
        (F, F * 0.54, ("baseline in mm", "P_rect_02 tx - P_rect_03 tx", "= -540 is out of range", "> 0")),
        (F, 0.0, ("baseline in mm", "= 0 is out of range")),
    ],
)
def test_kitti_focal_and_baseline_out_of_range(tmp_path: Path, p2_focal: float, tx3: float, facts) -> None:
    p2, p3 = projections(tx3=tx3)
    p2[0] = p2_focal
    path = tmp_path / "000000.txt"
    path.write_text(kitti_text(p2, p3))
    with pytest.raises(FormatError) as err:
        read_kitti_calib(path, 1242, 375)
    message = one_line(err)
    assert message.startswith(f"{path}: ")
    for fact in facts:
        assert fact in message, message


def test_kitti_file_without_projections_names_kitti_keys(tmp_path: Path) -> None:
    path = tmp_path / "calib_cam_to_cam.txt"
    path.write_text("calib_time: 09-Jan-2012 13:57:47\nK_02: 721.5 0 609.6 0 721.5 172.9 0 0 1\n")
    for where in (path, tmp_path / "other_name.txt"):
        where.write_text(path.read_text())
        with pytest.raises(FormatError) as err:
            read_any_calib(where, (375, 1242))
        message = one_line(err)
        assert "P_rect_02 and P_rect_03" in message and "P_rect_00 and P_rect_01" in message, message
        assert "missing field 'cam0'" not in message


def test_kitti_layout_refuses_nan_focal(tmp_path: Path) -> None:
    write_kitti(tmp_path / "training", 2015, frames=1)
    p2, p3 = projections()
    p2[0] = float("nan")
    calib = tmp_path / "training" / "calib_cam_to_cam" / "000000.txt"
    calib.parent.mkdir()
    calib.write_text(kitti_text(p2, p3))
    (ref,) = find_pairs(tmp_path, "train").pairs
    with pytest.raises(FormatError, match=r"000000\.txt: P_rect_02 = nan .* not a finite number"):
        ref.load()


# ---------------------------------------------------------------------------------- calib size
SIZE = "width x height = 999 x 48 but the images are 96 x 48"


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("width", "999", f"{SIZE} (rescaled images need a rescaled calib)"),
        # SGBM pads by its window and searches all of it: 16384 px on a 96 px image is minutes and GB, for
        # disparities that have no partner pixel.
        ("ndisp", "97", "ndisp = 97 exceeds the images' width 96 px; allowed: at most the width"),
    ],
)
def test_every_reader_refuses_a_calib_of_another_size_or_a_search_wider_than_the_images(
    tmp_path: Path, key: str, value: str, message: str
) -> None:
    write_ours_dataset(tmp_path / "ours", (0, 0, 1))
    damage(tmp_path / "ours" / "test" / "00000" / "calib.txt", key, value)
    write_middlebury(tmp_path / "mb", scenes=1)
    damage(tmp_path / "mb" / "Scene0" / "calib.txt", key, value)
    left, right, _ = textured_pair(48, 96, seed=1)
    write_png(tmp_path / "plain" / "left" / "a.png", to16(left))
    write_png(tmp_path / "plain" / "right" / "a.png", to16(right))
    write_calib(tmp_path / "plain" / "calib.txt", calib_for(96, 48))
    damage(tmp_path / "plain" / "calib.txt", key, value)
    for root, calib in (
        (tmp_path / "ours", tmp_path / "ours" / "test" / "00000" / "calib.txt"),
        (tmp_path / "mb", tmp_path / "mb" / "Scene0" / "calib.txt"),
        (tmp_path / "plain", tmp_path / "plain" / "calib.txt"),
    ):
        (ref,) = find_pairs(root, "test").pairs
        with pytest.raises(FormatError) as err:
            ref.load()
        assert one_line(err) == f"{calib}: {message}"
    damage(tmp_path / "plain" / "calib.txt", "width", "96")
    damage(tmp_path / "plain" / "calib.txt", "ndisp", "96")  # the width itself is accepted
    assert find_pairs(tmp_path / "plain", "test").pairs[0].load().calib.ndisp == 96


# ------------------------------------------------------------------------------------ commands
@pytest.fixture
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Our dataset with a calib of another size, one with a NaN baseline, and a KITTI folder with a NaN focal."""
    root = tmp_path_factory.mktemp("calib_inputs")
    paths: dict[str, Path] = {}
    for name, key, value in (
        ("wide", "width", "999"),
        ("nan", "baseline", "nan"),
        ("neg", "baseline", "-50"),
        ("ndisp", "ndisp", "4000"),
    ):
        write_ours_dataset(root / name, (0, 1, 1))
        for calib in (root / name).glob("test/*/calib.txt"):  # val (SGBM tunes on it) stays good
            damage(calib, key, value)
        paths[name] = root / name
    write_kitti(root / "kitti" / "training", 2015, frames=1)
    p2, p3 = projections(f=200.0, tx3=-200.0 * 0.05)
    p2[0] = float("nan")
    (root / "kitti" / "training" / "calib_cam_to_cam").mkdir()
    (root / "kitti" / "training" / "calib_cam_to_cam" / "000000.txt").write_text(kitti_text(p2, p3))
    paths["kitti"] = root / "kitti"
    return {name: str(path) for name, path in paths.items()}


SAMPLE = "{wide}/test/00001"
NAN_SAMPLE = "{nan}/test/00001"


@pytest.mark.parametrize(
    ("line", "facts"),
    [
        ("eval --data {wide} --method sgbm --out {out}", (f"{SAMPLE}/calib.txt: {SIZE}",)),
        (
            f"predict --left {SAMPLE}/im0.png --right {SAMPLE}/im1.png --calib {SAMPLE}/calib.txt --method sgbm "
            "--out {out}",
            (f"{SAMPLE}/calib.txt: {SIZE}",),
        ),
        (
            "eval --data {nan} --method sgbm --out {out}",
            (f"{NAN_SAMPLE}/calib.txt: field 'baseline' = nan is not a finite number", "> 0 and <= 10000 mm"),
        ),
        (
            f"predict --left {NAN_SAMPLE}/im0.png --right {NAN_SAMPLE}/im1.png --calib {NAN_SAMPLE}/calib.txt "
            "--method sgbm --out {out}",
            (f"{NAN_SAMPLE}/calib.txt: field 'baseline' = nan is not a finite number", "> 0 and <= 10000 mm"),
        ),
        ("predict --input {nan} --split test --method sgbm --out {out}", ("field 'baseline' = nan",)),
        ("eval --data {neg} --method sgbm --out {out}", ("field 'baseline' = -50 is out of range",)),
        (
            "predict --input {ndisp} --split test --method sgbm --out {out}",
            ("test/00001/calib.txt: ndisp = 4000 exceeds the images' width 96 px",),
        ),
        (
            "eval --data {kitti} --split train --method sgbm --out {out}",
            ("calib_cam_to_cam/000000.txt: P_rect_02 = nan", "not a finite number"),
        ),
    ],
)
def test_bad_calib_is_one_line_exit_2_and_writes_nothing(
    world: dict[str, str], tmp_path: Path, capsys: pytest.CaptureFixture, line: str, facts: tuple[str, ...]
) -> None:
    work = tmp_path / "work"
    work.mkdir()
    check_one_line_error(main, "sdmnet", line, facts, world, work, capsys)


def test_predict_checks_every_calib_before_writing(tmp_path: Path) -> None:
    """A folder whose second pair has a bad calib: the first pair's output is not written either."""
    write_ours_dataset(tmp_path / "data", (0, 0, 2))
    damage(tmp_path / "data" / "test" / "00001" / "calib.txt", "doffs", "inf")
    code = main(["predict", "--input", str(tmp_path / "data"), "--method", "sgbm", "--out", str(tmp_path / "out")])
    assert code == 2 and not (tmp_path / "out").exists()
    assert np.isfinite(read_any_calib(tmp_path / "data" / "test" / "00000" / "calib.txt", (48, 96)).doffs)

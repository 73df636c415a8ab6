"""``sdmnet predict``: depth and points from a known disparity (hand calculation), PLY files, vessel masks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from stereo_fixtures import calib_for, textured_pair, to16

from render.formats import read_pfm, read_png, write_calib, write_png
from sdmnet.cli import main
from sdmnet.reconstruction.predict import points_from_disparity, predict_pair, segment_vessels


class Constant:
    name = "constant"

    def __init__(self, value: float) -> None:
        self.value = value
        self.config = {"value": value}

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: object = None) -> np.ndarray:
        return np.full(left.shape, self.value, np.float32)


def test_points_by_hand() -> None:
    calib = calib_for(96, 48)  # f 200 px, cx 47.5, cy 23.5, baseline 50 mm, doffs 10 px
    disp = np.full((48, 96), np.inf)
    disp[33, 57] = 10.0
    disp[0, 0] = -10.0  # d + doffs = 0: no depth, no point
    points, pixels = points_from_disparity(disp, calib)
    assert pixels.tolist() == [[33, 57]]
    # Z = 200 * 50 / (10 + 10) = 500 mm; X = (57 - 47.5) * 500 / 200; Y = (33 - 23.5) * 500 / 200.
    np.testing.assert_allclose(points, [[23.75, 23.75, 500.0]])


def test_predict_pair_files(tmp_path: Path) -> None:
    calib = calib_for(96, 48)
    left = np.tile(np.linspace(0, 1, 96), (48, 1))
    mask = np.zeros((48, 96), np.uint8)
    mask[10:12, 20:30] = 1
    doc = predict_pair(Constant(15.0), left, left, calib, tmp_path, vessel_mask=mask)
    depth = read_pfm(tmp_path / "depth0.pfm")
    np.testing.assert_allclose(depth, 200.0 * 50.0 / 25.0, rtol=1e-6)  # 400 mm
    cloud = trimesh.load(tmp_path / "points.ply")
    assert isinstance(cloud, trimesh.PointCloud) and cloud.vertices.shape == (48 * 96, 3)
    v, u = 7, 90
    expected = [(u - 47.5) * 400.0 / 200.0, (v - 23.5) * 400.0 / 200.0, 400.0]
    np.testing.assert_allclose(cloud.vertices[v * 96 + u], expected, rtol=1e-6)
    raw = (tmp_path / "vessels.ply").read_bytes()
    body = raw[raw.index(b"end_header\n") + len(b"end_header\n") :]
    records = np.frombuffer(body, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("i", "u1")])
    assert records.shape == (20,) and doc["vessel_points"] == 20
    np.testing.assert_array_equal(records["i"][:10], np.rint(left[10, 20:30] * 255).astype(np.uint8))
    assert doc["vessel_mask"] == "given"


def test_segmentation_finds_a_dark_vessel() -> None:
    rng = np.random.default_rng(0)
    image = 0.7 + 0.02 * rng.standard_normal((64, 96))
    yy, xx = np.mgrid[0:64, 0:96]
    truth = np.abs(yy - (20 + 0.2 * xx)) <= 2.0
    image[truth] -= 0.3
    mask = segment_vessels(np.clip(image, 0, 1))
    overlap = (mask & truth).sum()
    assert overlap / truth.sum() > 0.7
    assert (mask & ~truth).sum() < 0.5 * truth.sum()


def write_pair(folder: Path, calib_text: str | None = None) -> None:
    left, right, _ = textured_pair(48, 96, d0=6.0, slope=0.0, seed=8)
    write_png(folder / "im0.png", to16(left))
    write_png(folder / "im1.png", to16(right))
    write_calib(folder / "calib.txt", calib_for(96, 48))
    if calib_text is not None:
        (folder / "calib.txt").write_text(calib_text)


def test_cli_sgbm_depth_and_folder(tmp_path: Path) -> None:
    write_pair(tmp_path / "pair")
    args = ["predict", "--left", str(tmp_path / "pair" / "im0.png"), "--right", str(tmp_path / "pair" / "im1.png")]
    assert (
        main([*args, "--calib", str(tmp_path / "pair" / "calib.txt"), "--method", "sgbm", "--out", str(tmp_path / "o")])
        == 0
    )
    depth = read_pfm(tmp_path / "o" / "depth0.pfm")[:, 12:]
    # True disparity 6 px: Z = 200 * 50 / 16 = 625 mm; 0.25 px off moves Z by about 10 mm.
    assert abs(float(np.median(depth)) - 625.0) < 10.0
    assert read_png(tmp_path / "o" / "vessel_mask.png").dtype == np.uint8
    assert main(["predict", "--input", str(tmp_path), "--method", "sgbm", "--out", str(tmp_path / "f")]) == 0
    for name in ("disp0.pfm", "depth0.pfm"):  # the folder's pair is predicted as the pair given by its files
        np.testing.assert_array_equal(read_pfm(tmp_path / "f" / "pair" / name), read_pfm(tmp_path / "o" / name))
    assert (tmp_path / "f" / "pair" / "points.ply").read_bytes() == (tmp_path / "o" / "points.ply").read_bytes()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("nodoffs", "missing field 'doffs'"),
        ("size", "differ in size"),
        ("calibsize", "192 x 96 but the images are 96 x 48"),
    ],
)
def test_bad_input_one_line(tmp_path: Path, capsys: pytest.CaptureFixture, change: str, message: str) -> None:
    write_pair(tmp_path)
    if change == "nodoffs":
        text = (tmp_path / "calib.txt").read_text()
        (tmp_path / "calib.txt").write_text("\n".join(x for x in text.splitlines() if not x.startswith("doffs")))
    elif change == "size":
        write_png(tmp_path / "im1.png", np.zeros((48, 80), np.uint16))
    else:
        write_calib(tmp_path / "calib.txt", calib_for(192, 96))
    assert main(["predict", "--input", str(tmp_path), "--method", "sgbm", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [x for x in err.splitlines() if x.startswith("sdmnet: error")]
    assert len(lines) == 1 and message in lines[0]


def test_skip_bad_leaves_out_a_pair_whose_calib_or_vessel_label_does_not_read(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    data = tmp_path / "data"
    for name in ("a", "b", "c"):
        write_pair(data / name)
    text = (data / "b" / "calib.txt").read_text()
    (data / "b" / "calib.txt").write_text("\n".join(x for x in text.splitlines() if not x.startswith("doffs")))
    write_png(data / "c" / "vessel0.png", np.zeros((40, 96), np.uint8))  # 8 rows short of the views
    args = ["predict", "--input", str(data), "--method", "sgbm"]
    assert main([*args, "--out", str(tmp_path / "stop")]) == 2  # without --skip-bad the first bad pair stops it
    assert not (tmp_path / "stop").exists()
    assert main([*args, "--skip-bad", "--out", str(tmp_path / "o")]) == 0
    assert sorted(p.name for p in (tmp_path / "o").iterdir() if p.is_dir()) == ["a"]
    skipped = [r.getMessage() for r in caplog.records if r.getMessage().startswith("skipped")]
    assert skipped[0].endswith(
        "missing field 'doffs' (Middlebury calib.txt needs cam0, cam1, doffs, baseline, width, height)"
    )
    assert skipped[1] == f"skipped: {data}/c/vessel0.png: vessel label (96, 40) and images (96, 48) differ in shape"
    assert skipped[2] == "skipped 2 of 3 pairs whose views, calibration or vessel label do not read (lines above)"
    # an RGB label of the views' size is no mask either: skipped, where predicting it stopped the run
    write_png(data / "c" / "vessel0.png", np.zeros((48, 96, 3), np.uint8))
    caplog.clear()
    assert main([*args, "--skip-bad", "--out", str(tmp_path / "rgb")]) == 0
    assert sorted(p.name for p in (tmp_path / "rgb").iterdir() if p.is_dir()) == ["a"]
    assert any("vessel label (3, 96, 48) and images (96, 48) differ in shape" in r.getMessage() for r in caplog.records)
    write_png(data / "c" / "vessel0.png", np.zeros((40, 96), np.uint8))
    # one mask given for every pair: the pair's own vessel label is not read, so it skips nothing
    write_png(tmp_path / "mask.png", np.zeros((48, 96), np.uint8))
    assert main([*args, "--skip-bad", "--vessel-mask", str(tmp_path / "mask.png"), "--out", str(tmp_path / "m")]) == 0
    assert sorted(p.name for p in (tmp_path / "m").iterdir() if p.is_dir()) == ["a", "c"]

"""The dataset format: PFM as Middlebury writes it (checked with OpenCV's reader), calib.txt, PNG."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from render.formats import (
    Calib,
    FormatError,
    read_calib,
    read_pfm,
    read_png,
    write_calib,
    write_pfm,
    write_png,
)


def test_pfm_round_trip_and_opencv_reads_it(tmp_path) -> None:
    rng = np.random.default_rng(0)
    disp = rng.uniform(0, 160, size=(7, 11)).astype(np.float32)
    disp[2, 3] = np.inf
    path = write_pfm(tmp_path / "disp0.pfm", disp)
    np.testing.assert_array_equal(read_pfm(path), disp)
    raw = path.read_bytes()
    assert raw.startswith(b"Pf\n11 7\n-1.0\n")
    # Middlebury stores the bottom row first, little-endian.
    first = np.frombuffer(raw[len(b"Pf\n11 7\n-1.0\n") :][:44], dtype="<f4")
    np.testing.assert_array_equal(first, disp[-1])
    via_cv = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(via_cv, disp)


def test_pfm_reads_big_endian_and_rejects_truncation(tmp_path) -> None:
    data = np.arange(6, dtype=np.float32).reshape(2, 3)
    path = tmp_path / "be.pfm"
    path.write_bytes(b"Pf\n3 2\n1.0\n" + np.flipud(data).astype(">f4").tobytes())
    np.testing.assert_array_equal(read_pfm(path), data)
    path.write_bytes(b"Pf\n3 2\n-1.0\n" + b"\0" * 8)
    with pytest.raises(FormatError, match="be.pfm: PFM body has 8 bytes"):
        read_pfm(path)


def test_png_round_trip_16bit(tmp_path) -> None:
    image = (np.arange(12, dtype=np.uint16) * 5000).reshape(3, 4)
    path = write_png(tmp_path / "im0.png", image)
    np.testing.assert_array_equal(read_png(path), image)
    with pytest.raises(FormatError, match="uint8 or uint16"):
        write_png(tmp_path / "x.png", image.astype(np.float32))


def test_calib_round_trip_and_depth_by_hand(tmp_path) -> None:
    cam0 = np.array([[1138.0, 0, 255.5], [0, 1138.0, 127.5], [0, 0, 1]])
    cam1 = cam0.copy()
    cam1[0, 2] += 12.0
    calib = Calib(cam0=cam0, cam1=cam1, doffs=12.0, baseline_mm=50.0, width=512, height=256, ndisp=160)
    back = read_calib(write_calib(tmp_path / "calib.txt", calib))
    np.testing.assert_allclose(back.cam0, cam0)
    assert (back.doffs, back.baseline_mm, back.width, back.height, back.ndisp) == (12.0, 50.0, 512, 256, 160)
    # Z = f b / (d + doffs): 1138 * 50 / (130.25 + 12) = 400 mm
    assert back.depth_from_disparity(np.array([130.25]))[0] == pytest.approx(400.0)
    assert back.disparity_from_depth(np.array([400.0]))[0] == pytest.approx(130.25)
    assert np.isinf(back.depth_from_disparity(np.array([np.inf]))[0])


def test_calib_without_doffs_is_one_clear_error(tmp_path) -> None:
    path = tmp_path / "calib.txt"
    path.write_text("cam0=[1 0 0; 0 1 0; 0 0 1]\ncam1=[1 0 0; 0 1 0; 0 0 1]\nbaseline=1\nwidth=4\nheight=4\n")
    with pytest.raises(FormatError, match="calib.txt: missing field 'doffs'"):
        read_calib(path)

"""The dataset format: PFM as Middlebury writes it (checked with OpenCV's reader), calib.txt, PNG."""

from __future__ import annotations

import dataclasses
import re
import struct
import zlib

import cv2
import numpy as np
import pytest

from render.formats import (
    Calib,
    FormatError,
    png_text,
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


def test_png_text_chunks_are_read_by_pillow_and_leave_the_pixels(tmp_path) -> None:
    """The tEXt chunks written after IHDR are what Pillow (an independent PNG reader) finds, pixels unchanged."""
    from PIL import Image

    image = np.random.default_rng(1).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    text = {"Software": "vein-factory preview", "Comment": "d = 20 px"}
    plain = write_png(tmp_path / "plain.png", image).read_bytes()
    marked = write_png(tmp_path / "marked.png", image, text=text).read_bytes()
    assert len(marked) == len(plain) + sum(12 + len(k) + 1 + len(v) for k, v in text.items())
    with Image.open(tmp_path / "marked.png") as pil:
        assert pil.text == text
        np.testing.assert_array_equal(np.asarray(pil), image)
    np.testing.assert_array_equal(read_png(tmp_path / "marked.png"), image)
    assert png_text(tmp_path / "marked.png") == text
    assert png_text(tmp_path / "plain.png") == {}
    (tmp_path / "note.txt").write_text("not a PNG")
    assert png_text(tmp_path / "note.txt") == {} and png_text(tmp_path / "missing.png") == {}


def test_a_png_cut_short_or_corrupted_is_one_line_and_libpng_prints_nothing(tmp_path, capfd) -> None:
    image = np.random.default_rng(0).integers(0, 65536, (40, 72), dtype=np.uint16)
    whole = write_png(tmp_path / "whole.png", image).read_bytes()
    assert whole.endswith(b"IEND\xaeB`\x82")  # the last chunk and its CRC, as the PNG specification gives them
    np.testing.assert_array_equal(read_png(tmp_path / "whole.png"), cv2.imread(str(tmp_path / "whole.png"), -1))
    flipped = bytearray(whole)
    flipped[len(whole) // 2] ^= 0xFF  # inside the image data
    cases = {
        "body.png": (
            whole[: len(whole) // 2],
            rf"PNG image cut short: chunk IDAT at byte 33 runs to byte \d+, the file ends at {len(whole) // 2}",
        ),
        "no_end.png": (whole[:-12], rf"PNG image cut short at byte {len(whole) - 12}, before its IEND chunk"),
        "crc.png": (bytes(flipped), r"PNG image corrupted: chunk IDAT at byte \d+ fails its CRC"),
    }
    capfd.readouterr()
    for name, (data, message) in cases.items():
        (tmp_path / name).write_bytes(data)
        assert cv2.imdecode(np.frombuffer(data, np.uint8), -1) is None  # OpenCV refuses each one too
        capfd.readouterr()
        with pytest.raises(FormatError) as raised:
            read_png(tmp_path / name)
        assert re.fullmatch(f"{re.escape(str(tmp_path / name))}: {message}", str(raised.value)), raised.value
        assert capfd.readouterr().err == ""  # no libpng line before the error
    with pytest.raises(FormatError, match=r": is a folder, not a file$"):
        read_png(tmp_path)
    # A bad CRC in a chunk the pixels do not come from (text) is only libpng's warning: OpenCV reads the image.
    text = b"tEXt" + b"Comment\x00made elsewhere"
    chunk = struct.pack(">I", len(text) - 4) + text + struct.pack(">I", (zlib.crc32(text) + 1) & 0xFFFFFFFF)
    (tmp_path / "text.png").write_bytes(whole[:33] + chunk + whole[33:])  # after IHDR (8 + 25 bytes)
    np.testing.assert_array_equal(read_png(tmp_path / "text.png"), image)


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


def _sample(folder, h: int = 8, w: int = 12):
    """A minimal sample folder: two grey 16-bit images, a label, an occlusion mask, calib.txt."""
    folder.mkdir()
    rng = np.random.default_rng(0)
    for name in ("im0.png", "im1.png"):
        write_png(folder / name, rng.integers(0, 65535, (h, w), dtype=np.uint16))
    write_pfm(folder / "disp0.pfm", np.full((h, w), 3.0, np.float32))
    write_png(folder / "mask0nocc.png", np.full((h, w), 255, np.uint8))
    cam = np.array([[10.0, 0, w / 2], [0, 10.0, h / 2], [0, 0, 1]])
    write_calib(folder / "calib.txt", Calib(cam0=cam, cam1=cam, doffs=0.0, baseline_mm=1.0, width=w, height=h, ndisp=8))
    return folder


@pytest.mark.parametrize(
    "name, value, message",
    [
        ("disp0.pfm", np.full((8, 12, 3), 3.0, np.float32), "disp0.pfm: 3 channels; allowed: one channel"),
        ("mask0nocc.png", np.full((8, 12, 3), 255, np.uint8), "mask0nocc.png: 3 channels; allowed: one channel"),
        ("vessel0.png", np.ones((8, 12, 3), np.uint8), "vessel0.png: 3 channels; allowed: one channel"),
        ("im1.png", np.ones((8, 12, 3), np.uint8), "im1.png: 3 channels; allowed: one channel"),
        ("disp0.pfm", np.full((8, 10), 3.0, np.float32), "disp0.pfm: 10 x 8 px but im0.png is 12 x 8"),
        ("mask0nocc.png", np.full((8, 12), 65535, np.uint16), "mask0nocc.png: uint16 pixels; allowed: 8-bit"),
        ("mask0nocc.png", np.eye(8, 12, dtype=np.uint8), "mask0nocc.png: values 1 found in 8 pixels; allowed: 8-bit"),
        (
            "mask1nocc.png",
            np.arange(96, dtype=np.uint8).reshape(8, 12),
            "mask1nocc.png: values 1, 2, 3, 4, 5, 6, 7, 8, ... found",
        ),
        ("depth0.pfm", 400 - 401 * np.eye(8, 12, dtype=np.float32), "depth0.pfm: 8 pixels with depth <= 0 mm (first"),
        ("depth1.pfm", np.zeros((8, 12), np.float32), "depth1.pfm: 96 pixels with depth <= 0 mm"),
    ],
)
def test_a_sample_file_of_other_channels_size_or_depth_is_one_line(tmp_path, name, value, message) -> None:
    """A 3-channel label used to fail at the masks' broadcast, a 16-bit or a 0/1 mask scored nocc on 0 pixels, and a
    depth of 0 or below (Z is in front of the camera) was read."""
    from render.formats import load_sample

    folder = _sample(tmp_path / "s")
    sample = load_sample(folder)
    assert sample.disp0.shape == sample.mask0nocc.shape == (8, 12)  # the untouched folder reads
    (write_pfm if name.endswith(".pfm") else write_png)(folder / name, value)
    with pytest.raises(FormatError, match=re.escape(f"{folder}/{message}")):
        load_sample(folder)


def test_a_disparity_label_beyond_the_image_width_is_one_line(tmp_path) -> None:
    """A label of 1e30 px was scored (an MAE of 1.25e29 px); -5 px is a disparity a verged rig can have."""
    from render.formats import load_sample

    folder = _sample(tmp_path / "s")
    label = np.full((8, 12), 3.0, np.float32)
    label[2, 5], label[3, 1] = -5.0, np.inf
    write_pfm(folder / "disp0.pfm", label)
    np.testing.assert_array_equal(load_sample(folder).disp0, label)
    label[4, 7] = 12.0  # the image is 12 px wide: the match would lie outside the right image
    write_pfm(folder / "disp0.pfm", label)
    with pytest.raises(
        FormatError, match=re.escape("1 pixels with |disparity| >= 12 px, the image width (first at row 4, col 7: 12)")
    ):
        load_sample(folder)


def test_a_sample_mask_or_depth_of_the_format_s_values_reads(tmp_path) -> None:
    """Every mask value the format defines, and depth > 0 or +inf (nothing hit), read unchanged."""
    from render.formats import load_sample

    folder = _sample(tmp_path / "s")
    mask = np.tile(np.array([0, 128, 255], np.uint8), (8, 4))
    depth = np.full((8, 12), 400.0, np.float32)
    depth[0, 0] = np.inf
    write_png(folder / "mask0nocc.png", mask)
    write_pfm(folder / "depth0.pfm", depth)
    sample = load_sample(folder)
    np.testing.assert_array_equal(sample.mask0nocc, mask)
    np.testing.assert_array_equal(sample.depth0, depth)


def test_a_sample_calib_of_another_size_than_the_images_is_one_line(tmp_path) -> None:
    """load_sample took it, although the sdmnet readers refuse it: its focal length and centre are another size's."""
    from render.formats import load_sample

    folder = _sample(tmp_path / "s")
    calib = read_calib(folder / "calib.txt")
    for changes, message in (
        ({"width": 24, "height": 16}, "width x height = 24 x 16 but the images are 12 x 8"),
        ({"ndisp": 13}, "ndisp = 13 exceeds the images' width 12 px; allowed: at most the width"),
    ):
        write_calib(folder / "calib.txt", dataclasses.replace(calib, **changes))
        with pytest.raises(FormatError) as err:
            load_sample(folder)
        assert str(err.value).startswith(f"{folder / 'calib.txt'}: {message}"), err.value

"""PFM and PNG files from the Python API: what cannot be written or read as the format says is one line, and
nothing is written (the ``tmp_path`` folder is compared with what was there before)."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from phantom.common.config import UserError
from phantom.common.files import (
    OutputPathError,
    PathTypeError,
    atomic_write_json,
    atomic_write_text,
    check_output_path,
)
from render.formats import FormatError, image_to_float, png_text, read_pfm, read_png, write_calib, write_pfm, write_png
from render.rig import load_rig


def one_line(error: pytest.ExceptionInfo) -> str:
    message = str(error.value)
    assert "\n" not in message, message
    return message


@pytest.mark.parametrize(
    ("shape", "channels"),
    [((4, 5, 1), "(4, 5, 1)"), ((4, 5, 4), "(4, 5, 4)"), ((7,), "(7,)"), ((4, 5, 2), "(4, 5, 2)"), ((0, 5), "(0, 5)")],
)
def test_write_png_takes_only_grey_or_rgb(tmp_path, shape, channels) -> None:
    """(H, W, 1) became three channels, RGBA lost its alpha, 1-D one row, (H, W, 2) and empty ones a cv2.error."""
    path = tmp_path / "x.png"
    with pytest.raises(FormatError) as err:
        write_png(path, np.zeros(shape, np.uint8))
    assert one_line(err) == (
        f"{path}: PNG image of shape {channels}; allowed: a non-empty (H, W) grey or (H, W, 3) RGB array"
    )
    assert list(tmp_path.iterdir()) == []
    grey, rgb = np.full((4, 5), 7, np.uint16), np.arange(60, dtype=np.uint8).reshape(4, 5, 3)
    np.testing.assert_array_equal(read_png(write_png(tmp_path / "g.png", grey)), grey)
    np.testing.assert_array_equal(read_png(write_png(tmp_path / "c.png", rgb)), rgb)


@pytest.mark.parametrize(
    ("text", "fact"),
    [
        ({1: "a"}, "text 1: 'a': allowed: a str keyword and a str value"),
        ({"Software": 3}, "text 'Software': 3: allowed: a str keyword and a str value"),
        ({"Title": "π"}, "text 'Title': 'π' is not Latin-1"),
        ({"Ti\0tle": "x"}, "holds a NUL character"),
        ({"Title": "a\0b"}, "holds a NUL character"),
        ({"": "x"}, "text keyword '' (0 characters): allowed: 1-79 printable Latin-1 characters"),
        ({"k" * 80: "x"}, "(80 characters): allowed: 1-79"),
        ({" Title": "x"}, "without leading, trailing or double spaces"),
        ({"Ti\ttle": "x"}, "printable"),
        ("Software", "text = 'Software': allowed: a mapping of str keywords to str values"),
    ],
)
def test_write_png_text_follows_the_tEXt_rules(tmp_path, text, fact) -> None:
    path = tmp_path / "x.png"
    with pytest.raises(FormatError) as err:
        write_png(path, np.zeros((2, 3), np.uint8), text=text)
    message = one_line(err)
    assert message.startswith(f"{path}: ") and fact in message, message
    assert list(tmp_path.iterdir()) == []


def test_write_png_text_at_the_limits_reads_back(tmp_path) -> None:
    text = {"k" * 79: "é\nsecond line", "Software": ""}  # a value may hold line breaks and any Latin-1
    assert png_text(write_png(tmp_path / "x.png", np.zeros((2, 3), np.uint8), text=text)) == text


def test_read_png_of_an_empty_file_is_one_line(tmp_path) -> None:
    """cv2.imdecode raised cv2.error (!buf.empty()) on the empty buffer."""
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(FormatError) as err:
        read_png(tmp_path / "empty.png")
    assert one_line(err) == f"{tmp_path / 'empty.png'}: empty file (0 bytes); allowed: a PNG image"
    (tmp_path / "text.png").write_bytes(b"not an image")
    with pytest.raises(FormatError, match=r"text.png: not a readable image$"):
        read_png(tmp_path / "text.png")


@pytest.mark.parametrize(
    ("scale", "fact"),
    [
        (b"e", "PFM scale 'e' is not a number"),
        (b"1.0.0", "PFM scale '1.0.0' is not a number"),
        (b"0", "PFM scale '0' is 0, which gives no byte order"),
        (b"-0.0", "PFM scale '-0.0' is 0, which gives no byte order"),
    ],
)
def test_a_pfm_scale_without_a_sign_is_one_line(tmp_path, scale, fact) -> None:
    """'e' gave float's ValueError; 0 was read as big-endian without a word (the sign gives the byte order)."""
    path = tmp_path / "d.pfm"
    path.write_bytes(b"Pf\n3 2\n" + scale + b"\n" + np.zeros(6, "<f4").tobytes())
    with pytest.raises(FormatError) as err:
        read_pfm(path)
    message = one_line(err)
    assert message == f"{path}: {fact}; allowed: a non-zero number (negative: little-endian, positive: big-endian)"


def test_write_pfm_refuses_a_non_path_text_and_complex_data(tmp_path) -> None:
    """None or 5 gave TypeError; complex lost its imaginary part without a word, text failed inside numpy."""
    data = np.ones((2, 3), np.float32)
    for path in (None, 5):
        with pytest.raises(PathTypeError) as err:
            write_pfm(path, data)
        assert one_line(err) == f"path = {path!r}: allowed: a .pfm file path (a str or os.PathLike)"
    for bad, dtype in ((data + 1j, "complex64"), (np.array([["a", "b"]]), "<U1"), (np.array([[None]]), "object")):
        with pytest.raises(FormatError) as err:
            write_pfm(tmp_path / "d.pfm", bad)
        assert one_line(err) == (
            f"{tmp_path / 'd.pfm'}: PFM holds real numbers, got {dtype} data; allowed: a float or integer array"
        )
    assert list(tmp_path.iterdir()) == []
    ints = np.arange(6).reshape(2, 3)  # integers are real numbers: written as float32
    np.testing.assert_array_equal(read_pfm(write_pfm(tmp_path / "i.pfm", ints)), ints.astype(np.float32))


def test_any_file_output_onto_a_folder_or_under_a_file_is_one_line(tmp_path) -> None:
    """The rename onto a folder raised IsADirectoryError from the atomic write, after the data was written."""
    folder = tmp_path / "taken"
    folder.mkdir()
    (folder / "mine.txt").write_text("kept\n")
    calib = load_rig("tiny").calib()
    writers = [
        lambda p: write_pfm(p, np.ones((2, 2), np.float32)),
        lambda p: write_png(p, np.ones((2, 2), np.uint8)),
        lambda p: write_calib(p, calib),
        lambda p: atomic_write_json(p, {"a": 1}),
        lambda p: atomic_write_text(p, "x"),
    ]
    for write in writers:
        with pytest.raises(OutputPathError) as err:
            write(folder)
        assert one_line(err) == f"{folder}: is a folder; allowed: a file path (a new file, or a file to replace)"
        with pytest.raises(UserError) as err:
            write(folder / "mine.txt" / "x.png")
        assert one_line(err).endswith(
            f"{folder / 'mine.txt'} is a regular file, so nothing can be created under it; "
            "allowed: a path whose existing part is a folder"
        )
    fifo = tmp_path / "pipe"  # a device such as /dev/null, written as root, became a regular file
    os.mkfifo(fifo)
    for write in writers:
        with pytest.raises(OutputPathError) as err:
            write(fifo)
        assert one_line(err).startswith(f"{fifo}: is not a regular file (a device, a pipe or a socket)")
    with pytest.raises(OutputPathError, match=r"^--json .*pipe: is not a regular file"):
        check_output_path(fifo, "--json", kind="file")
    assert stat.S_ISFIFO(fifo.stat().st_mode)
    fifo.unlink()
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == ["taken", "taken/mine.txt"]
    assert (folder / "mine.txt").read_text() == "kept\n"


def test_a_float_image_within_rounding_of_0_1_is_clipped_and_one_beyond_it_refused() -> None:
    """The matcher takes 1e-6 beyond [0, 1]; the reader refused one pixel at nextafter(1, 2), naming it '1'."""
    image = np.full((2, 3), 0.5, np.float32)
    image[0, 0], image[1, 2] = np.nextafter(np.float32(1), np.float32(2)), -4e-7
    read = image_to_float(image, "a.tif")
    assert read.dtype == np.float32 and (read[0, 0], read[1, 2], read[0, 1]) == (1.0, 0.0, 0.5)
    image[0, 0] = 1.0001
    with pytest.raises(FormatError, match=r"^b.tif: float pixels from -4e-07 to 1.0001; allowed: 8- or 16-bit"):
        image_to_float(image, "b.tif")


def test_an_empty_path_to_a_file_reader_is_named_as_itself(tmp_path, monkeypatch) -> None:
    """Path('') is the working folder: read_calib('') said '.: is a folder, not a file'."""
    from render.formats import read_calib

    monkeypatch.chdir(tmp_path)
    for read in (read_calib, read_png, read_pfm):
        with pytest.raises(FormatError, match=r"^'': an empty path names the working folder; allowed: a file path$"):
            read("")

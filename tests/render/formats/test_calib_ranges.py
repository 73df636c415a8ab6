"""``calib.txt`` values out of range (inf, nan, focal 0, baseline < 0, ndisp absurd) are one-line errors.

Every calib the project writes (each rig of ``scenes/rigs.toml``) and a real Middlebury 2014 one still read.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from render.formats import FormatError, read_calib, write_calib
from render.formats.calib import CALIB_LIMITS, MAX_SIZE_PX
from render.rig import load_rig, rig_names

# The tiny rig's calib as the factory writes it.
GOOD = {
    "cam0": "[142.207053 0.000000 31.500000; 0.000000 142.207053 15.500000; 0.000000 0.000000 1.000000]",
    "cam1": "[142.207053 0.000000 41.500000; 0.000000 142.207053 15.500000; 0.000000 0.000000 1.000000]",
    "doffs": "10.000000",
    "baseline": "50.000000",
    "width": "64",
    "height": "32",
    "ndisp": "16",
    "isint": "0",
    "vmin": "7.155287",
    "vmax": "7.704720",
    "dyavg": "0.000049",
    "dymax": "0.000222",
}

# A real Middlebury 2014 file (Adirondack-perfect, full size).
MIDDLEBURY = """cam0=[4161.221 0 1445.577; 0 4161.221 984.686; 0 0 1]
cam1=[4161.221 0 1654.636; 0 4161.221 984.686; 0 0 1]
doffs=209.059
baseline=176.252
width=2880
height=1988
ndisp=280
isint=0
vmin=27
vmax=260
dyavg=0.000
dymax=0.000
"""


def write(tmp_path, **changes: str | None):
    """``calib.txt`` of the tiny rig with some fields changed (None: left out)."""
    values = {**GOOD, **changes}
    path = tmp_path / "calib.txt"
    path.write_text("".join(f"{k}={v}\n" for k, v in values.items() if v is not None))
    return path


def one_line_error(path) -> str:
    with pytest.raises(FormatError) as err:
        read_calib(path)
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"{path}: "), message
    return message


@pytest.mark.parametrize(
    ("changes", "facts"),
    [
        ({"baseline": "-50"}, ("field 'baseline' = -50 is out of range", "allowed: > 0 and <= 10000 mm")),
        ({"baseline": "0"}, ("field 'baseline' = 0 is out of range", "> 0")),
        ({"baseline": "nan"}, ("field 'baseline' = nan is not a finite number", "allowed: > 0")),
        ({"doffs": "inf"}, ("field 'doffs' = inf is not a finite number", "allowed: >= -16384 and <= 16384 px")),
        ({"doffs": "-1e9"}, ("field 'doffs' = -1e9 is out of range",)),
        ({"ndisp": "-16"}, ("field 'ndisp' = -16 is out of range", "allowed: a whole number >= 1 and <= 16384")),
        ({"ndisp": "100000"}, ("field 'ndisp' = 100000 is out of range", "<= 16384")),
        ({"ndisp": "0"}, ("field 'ndisp' = 0 is out of range", ">= 1")),
        ({"ndisp": "16.5"}, ("field 'ndisp' = 16.5 is not a whole number",)),
        ({"width": "0"}, ("field 'width' = 0 is out of range", "a whole number >= 1")),
        ({"width": "64.5"}, ("field 'width' = 64.5 is not a whole number",)),
        ({"height": "nan"}, ("field 'height' = nan is not a finite number",)),
        ({"height": "1e12"}, ("field 'height' = 1e12 is out of range",)),
        ({"isint": "2"}, ("field 'isint' = 2 is out of range", "allowed: a whole number >= 0 and <= 1")),
        ({"vmin": "nan"}, ("field 'vmin' = nan is not a finite number",)),
        ({"vmax": "-inf"}, ("field 'vmax' = -inf is not a finite number",)),
        ({"vmin": "9", "vmax": "3"}, ("field 'vmin' = 9 is above field 'vmax' = 3", "allowed: vmin <= vmax")),
        ({"dymax": "-1"}, ("field 'dymax' = -1 is out of range", "allowed: >= 0")),
        ({"cam0": "[0 0 31.5; 0 142.2 15.5; 0 0 1]"}, ("field 'cam0' fx = 0 is out of range", "allowed: > 0")),
        ({"cam1": "[142.2 0 41.5; 0 -142.2 15.5; 0 0 1]"}, ("field 'cam1' fy = -142.2 is out of range",)),
        ({"cam0": "[142.2 0 nan; 0 142.2 15.5; 0 0 1]"}, ("field 'cam0' = [142.2 0 nan;", "not a finite number")),
        ({"cam1": "[142.2 0 41.5; 0 142.2 inf; 0 0 1]"}, ("field 'cam1' =", "not a finite number")),
        ({"cam0": "[142.2 0 1e9; 0 142.2 15.5; 0 0 1]"}, ("field 'cam0' cx = 1e+09 is out of range",)),
    ],
)
def test_out_of_range_field_is_one_line(tmp_path, changes: dict[str, str], facts: tuple[str, ...]) -> None:
    message = one_line_error(write(tmp_path, **changes))
    for fact in facts:
        assert fact in message, message


def test_good_calib_and_ndisp_left_out_read(tmp_path) -> None:
    calib = read_calib(write(tmp_path))
    assert (calib.width, calib.height, calib.ndisp, calib.baseline_mm) == (64, 32, 16, 50.0)
    assert read_calib(write(tmp_path, ndisp=None, vmin=None, vmax=None, isint=None)).ndisp == 0  # no search range
    assert read_calib(write(tmp_path, width="64.0")).width == 64


def test_a_calib_without_a_search_range_writes_back_without_one(tmp_path) -> None:
    """read_calib gives ndisp = 0 for a file without the line; write_calib refused that calib (0 is below 1)."""
    calib = read_calib(write(tmp_path, ndisp=None))
    assert calib.ndisp == 0
    out = write_calib(tmp_path / "again" / "calib.txt", calib)
    assert "ndisp" not in out.read_text()
    back = read_calib(out)
    assert (back.ndisp, back.width, back.height, back.baseline_mm) == (0, calib.width, calib.height, calib.baseline_mm)
    np.testing.assert_array_equal(back.cam1, calib.cam1)


def test_real_middlebury_2014_calib_reads(tmp_path) -> None:
    path = tmp_path / "calib.txt"
    path.write_text(MIDDLEBURY)
    calib = read_calib(path)
    assert (calib.width, calib.height, calib.ndisp) == (2880, 1988, 280)
    assert calib.focal_px == pytest.approx(4161.221) and calib.doffs == pytest.approx(209.059)


@pytest.mark.parametrize("name", rig_names())
def test_every_rig_calib_the_project_writes_reads(tmp_path, name: str) -> None:
    rig = load_rig(name)
    written = rig.calib(vmin=0.5, vmax=float(rig.ndisp) - 0.5)
    back = read_calib(write_calib(tmp_path / "calib.txt", written))
    np.testing.assert_allclose(back.cam0, written.cam0, atol=1e-6)
    assert (back.width, back.height, back.ndisp) == (written.width, written.height, written.ndisp)


def test_limits_hold_the_rigs_and_middlebury_sizes() -> None:
    assert max(load_rig(name).width for name in rig_names()) <= MAX_SIZE_PX
    assert CALIB_LIMITS["ndisp"].allowed() == "a whole number >= 1 and <= 16384 px"
    assert CALIB_LIMITS["baseline"].allowed() == "> 0 and <= 10000 mm"


def test_a_calib_that_is_no_text_file_is_one_line(tmp_path) -> None:
    """None and 5 gave TypeError, a folder IsADirectoryError, an image or a Latin-1 file UnicodeDecodeError."""
    for value in (None, 5):
        with pytest.raises(FormatError, match=rf"^{value!r}: allowed: a file path \(str or pathlib.Path\)$"):
            read_calib(value)
    with pytest.raises(FormatError, match=rf"^{tmp_path}: is a folder, not a file$"):
        read_calib(tmp_path)
    with pytest.raises(FormatError, match=rf"^{tmp_path / 'nosuch.txt'}: file not found$"):
        read_calib(tmp_path / "nosuch.txt")
    png = tmp_path / "im0.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    latin1 = write(tmp_path)
    latin1.write_bytes(latin1.read_bytes() + "note=caméra\n".encode("latin-1"))
    offset = latin1.read_bytes().index(b"\xe9")
    for path, byte in ((png, 0), (latin1, offset)):
        message = one_line_error(path)
        assert message == f"{path}: not a text file (byte {byte} is not UTF-8); allowed: a Middlebury calib.txt"
    assert read_calib(write(tmp_path, note="caméra")).extra == {"note": "caméra"}  # UTF-8 text reads


def tiny_calib(**changes):
    """The tiny rig's calib with some attributes changed."""
    return dataclasses.replace(load_rig("tiny").calib(vmin=7.0, vmax=8.0), **changes)


@pytest.mark.parametrize(
    ("changes", "facts"),
    [
        ({"baseline_mm": -50.0}, ("field 'baseline' = -50 is out of range", "allowed: > 0 and <= 10000 mm")),
        ({"baseline_mm": 1e-9}, ("field 'baseline' = 0.000000 is out of range",)),  # what 1e-9 would be written as
        ({"ndisp": 48.7}, ("field 'ndisp' = 48.7 is not a whole number", "a whole number >= 1 and <= 16384")),
        ({"ndisp": -16}, ("field 'ndisp' = -16 is out of range", ">= 1")),  # 0: no search range, no line
        ({"width": "64"}, ("field 'width' = '64' is not a number", "a whole number >= 1")),
        ({"isint": True}, ("field 'isint' = True is not a number",)),
        ({"doffs": float("nan")}, ("field 'doffs' = nan is not a finite number",)),
        ({"vmin": 9.0, "vmax": 3.0}, ("field 'vmin' = 9 is above field 'vmax' = 3", "allowed: vmin <= vmax")),
        ({"cam0": np.eye(2)}, ("field 'cam0' is not a 3x3 matrix (shape (2, 2))",)),
        ({"cam0": None}, ("field 'cam0' is not a 3x3 matrix (shape ())",)),
        ({"cam1": np.diag([0.0, 142.2, 1.0])}, ("field 'cam1' fx = 0 is out of range", "allowed: > 0")),
        ({"extra": {"baseline": "500"}}, ("extra key 'baseline' is a Middlebury field", "replace the field")),
        ({"extra": {"note": "a\nbaseline=500"}}, ("extra key 'note' = 'a\\nbaseline=500'", "without line breaks")),
        ({"extra": {"a=b": "1"}}, ("extra key 'a=b'", "without '='")),
        ({"extra": {" note": "x"}}, ("extra key ' note'", "spaces at its ends")),
        ({"extra": {"note": "x "}}, ("extra key 'note' = 'x '", "spaces at its ends")),
        ({"extra": {"threads": 4}}, ("extra 'threads': 4: allowed: a str key and a str value",)),
    ],
)
def test_write_calib_refuses_what_read_calib_would_refuse_and_writes_nothing(tmp_path, changes, facts) -> None:
    """A standard field in ``extra`` replaced it on reading, a line break added lines, and values the reader then
    refused (baseline -50, ndisp 48.7) were written."""
    path = tmp_path / "calib.txt"
    with pytest.raises(FormatError) as err:
        write_calib(path, tiny_calib(**changes))
    message = str(err.value)
    assert message.startswith(f"{path} (not written): ") and "\n" not in message, message
    for fact in facts:
        assert fact in message, message
    assert list(tmp_path.iterdir()) == []


def test_write_calib_keeps_extra_lines_that_read_back_as_themselves(tmp_path) -> None:
    extra = {"note": "made by a test", "empty": "", "ratio": "a=b"}
    back = read_calib(write_calib(tmp_path / "calib.txt", tiny_calib(extra=extra)))
    assert back.extra == extra and back.baseline_mm == 50.0
    with pytest.raises(FormatError) as err:
        write_calib(tmp_path / "other.txt", 3)
    assert str(err.value) == f"{tmp_path / 'other.txt'} (not written): calib = 3: allowed: a render.formats.Calib"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calib.txt"]

"""Image files of the dataset format: PFM (float labels, Middlebury byte layout) and 8/16-bit PNG.

numpy only at import time; OpenCV is imported inside the PNG helpers.
"""

from __future__ import annotations

import re
import struct
import zlib
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from phantom.common.config import UserError
from phantom.common.files import atomic_write_bytes, given_path


class FormatError(UserError, ValueError):
    """A file that does not follow the dataset format, worded as one line naming the file."""


def read_file_bytes(path: object) -> bytes:
    """The bytes of an image or label file; a missing or unreadable one, a folder or a non-path is one line."""
    if not isinstance(path, str | Path):
        raise FormatError(f"{path!r}: allowed: a file path (str or pathlib.Path)")
    if not str(path):  # Path('') is the working folder, which would be named as '.: is a folder'
        raise FormatError("'': an empty path names the working folder; allowed: a file path")
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise FormatError(f"{path}: is a folder, not a file") from None
    except OSError as exc:
        raise FormatError(f"{path}: cannot be read ({exc.strerror or exc})") from None


# ----------------------------------------------------------------------------------------------- PFM
def write_pfm(path: str | Path, image: np.ndarray) -> Path:
    """Write a float image as PFM the way Middlebury does: little-endian, rows from bottom to top.

    Args:
        path: output file (written atomically; a folder there, or a value that is not a path, is one line).
        image: (H, W) grey or (H, W, 3) colour of real numbers (float or integer); converted to float32. inf marks
            pixels with no label. Text or complex data is refused: float32 would fail on the one and silently drop
            the imaginary part of the other.
    """
    given_path(path, "path", "a .pfm file path")
    data = np.asarray(image)
    if data.dtype.kind not in "fiu":
        raise FormatError(f"{path}: PFM holds real numbers, got {data.dtype} data; allowed: a float or integer array")
    data = data.astype(np.float32)
    if data.ndim == 2:
        kind = "Pf"
    elif data.ndim == 3 and data.shape[2] == 3:
        kind = "PF"
    else:
        raise FormatError(f"{path}: PFM needs an (H, W) or (H, W, 3) array, got shape {data.shape}")
    height, width = data.shape[:2]
    header = f"{kind}\n{width} {height}\n-1.0\n".encode("ascii")
    body = np.ascontiguousarray(np.flipud(data)).astype("<f4").tobytes()
    return atomic_write_bytes(path, header + body)


def read_pfm(path: str | Path) -> np.ndarray:
    """Read a PFM file (either byte order) as float32, rows from top to bottom."""
    raw = read_file_bytes(path)
    match = re.match(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", raw)
    if match is None:
        raise FormatError(f"{path}: not a PFM file (bad header)")
    kind, width, height = match.group(1), int(match.group(2)), int(match.group(3))
    scale = _pfm_scale(match.group(4).decode("ascii"), path)
    channels = 3 if kind == b"PF" else 1
    count = width * height * channels
    body = raw[match.end() :]
    if len(body) != 4 * count:
        raise FormatError(f"{path}: PFM body has {len(body)} bytes, header promises {4 * count}")
    dtype = "<f4" if scale < 0 else ">f4"
    data = np.frombuffer(body, dtype=dtype, count=count).astype(np.float32)
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.flipud(data.reshape(shape)).copy()


def _pfm_scale(token: str, path: object) -> float:
    """The scale of a PFM header: its sign is the byte order (negative little-, positive big-endian), so a token
    that is not a number, or 0, which has no sign, is one line."""
    allowed = "allowed: a non-zero number (negative: little-endian, positive: big-endian)"
    try:
        scale = float(token)
    except ValueError:
        raise FormatError(f"{path}: PFM scale {token!r} is not a number; {allowed}") from None
    if scale == 0:
        raise FormatError(f"{path}: PFM scale {token!r} is 0, which gives no byte order; {allowed}")
    return scale


# ----------------------------------------------------------------------------------------------- PNG
def write_png(path: str | Path, image: np.ndarray, text: Mapping[str, str] | None = None) -> Path:
    """Write a uint8 or uint16 image as PNG atomically (grey (H, W) or colour (H, W, 3) in RGB order).

    Only a non-empty (H, W) or (H, W, 3) array is written: OpenCV would write (H, W, 1) as three channels, drop the
    alpha of (H, W, 4), write a 1-D array as one row and fail on (H, W, 2) or an empty one.

    ``text``: Latin-1 keyword/value pairs stored as ``tEXt`` chunks right after ``IHDR`` (PNG specification,
    section 11.3.4.3), e.g. ``{"Software": ...}`` so that a command can tell its own earlier output
    (:func:`png_text`); without it the bytes are OpenCV's encoding, unchanged. Keywords and values must be str
    and Latin-1 without NUL (the separator), keywords 1-79 printable characters without leading, trailing or
    double spaces, as the specification asks; anything else is one line.
    """
    import cv2

    given_path(path, "path", "a .png file path")
    data = np.asarray(image)
    if data.dtype not in (np.uint8, np.uint16):
        raise FormatError(f"{path}: PNG needs uint8 or uint16 data, got {data.dtype}")
    if not (data.ndim == 2 or (data.ndim == 3 and data.shape[2] == 3)) or data.size == 0:
        raise FormatError(
            f"{path}: PNG image of shape {data.shape}; allowed: a non-empty (H, W) grey or (H, W, 3) RGB array"
        )
    chunks = _text_chunks(text, path)
    if data.ndim == 3:
        data = cv2.cvtColor(data, cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", data)
    if not ok:
        raise FormatError(f"{path}: OpenCV could not encode the image")
    raw = encoded.tobytes()
    if chunks:
        after_ihdr = len(PNG_SIGNATURE) + 12 + 13  # IHDR: length, type, 13 data bytes, CRC
        raw = raw[:after_ihdr] + chunks + raw[after_ihdr:]
    return atomic_write_bytes(path, raw)


def _text_chunks(text: Mapping[str, str] | None, path: object) -> bytes:
    """The ``tEXt`` chunks of ``text`` (see :func:`write_png`), or one line on what the PNG specification forbids."""
    if text is None:
        return b""
    if not isinstance(text, Mapping):
        raise FormatError(f"{path}: text = {text!r}: allowed: a mapping of str keywords to str values")
    chunks = []
    for key, value in text.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise FormatError(f"{path}: text {key!r}: {value!r}: allowed: a str keyword and a str value")
        try:
            data = key.encode("latin-1") + b"\0" + value.encode("latin-1")
        except UnicodeEncodeError:
            raise FormatError(f"{path}: text {key!r}: {value!r} is not Latin-1; allowed: Latin-1 text") from None
        if "\0" in key or "\0" in value:
            raise FormatError(f"{path}: text {key!r}: {value!r} holds a NUL character; allowed: text without NUL")
        printable = all(32 <= ord(c) <= 126 or 161 <= ord(c) <= 255 for c in key)
        if not 1 <= len(key) <= 79 or not printable or key != key.strip(" ") or "  " in key:
            raise FormatError(
                f"{path}: text keyword {key!r} ({len(key)} characters): allowed: 1-79 printable Latin-1 characters, "
                "without leading, trailing or double spaces (PNG tEXt)"
            )
        chunks.append(_chunk(b"tEXt", data))
    return b"".join(chunks)


def _chunk(kind: bytes, data: bytes) -> bytes:
    """One PNG chunk: length, type, data, CRC-32 over type and data."""
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_text(path: str | Path) -> dict[str, str]:
    """The ``tEXt`` keyword/value pairs of a PNG file; empty for a file that is not a whole PNG or cannot be read."""
    try:
        raw = Path(path).read_bytes()
    except OSError:
        return {}
    if not raw.startswith(PNG_SIGNATURE):
        return {}
    found, offset = {}, len(PNG_SIGNATURE)
    while offset + 12 <= len(raw):
        length, kind = struct.unpack(">I4s", raw[offset : offset + 8])
        data = raw[offset + 8 : offset + 8 + length]
        if kind == b"tEXt" and b"\0" in data:
            key, value = data.split(b"\0", 1)
            found[key.decode("latin-1")] = value.decode("latin-1")
        if kind == b"IEND":
            break
        offset += 12 + length
    return found


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_DECODED_CHUNKS = (b"IHDR", b"PLTE", b"IDAT")  # a bad CRC elsewhere (text, IEND) is only a warning to libpng


def check_png_chunks(raw: bytes, path: Path) -> None:
    """Walk a PNG's chunks (length, type, data, CRC-32) up to ``IEND``; a file cut short or corrupted is one line.

    libpng would find the same faults while decoding, but it prints its own line to stderr before OpenCV gives
    up, so they are found here first. A chunk's CRC covers its type and data (PNG specification, section 5.3);
    only the chunks the pixels are decoded from are checked, as libpng only warns about the others.
    """
    offset = len(PNG_SIGNATURE)
    while True:
        if offset + 8 > len(raw):
            raise FormatError(f"{path}: PNG image cut short at byte {len(raw)}, before its IEND chunk")
        length, kind = struct.unpack(">I4s", raw[offset : offset + 8])
        end = offset + 12 + length
        if end > len(raw):
            name = kind.decode("latin-1")
            raise FormatError(
                f"{path}: PNG image cut short: chunk {name} at byte {offset} runs to byte {end}, "
                f"the file ends at {len(raw)}"
            )
        (crc,) = struct.unpack(">I", raw[end - 4 : end])
        if kind in _DECODED_CHUNKS and zlib.crc32(raw[offset + 4 : end - 4]) != crc:
            raise FormatError(
                f"{path}: PNG image corrupted: chunk {kind.decode('latin-1')} at byte {offset} fails its CRC"
            )
        if kind == b"IEND":
            return
        offset = end


def read_png(path: str | Path) -> np.ndarray:
    """Read a PNG unchanged (uint8 or uint16; colour comes back in RGB order)."""
    import cv2

    raw = read_file_bytes(path)
    if not raw:  # OpenCV's imdecode raises its own multi-line cv2.error on an empty buffer
        raise FormatError(f"{path}: empty file (0 bytes); allowed: a PNG image")
    if raw.startswith(PNG_SIGNATURE):
        check_png_chunks(raw, path)
    try:
        data = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        data = None
    if data is None:
        raise FormatError(f"{path}: not a readable image")
    if data.ndim == 3:
        data = cv2.cvtColor(data, cv2.COLOR_BGR2RGB)
    return data


def check_bit_depths(first: np.ndarray, second: np.ndarray, where: object, names: tuple[str, str]) -> None:
    """Refuse two views of a pair decoded at two bit depths (one line naming ``where`` and each view's ``names``):
    each is scaled by its own type's range, so a 12-bit camera's counts in 16 bits beside an 8-bit view would
    compare an image at most 1/16 of full range with a full-range one."""
    bits = [8 * image.dtype.itemsize for image in (first, second)]
    if bits[0] != bits[1]:
        raise FormatError(
            f"{where}: {names[0]} is {bits[0]}-bit and {names[1]} {bits[1]}-bit; allowed: both views of one bit depth"
        )


# How far a float image may stray outside [0, 1] (resampling and float32 rounding) before it is refused; within
# it, readers clip the image into [0, 1] and matchers take it as it is.
IMAGE_TOLERANCE = 1e-6


def image_to_float(image: np.ndarray, where: str | Path = "image") -> np.ndarray:
    """An 8- or 16-bit image as float32 in [0, 1]; a float image (a float TIFF) must lie in [0, 1] already.

    A float image of 0..255 (what some NIR cameras write) or of raw counts was passed on unscaled, and a matcher
    or loss given it returned numbers that mean nothing (SGBM erred 26 px instead of 3); an integer image of
    another depth (int32) the same. Both are one :class:`FormatError` line naming ``where`` (the file). A float
    image within :data:`IMAGE_TOLERANCE` of [0, 1] (rounding) is clipped into it.
    """
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    if image.dtype == np.uint16:
        return image.astype(np.float32) / 65535.0
    allowed = "allowed: 8- or 16-bit unsigned integers, or floats in [0, 1]"
    if not np.issubdtype(image.dtype, np.floating):
        raise FormatError(f"{where}: {image.dtype} pixels; {allowed}")
    values = image.astype(np.float32)
    finite = np.isfinite(values)
    if not finite.all():
        raise FormatError(f"{where}: {int((~finite).sum())} pixels are not finite (NaN or inf); {allowed}")
    if values.size and (values.min() < -IMAGE_TOLERANCE or values.max() > 1.0 + IMAGE_TOLERANCE):
        raise FormatError(
            f"{where}: float pixels from {values.min():.7g} to {values.max():.7g}; {allowed} (divide by the "
            "sensor's full scale first)"
        )
    return np.clip(values, 0.0, 1.0)

"""Image sizes from file headers, so that listing thousands of pairs reads a few bytes per image, no pixels.

PNG keeps its size in the ``IHDR`` chunk right after the signature; JPEG in its first frame header (``SOFn``),
after any number of other segments. Other types (TIFF, BMP, PGM/PPM) are decoded whole, which is rare enough.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

from render.formats import FormatError
from render.formats.images import PNG_SIGNATURE
from sdmnet.data.readers import read_grey

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm")

_JPEG_START = b"\xff\xd8"


def image_header(path: Path) -> tuple[int, int]:
    """(H, W) of an image from its header (PNG ``IHDR``, JPEG ``SOFn``; other types are decoded).

    Raises:
        FormatError: a missing file or one that is not a readable image, naming it.
    """
    try:
        with path.open("rb") as handle:
            head = handle.read(32)
            if head[:8] == PNG_SIGNATURE and head[12:16] == b"IHDR":
                width, height = struct.unpack(">II", head[16:24])
                return int(height), int(width)
            if head[:2] == _JPEG_START:
                handle.seek(2)
                return _jpeg_size(handle, path)
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    if path.suffix.lower() in (".png", ".jpg", ".jpeg"):
        raise FormatError(f"{path}: not a readable {path.suffix.lstrip('.').upper()} image (bad header)")
    image = read_grey(path)  # TIFF, BMP, PNM: let OpenCV decode it
    return image.shape[0], image.shape[1]


def _jpeg_size(handle: BinaryIO, path: Path) -> tuple[int, int]:
    """Walk the JPEG segments from just after the start marker to the first frame header; its (H, W)."""
    while True:
        marker = handle.read(2)
        if len(marker) < 2 or marker[0] != 0xFF:
            raise FormatError(f"{path}: not a readable JPEG image (no frame header)")
        kind = marker[1]
        if kind in (0xD8, 0x01) or 0xD0 <= kind <= 0xD7:  # markers without a length
            continue
        size = handle.read(2)
        if len(size) < 2:
            raise FormatError(f"{path}: not a readable JPEG image (truncated header)")
        length = struct.unpack(">H", size)[0]
        # SOF0..SOF15 hold the frame size; C4 (Huffman tables), C8 (reserved) and CC (arithmetic) do not.
        if 0xC0 <= kind <= 0xCF and kind not in (0xC4, 0xC8, 0xCC):
            body = handle.read(5)
            if len(body) < 5:
                raise FormatError(f"{path}: not a readable JPEG image (truncated frame header)")
            height, width = struct.unpack(">HH", body[1:5])
            return int(height), int(width)
        handle.seek(length - 2, 1)


__all__ = ["IMAGE_SUFFIXES", "image_header"]

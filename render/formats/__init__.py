"""The on-disk contract of a dataset, numpy-only, shared by ``render`` (writes) and ``sdmnet`` (reads).

- :mod:`render.formats.images`: PFM and PNG files (``FormatError`` for a file that breaks the format).
- :mod:`render.formats.calib`: Middlebury 2014 ``calib.txt``.
- :mod:`render.formats.sample`: one Middlebury-layout sample folder, read and written.
- :mod:`render.formats.manifest`: the dataset's ``manifest.json`` and the checksums of its files.
- :mod:`render.formats.kitti`: KITTI's 16-bit disparity PNG codec.
- :mod:`render.formats.colour`: false-colour disparity pictures.

Nothing here imports Mitsuba, torch or trimesh; OpenCV is imported inside the PNG and colour helpers. The names
below are re-exported so that ``from render.formats import load_sample, read_pfm, ...`` keeps working.
"""

from phantom.common.files import atomic_path
from render.formats.calib import Calib, check_calib_size, read_calib, write_calib
from render.formats.images import FormatError, image_to_float, png_text, read_pfm, read_png, write_pfm, write_png
from render.formats.manifest import (
    FORMAT_NAME,
    FORMAT_VERSION,
    SAMPLE_CHECKSUMS,
    ManifestUnreadableError,
    checksum_tree,
    config_digest,
    read_manifest,
    read_sample_checksums,
    sha256_file,
    verify_entry,
    write_sample_checksums,
)
from render.formats.sample import (
    MASK_VALUES,
    SAMPLE_IMAGES,
    SAMPLE_LABELS,
    Sample,
    check_depth,
    check_disparity_span,
    check_label,
    check_mask,
    check_plane,
    first_bad,
    load_sample,
    write_sample,
)

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MASK_VALUES",
    "SAMPLE_CHECKSUMS",
    "SAMPLE_IMAGES",
    "SAMPLE_LABELS",
    "Calib",
    "FormatError",
    "ManifestUnreadableError",
    "Sample",
    "atomic_path",
    "check_calib_size",
    "check_depth",
    "check_disparity_span",
    "check_label",
    "check_mask",
    "check_plane",
    "checksum_tree",
    "config_digest",
    "first_bad",
    "image_to_float",
    "load_sample",
    "png_text",
    "read_calib",
    "read_manifest",
    "read_pfm",
    "read_png",
    "read_sample_checksums",
    "sha256_file",
    "verify_entry",
    "write_calib",
    "write_pfm",
    "write_png",
    "write_sample",
    "write_sample_checksums",
]

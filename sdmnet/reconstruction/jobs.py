"""The pairs that ``sdmnet predict`` runs on, each with its calib file and output folder, checked before any pair
is predicted: :func:`prediction_jobs` lists them, :func:`read_job_calib` reads one pair's calib sized by its image
headers, and :func:`readable_jobs` leaves out (``--skip-bad``) the pairs whose calib or vessel label does not read.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from render.formats import Calib, FormatError, read_png
from sdmnet.data.pairs import PairRef, find_pairs, image_header
from sdmnet.data.readers import ReaderError, check_pair, read_any_calib
from sdmnet.evaluation.methods import EvalError

log = logging.getLogger(__name__)


def prediction_jobs(
    out: Path,
    *,
    input: str | Path | None = None,
    left: str | Path | None = None,
    right: str | Path | None = None,
    calib: str | Path | None = None,
    split: str = "",
    skip_bad: bool = False,
) -> list[tuple[PairRef, Path | None, Path]]:
    """(pair, calib file or None, output folder) of each pair to predict.

    ``input`` is a folder in any layout of :mod:`sdmnet.data.pairs` (only ``split`` of it if given); ``left`` and
    ``right`` are two images, or two folders of images matched by file name. ``calib`` applies to every pair
    (else each pair's own, if its layout has one). Each pair writes into ``out/NAME``; a single pair given by
    its files, or a sample folder given itself, writes straight into ``out``.

    Raises:
        EvalError: neither ``input`` nor both ``left`` and ``right``.
    """
    calib = Path(calib) if calib else None
    if input is None and not (left and right):
        raise EvalError("give --left and --right (two images, or two folders of images), or --input FOLDER")
    if input is None and not Path(left).is_dir():
        if calib is None:
            raise EvalError(
                "--calib CALIB.txt is needed for a single pair (depth and points need its focal length and "
                "baseline); for the disparity only, give two folders: --left DIR --right DIR"
            )
        return [(PairRef(Path(left).stem, "folders", Path(left), Path(right)), calib, out)]
    if input is None:
        pairs = find_pairs(left=left, right=right, skip_bad=skip_bad, labels=False).pairs
    else:
        pairs = find_pairs(input, split, skip_bad=skip_bad, labels=False).pairs
    if len(pairs) == 1 and input is not None and pairs[0].folder == Path(input):
        return [(pairs[0], calib or pairs[0].calib, out)]
    lacking = [ref.name for ref in pairs if ref.calib is None] if calib is None else []
    if lacking:
        shown = ", ".join(lacking[:4]) + (", ..." if len(lacking) > 4 else "")
        log.warning(
            "%d of %d pairs have no calibration and get the disparity only (%s; give --calib for depth and points)",
            len(lacking),
            len(pairs),
            shown,
        )
    return [(ref, calib or ref.calib, out / ref.name) for ref in pairs]


def read_job_calib(ref: PairRef, calib_path: str | Path | None) -> Calib | None:
    """The checked calib of one job of :func:`prediction_jobs` (None without one), sized by the image headers.

    Read before any image is decoded so that :func:`predict_all` refuses a bad calib before writing anything.
    A pair given by its files (no size from :func:`sdmnet.data.pairs.find_pairs`) has its two headers compared
    first, so that views of unequal size are named as such rather than as a calib of the wrong size.
    """
    if calib_path is None:
        return None
    shape = ref.shape
    if shape == (0, 0):
        shape, other = image_header(Path(ref.left)), image_header(Path(ref.right))
        check_pair(np.broadcast_to(False, shape), np.broadcast_to(False, other), ref.left)  # compares shapes only
    return read_any_calib(Path(calib_path), shape)


def readable_jobs(jobs: list, vessel_mask: str | Path | None = None) -> list:
    """The jobs of :func:`prediction_jobs` whose views' headers, calib and (without one ``vessel_mask`` for all)
    vessel label read and fit together, as :func:`sdmnet.reconstruction.predict.predict_pair` will need them; each
    other one is logged with its problem and left out (``--skip-bad``)."""
    kept = []
    for ref, calib_path, target in jobs:
        try:
            read_job_calib(ref, calib_path)
            shape = ref.shape if ref.shape != (0, 0) else image_header(Path(ref.left))
            label = ref.folder / "vessel0.png" if ref.folder is not None and not vessel_mask else None
            if label is not None and label.exists():
                found = read_png(label).shape
                if found != shape:  # an RGB label too: the mask must be one grey (H, W) plane
                    raise FormatError(f"{label}: vessel label {found[::-1]} and images {shape[::-1]} differ in shape")
        except (FormatError, ReaderError, OSError) as exc:
            log.warning("skipped: %s", exc)
            continue
        kept.append((ref, calib_path, target))
    if len(kept) < len(jobs):
        log.warning(
            "skipped %d of %d pairs whose views, calibration or vessel label do not read (lines above)",
            len(jobs) - len(kept),
            len(jobs),
        )
    if jobs and not kept:
        raise EvalError(
            f"none of the {len(jobs)} pairs has views, a calibration and a vessel label that read (lines above)"
        )
    return kept


__all__ = ["prediction_jobs", "read_job_calib", "readable_jobs"]

"""Find the stereo pairs of a folder in every layout the tools read: one discovery for train, eval and predict.

Layouts, detected in this order (``--format`` names one instead):

- ``veinstereo`` (ours): ``DIR/{train,val,test}/NNNNN/`` with ``im0.png``, ``im1.png``, ``calib.txt`` and labels
  (a ``manifest.json`` at the top, or ``meta.json`` / ``vessel0.png`` in the samples).
- ``folders``: a plain pair of folders matched by file name (the stem: ``left/0001.png`` pairs with
  ``right/0001.jpg``): ``DIR/left`` and ``DIR/right`` (or ``DIR/SPLIT/left``), or any two folders given as
  ``--left DIR --right DIR``. Optional ``DIR/calib.txt`` (Middlebury 2014 form, for every pair) and
  ``DIR/disp/NAME.pfm`` (px, inf = no label) or ``DIR/disp/NAME.png`` (KITTI's uint16 disparity * 256) labels.
- ``kitti2015`` / ``kitti2012``: ``image_2``/``image_3`` or ``colored_0``/``colored_1`` (or ``image_0``/``image_1``)
  with optional ``disp_occ(_0)``/``disp_noc(_0)`` labels; frames ``*_10.png``.
- ``kitti_raw``: ``DATE/DATE_drive_NNNN_sync/image_02/data/*.png`` and ``image_03/data``, left and right
  matched by frame; ``DATE/calib_cam_to_cam.txt`` gives the calibration. No labels.
- ``middlebury2014``: one folder per scene with ``im0.png``, ``im1.png``, ``calib.txt`` and optional
  ``disp0GT.pfm`` / ``disp0.pfm`` (MiddEval3 ``trainingQ``/``testQ`` folders are splits).

Images may be PNG or JPEG (also TIFF, BMP, PGM/PPM), 8 or 16 bit, grey or colour (converted to grey with
OpenCV's luma weights). Discovery reads only file names and image headers (PNG ``IHDR``, JPEG ``SOFn``), so
listing thousands of pairs costs milliseconds per pair and no image memory. A pair whose views differ in size,
an image that cannot be read or a name without its partner stops with one line naming the file; with
``skip_bad`` such pairs are left out, each logged, and counted in :attr:`Discovery.skipped`.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from render.formats import FormatError
from sdmnet.data.readers import EvalSample, ReaderError, check_pair, read_grey

log = logging.getLogger(__name__)

FORMATS = ("veinstereo", "folders", "kitti2015", "kitti2012", "kitti_raw", "middlebury2014")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm")
KITTI_LAYOUTS = {
    # format: (left image folders in order of preference, right, all-labels folder, non-occluded folder)
    "kitti2015": (("image_2", "image_0"), ("image_3", "image_1"), "disp_occ_0", "disp_noc_0"),
    "kitti2012": (("colored_0", "image_0"), ("colored_1", "image_1"), "disp_occ", "disp_noc"),
}
SPLIT_ALIASES = {
    "train": ("train", "training", "trainingQ", "trainingH", "trainingF"),
    "test": ("test", "testing", "testQ", "testH", "testF"),
    "val": ("val", "validation"),
}
RAW_LEFT, RAW_RIGHT = "image_02", "image_03"


@dataclass(frozen=True)
class PairRef:
    """A stereo pair found on disk, not read yet (plain paths, so it pickles into loader workers).

    Attributes:
        name: unique name in its listing (a sample folder, a frame, ``DRIVE/FRAME`` for KITTI raw).
        fmt: the layout (one of :data:`FORMATS`).
        left, right: the two image files.
        shape: (H, W) of both views in px, from the image headers.
        calib: ``calib.txt`` (Middlebury form) or KITTI's ``calib_cam_to_cam`` file, or None.
        labels: label files of the layout (KITTI: all, non-occluded; folders: the disparity), may not exist.
        folder: the sample folder (ours, Middlebury), else None.
    """

    name: str
    fmt: str
    left: Path
    right: Path
    shape: tuple[int, int] = (0, 0)
    calib: Path | None = None
    labels: tuple[Path, ...] = ()
    folder: Path | None = None

    @property
    def path(self) -> Path:
        """The sample folder (ours, Middlebury), else the left image: tells samples apart unread."""
        return self.folder if self.folder is not None else self.left

    def load_images(self) -> tuple[np.ndarray, np.ndarray]:
        """The two views as (H, W) float32 grey in [0, 1] (labels are never opened)."""
        left, right = read_grey(self.left), read_grey(self.right)
        check_pair(left, right, self.left)
        return left, right

    def load(self) -> EvalSample:
        """The pair with its calibration and labels in the common evaluation form."""
        from sdmnet.data import readers

        if self.fmt == "veinstereo":
            return readers.read_ours(self.folder)
        if self.fmt == "middlebury2014":
            return readers.read_middlebury(self.folder)
        if self.fmt in KITTI_LAYOUTS:
            occ, noc = self.labels
            sample = readers.read_kitti(self.left, self.right, occ, noc, self.fmt, self.calib or Path("-"))
        else:  # folders, kitti_raw
            sample = readers.read_plain_pair(self.left, self.right, self.calib, self.labels[0] if self.labels else None)
            sample.fmt = self.fmt
        sample.name = self.name
        return sample


@dataclass
class Discovery:
    """The result of :func:`find_pairs`: the pairs in name order, the layout, and what was left out."""

    pairs: list[PairRef]
    fmt: str
    root: Path
    skipped: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.pairs)


# -------------------------------------------------------------------------------------- image headers
def image_header(path: Path) -> tuple[int, int]:
    """(H, W) of an image from its header (PNG ``IHDR``, JPEG ``SOFn``; other types are decoded).

    Raises:
        FormatError: a missing file or one that is not a readable image, naming it.
    """
    try:
        with path.open("rb") as handle:
            head = handle.read(32)
            if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
                width, height = struct.unpack(">II", head[16:24])
                return int(height), int(width)
            if head[:2] == b"\xff\xd8":
                handle.seek(2)
                return _jpeg_size(handle, path)
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    if path.suffix.lower() in (".png", ".jpg", ".jpeg"):
        raise FormatError(f"{path}: not a readable {path.suffix.lstrip('.').upper()} image (bad header)")
    image = read_grey(path)  # TIFF, BMP, PNM: let OpenCV decode it
    return image.shape[0], image.shape[1]


def _jpeg_size(handle, path: Path) -> tuple[int, int]:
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
        if 0xC0 <= kind <= 0xCF and kind not in (0xC4, 0xC8, 0xCC):
            body = handle.read(5)
            if len(body) < 5:
                raise FormatError(f"{path}: not a readable JPEG image (truncated frame header)")
            height, width = struct.unpack(">HH", body[1:5])
            return int(height), int(width)
        handle.seek(length - 2, 1)


# ------------------------------------------------------------------------------------------ detection
def _kitti_format(folder: Path) -> str | None:
    for fmt, (_lefts, _rights, occ, noc) in KITTI_LAYOUTS.items():
        if (folder / occ).is_dir() or (folder / noc).is_dir():
            return fmt
    if any((folder / name).is_dir() for name in ("image_2", "colored_0")):
        return "kitti2015" if (folder / "image_2").is_dir() else "kitti2012"
    return None


def _raw_drives(root: Path) -> list[Path]:
    """Drive folders (holding ``image_02/data``) at the root, one or two levels below."""
    found = {p.parent.parent for depth in ("", "*/", "*/*/") for p in root.glob(f"{depth}{RAW_LEFT}/data")}
    return sorted(found)


def _children(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_dir())


def _sample_dirs(folder: Path) -> list[Path]:
    """The folder itself if it holds ``im0.*``, else its subfolders that do, else their subfolders."""
    if _image(folder, "im0"):
        return [folder]
    level = [folder]
    for _ in range(2):
        level = [c for p in level for c in _children(p)]
        found = [p for p in level if _image(p, "im0")]
        if found:
            return found
    return []


def _image(folder: Path, stem: str) -> Path | None:
    for suffix in IMAGE_SUFFIXES:
        if (folder / f"{stem}{suffix}").exists():
            return folder / f"{stem}{suffix}"
    return None


def _has_folders(folder: Path) -> bool:
    return (folder / "left").is_dir() and (folder / "right").is_dir()


def detect_format(root: str | Path) -> str:
    """Name the layout of a folder (see the module docstring); a one-line error if none fits."""
    root = Path(root)
    if not root.is_dir():
        raise ReaderError(f"{root}: dataset folder not found")
    if (root / "manifest.json").exists():
        return "veinstereo"
    candidates = [root, *_children(root)]
    if any(_has_folders(folder) for folder in candidates):
        return "folders"
    for folder in candidates:
        fmt = _kitti_format(folder)
        if fmt is not None:
            return fmt
    if _raw_drives(root):
        return "kitti_raw"
    for sample in _sample_dirs(root):
        if (sample / "meta.json").exists() or (sample / "vessel0.png").exists():
            return "veinstereo"
        return "middlebury2014"
    raise ReaderError(
        f"{root}: no pair found, no known stereo layout (looked for left/ and right/ folders, manifest.json, "
        "KITTI image_2 or colored_0 folders, KITTI raw image_02/data, im0.png + im1.png folders); pass --left and "
        "--right, or --format"
    )


def split_dir(root: Path, split: str) -> Path:
    """The folder of ``split`` under ``root`` (``test`` also finds KITTI's ``testing``); ``root`` if none."""
    for name in SPLIT_ALIASES.get(split, (split,)):
        if name and (root / name).is_dir():
            return root / name
    return root


def has_split(root: str | Path, split: str) -> bool:
    """Whether ``root`` holds a folder for ``split`` (or its alias)."""
    return split_dir(Path(root), split) != Path(root)


# ---------------------------------------------------------------------------------------------- lists
def _list_samples(folder: Path, fmt: str, problems: list[str]) -> list[PairRef]:
    refs = []
    for sample in _sample_dirs(folder):
        left, right = _image(sample, "im0"), _image(sample, "im1")
        if right is None:
            problems.append(f"{sample}: im0 has no partner im1 (a pair needs im0.png and im1.png)")
            continue
        calib = sample / "calib.txt"
        name = sample.relative_to(folder).as_posix() if sample != folder else sample.name
        refs.append(PairRef(name, fmt, left, right, calib=calib if calib.exists() else None, folder=sample))
    return refs


def _matched(left_dir: Path, right_dir: Path, problems: list[str], pattern: str = "*") -> list[tuple[Path, Path]]:
    """Files of two folders matched by stem; names without a partner become problems."""

    def by_stem(folder: Path) -> dict[str, Path]:
        files: dict[str, Path] = {}
        for path in sorted(folder.glob(pattern)):
            if path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES and not path.name.startswith("."):
                if path.stem in files:
                    problems.append(f"{path}: two images named '{path.stem}' ({files[path.stem].name}, {path.name})")
                    continue
                files[path.stem] = path
        return files

    lefts, rights = by_stem(left_dir), by_stem(right_dir)
    for stem in sorted(set(lefts) ^ set(rights)):
        lonely, other = (lefts[stem], right_dir) if stem in lefts else (rights[stem], left_dir)
        problems.append(f"{lonely}: no image named '{stem}' in {other}")
    return [(lefts[s], rights[s]) for s in sorted(set(lefts) & set(rights))]


def _list_folders(folder: Path, left_dir: Path, right_dir: Path, problems: list[str]) -> list[PairRef]:
    for path in (left_dir, right_dir):
        if not path.is_dir():
            raise ReaderError(f"{path}: image folder not found")
    calib = folder / "calib.txt"
    refs = []
    for left, right in _matched(left_dir, right_dir, problems):
        label = next((p for p in (folder / "disp" / f"{left.stem}{s}" for s in (".pfm", ".png")) if p.exists()), None)
        refs.append(
            PairRef(
                left.stem,
                "folders",
                left,
                right,
                calib=calib if calib.exists() else None,
                labels=(label,) if label else (),
            )
        )
    return refs


def _list_kitti(folder: Path, fmt: str, problems: list[str]) -> list[PairRef]:
    lefts, rights, occ, noc = KITTI_LAYOUTS[fmt]
    found = [(folder / a, folder / b) for a, b in zip(lefts, rights, strict=True)]
    found = [(a, b) for a, b in found if a.is_dir() and b.is_dir()]
    if not found:
        options = " or ".join(f"{a}/{b}" for a, b in zip(lefts, rights, strict=True))
        raise ReaderError(f"{folder}: {fmt} needs image folders {options}")
    left_dir, right_dir = found[0]
    pattern = "*_10.*" if any(left_dir.glob("*_10.*")) else "*"
    refs = []
    for left, right in _matched(left_dir, right_dir, problems, pattern):
        own = folder / "calib_cam_to_cam" / f"{left.stem.split('_')[0]}.txt"
        calib = own if own.exists() else folder / "calib.txt"
        labels = (folder / occ / left.name, folder / noc / left.name)
        refs.append(PairRef(left.stem, fmt, left, right, calib=calib if calib.exists() else None, labels=labels))
    return refs


def _list_raw(root: Path, problems: list[str]) -> list[PairRef]:
    refs = []
    for drive in _raw_drives(root):
        calib = drive.parent / "calib_cam_to_cam.txt"
        right_dir = drive / RAW_RIGHT / "data"
        if not right_dir.is_dir():
            problems.append(f"{drive}: {RAW_LEFT}/data has no partner {RAW_RIGHT}/data")
            continue
        for left, right in _matched(drive / RAW_LEFT / "data", right_dir, problems):
            name = f"{drive.name}/{left.stem}"
            refs.append(PairRef(name, "kitti_raw", left, right, calib=calib if calib.exists() else None))
    return refs


def _check_sizes(refs: list[PairRef], problems: list[str]) -> list[PairRef]:
    """Read both headers of every pair; keep the pairs whose views are readable and of one size."""
    kept = []
    for ref in refs:
        try:
            shape, other = image_header(ref.left), image_header(ref.right)
        except FormatError as exc:
            problems.append(str(exc))
            continue
        if shape != other:
            problems.append(
                f"{ref.left}: left image {shape[1]} x {shape[0]} and right image {ref.right.name} "
                f"{other[1]} x {other[0]} differ in size"
            )
            continue
        kept.append(PairRef(ref.name, ref.fmt, ref.left, ref.right, shape, ref.calib, ref.labels, ref.folder))
    return kept


def find_pairs(
    root: str | Path | None = None,
    split: str = "train",
    fmt: str | None = None,
    *,
    left: str | Path | None = None,
    right: str | Path | None = None,
    skip_bad: bool = False,
) -> Discovery:
    """The stereo pairs of one split of a folder, in name order, not read yet.

    Args:
        root: the dataset folder (any layout of the module docstring); may be None with ``left`` and ``right``.
        split: ``train``, ``val``, ``test`` (or a folder name under ``root``); a folder without that split is
            read whole.
        fmt: one of :data:`FORMATS`, or None to detect it.
        left, right: two image folders matched by file name (the ``folders`` layout); ``root`` then only
            supplies ``calib.txt`` and ``disp/`` if given.
        skip_bad: leave out (and log) pairs with a problem instead of stopping at the first.

    Returns:
        The :class:`Discovery` (``pairs`` each with its (H, W) from the headers).

    Raises:
        ReaderError: no folder, an unknown layout, or no pair found (one line naming the folder).
        FormatError: without ``skip_bad``, the first bad pair (one line naming the file).
    """
    if (left is None) != (right is None):
        raise ReaderError("give both --left and --right (two folders of images matched by file name)")
    problems: list[str] = []
    if left is not None:
        left, right = Path(left), Path(right)
        base = Path(root) if root is not None else left.parent
        folder, fmt = base, "folders"
        refs = _list_folders(base, left, right, problems)
    else:
        if root is None:
            raise ReaderError("give a dataset folder (--data) or --left and --right")
        root = Path(root)
        if not root.is_dir():
            raise ReaderError(f"{root}: dataset folder not found")
        fmt = fmt or detect_format(root)
        if fmt not in FORMATS:
            raise ReaderError(f"{root}: unknown format '{fmt}'; allowed: {', '.join(FORMATS)}")
        if fmt in KITTI_LAYOUTS and (root / "manifest.json").exists() and (root / "kitti").is_dir():
            root = root / "kitti"  # our factory's KITTI export of the same dataset
        folder = split_dir(root, split)
        if folder == root and split not in ("", ".", *SPLIT_ALIASES):
            raise ReaderError(f"{root}: no '{split}' folder; allowed: train, val, test (or a folder name under {root})")
        if folder == root and split not in ("", "."):
            others = [name for names in SPLIT_ALIASES.values() for name in names if (root / name).is_dir()]
            if others:  # never read another split in place of the one asked for
                raise ReaderError(f"{root}: no '{split}' split (it has {', '.join(others)})")
            log.info("%s has no '%s' folder: reading the whole folder", root, split)
        if fmt == "folders":
            refs = _list_folders(folder, folder / "left", folder / "right", problems)
        elif fmt in KITTI_LAYOUTS:
            refs = _list_kitti(folder, fmt, problems)
        elif fmt == "kitti_raw":
            refs = _list_raw(folder, problems)
        else:
            refs = _list_samples(folder, fmt, problems)
    refs = _check_sizes(refs, problems)
    if problems and not skip_bad:
        more = f" ({len(problems) - 1} more problems)" if len(problems) > 1 else ""
        raise FormatError(f"{problems[0]}{more}; --skip-bad leaves such pairs out and goes on")
    for problem in problems:
        log.warning("skipped: %s", problem)
    if problems:
        log.warning("skipped %d bad pairs or files in %s, kept %d pairs", len(problems), folder, len(refs))
    if not refs:
        raise ReaderError(f"{folder}: no {fmt} stereo pairs found for split '{split}'")
    return Discovery(refs, fmt, folder, problems)


__all__ = [
    "FORMATS",
    "IMAGE_SUFFIXES",
    "Discovery",
    "PairRef",
    "detect_format",
    "find_pairs",
    "has_split",
    "image_header",
    "split_dir",
]

"""The stereo layouts on disk, one class each: how to recognise it, list its pairs, and read one pair.

Every layout is a :class:`Layout` registered in :data:`LAYOUTS`; detection and listing both walk that one table,
in its order, so a new layout is one class with :func:`register`. The layouts, in detection order:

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

A layout is recognised in two passes over the table: first by a structure that names it (:meth:`Layout.detect`:
``manifest.json``, ``left``/``right``, KITTI's folders, KITTI raw drives), then, for a folder of sample folders
(``im0.*`` + ``im1.*``), by what its first sample holds (:meth:`Layout.detect_sample`: ours has ``meta.json`` or
``vessel0.png``; anything else is Middlebury).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from pathlib import Path
from typing import ClassVar

import numpy as np

from sdmnet.data import readers
from sdmnet.data.headers import IMAGE_SUFFIXES
from sdmnet.data.readers import EvalSample, ReaderError, read_views


@dataclass(frozen=True)
class PairRef:
    """A stereo pair found on disk, not read yet (plain paths, so it pickles into loader workers).

    Attributes:
        name: unique name in its listing (a sample folder, a frame, ``DRIVE/FRAME`` for KITTI raw).
        fmt: the layout (a name in :data:`LAYOUTS`).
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
        return read_views(self.left, self.right, self.left)

    def load(self) -> EvalSample:
        """The pair with its calibration and labels in the common evaluation form (read by its layout)."""
        return LAYOUTS[self.fmt].load(self)


class Layout(ABC):
    """One way of laying stereo pairs out on disk. Subclasses set :attr:`name` and override what applies."""

    name: ClassVar[str]

    def detect(self, root: Path) -> bool:
        """Whether ``root`` (or a folder just below it) has a structure that names this layout."""
        return False

    def detect_sample(self, sample: Path) -> bool:
        """For layouts of sample folders: whether ``sample`` (holding ``im0.*``) is one of this layout."""
        return False

    def dataset_root(self, root: Path) -> Path:
        """The folder whose splits hold this layout's pairs (``root`` itself but for an export inside it)."""
        return root

    @abstractmethod
    def list_pairs(self, folder: Path, problems: list[str]) -> list[PairRef]:
        """The pairs of one split folder, sizes not read yet; problems (a name without its partner) appended."""

    @abstractmethod
    def load(self, ref: PairRef) -> EvalSample:
        """One pair of this layout, with its calibration and labels, in the common evaluation form."""


LAYOUTS: dict[str, Layout] = {}


def register(cls: type[Layout]) -> type[Layout]:
    """Add a layout to :data:`LAYOUTS` (detection and listing follow the order of registration)."""
    LAYOUTS[cls.name] = cls()
    return cls


# ------------------------------------------------------------------------------------ shared listing
def children(folder: Path) -> list[Path]:
    """The subfolders of ``folder`` in name order."""
    return sorted(p for p in folder.iterdir() if p.is_dir())


def find_image(folder: Path, stem: str) -> Path | None:
    """``folder/STEM.EXT`` for the first image suffix that exists, else None."""
    for suffix in IMAGE_SUFFIXES:
        if (folder / f"{stem}{suffix}").exists():
            return folder / f"{stem}{suffix}"
    return None


def sample_dirs(folder: Path) -> list[Path]:
    """The folder itself if it holds ``im0.*``, else its subfolders that do, else their subfolders."""
    if find_image(folder, "im0"):
        return [folder]
    level = [folder]
    for _ in range(2):
        level = [c for p in level for c in children(p)]
        found = [p for p in level if find_image(p, "im0")]
        if found:
            return found
    return []


def matched(left_dir: Path, right_dir: Path, problems: list[str], pattern: str = "*") -> list[tuple[Path, Path]]:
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


def _existing(path: Path) -> Path | None:
    return path if path.exists() else None


# ------------------------------------------------------------------------------------ sample folders
class SampleFolders(Layout):
    """Layouts of one folder per pair holding ``im0.*``, ``im1.*`` and ``calib.txt`` (ours, Middlebury)."""

    def list_pairs(self, folder: Path, problems: list[str]) -> list[PairRef]:
        refs = []
        for sample in sample_dirs(folder):
            left, right = find_image(sample, "im0"), find_image(sample, "im1")
            if right is None:
                problems.append(f"{sample}: im0 has no partner im1 (a pair needs im0.png and im1.png)")
                continue
            name = sample.relative_to(folder).as_posix() if sample != folder else sample.name
            refs.append(PairRef(name, self.name, left, right, calib=_existing(sample / "calib.txt"), folder=sample))
        return refs


@register
class Veinstereo(SampleFolders):
    """Our datasets: a ``manifest.json`` at the top, or samples with ``meta.json`` / ``vessel0.png``."""

    name = "veinstereo"

    def detect(self, root: Path) -> bool:
        return (root / "manifest.json").exists()

    def detect_sample(self, sample: Path) -> bool:
        return (sample / "meta.json").exists() or (sample / "vessel0.png").exists()

    def load(self, ref: PairRef) -> EvalSample:
        return readers.read_ours(ref.folder)


# ------------------------------------------------------------------------------------ plain folders
def _has_folders(folder: Path) -> bool:
    return (folder / "left").is_dir() and (folder / "right").is_dir()


@register
class Folders(Layout):
    """``left/`` and ``right/`` image folders matched by file name, with ``calib.txt`` and ``disp/`` beside."""

    name = "folders"

    def detect(self, root: Path) -> bool:
        return any(_has_folders(folder) for folder in (root, *children(root)))

    def list_pairs(self, folder: Path, problems: list[str]) -> list[PairRef]:
        return self.list_dirs(folder, folder / "left", folder / "right", problems)

    def list_dirs(self, folder: Path, left_dir: Path, right_dir: Path, problems: list[str]) -> list[PairRef]:
        """The pairs of two image folders given by name; ``folder`` supplies ``calib.txt`` and ``disp/``."""
        for path in (left_dir, right_dir):
            if not path.is_dir():
                raise ReaderError(f"{path}: image folder not found")
        calib = _existing(folder / "calib.txt")
        refs = []
        for left, right in matched(left_dir, right_dir, problems):
            labels = (folder / "disp" / f"{left.stem}{s}" for s in (".pfm", ".png"))
            label = next((p for p in labels if p.exists()), None)
            refs.append(PairRef(left.stem, self.name, left, right, calib=calib, labels=(label,) if label else ()))
        return refs

    def load(self, ref: PairRef) -> EvalSample:
        sample = readers.read_plain_pair(ref.left, ref.right, ref.calib, ref.labels[0] if ref.labels else None)
        sample.fmt, sample.name = ref.fmt, ref.name
        return sample


# -------------------------------------------------------------------------------------------- KITTI
class Kitti(Layout):
    """KITTI stereo benchmarks: two image folders, all-label and non-occluded label folders, frames ``*_10``."""

    lefts: ClassVar[tuple[str, ...]]  # left image folders in order of preference
    rights: ClassVar[tuple[str, ...]]
    occ: ClassVar[str]  # all labels
    noc: ClassVar[str]  # non-occluded labels

    def detect(self, root: Path) -> bool:
        return kitti_format(root) == self.name

    def _image_dirs(self, folder: Path) -> list[tuple[Path, Path]]:
        """The (left, right) image folders of ``folder`` that exist, in order of preference."""
        found = [(folder / a, folder / b) for a, b in zip(self.lefts, self.rights, strict=True)]
        return [(a, b) for a, b in found if a.is_dir() and b.is_dir()]

    def dataset_root(self, root: Path) -> Path:
        if (root / "manifest.json").exists() and (root / "kitti").is_dir():
            return root / "kitti"  # our factory's KITTI export of the same dataset
        return root

    def list_pairs(self, folder: Path, problems: list[str]) -> list[PairRef]:
        found = self._image_dirs(folder)
        splits = [] if found else [d for d in sorted(folder.iterdir()) if d.is_dir() and self._image_dirs(d)]
        if splits:  # a folder read whole whose splits (training/, testing/, or ours: train/ val/ test/) hold the frames
            return [
                replace(ref, name=f"{split.name}/{ref.name}")
                for split in splits
                for ref in self.list_pairs(split, problems)
            ]
        if not found:
            options = " or ".join(f"{a}/{b}" for a, b in zip(self.lefts, self.rights, strict=True))
            raise ReaderError(f"{folder}: {self.name} needs image folders {options}")
        left_dir, right_dir = found[0]
        pattern = "*_10.*" if any(left_dir.glob("*_10.*")) else "*"
        refs = []
        for left, right in matched(left_dir, right_dir, problems, pattern):
            own = folder / "calib_cam_to_cam" / f"{left.stem.split('_')[0]}.txt"
            calib = own if own.exists() else folder / "calib.txt"
            labels = (folder / self.occ / left.name, folder / self.noc / left.name)
            refs.append(PairRef(left.stem, self.name, left, right, calib=_existing(calib), labels=labels))
        return refs

    def load(self, ref: PairRef) -> EvalSample:
        occ, noc = ref.labels
        sample = readers.read_kitti(ref.left, ref.right, occ, noc, ref.fmt, ref.calib or Path("-"))
        sample.name = ref.name
        return sample


@register
class Kitti2015(Kitti):
    name = "kitti2015"
    lefts, rights, occ, noc = ("image_2", "image_0"), ("image_3", "image_1"), "disp_occ_0", "disp_noc_0"


@register
class Kitti2012(Kitti):
    name = "kitti2012"
    lefts, rights, occ, noc = ("colored_0", "image_0"), ("colored_1", "image_1"), "disp_occ", "disp_noc"


def kitti_format(root: Path) -> str | None:
    """The KITTI layout of the first of ``root`` and its subfolders that looks like one, or None.

    A folder is KITTI by a label folder of a layout, else by that layout's first left image folder.
    """
    kittis = [layout for layout in LAYOUTS.values() if isinstance(layout, Kitti)]
    for folder in (root, *children(root)):
        for kitti in kittis:
            if (folder / kitti.occ).is_dir() or (folder / kitti.noc).is_dir():
                return kitti.name
        for kitti in kittis:
            if (folder / kitti.lefts[0]).is_dir():
                return kitti.name
    return None


# ---------------------------------------------------------------------------------------- KITTI raw
RAW_LEFT, RAW_RIGHT = "image_02", "image_03"


def raw_drives(root: Path) -> list[Path]:
    """Drive folders (holding ``image_02/data``) at the root, one or two levels below."""
    found = {p.parent.parent for depth in ("", "*/", "*/*/") for p in root.glob(f"{depth}{RAW_LEFT}/data")}
    return sorted(found)


@register
class KittiRaw(Folders):
    """KITTI raw drives: ``image_02/data`` and ``image_03/data`` matched by frame, no labels."""

    name = "kitti_raw"

    def detect(self, root: Path) -> bool:
        return bool(raw_drives(root))

    def list_pairs(self, folder: Path, problems: list[str]) -> list[PairRef]:
        refs = []
        for drive in raw_drives(folder):
            calib = _existing(drive.parent / "calib_cam_to_cam.txt")
            right_dir = drive / RAW_RIGHT / "data"
            if not right_dir.is_dir():
                problems.append(f"{drive}: {RAW_LEFT}/data has no partner {RAW_RIGHT}/data")
                continue
            for left, right in matched(drive / RAW_LEFT / "data", right_dir, problems):
                refs.append(PairRef(f"{drive.name}/{left.stem}", self.name, left, right, calib=calib))
        return refs


# ------------------------------------------------------------------------------------------- last
@register
class Middlebury2014(SampleFolders):
    """Middlebury 2014 scenes (and MiddEval3): any folder of ``im0``/``im1`` samples that is not ours."""

    name = "middlebury2014"

    def detect_sample(self, sample: Path) -> bool:
        return True

    def load(self, ref: PairRef) -> EvalSample:
        return readers.read_middlebury(ref.folder)


__all__ = ["LAYOUTS", "Layout", "PairRef", "find_image", "matched", "register", "sample_dirs"]

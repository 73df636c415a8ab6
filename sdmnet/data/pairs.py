"""Find the stereo pairs of a folder in every layout the tools read: one discovery for train, eval and predict.

The layouts and how each is recognised are in :mod:`sdmnet.data.layouts` (``--format`` names one instead of
detecting it). A dataset folder may hold splits (``train``, ``val``, ``test`` and their KITTI / MiddEval3
names); a folder without them is read whole, but never another split in place of the one asked for.
:attr:`Discovery.split` says which: scoring a checkpoint on a folder read whole is refused unless asked for
(``--allow-seen``, :func:`sdmnet.evaluation.scoring.check_unseen`), and the outputs record ``held_out``.

Images may be PNG or JPEG (also TIFF, BMP, PGM/PPM), 8 or 16 bit, grey or colour (converted to grey with
OpenCV's luma weights). Discovery reads only file names and image headers (:mod:`sdmnet.data.headers`), so
listing thousands of pairs costs milliseconds per pair and no image memory. A pair whose views differ in size,
an image that cannot be read or a name without its partner stops with one line naming the file; with
``skip_bad`` such pairs are left out, each logged, and counted in :attr:`Discovery.skipped`. A header can be whole
while the pixels after it are cut short, so ``skip_bad`` also reads every pair once whole: both views, and the
labels, masks and calibration beside them where the caller reads those (a full read, only when asked for). A pair
whose label is cut short or of another size is then left out of scoring too; the training pairs, which read no
labels, keep it (``predict`` checks the calibration and vessel label it reads itself,
:func:`sdmnet.reconstruction.jobs.readable_jobs`). Without ``skip_bad`` such a file stops the command when it is read.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from phantom.common.config import DatasetError, check_flags
from phantom.common.files import MANIFEST_FILE, given_path
from render.formats import FormatError
from render.formats.manifest import read_manifest
from sdmnet.data.headers import IMAGE_SUFFIXES, image_header
from sdmnet.data.layouts import LAYOUTS, Folders, PairRef, sample_dirs
from sdmnet.data.readers import ReaderError

log = logging.getLogger(__name__)

FORMATS = tuple(LAYOUTS)  # the layout names, in detection order (the choices of --format)
SPLIT_ALIASES = {
    "train": ("train", "training", "trainingQ", "trainingH", "trainingF"),
    "test": ("test", "testing", "testQ", "testH", "testF"),
    "val": ("val", "validation"),
}


@dataclass
class Discovery:
    """The result of :func:`find_pairs`: the pairs in name order, the layout, and what was left out.

    ``split`` is the split asked for when a split folder of that name (or alias) was read, and ``""`` when the
    folder was read whole (no split folders, ``split=""``, or ``--left``/``--right``): then nothing marks these
    pairs as held out from any other use of the folder (:attr:`held_out`).
    """

    pairs: list[PairRef]
    fmt: str
    root: Path
    skipped: list[str] = field(default_factory=list)
    split: str = ""

    def __len__(self) -> int:
        return len(self.pairs)

    @property
    def held_out(self) -> bool:
        """Whether the pairs came from a real split folder (a folder read whole holds every pair of it)."""
        return bool(self.split)


def as_path(value: object, name: str) -> Path:
    """``value`` as a :class:`~pathlib.Path` if it is a str or a path, else one :class:`ReaderError` line (the
    empty string, which names the working folder, too: :func:`phantom.common.files.given_path`)."""
    if not isinstance(value, str | Path):
        raise ReaderError(f"{name} = {value!r}: allowed: a path (str or pathlib.Path)")
    return given_path(value, name, "a folder path")


def check_folder(root: Path) -> None:
    """Refuse, in one line, a dataset path that is missing or a file (a file says so: an image or a zip, say)."""
    if root.is_file():
        raise ReaderError(f"{root}: is a file, not a dataset folder; allowed: a folder of stereo pairs in any layout")
    if not root.is_dir():
        raise ReaderError(f"{root}: dataset folder not found")


def detect_format(root: str | Path) -> str:
    """Name the layout of a folder (see :mod:`sdmnet.data.layouts`); a one-line error if none fits."""
    root = as_path(root, "root")
    check_folder(root)
    for layout in LAYOUTS.values():
        if layout.detect(root):
            return layout.name
    for sample in sample_dirs(root)[:1]:
        for layout in LAYOUTS.values():
            if layout.detect_sample(sample):
                return layout.name
    raise ReaderError(
        f"{root}: no pair found, no known stereo layout (looked for left/ and right/ folders, manifest.json, "
        "KITTI image_2 or colored_0 folders, KITTI raw image_02/data, im0.png + im1.png folders); pass --left and "
        "--right, or --format"
    )


def check_split(split: object) -> str:
    """``split`` if it is a str, else one :class:`ReaderError` line: a number failed inside the path joins, and
    None was looked for as a folder named 'None'."""
    if not isinstance(split, str):
        raise ReaderError(
            f"split = {split!r}: allowed: a split name such as 'test' (a str: train, val, test or a folder name), "
            "or '' for the whole folder"
        )
    return split


def warn_forced_layout(root: Path, fmt: str) -> None:
    """Log a warning where a layout was named (``--format``, ``fmt``) and ``root`` is detected as another: ours read
    as Middlebury reads no vessel masks, so the vessel figure went missing without a word. Once per folder and
    layout in a process (a command lists one folder several times). A layout that finds its own folder inside
    ``root`` (our factory's ``kitti/`` export, read with ``--format kitti2015``) is what was meant: no warning."""
    if (root, fmt) in _WARNED_LAYOUTS or (fmt in LAYOUTS and LAYOUTS[fmt].dataset_root(root) != root):
        return
    try:
        detected = detect_format(root)
    except ReaderError:
        return
    if detected == fmt:
        return
    _WARNED_LAYOUTS.add((root, fmt))
    lost = " (its vessel masks are not read, so no vessel figure is scored)" if detected == "veinstereo" else ""
    log.warning("%s is laid out as %s but is read as %s, as asked%s", root, detected, fmt, lost)


_WARNED_LAYOUTS: set[tuple[Path, str]] = set()


def split_dir(root: str | Path, split: str) -> Path:
    """The folder of ``split`` under ``root`` (``test`` also finds KITTI's ``testing``); ``root`` if none (a folder
    without splits is read whole, :func:`find_pairs`)."""
    root = as_path(root, "root")
    check_split(split)
    for name in SPLIT_ALIASES.get(split, (split,)):
        if name and (root / name).is_dir():
            return root / name
    return root


def has_split(root: str | Path, split: str) -> bool:
    """Whether ``root`` holds a folder for ``split`` (or its alias)."""
    return split_dir(Path(root), split) != Path(root)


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


def _check_pixels(refs: list[PairRef], problems: list[str], labels: bool) -> list[PairRef]:
    """Read every pair (both views; with ``labels`` also the labels, masks and calibration); keep the pairs that
    read (a truncated file's header may be whole, and a label may be cut short or of another size)."""
    kept = []
    for ref in refs:
        try:
            ref.load() if labels else ref.load_images()
        except (FormatError, ReaderError) as exc:
            problems.append(str(exc))
            continue
        kept.append(ref)
    return kept


def planned_samples(root: Path, split: str) -> int | None:
    """How many samples of ``split`` our factory's ``manifest.json`` in ``root`` plans; None without one (or for a
    shard's manifest, which plans only its share; an unreadable manifest is ``vein-factory validate``'s to report).
    """
    if not (root / MANIFEST_FILE).is_file():
        return None
    try:
        manifest = read_manifest(root / MANIFEST_FILE)
    except DatasetError:
        return None
    if manifest.get("shard"):
        return None
    names = SPLIT_ALIASES.get(split, (split,))
    return sum(1 for entry in manifest["samples"] if isinstance(entry, dict) and entry.get("split") in names)


def find_pairs(
    root: str | Path | None = None,
    split: str = "train",
    fmt: str | None = None,
    *,
    left: str | Path | None = None,
    right: str | Path | None = None,
    skip_bad: bool = False,
    labels: bool = True,
    whole: bool = True,
    skip_hint: bool = True,
) -> Discovery:
    """The stereo pairs of one split of a folder, in name order, not read yet.

    Args:
        root: the dataset folder (any layout of :mod:`sdmnet.data.layouts`); may be None with ``left`` and ``right``.
        split: ``train``, ``val``, ``test`` (or a folder name under ``root``); a folder without that split is
            read whole.
        fmt: one of :data:`FORMATS` (the layouts), or None to detect it; one that is not the layout detected is
            read as asked, with a warning naming the folder's own (:func:`warn_forced_layout`).
        left, right: two image folders matched by file name (the ``folders`` layout); ``root`` then only
            supplies ``calib.txt`` and ``disp/`` if given.
        skip_bad: leave out (and log) pairs with a problem instead of stopping at the first; every pair is then
            read once whole here (views, labels, masks, calibration), so that a truncated file is found too.
        labels: whether the caller reads the labels, masks and calibration (scoring, validation); False (``predict``,
            the training pairs) reads only the views under ``skip_bad``, so that a label nobody reads skips nothing.
        whole: whether ``split=""`` may read a folder that has split folders whole (``predict``); False (scoring)
            refuses it, so that no split's pairs are scored beside another's (training's and tuning's among them).
        skip_hint: whether the error on a bad pair says that ``--skip-bad`` leaves such pairs out; False for the
            callers whose command has no ``--skip-bad`` (the experiments, the loader bench), so that the one line
            never names an option the command lacks.

    Returns:
        The :class:`Discovery` (``pairs`` each with its (H, W) from the headers; ``split`` the split read, ``""``
        for a folder read whole).

    Raises:
        ReaderError: no folder, an unknown layout, or no pair found (one line naming the folder).
        FormatError: without ``skip_bad``, the first bad pair (one line naming the file).
    """
    check_split(split)
    # bools only: whole="no" is truthy and would read the splits of a folder together
    check_flags({"skip_bad": skip_bad, "labels": labels, "whole": whole, "skip_hint": skip_hint}, ReaderError)
    if (left is None) != (right is None):
        raise ReaderError("give both --left and --right (two folders of images matched by file name)")
    problems: list[str] = []
    read = ""  # the split folder read; "" = the folder read whole
    if left is not None:
        left, right = as_path(left, "left"), as_path(right, "right")
        base = as_path(root, "root") if root is not None else left.parent
        folder, fmt = base, "folders"
        refs = Folders().list_dirs(base, left, right, problems)
    else:
        if root is None:
            raise ReaderError("give a dataset folder (--data) or --left and --right")
        root = as_path(root, "root")
        check_folder(root)
        if fmt and fmt not in LAYOUTS:
            raise ReaderError(f"{root}: unknown format {fmt!r}; allowed: {', '.join(LAYOUTS)}")
        if fmt:
            warn_forced_layout(root, fmt)
        fmt = fmt or detect_format(root)
        layout = LAYOUTS[fmt]
        root = layout.dataset_root(root)
        folder = split_dir(root, split)
        present = [name for names in SPLIT_ALIASES.values() for name in names if (root / name).is_dir()]
        if not whole and split in ("", ".") and present:
            raise ReaderError(
                f"{root}: --split {split!r} would score its {', '.join(present)} folders together; "
                "allowed: one split (train, val, test)"
            )
        if folder == root and split not in ("", ".", *SPLIT_ALIASES):
            raise ReaderError(f"{root}: no '{split}' folder; allowed: train, val, test (or a folder name under {root})")
        planned = planned_samples(root, split) if fmt == "veinstereo" and split not in ("", ".") else None
        if folder == root and split not in ("", "."):
            if planned:
                raise ReaderError(
                    f"{root}: no '{split}' sample yet, of {planned} planned: the dataset is unfinished (run the same "
                    "vein-factory dataset command again to finish it)"
                )
            if present:  # never read another split in place of the one asked for
                raise ReaderError(f"{root}: no '{split}' split (it has {', '.join(present)})")
            log.info("%s has no '%s' folder: reading the whole folder", root, split)
        read = split if folder != root else ""
        refs = layout.list_pairs(folder, problems)
        if planned and len(refs) < planned:
            log.warning(
                "%s: the dataset is unfinished: %d of the %d planned '%s' samples are there, and only they are read "
                "(run the same vein-factory dataset command again to finish it)",
                root,
                len(refs),
                planned,
                split,
            )
    refs = _check_sizes(refs, problems)
    if skip_bad:
        refs = _check_pixels(refs, problems, labels)
    if problems and not skip_bad:
        more = f" ({len(problems) - 1} more problems)" if len(problems) > 1 else ""
        hint = "; --skip-bad leaves such pairs out and goes on" if skip_hint else ""
        raise FormatError(f"{problems[0]}{more}{hint}")
    for problem in problems:
        log.warning("skipped: %s", problem)
    if problems:
        log.warning("skipped %d bad pairs or files in %s, kept %d pairs", len(problems), folder, len(refs))
    if not refs and fmt == "folders" and left is not None:
        raise ReaderError(
            f"{left} and {right}: no images matched by file name (both folders hold none, or none in common)"
        )
    if not refs:
        raise ReaderError(f"{folder}: no {fmt} stereo pairs found for split '{split}'")
    return Discovery(refs, fmt, folder, problems, read)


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

"""Read stereo samples with labels for scoring: our datasets, KITTI 2012/2015, Middlebury 2014, plain pairs.

:mod:`sdmnet.data.pairs` finds the pairs of a folder (every layout); this module reads one.

Each benchmark keeps its own validity rules, turned here into one common form (:class:`EvalSample`): grey
images in [0, 1], a disparity label with inf where there is none, and the evaluation masks of
:func:`sdmnet.data.masks.label_masks`.

- ``veinstereo`` (ours): ``DIR/{train,val,test}/NNNNN/`` Middlebury-layout samples read with
  :func:`render.formats.load_sample`; masks all (finite label), nocc (``mask0nocc == 255``), vessel
  (``vessel0 > 0``).
- ``kitti2015``: ``image_2``/``image_3`` (or ``image_0``/``image_1``), ``disp_occ_0``/``disp_noc_0`` uint16 PNG
  of disparity * 256, 0 = no label; all = ``disp_occ > 0``, nocc = ``disp_noc > 0``. Frames ``*_10.png``.
- ``kitti2012``: ``colored_0``/``colored_1`` (or ``image_0``/``image_1``), ``disp_occ``/``disp_noc``, same rules.
- ``middlebury2014``: one folder per scene with ``im0.png``, ``im1.png``, ``calib.txt``, ``disp0GT.pfm`` (MiddEval3)
  or ``disp0.pfm`` (inf = no label) and optionally ``mask0nocc.png`` (255 = not occluded).

KITTI calibration comes from ``calib_cam_to_cam/NNNNNN.txt`` (``P_rect_02/03``) when present (the scene-flow
calib download, and our KITTI export), else a ``calib.txt`` beside the image folders; without either, depth
figures are skipped.

Every calibration read here is checked the way ``sdmnet predict`` checks it: values in the ranges of
:data:`render.formats.calib.CALIB_LIMITS` (finite, focal length and baseline > 0) and, for a Middlebury
``calib.txt``, a width x height equal to the images' (:func:`check_calib_size`), each failure one line.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phantom.common.config import UserError
from render.formats import (
    Calib,
    FormatError,
    check_disparity_span,
    check_label,
    check_plane,
    image_to_float,
    load_sample,
    read_calib,
    read_pfm,
    read_png,
)
from render.formats.calib import CALIB_LIMITS, check_calib_size, check_intrinsics
from render.formats.images import check_bit_depths
from render.formats.kitti import read_kitti_disparity
from sdmnet.data.masks import label_masks

log = logging.getLogger(__name__)


class ReaderError(UserError, ValueError):
    """A dataset folder that cannot be read, worded as one line naming the folder."""


@dataclass
class EvalSample:
    """One stereo sample in the common evaluation form.

    Attributes:
        name: sample name (folder or KITTI frame name).
        left, right: (H, W) float32 grey images in [0, 1].
        calib: the Middlebury calibration, or None (KITTI).
        disp: (H, W) float32 left-view label in px, inf where there is none; None without labels.
        masks: evaluation masks (``all``, ``nocc``, ``vessel`` where the format has them), (H, W) bool.
        vessel: (H, W) vessel ids (0 = background) or None.
        path: the sample folder (or the left image for KITTI).
        fmt: the format name.
    """

    name: str
    left: np.ndarray
    right: np.ndarray
    calib: Calib | None
    disp: np.ndarray | None
    masks: dict[str, np.ndarray] = field(default_factory=dict)
    vessel: np.ndarray | None = None
    path: Path = Path(".")
    fmt: str = "veinstereo"


def eval_samples(samples: object, where: str) -> list[EvalSample]:
    """``samples`` as a list of :class:`EvalSample`, or one :class:`ReaderError` line naming the first that is not
    one (a ``render.formats.Sample``, whose views are ``im0``/``im1``, failed with AttributeError 'disp')."""
    if samples is None or isinstance(samples, str | Path | EvalSample) or not isinstance(samples, Iterable):
        raise ReaderError(f"{where}: samples = {samples!r}: allowed: a sequence of EvalSample")
    listed = list(samples)
    for i, sample in enumerate(listed):
        if not isinstance(sample, EvalSample):
            kind = f"{type(sample).__module__}.{type(sample).__qualname__}"
            raise ReaderError(
                f"{where}: samples[{i}] is a {kind}; allowed: sdmnet.data.readers.EvalSample, as "
                "find_pairs(data, 'val').pairs[k].load() or sdmnet.data.readers.read_ours(folder) give it"
            )
    return listed


# ------------------------------------------------------------------------------------------- images
def _grey(image: np.ndarray, where: Path | str) -> np.ndarray:
    """A decoded 8/16-bit grey or colour image (or a float one in [0, 1]) as (H, W) float32 grey in [0, 1] (colour
    by OpenCV's luma weights); another kind is one line naming ``where`` (:func:`image_to_float`)."""
    import cv2

    if image.ndim == 3:
        image = cv2.cvtColor(image[..., :3], cv2.COLOR_RGB2GRAY)
    return image_to_float(image, where)


def read_grey(path: Path) -> np.ndarray:
    """An 8/16-bit grey or colour PNG as (H, W) float32 grey in [0, 1] (colour by OpenCV's luma weights)."""
    return _grey(read_png(path), path)


def check_pair(left: np.ndarray, right: np.ndarray, where: Path | str) -> None:
    """Raise a one-line :class:`FormatError` if the two views differ in size."""
    if left.shape != right.shape:
        raise FormatError(f"{where}: left image {left.shape[::-1]} and right image {right.shape[::-1]} differ in size")


def read_views(left: Path, right: Path, where: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """Both views of a pair as (H, W) float32 grey in [0, 1], of one size and one bit depth
    (:func:`render.formats.images.check_bit_depths`).

    Raises:
        FormatError: a view that cannot be read, views of two sizes or two bit depths (one line naming ``where``).
    """
    raw = read_png(left), read_png(right)
    views = _grey(raw[0], left), _grey(raw[1], right)
    check_pair(*views, where)
    check_bit_depths(*raw, where, ("left image", f"right image {Path(right).name}"))
    return views


KITTI_PROJECTIONS = (("P_rect_02", "P_rect_03"), ("P_rect_00", "P_rect_01"))
"""The (left, right) projection-matrix keys of a KITTI ``calib_cam_to_cam`` file, in order of preference."""


def read_kitti_calib(path: Path, width: int, height: int) -> Calib:
    """A Middlebury :class:`Calib` from KITTI's ``calib_cam_to_cam`` (``P_rect_02/03`` or ``00/01``, metres).

    ``P_rect_0i = K_i [I | -t_i]``: the baseline is ``(P_left[0, 3] - P_right[0, 3]) / f`` and
    ``doffs = cx_right - cx_left``. KITTI gives no search range, so ``ndisp`` is 0 (the matcher's default).

    Raises:
        FormatError: no usable pair of ``P_rect_`` lines, a non-finite entry, or a focal length, baseline or
            doffs outside :data:`render.formats.calib.CALIB_LIMITS` (one line naming the file and the key).
    """
    values: dict[str, np.ndarray] = {}
    for line in path.read_text(errors="replace").splitlines():
        key, _, rest = line.partition(":")
        try:
            values[key.strip()] = np.array([float(v) for v in rest.split()])
        except ValueError:
            continue
    for left_key, right_key in KITTI_PROJECTIONS:
        if values.get(left_key, np.empty(0)).size == 12 and values.get(right_key, np.empty(0)).size == 12:
            p0, p1 = values[left_key].reshape(3, 4), values[right_key].reshape(3, 4)
            break
    else:
        raise FormatError(
            f"{path}: KITTI calib needs lines P_rect_02 and P_rect_03 (or P_rect_00 and P_rect_01), "
            "12 numbers each (a Middlebury calib.txt needs cam0=, cam1=, doffs=, baseline=, width=, height=)"
        )
    for key, p in ((left_key, p0), (right_key, p1)):
        shown = " ".join(f"{v:g}" for v in p.ravel())
        if not np.isfinite(p).all():
            raise FormatError(
                f"{path}: {key} = {shown} has an entry that is not a finite number; allowed: 12 finite numbers"
            )
        check_intrinsics(path, key, p[:, :3], shown)
    focal = p0[0, 0]
    doffs = CALIB_LIMITS["doffs"].check(path, f"doffs ({right_key} cx - {left_key} cx)", float(p1[0, 2] - p0[0, 2]))
    baseline = CALIB_LIMITS["baseline"].check(
        path,
        f"baseline in mm (1000 * ({left_key} tx - {right_key} tx) / fx)",
        float((p0[0, 3] - p1[0, 3]) / focal * 1000.0),
    )
    return Calib(
        cam0=p0[:, :3].copy(),
        cam1=p1[:, :3].copy(),
        doffs=doffs,
        baseline_mm=baseline,
        width=width,
        height=height,
        ndisp=0,
    )


def read_ours(folder: str | Path) -> EvalSample:
    """One of our samples (``render.formats`` layout) in the common form."""
    folder = Path(folder)
    sample = load_sample(folder)
    check_calib_size(sample.calib, sample.im0.shape, folder / "calib.txt")
    disp = None if sample.disp0 is None else np.where(np.isfinite(sample.disp0), sample.disp0, np.inf)
    masks = {} if disp is None else label_masks(disp, mask_nocc=sample.mask0nocc, vessel=sample.vessel0)
    return EvalSample(
        name=folder.name,
        left=sample.im0,
        right=sample.im1,
        calib=sample.calib,
        disp=None if disp is None else disp.astype(np.float32),
        masks=masks,
        vessel=sample.vessel0,
        path=folder,
        fmt="veinstereo",
    )


def read_middlebury(folder: Path) -> EvalSample:
    """A Middlebury 2014 scene folder (MiddEval3 ``disp0GT.pfm`` or full-size ``disp0.pfm``)."""
    left, right = read_views(folder / "im0.png", folder / "im1.png", folder)
    calib = read_calib(folder / "calib.txt")
    check_calib_size(calib, left.shape, folder / "calib.txt")
    disp = None
    for name in ("disp0GT.pfm", "disp0.pfm"):
        if (folder / name).exists():
            disp = check_disparity_span(check_label(read_pfm(folder / name), folder / name), folder / name)
            break
    masks: dict[str, np.ndarray] = {}
    if disp is not None:
        if disp.shape != left.shape:
            raise FormatError(f"{folder}: disparity {disp.shape[::-1]} and im0.png {left.shape[::-1]} differ in size")
        disp = np.where(np.isfinite(disp), disp, np.inf).astype(np.float32)
        mask_file = folder / "mask0nocc.png"
        mask = check_plane(read_png(mask_file), mask_file, left.shape) if mask_file.exists() else None
        masks = label_masks(disp, mask_nocc=mask)
    return EvalSample(folder.name, left, right, calib, disp, masks, None, folder, "middlebury2014")


def read_kitti(left: Path, right: Path, occ: Path, noc: Path, fmt: str, calib: Path) -> EvalSample:
    """One KITTI frame: images, ``disp_occ`` (all labels) and ``disp_noc`` (non-occluded) if present."""
    im0, im1 = read_views(left, right, left)
    disp = read_kitti_disparity(occ) if occ.exists() else None
    masks: dict[str, np.ndarray] = {}
    if disp is not None:
        if disp.shape != im0.shape:
            raise FormatError(f"{occ}: disparity {disp.shape[::-1]} and image {im0.shape[::-1]} differ in size")
        nocc = np.isfinite(read_kitti_disparity(noc)) if noc.exists() else None
        if nocc is not None and nocc.shape != im0.shape:
            raise FormatError(f"{noc}: disparity {nocc.shape[::-1]} and image {im0.shape[::-1]} differ in size")
        masks = label_masks(disp, nocc_bool=nocc)
    cal = read_any_calib(calib, im0.shape) if calib.exists() else None
    return EvalSample(left.stem, im0, im1, cal, disp, masks, None, left, fmt)


def read_any_calib(path: Path, shape: tuple[int, int]) -> Calib:
    """A KITTI ``calib_cam_to_cam`` file or else a Middlebury ``calib.txt``, checked against the images' size.

    A file is KITTI's when it has ``P_rect_`` lines, lies under a ``calib_cam_to_cam`` name, or has
    ``key: values`` lines and no ``key=value`` one (so a KITTI file without the projections is told which
    KITTI keys it needs, not Middlebury's).

    Args:
        path: the calibration file.
        shape: (H, W) of the images (KITTI files do not hold it; a Middlebury one must match it).

    Raises:
        FormatError: a missing or unreadable file, a value out of range, or a Middlebury width x height other
            than the images' (:func:`check_calib_size`), in one line.
    """
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except OSError as exc:
        raise FormatError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    lines = [line for line in text.splitlines() if line.strip()]
    kitti = (
        "P_rect_" in text
        or "calib_cam_to_cam" in (path.name, path.stem, path.parent.name)
        or (any(":" in line for line in lines) and not any("=" in line for line in lines))
    )
    if kitti:
        return read_kitti_calib(path, shape[1], shape[0])
    calib = read_calib(path)
    check_calib_size(calib, shape, path)
    return calib


def read_plain_pair(
    left: str | Path, right: str | Path, calib: str | Path | None, label: str | Path | None
) -> EvalSample:
    """Two image files, with a Middlebury ``calib.txt`` or KITTI ``calib_cam_to_cam.txt`` and a label if given.

    The label is a PFM in px (inf = none) or a KITTI uint16 PNG (disparity * 256, 0 = none).
    """
    left, right = Path(left), Path(right)
    calib, label = (None if v is None else Path(v) for v in (calib, label))
    im0, im1 = read_views(left, right, left)
    disp = None
    masks: dict[str, np.ndarray] = {}
    if label is not None:
        disp = read_pfm(label) if label.suffix == ".pfm" else read_kitti_disparity(label)
        if disp.shape != im0.shape:
            raise FormatError(f"{label}: disparity {disp.shape[::-1]} and image {im0.shape[::-1]} differ in size")
        disp = np.where(np.isfinite(disp), disp, np.inf).astype(np.float32)
        masks = label_masks(disp)
    cal = read_any_calib(calib, im0.shape) if calib is not None else None
    return EvalSample(left.stem, im0, im1, cal, disp, masks, None, left, "folders")


__all__ = [
    "KITTI_PROJECTIONS",
    "EvalSample",
    "ReaderError",
    "check_calib_size",
    "check_pair",
    "eval_samples",
    "read_any_calib",
    "read_grey",
    "read_kitti",
    "read_kitti_calib",
    "read_kitti_disparity",
    "read_middlebury",
    "read_ours",
    "read_plain_pair",
    "read_views",
]

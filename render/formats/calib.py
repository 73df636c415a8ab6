"""Middlebury 2014 ``calib.txt``: the :class:`Calib` of a rectified pair, read and written.

:func:`read_calib` refuses, in one line naming the file, the field, the value and the allowed range, any value
that is not a finite number or lies outside :data:`CALIB_LIMITS`. The ranges hold every calib this project
writes (``scenes/rigs.toml``: 64-512 px wide, focal 142-1138 px, baseline 50 mm, ndisp 16-160) and the real
ones with room to spare: Middlebury 2014 (full size up to ~3000 px wide, focal ~3000-7000 px, baseline up to
~200 mm, doffs up to a few hundred px, ndisp up to ~800) and KITTI (focal ~720 px, baseline ~540 mm).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phantom.common.files import atomic_write_text, given_path
from render.formats.images import FormatError, read_file_bytes

# -------------------------------------------------------------------------------------------- ranges
MAX_SIZE_PX = 16384
"""Largest width, height and ndisp (and largest |doffs|, |cx|, |cy|, |vmin|, |vmax|) in px: the cap on a rig's
image size in :class:`render.rig.RigConfig`."""
MAX_FOCAL_PX = 100_000.0
"""Largest focal length in px (Middlebury 2014 full size ~3000-7000 px, our rigs up to 4266 px at full size)."""
MAX_BASELINE_MM = 10_000.0
"""Largest baseline in mm (Middlebury 2014 up to ~200 mm, KITTI ~540 mm, our rigs 50 mm)."""


@dataclass(frozen=True)
class Limit:
    """The allowed range of one calib value: ``low <= v <= high`` (``low < v`` where ``low_open``).

    Attributes:
        low, high: the bounds.
        unit: shown after the range ("px", "mm", or "" for a count).
        low_open: the low bound itself is not allowed (focal length, baseline: must be > 0).
        integer: the value must be a whole number (sizes, ndisp, isint).
    """

    low: float
    high: float
    unit: str = "px"
    low_open: bool = False
    integer: bool = False

    def allowed(self) -> str:
        """The range as text, e.g. ``> 0 and <= 10000 mm`` or ``a whole number >= 1 and <= 16384``."""
        text = f"{'>' if self.low_open else '>='} {self.low:g} and <= {self.high:g}"
        text = f"a whole number {text}" if self.integer else text
        return f"{text} {self.unit}".rstrip()

    def check(self, where: str | Path, label: str, value: float, shown: str | None = None) -> float:
        """Return ``value`` if it is allowed, else raise a one-line :class:`FormatError`.

        Args:
            where: the file, first in the message.
            label: what the value is, e.g. ``field 'baseline'``.
            value: the number read.
            shown: the value as the file wrote it (default: ``value`` itself).
        """
        shown = f"{value:g}" if shown is None else shown
        if not math.isfinite(value):
            problem = "is not a finite number"
        elif self.integer and value != int(value):
            problem = "is not a whole number"
        elif value < self.low or (self.low_open and value == self.low) or value > self.high:
            problem = "is out of range"
        else:
            return value
        raise FormatError(f"{where}: {label} = {shown} {problem}; allowed: {self.allowed()}")


CALIB_LIMITS: dict[str, Limit] = {
    "focal": Limit(0.0, MAX_FOCAL_PX, low_open=True),  # fx and fy of cam0 and cam1
    "principal": Limit(-MAX_SIZE_PX, MAX_SIZE_PX),  # cx and cy of cam0 and cam1
    "doffs": Limit(-MAX_SIZE_PX, MAX_SIZE_PX),
    "baseline": Limit(0.0, MAX_BASELINE_MM, unit="mm", low_open=True),
    "width": Limit(1, MAX_SIZE_PX, integer=True),
    "height": Limit(1, MAX_SIZE_PX, integer=True),
    "ndisp": Limit(1, MAX_SIZE_PX, integer=True),
    "isint": Limit(0, 1, unit="", integer=True),
    "vmin": Limit(-MAX_SIZE_PX, MAX_SIZE_PX),
    "vmax": Limit(-MAX_SIZE_PX, MAX_SIZE_PX),
    "dyavg": Limit(0.0, MAX_SIZE_PX),
    "dymax": Limit(0.0, MAX_SIZE_PX),
}
"""The allowed range of each ``calib.txt`` field (``focal``/``principal``: the entries of ``cam0`` and ``cam1``)."""


# --------------------------------------------------------------------------------------------- calib
@dataclass(frozen=True)
class Calib:
    """Middlebury 2014 calibration of a rectified pair (intrinsics in px, baseline in mm).

    ``cam0`` and ``cam1`` are the 3x3 intrinsic matrices; pixel (i, j) has its centre at (i, j).
    ``doffs = cx1 - cx0``, so ``Z = focal_px * baseline_mm / (d + doffs)``. ``dyavg`` and ``dymax`` are the mean
    and largest vertical offset in px between corresponding points (non-zero only where a refracting plate bends
    the rays slightly out of the epipolar plane).
    """

    cam0: np.ndarray
    cam1: np.ndarray
    doffs: float
    baseline_mm: float
    width: int
    height: int
    ndisp: int
    vmin: float = 0.0
    vmax: float = 0.0
    isint: int = 0
    dyavg: float = 0.0
    dymax: float = 0.0
    extra: dict[str, str] = field(default_factory=dict)

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (fx of the left camera)."""
        return float(self.cam0[0, 0])

    def depth_from_disparity(self, disparity: np.ndarray) -> np.ndarray:
        """Z in mm for a disparity map in px; inf where the disparity is not finite or ``d + doffs <= 0``."""
        disparity = np.asarray(disparity, dtype=np.float64)
        denom = disparity + self.doffs
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(np.isfinite(denom) & (denom > 0), self.focal_px * self.baseline_mm / denom, np.inf)
        return depth

    def disparity_from_depth(self, depth_mm: np.ndarray) -> np.ndarray:
        """Disparity in px for Z in mm; inf where Z is not finite or not positive."""
        depth_mm = np.asarray(depth_mm, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            disp = np.where(
                np.isfinite(depth_mm) & (depth_mm > 0),
                self.focal_px * self.baseline_mm / depth_mm - self.doffs,
                np.inf,
            )
        return disp


def _matrix_text(matrix: np.ndarray) -> str:
    rows = ["{:.6f} {:.6f} {:.6f}".format(*row) for row in np.asarray(matrix, dtype=float)]
    return "[" + "; ".join(rows) + "]"


CALIB_FIELDS = (
    "cam0",
    "cam1",
    "doffs",
    "baseline",
    "width",
    "height",
    "ndisp",
    "isint",
    "vmin",
    "vmax",
    "dyavg",
    "dymax",
)
"""The Middlebury 2014 fields, in the order :func:`write_calib` writes them; any other key is ``Calib.extra``."""


def write_calib(path: str | Path, calib: Calib) -> Path:
    """Write ``calib.txt`` with every Middlebury 2014 field (plus any ``extra`` key=value lines), atomically.

    Nothing is written for a calib that :func:`read_calib` would refuse or read back otherwise; each is one
    :class:`FormatError` line naming the file, the field and the allowed range. The values are checked against
    :data:`CALIB_LIMITS`, and the text is read back with the reader's own checks (a baseline of 1e-9 mm is written
    as 0.000000). An ``extra`` key must be a str that is no field's name (it would replace that field on
    reading), holds no ``=`` and no line break, and its str value no line break (either would add lines of its
    own) and no spaces at its ends (the reader strips them). ``ndisp = 0`` (no search range given, what
    :func:`read_calib` returns for a file without the line, e.g. one made from KITTI's) writes no ``ndisp`` line.
    """
    given_path(path, "path", "a calib.txt path")
    where = f"{path} (not written)"
    text = _calib_text(calib, where)
    back = parse_calib(text, where)
    changed = [key for key in calib.extra if back.extra.get(key) != calib.extra[key]]
    if changed:  # every way found to change an extra line is refused above; this guards against the rest
        raise FormatError(f"{where}: extra key {changed[0]!r} would read back as {back.extra.get(changed[0])!r}")
    return atomic_write_text(path, text)


def _calib_text(calib: Calib, where: str) -> str:
    """The text of ``calib.txt``, once every value is one the reader takes (see :func:`write_calib`)."""
    if not isinstance(calib, Calib):
        raise FormatError(f"{where}: calib = {calib!r}: allowed: a render.formats.Calib")
    for key in ("cam0", "cam1"):
        value = getattr(calib, key)
        try:
            matrix = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            matrix = None
        if matrix is None or matrix.shape != (3, 3):
            got = f"{type(value).__name__}" if matrix is None else f"shape {matrix.shape}"
            raise FormatError(f"{where}: field '{key}' is not a 3x3 matrix ({got}); allowed: a 3x3 of numbers")
        check_intrinsics(where, key, matrix)
    scalars = {
        "doffs": calib.doffs,
        "baseline": calib.baseline_mm,
        "width": calib.width,
        "height": calib.height,
        "ndisp": calib.ndisp,
        "isint": calib.isint,
        "vmin": calib.vmin,
        "vmax": calib.vmax,
        "dyavg": calib.dyavg,
        "dymax": calib.dymax,
    }
    if calib.ndisp == 0 and not isinstance(calib.ndisp, bool):  # no search range (a KITTI calib): no line
        del scalars["ndisp"]
    for key, value in scalars.items():
        limit = CALIB_LIMITS[key]
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise FormatError(f"{where}: field '{key}' = {value!r} is not a number; allowed: {limit.allowed()}")
        limit.check(where, f"field '{key}'", float(value))
    if calib.vmin > calib.vmax:
        raise FormatError(
            f"{where}: field 'vmin' = {calib.vmin:g} is above field 'vmax' = {calib.vmax:g}; allowed: vmin <= vmax"
        )
    _check_extra(calib.extra, where)
    lines = [
        f"cam0={_matrix_text(calib.cam0)}",
        f"cam1={_matrix_text(calib.cam1)}",
        f"doffs={calib.doffs:.6f}",
        f"baseline={calib.baseline_mm:.6f}",
        f"width={calib.width}",
        f"height={calib.height}",
        *([f"ndisp={calib.ndisp}"] if "ndisp" in scalars else []),
        f"isint={calib.isint}",
        f"vmin={calib.vmin:.6f}",
        f"vmax={calib.vmax:.6f}",
        f"dyavg={calib.dyavg:.6f}",
        f"dymax={calib.dymax:.6f}",
    ]
    lines += [f"{key}={value}" for key, value in calib.extra.items()]
    return "\n".join(lines) + "\n"


def _check_extra(extra: object, where: str) -> None:
    """Refuse an ``extra`` line that would not read back as itself (see :func:`write_calib`)."""
    if not isinstance(extra, dict):
        raise FormatError(f"{where}: extra = {extra!r}: allowed: a dict of str keys and str values")
    for key, value in extra.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise FormatError(f"{where}: extra {key!r}: {value!r}: allowed: a str key and a str value")
        if key in CALIB_FIELDS:
            raise FormatError(
                f"{where}: extra key {key!r} is a Middlebury field (it would replace the field when read); allowed: "
                f"a key other than {', '.join(CALIB_FIELDS)}"
            )
        if not key or "=" in key or key.splitlines() != [key] or key != key.strip():
            raise FormatError(
                f"{where}: extra key {key!r}: allowed: a non-empty key without '=', line breaks or spaces at its ends"
            )
        if value.splitlines() not in ([value], []) or value != value.strip():
            raise FormatError(
                f"{where}: extra key {key!r} = {value!r}: allowed: a value without line breaks or spaces at its ends"
            )


def check_calib_size(calib: Calib | None, shape: tuple[int, int], where: str | Path | None) -> None:
    """Refuse in one line a calib whose width x height is not the images' (H, W), or whose ``ndisp`` is wider than
    the images (no disparity of the width or more has a partner pixel); None (no calib) passes.

    A calib of another size has another focal length and principal point in px, so depth and points from it
    would be wrong without any sign; :func:`render.formats.load_sample` and the ``sdmnet`` readers refuse it.
    """
    if calib is not None and (calib.width, calib.height) != (shape[1], shape[0]):
        raise FormatError(
            f"{where}: width x height = {calib.width} x {calib.height} but the images are "
            f"{shape[1]} x {shape[0]} (rescaled images need a rescaled calib)"
        )
    if calib is not None and calib.ndisp > shape[1]:  # a matcher would search (and pad) that far
        raise FormatError(
            f"{where}: ndisp = {calib.ndisp} exceeds the images' width {shape[1]} px; allowed: at most the width"
        )


def check_intrinsics(where: str | Path, key: str, matrix: np.ndarray, shown: str | None = None) -> np.ndarray:
    """Return a 3x3 intrinsic matrix whose entries are finite with focal lengths and principal point in range.

    Args:
        where: the file, first in the message.
        key: the matrix's name in the file (``cam0``, ``P_rect_02``).
        matrix: the 3x3 matrix read (or the 3x3 left block of a projection matrix).
        shown: the matrix as the file wrote it, for the message (default: the numbers read).

    Raises:
        FormatError: a non-finite entry, or fx, fy, cx or cy out of :data:`CALIB_LIMITS`, in one line.
    """
    if not np.isfinite(matrix).all():
        text = shown if shown is not None else _matrix_text(matrix)
        raise FormatError(
            f"{where}: field '{key}' = {text} has an entry that is not a finite number; allowed: finite numbers"
        )
    for name, (row, col), limit in (
        ("fx", (0, 0), "focal"),
        ("fy", (1, 1), "focal"),
        ("cx", (0, 2), "principal"),
        ("cy", (1, 2), "principal"),
    ):
        CALIB_LIMITS[limit].check(where, f"field '{key}' {name}", float(matrix[row, col]))
    return matrix


def read_calib(path: str | Path) -> Calib:
    """Read a Middlebury 2014 ``calib.txt``.

    A missing required field, a value that is not a number and a value outside :data:`CALIB_LIMITS` (inf and
    nan included) are each a one-line :class:`FormatError` naming the file, the field, the value and the
    allowed range: a calib that reads is one whose depth, search range and JSON records can be computed.
    ``ndisp`` may be left out (0: no search range given, as for KITTI), but a given one must be >= 1. A value
    that is not a path, a missing file, a folder and a file that is not UTF-8 text (an image, a Latin-1 file) are
    one line too.
    """
    raw = read_file_bytes(path)
    path = Path(path)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FormatError(
            f"{path}: not a text file (byte {exc.start} is not UTF-8); allowed: a Middlebury calib.txt"
        ) from None
    return parse_calib(text, path)


def parse_calib(text: str, path: str | Path) -> Calib:
    """The :class:`Calib` of the text of a ``calib.txt`` (``path`` names it in messages); see :func:`read_calib`."""
    values: dict[str, str] = {}
    for line in text.splitlines():
        if "=" in line:
            key, value = line.split("=", 1)
            values[key.strip()] = value.strip()
    required = ("cam0", "cam1", "doffs", "baseline", "width", "height")
    for key in required:
        if key not in values:
            raise FormatError(f"{path}: missing field '{key}' (Middlebury calib.txt needs {', '.join(required)})")

    def matrix(key: str) -> np.ndarray:
        text = values[key].strip("[]")
        try:
            rows = [[float(v) for v in row.split()] for row in text.split(";")]
            out = np.array(rows, dtype=np.float64)
        except ValueError:
            raise FormatError(f"{path}: field '{key}' is not a 3x3 matrix: {values[key]}") from None
        if out.shape != (3, 3):
            raise FormatError(f"{path}: field '{key}' is not a 3x3 matrix: {values[key]}")
        return check_intrinsics(path, key, out, values[key])

    def number(key: str, default: float = 0.0) -> float:
        if key not in values:
            return default
        try:
            value = float(values[key])
        except ValueError:
            raise FormatError(f"{path}: field '{key}' is not a number: {values[key]}") from None
        return CALIB_LIMITS[key].check(path, f"field '{key}'", value, values[key])

    cam0, cam1 = matrix("cam0"), matrix("cam1")
    doffs, baseline = number("doffs"), number("baseline")
    width, height, ndisp = int(number("width")), int(number("height")), int(number("ndisp", 0))
    vmin, vmax = number("vmin"), number("vmax")
    if vmin > vmax:
        raise FormatError(
            f"{path}: field 'vmin' = {values['vmin']} is above field 'vmax' = {values['vmax']}; allowed: vmin <= vmax"
        )
    return Calib(
        cam0=cam0,
        cam1=cam1,
        doffs=doffs,
        baseline_mm=baseline,
        width=width,
        height=height,
        ndisp=ndisp,
        vmin=vmin,
        vmax=vmax,
        isint=int(number("isint", 0)),
        dyavg=number("dyavg"),
        dymax=number("dymax"),
        extra={k: v for k, v in values.items() if k not in CALIB_FIELDS},
    )

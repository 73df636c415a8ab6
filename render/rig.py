"""The rectified, parallel stereo rig: two identical pinhole cameras a baseline apart along x.

Frame and conventions (binding for the whole project): millimetres in the LEFT camera's OpenCV frame (x right,
y down, z forward), the left camera centre at the origin, the right one at ``(baseline_mm, 0, 0)``, both looking
along +z. Pixel (col i, row j) has its centre at (i, j); ``cx``, ``cy`` follow that convention. ``doffs`` is the
Middlebury offset of the principal points, ``cx_right - cx_left``, so that::

    x_right = x_left - d,     d = focal_px * baseline_mm / Z - doffs,     Z = focal_px * baseline_mm / (d + doffs)

Views are numbered as the files are: 0 = left (im0), 1 = right (im1); ``"left"`` / ``"right"`` work too.

Example:
    >>> rig = load_rig("tiny")
    >>> col_row = rig.project(np.array([[0.0, 0.0, 400.0]]), view=1)
    >>> round(float(rig.cx - col_row[0, 0]), 4) == round(rig.focal_px * rig.baseline_mm / 400.0 - rig.doffs, 4)
    True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phantom.common.config import (
    ConfigError,
    UserError,
    from_table,
    load_toml,
    param,
    preset_file_table,
    repo_root,
    validate,
)
from render.formats import Calib
from render.formats.calib import MAX_BASELINE_MM, MAX_FOCAL_PX, MAX_SIZE_PX

RIGS_FILE = "rigs.toml"
LEVEL_PX = 4  # one quarter-resolution level of SDMNet's cost volume
WINDOW_MARGIN_PX = 8  # default spare px on both sides of the working range (SDMNet's ``window_margin_px``)


def window_from_range(lo_px: float, hi_px: float, margin_px: int) -> tuple[int, int]:
    """The search window holding the disparities ``[lo_px, hi_px]`` with ``margin_px`` to spare on each side.

    Args:
        lo_px, hi_px: smallest and largest disparity of the working range, px (``lo_px <= hi_px``).
        margin_px: spare px on both sides, a multiple of 4 (>= 0).

    Returns:
        ``(min_disp, max_disp)`` px, both multiples of 4: the window is ``[min_disp, min_disp + max_disp]``.
    """
    if margin_px < 0 or margin_px % LEVEL_PX:
        raise ConfigError(f"key 'window_margin_px' = {margin_px} must be a multiple of {LEVEL_PX} and >= 0")
    if not (math.isfinite(lo_px) and math.isfinite(hi_px)) or lo_px > hi_px:
        raise ConfigError(f"working disparities [{lo_px}, {hi_px}] px must be finite and increasing")
    low = LEVEL_PX * math.floor((lo_px - margin_px) / LEVEL_PX)
    high = LEVEL_PX * math.ceil((hi_px + margin_px) / LEVEL_PX)
    return low, max(high - low, LEVEL_PX)


class RigError(UserError, ValueError):
    """An unknown rig name or a rig file that cannot be used, worded as one line."""


def _view_index(view: int | str) -> int:
    """0 for the left view, 1 for the right one; anything else is a :class:`RigError`."""
    names = {0: 0, 1: 1, "left": 0, "right": 1, "0": 0, "1": 1}
    if isinstance(view, bool) or view not in names:
        raise RigError(f"view {view!r} is not a camera of the rig; allowed: 0 (left), 1 (right)")
    return names[view]


@dataclass(frozen=True)
class RigConfig:
    """A rectified stereo rig: intrinsics in px (pixel-centre convention, left camera), baseline in mm."""

    name: str = param("custom", help="preset name, written into meta.json")
    width: int = param(512, ge=2, le=MAX_SIZE_PX, help="image width in px")
    height: int = param(256, ge=2, le=MAX_SIZE_PX, help="image height in px")
    focal_px: float = param(
        1137.656427758817, ge=1.0, le=MAX_FOCAL_PX, help="focal length in px (both cameras, square pixels)"
    )
    cx: float = param(
        255.5,
        ge=-MAX_SIZE_PX,
        le=MAX_SIZE_PX,
        help="principal point column of the LEFT camera, pixel-centre convention",
    )
    cy: float = param(
        127.5, ge=-MAX_SIZE_PX, le=MAX_SIZE_PX, help="principal point row of both cameras, pixel-centre convention"
    )
    baseline_mm: float = param(50.0, gt=0.0, le=MAX_BASELINE_MM, help="distance between the camera centres along x, mm")
    doffs: float = param(0.0, ge=-MAX_SIZE_PX, le=MAX_SIZE_PX, help="cx_right - cx_left in px (Middlebury doffs)")
    ndisp: int = param(160, ge=1, le=MAX_SIZE_PX, help="disparity search range [0, ndisp) in px")
    range_mm: tuple[float, ...] = param(
        (), gt=0.0, help="working range [near, far] in mm the rig is built for (sets SDMNet's search window)"
    )
    range_px: tuple[float, ...] = param((), help="working range as disparities [lo, hi] in px, instead of range_mm")

    def __post_init__(self) -> None:
        validate(self)
        for key in ("range_mm", "range_px"):
            value = getattr(self, key)
            if value and (len(value) != 2 or not value[0] < value[1]):
                raise ConfigError(f"key '{key}' = {list(value)} must be two increasing numbers [low, high]")
        if self.range_mm and self.range_px:
            raise ConfigError("keys 'range_mm' and 'range_px' both set: declare the working range once")

    def working_disparities(self) -> tuple[float, float] | None:
        """The disparities ``(lo, hi)`` in px of the declared working range; None when the rig declares none.

        ``range_mm = [near, far]`` gives ``lo = f b / far - doffs`` and ``hi = f b / near - doffs``.
        """
        if self.range_px:
            return float(self.range_px[0]), float(self.range_px[1])
        if not self.range_mm:
            return None
        near, far = self.range_mm
        fb = self.focal_px * self.baseline_mm
        return fb / far - self.doffs, fb / near - self.doffs

    def search_window(self, margin_px: int = WINDOW_MARGIN_PX) -> tuple[float, float] | None:
        """``(lo, hi)`` px of the window a rig-based SDMNet preset searches (:func:`window_from_range`), or None.

        The labels a dataset may hold for this rig: the working range with ``margin_px`` to spare, in whole
        quarter-resolution levels, cut to the rig's own search range ``[0, ndisp)``.
        """
        found = self.working_disparities()
        if found is None:
            return None
        low, width = window_from_range(found[0], found[1], margin_px)
        return float(max(low, 0)), float(min(low + width, self.ndisp))

    # ------------------------------------------------------------------------------------------- cameras
    def cx_of(self, view: int | str) -> float:
        """Principal point column of ``view`` (0 left, 1 right) in px: ``cx`` or ``cx + doffs``."""
        return self.cx + (self.doffs if _view_index(view) == 1 else 0.0)

    def camera_center_mm(self, view: int | str) -> np.ndarray:
        """Camera centre of ``view`` in the left camera's frame, (3,) float64 mm."""
        return np.array([self.baseline_mm if _view_index(view) == 1 else 0.0, 0.0, 0.0])

    def intrinsics(self, view: int | str) -> np.ndarray:
        """The 3x3 intrinsic matrix K of ``view`` (pixel-centre convention)."""
        return np.array([[self.focal_px, 0.0, self.cx_of(view)], [0.0, self.focal_px, self.cy], [0.0, 0.0, 1.0]])

    def pixel_rays(self, view: int | str) -> tuple[np.ndarray, np.ndarray]:
        """Straight camera rays through every pixel centre of ``view``.

        Returns:
            origins: (H, W, 3) float64 mm, the camera centre repeated.
            directions: (H, W, 3) float64 unit vectors; ``directions[j, i]`` goes through pixel (col i, row j).
        """
        cols = (np.arange(self.width, dtype=np.float64) - self.cx_of(view)) / self.focal_px
        rows = (np.arange(self.height, dtype=np.float64) - self.cy) / self.focal_px
        directions = np.empty((self.height, self.width, 3))
        directions[..., 0] = cols[None, :]
        directions[..., 1] = rows[:, None]
        directions[..., 2] = 1.0
        directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
        origins = np.broadcast_to(self.camera_center_mm(view), directions.shape).copy()
        return origins, directions

    def project(self, points_mm: np.ndarray, view: int | str) -> np.ndarray:
        """Straight pinhole projection (no refraction) of points into ``view``.

        Args:
            points_mm: (n, 3) points in the left camera's frame, mm; Z must be positive.
            view: 0 (left) or 1 (right).

        Returns:
            (n, 2) float64 (col, row) in px, pixel-centre convention.
        """
        points = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
        local = points - self.camera_center_mm(view)
        with np.errstate(divide="ignore", invalid="ignore"):
            col = self.focal_px * local[:, 0] / local[:, 2] + self.cx_of(view)
            row = self.focal_px * local[:, 1] / local[:, 2] + self.cy
        return np.stack([col, row], axis=1)

    def disparity_from_depth(self, depth_mm: np.ndarray) -> np.ndarray:
        """``focal_px * baseline_mm / Z - doffs`` in px (inf where Z is not finite or not positive)."""
        return self.calib().disparity_from_depth(depth_mm)

    def calib(self, vmin: float = 0.0, vmax: float = 0.0) -> Calib:
        """The Middlebury calibration of this rig (vmin/vmax: the sample's label range, if known).

        Its ``ndisp`` is the rig's, cut to the image width for a rig narrower than its search range (a strip of
        :mod:`render.optics`, a test rig): no disparity of the width or more has a partner pixel, and the readers
        refuse a calib whose ``ndisp`` exceeds its width.
        """
        return Calib(
            cam0=self.intrinsics(0),
            cam1=self.intrinsics(1),
            doffs=float(self.doffs),
            baseline_mm=float(self.baseline_mm),
            width=int(self.width),
            height=int(self.height),
            ndisp=int(min(self.ndisp, self.width)),
            vmin=float(vmin),
            vmax=float(vmax),
        )


def rig_names(path: str | Path | None = None) -> list[str]:
    """The rig presets defined in ``scenes/rigs.toml`` (or in ``path``)."""
    return sorted(k for k, v in load_toml(path or repo_root() / "scenes" / RIGS_FILE).items() if isinstance(v, dict))


def load_rig(name_or_path: str | Path) -> RigConfig:
    """A rig preset by name (a table of ``scenes/rigs.toml``) or from a TOML file.

    Args:
        name_or_path: ``"paper"``, ``"cpu"``, ``"tiny"`` (or any other table of rigs.toml); or the path of a
            TOML file holding a ``[rig]`` table, or exactly one table (its name becomes the rig's name).

    Raises:
        RigError: an unknown name (the message lists the allowed names) or an unusable file.
        ConfigError: an unknown key or a value out of range in the table.
    """
    own = preset_file_table(name_or_path, "rig")
    if own is not None:
        key, table, path = own
        return from_table(RigConfig, table, source=str(path), section=key)
    source = repo_root() / "scenes" / RIGS_FILE
    data = load_toml(source)
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    name = str(name_or_path)
    if name not in tables:
        raise RigError(
            f"unknown rig '{name}'; allowed: {', '.join(sorted(tables))} (or a .toml file with a [rig] table)"
        )
    table = dict(tables[name])
    if table.setdefault("name", name) != name:
        raise ConfigError(f"{source}: key '{name}.name' = {table['name']!r} must equal the table name '{name}'")
    return from_table(RigConfig, table, source=str(source), section=name)

"""The optics benchmark's scene: one straight vessel, its render settings and how its profile is read.

Phantoms: ONE straight vessel along y through the middle of the rig's common field of view (x = 25 mm), built
from the scene file's own materials, lights, skin or plate:

- ``hand``: the scene's tissue block with its skin curved across the vessel at the middle of the drawn
  ``curvature_x_per_mm`` range and straight along it (so every image row sees the same vessel and a crop of a
  few rows stands for the whole view), the vessel ``depth`` under the skin;
- ``acrylic``: the scene's plate at each ``slab_roughness`` asked for, in front of a uniform background of albedo
  0.5 (the middle of the texture's albedo range: a texture would add its own structure to the profile), the
  tube's top ``depth`` behind the plate's far face.

Also the reduced rig window on the vessel (:func:`strip_rig`) and the profile of a view (rows' median per column,
measured by :mod:`render.optics.contrast`). The benchmark itself is :mod:`render.optics.bench`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phantom.common.config import ConfigError
from phantom.generate import load_phantom_config, make_slab
from phantom.heightfield import HeightField, block_mesh, sheet_mesh
from phantom.model import Background, Phantom, Tissue, Vessel
from phantom.vessels import sweep_tube
from render.optics.contrast import BAND_MM, VesselMeasure, column_x_mm, covers_vessel, measure_profile
from render.rig import RigConfig
from render.scene.materials import SceneRenderConfig

VESSEL_X_MM = 25.0  # the middle of the rig's common field of view
BACKGROUND_ALBEDO = 0.5


@dataclass(frozen=True)
class OpticsCase:
    """One benchmark phantom: a scene, the vessel's top depth and, for the plate, its roughness."""

    scene: str
    depth_mm: float
    diameter_mm: float
    slab_roughness: float | None = None

    @property
    def label(self) -> str:
        """Short name for tables."""
        plate = "" if self.slab_roughness is None else f" alpha {self.slab_roughness:g}"
        return f"{self.scene} {self.depth_mm:g} mm{plate}"


def _midpoint(span: tuple[float, float]) -> float:
    return 0.5 * (float(span[0]) + float(span[1]))


def bench_phantom(scene_path: str | Path, case: OpticsCase) -> Phantom:
    """The single straight vessel phantom of ``case``, from the scene file's own tissue or plate settings.

    Args:
        scene_path: the scene preset (``hand`` or ``acrylic`` kind).
        case: depth (mm under the skin, or behind the plate's far face) and diameter of the vessel.

    Returns:
        a :class:`phantom.model.Phantom` with one vessel (id 1) running along y at x = 25 mm.
    """
    config = load_phantom_config(scene_path)
    radius = 0.5 * case.diameter_mm
    ys = np.arange(-70.0, 70.0 + 1e-9, 1.0)
    xs = np.full_like(ys, VESSEL_X_MM)
    background = slab = tissue = None
    if config.scene == "hand":
        cfg = config.tissue
        skin = HeightField(cfg.skin_z_mm, cfg.centre_mm, 0.0, 0.0, _midpoint(cfg.curvature_x_per_mm), 0.0)
        mesh = block_mesh(skin, cfg.thickness_mm, cfg.x_mm, cfg.y_mm, cfg.cell_mm)
        tissue = Tissue(mesh=mesh, skin_z_mm=skin.z, thickness_mm=cfg.thickness_mm, pose=skin.pose())
        if case.depth_mm + case.diameter_mm + config.clearance_mm >= cfg.thickness_mm:
            raise ConfigError(f"bench optics: a vessel {case.depth_mm} mm deep does not fit the tissue block")
        zs = skin.z(xs, ys) + case.depth_mm + radius
    else:
        slab = make_slab(config.slab)
        flat = HeightField(config.background.z_mm, config.background.centre_mm)
        mesh, _, _ = sheet_mesh(flat, config.background.x_mm, config.background.y_mm, 20.0)
        extent = (*config.background.x_mm, *config.background.y_mm)
        background = Background(mesh, np.full((4, 4), BACKGROUND_ALBEDO, np.float32), extent, 0, flat.pose())
        zs = np.full_like(ys, slab.z_far_mm + case.depth_mm + radius)
        if zs[0] + radius + config.clearance_mm > config.background.z_mm:
            raise ConfigError(f"bench optics: a tube {case.depth_mm} mm behind the plate reaches the background")
    centerline = np.stack([xs, ys, zs], axis=1)
    vessel = Vessel(1, case.diameter_mm, centerline, [], sweep_tube(centerline, radius, 48))
    return Phantom(config.scene, 0, config, [vessel], background, slab, tissue)


def scene_for_case(scene_cfg: SceneRenderConfig, case: OpticsCase) -> SceneRenderConfig:
    """The scene's render config with the case's plate roughness, and the skin's bump texture kept as is."""
    if case.slab_roughness is None:
        return scene_cfg
    materials = dataclasses.replace(scene_cfg.materials, slab_roughness=float(case.slab_roughness))
    return dataclasses.replace(scene_cfg, materials=materials)


def profile_plane_z(phantom: Phantom) -> float:
    """z of the surface the profile is read on: the skin at the vessel, or the vessel's top behind the plate."""
    vessel = phantom.vessels[0]
    if phantom.tissue is not None:
        return float(phantom.tissue.skin_z_mm(np.array([VESSEL_X_MM]), np.array([0.0]))[0])
    return float(vessel.centerline_mm[len(vessel.centerline_mm) // 2, 2] - 0.5 * vessel.diameter_mm)


def view_columns_mm(rig: RigConfig, view: int, z_mm: float) -> np.ndarray:
    """x (mm) of each column of ``view`` at depth ``z_mm``."""
    return column_x_mm(rig.width, rig.cx_of(view), rig.focal_px, float(rig.camera_center_mm(view)[0]), z_mm)


def band_rows(rig: RigConfig, rows: int) -> tuple[int, int]:
    """The central band of ``rows`` image rows, (first, count); ``rows <= 0``: every row."""
    rows = rig.height if rows <= 0 else max(1, min(int(rows), rig.height))
    return (rig.height - rows) // 2, rows


def row_profile(image: np.ndarray) -> np.ndarray:
    """(W,) the median over rows of each column: one firefly (a pixel 10-30x its neighbours at 128-512 spp in the
    hand scene) cannot move a column, nor, once a denoiser has spread it into a blob, the vessel's few columns."""
    return np.median(image, axis=0)


def check_coverage(rig: RigConfig, phantom: Phantom) -> None:
    """Refuse, before anything renders, a rig (or strip of it) whose views miss the vessel or its background band.

    Raises:
        ConfigError: one line with what each view spans at the vessel and what the measurement needs.
    """
    z_mm, diameter = profile_plane_z(phantom), phantom.vessels[0].diameter_mm
    for view in (0, 1):
        x_mm = view_columns_mm(rig, view, z_mm)
        if not covers_vessel(x_mm, VESSEL_X_MM, diameter):
            pitch = float(np.median(np.abs(np.diff(x_mm)))) if x_mm.size > 1 else float("inf")
            raise ConfigError(
                f"rig '{rig.name}': view {view} spans x {x_mm.min():.1f} .. {x_mm.max():.1f} mm at the "
                f"vessel with columns {pitch:.2f} mm apart, so it misses a column within {0.25 * diameter:g} mm of "
                f"the vessel's axis (x {VESSEL_X_MM:g} mm) or two columns {BAND_MM[0]:g}-{BAND_MM[1]:g} mm from it; "
                "allowed: a rig with finer columns (e.g. cpu or paper) and a --size that spans the band"
            )


def measure_view(
    image: np.ndarray, rig: RigConfig, view: int, phantom: Phantom, rows: tuple[int, int]
) -> VesselMeasure:
    """:class:`VesselMeasure` of the vessel in one view, rows ``rows`` (first, count) averaged."""
    first, count = rows
    profile = row_profile(np.asarray(image, np.float64)[first : first + count])
    x_mm = view_columns_mm(rig, view, profile_plane_z(phantom))
    return measure_profile(profile, x_mm, VESSEL_X_MM, phantom.vessels[0].diameter_mm)


def combine(measures: list[VesselMeasure]) -> VesselMeasure:
    """The mean of several views' measures (NaN-aware for width and rise)."""
    values = {k: float(np.nanmean([getattr(m, k) for m in measures])) for k in measures[0].__dict__}
    return VesselMeasure(**values)


def strip_rig(rig: RigConfig, width: int, height: int) -> RigConfig:
    """A ``width`` x ``height`` px window of ``rig`` (same focal length) centred on the vessel in both views.

    The window keeps the rig's pixel pitch, so profiles, widths and edge rises read as in the full view; it only
    saves pixels (for the test suite's reduced size).
    """
    shift = rig.focal_px * VESSEL_X_MM / 400.0
    cx = 0.5 * (width - 1) - shift
    right_shift = rig.focal_px * (VESSEL_X_MM - rig.baseline_mm) / 400.0
    doffs = (0.5 * (width - 1) - right_shift) - cx
    return dataclasses.replace(
        rig, name=f"{rig.name}-strip", width=width, height=height, cx=cx, cy=0.5 * (height - 1), doffs=doffs
    )

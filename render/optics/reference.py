"""The optics benchmark's converged reference: a crop of the left view at many spp, cached on disk.

The reference is the left view's band around the vessel at many samples per pixel without denoiser, rendered in
:data:`REFERENCE_PARTS` independent passes whose spread states its own noise (the jackknife standard error of
contrast, width and edge rise), cached under a digest of every resolved setting it depends on. Also the skin's
surface reflection, measured from the same crop rendered with black tissue and blood.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phantom.common.config import to_dict
from phantom.model import Phantom
from render.optics.contrast import VesselMeasure, measure_profile
from render.optics.phantom import VESSEL_X_MM, OpticsCase, band_rows, profile_plane_z, row_profile, view_columns_mm
from render.rig import RigConfig
from render.scene.materials import SceneRenderConfig
from render.variant import set_variant


def cache_key(case: OpticsCase, phantom: Phantom, scene_cfg: SceneRenderConfig, rig: RigConfig, extra: dict) -> str:
    """A digest of everything a cached reference depends on (resolved settings, not the file's text)."""
    phantom_cfg = to_dict(phantom.config)
    phantom_cfg.pop("source", None)
    render_cfg = to_dict(scene_cfg)
    render_cfg["materials"].pop("slab_roughness_range", None)  # a range for varied scenes, not rendered
    key = {
        "case": dataclasses.asdict(case),
        "phantom": phantom_cfg,
        "render": render_cfg,
        "rig": to_dict(rig),
        **extra,
    }
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]


REFERENCE_SETTINGS = {"max_depth": 1024, "rr_depth": 32, "rfilter": "box"}
REFERENCE_PARTS = 8  # independent passes: their spread is the reference's own noise


@dataclass
class ReferenceBand:
    """A converged crop of the left view around the vessel: ``parts`` independent passes of equal spp."""

    parts: np.ndarray  # (k, h, w) float32
    spp: int
    crop: tuple[int, int, int, int]  # col0, row0, width, height
    seconds: float

    @property
    def image(self) -> np.ndarray:
        """(h, w) the mean of the passes."""
        return self.parts.mean(axis=0)


def reference_crop(
    rig: RigConfig, phantom: Phantom, rows: int, half_width_mm: float = 16.0
) -> tuple[int, int, int, int]:
    """(col0, row0, width, height) of the left view covering the vessel +- ``half_width_mm`` and ``rows`` rows."""
    x_mm = view_columns_mm(rig, 0, profile_plane_z(phantom))
    cols = np.flatnonzero(np.abs(x_mm - VESSEL_X_MM) <= half_width_mm)
    first, count = band_rows(rig, rows)
    return int(cols[0]), first, int(cols[-1] - cols[0] + 1), count


def render_reference(
    phantom: Phantom,
    rig: RigConfig,
    scene_cfg: SceneRenderConfig,
    crop: tuple[int, int, int, int],
    spp: int,
    seed: int,
    cache_file: Path | None,
) -> ReferenceBand:
    """The converged crop: ``spp`` samples in :data:`REFERENCE_PARTS` passes, no denoiser, cached in ``cache_file``.

    Args:
        phantom, rig, scene_cfg: the case to render; crop: (col0, row0, w, h) of the left view.
        spp: total samples per pixel (rounded up to a multiple of the number of passes).
        seed: base seed of the passes (distinct from any preset's render seeds).
        cache_file: an ``.npz`` path to read or write (None: no cache).
    """
    set_variant()
    import mitsuba as mi

    from phantom.common.files import atomic_path
    from render.scene.build import IntegratorSettings, load_scene, scene_dict, sensor_dict

    if cache_file is not None and cache_file.exists():
        with np.load(cache_file) as data:
            return ReferenceBand(data["parts"], int(data["spp"]), tuple(int(v) for v in data["crop"]), float(data["s"]))
    per_part = -(-int(spp) // REFERENCE_PARTS)
    settings = IntegratorSettings(**REFERENCE_SETTINGS)
    spec = scene_dict(phantom, rig, scene_cfg.materials, scene_cfg.lights, settings)
    spec["sensor0"] = sensor_dict(rig, 0, spp=per_part, rfilter="box", crop=crop)
    del spec["sensor1"]
    scene, sensors = load_scene(spec)
    start = time.perf_counter()
    parts = []
    for k in range(REFERENCE_PARTS):
        image = np.asarray(mi.render(scene, sensor=sensors[0], spp=per_part, seed=(1 << 29) + 64 * seed + k))
        parts.append(image.reshape(crop[3], crop[2], -1).mean(axis=2).astype(np.float32))
    band = ReferenceBand(np.stack(parts), per_part * REFERENCE_PARTS, crop, time.perf_counter() - start)
    if cache_file is not None:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(cache_file) as tmp, tmp.open("wb") as handle:
            np.savez(handle, parts=band.parts, spp=band.spp, crop=np.array(crop), s=band.seconds)
    return band


def surface_reflection(
    phantom: Phantom,
    rig: RigConfig,
    scene_cfg: SceneRenderConfig,
    band: ReferenceBand,
    seed: int,
    cache_dir: Path | None,
    key: str,
    spp: int = 2048,
) -> dict[str, float]:
    """The light the skin reflects at its surface, and the contrast of the light that went through the tissue.

    The same crop is rendered with black tissue and blood (albedo 0): what is left is the skin's rough specular
    reflection of the ring light, which carries no vessel. The subsurface contrast is then
    ``1 - (I_v - S_v) / (I_b - S_b)``, the quantity the photon Monte Carlo (which leaves the surface out) gives.
    """
    materials = dataclasses.replace(scene_cfg.materials, tissue_albedo=0.0, blood_albedo=0.0)
    black = dataclasses.replace(scene_cfg, materials=materials)
    cache_file = None if cache_dir is None else cache_dir / f"optics_surface_{key}.npz"
    shell = render_reference(phantom, rig, black, band.crop, spp, seed, cache_file)
    col0, _, width, _ = band.crop
    x_mm = view_columns_mm(rig, 0, profile_plane_z(phantom))[col0 : col0 + width] - VESSEL_X_MM
    diameter = phantom.vessels[0].diameter_mm
    total, spec = row_profile(band.image), row_profile(shell.image)
    centre = np.abs(x_mm) < 0.25 * diameter
    ring = (np.abs(x_mm) >= 6.0) & (np.abs(x_mm) <= 12.0)
    i_v, i_b = float(np.median(total[centre])), float(np.median(total[ring]))
    s_v, s_b = float(np.mean(spec[centre])), float(np.mean(spec[ring]))
    return {"share_of_background": s_b / i_b, "subsurface_contrast": 1.0 - (i_v - s_v) / (i_b - s_b)}


def measure_reference(band: ReferenceBand, rig: RigConfig, phantom: Phantom) -> tuple[VesselMeasure, VesselMeasure]:
    """(measure of the converged crop, its standard error by the jackknife over the passes)."""
    col0, _, width, _ = band.crop
    x_mm = view_columns_mm(rig, 0, profile_plane_z(phantom))[col0 : col0 + width]
    diameter = phantom.vessels[0].diameter_mm

    def measure(image: np.ndarray) -> VesselMeasure:
        return measure_profile(row_profile(np.asarray(image, np.float64)), x_mm, VESSEL_X_MM, diameter)

    full = measure(band.image)
    k = len(band.parts)
    total = band.parts.sum(axis=0)
    leave_one_out = [measure((total - band.parts[i]) / (k - 1)) for i in range(k)]
    error = {}
    for name in full.__dict__:
        values = np.array([getattr(m, name) for m in leave_one_out])
        error[name] = float(np.sqrt((k - 1) / k * np.nansum((values - np.nanmean(values)) ** 2)))
    return full, VesselMeasure(**error)

"""``vein-factory bench optics``: does a quality preset keep the 850 nm physics of a vessel?

Phantoms: ONE straight vessel along y through the middle of the rig's common field of view (x = 25 mm), built
from the scene file's own materials, lights, skin or plate:

- ``hand``: the scene's tissue block with its skin curved across the vessel at the middle of the drawn
  ``curvature_x_per_mm`` range and straight along it (so every image row sees the same vessel and a crop of a
  few rows stands for the whole view), the vessel ``depth`` under the skin;
- ``acrylic``: the scene's plate at each ``slab_roughness`` asked for, in front of a uniform background of albedo
  0.5 (the middle of the texture's albedo range: a texture would add its own structure to the profile), the
  tube's top ``depth`` behind the plate's far face.

For each case and each quality preset a full stereo pair is rendered and timed; the vessel's profile (rows of the
central band averaged, both views) gives contrast, FWHM and edge rise (:mod:`render.contrast`). The converged
reference is the left view's band at many samples per pixel without denoiser, cached on disk, rendered in passes
whose spread states its own noise (standard error of the contrast).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import ConfigError, resolve_preset, to_dict
from phantom.generate import load_phantom_config, make_slab
from phantom.heightfield import HeightField, block_mesh, sheet_mesh
from phantom.model import Background, Phantom, Tissue, Vessel
from phantom.vessels import sweep_tube
from render.contrast import VesselMeasure, column_x_mm, measure_profile
from render.materials import SceneRenderConfig
from render.rig import RigConfig

log = logging.getLogger("veinstereo.render")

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
    """The central band of ``rows`` image rows, (first, count)."""
    rows = max(1, min(int(rows), rig.height))
    return (rig.height - rows) // 2, rows


def row_profile(image: np.ndarray) -> np.ndarray:
    """(W,) the median over rows of each column: one firefly (a pixel 10-30x its neighbours at 128-512 spp in the
    hand scene) cannot move a column, nor, once a denoiser has spread it into a blob, the vessel's few columns."""
    return np.median(image, axis=0)


def measure_view(image: np.ndarray, rig: RigConfig, view: int, phantom: Phantom, rows: tuple[int, int]):
    """:class:`VesselMeasure` of the vessel in one view, rows ``rows`` (first, count) averaged."""
    first, count = rows
    profile = row_profile(np.asarray(image, np.float64)[first : first + count])
    x_mm = view_columns_mm(rig, view, profile_plane_z(phantom))
    return measure_profile(profile, x_mm, VESSEL_X_MM, phantom.vessels[0].diameter_mm)


def combine(measures: list[VesselMeasure]) -> VesselMeasure:
    """The mean of several views' measures (NaN-aware for width and rise)."""
    values = {k: float(np.nanmean([getattr(m, k) for m in measures])) for k in measures[0].__dict__}
    return VesselMeasure(**values)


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


def time_call(fn, *args, **kwargs) -> tuple[Any, float]:
    """(fn(*args, **kwargs), seconds)."""
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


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


def reference_crop(rig: RigConfig, phantom: Phantom, rows: int, half_width_mm: float = 16.0):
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
    import mitsuba as mi

    from phantom.common.files import atomic_path
    from render.scene import IntegratorSettings, load_scene, scene_dict, sensor_dict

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


BENCH_VERSION = 1
TOLERANCE_CONTRAST = 0.01  # the targets: contrast within 0.01 absolute, width within 10 %
TOLERANCE_WIDTH = 0.10
TINY_SIZE = (64, 8)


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


@dataclass
class CaseResult:
    """The reference and every preset's measures of one case."""

    case: OpticsCase
    reference: VesselMeasure
    reference_error: VesselMeasure
    reference_spp: int
    reference_s: float
    presets: dict[str, dict[str, Any]]
    surface: dict[str, float] | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "case": dataclasses.asdict(self.case),
            "reference": self.reference.as_dict(),
            "reference_standard_error": self.reference_error.as_dict(),
            "reference_spp": self.reference_spp,
            "reference_render_s": self.reference_s,
            "presets": self.presets,
            "surface_reflection": self.surface,
        }


def psnr_db(reference: np.ndarray, image: np.ndarray) -> float:
    """PSNR of ``image`` against ``reference`` with the reference's maximum as peak, dB."""
    mse = float(np.mean((np.asarray(image, np.float64) - reference) ** 2))
    return 10.0 * float(np.log10(float(reference.max()) ** 2 / mse)) if mse > 0 else float("inf")


def run_case(
    scene_path: Path,
    case: OpticsCase,
    rig: RigConfig,
    qualities: list,
    *,
    ref_spp: int,
    ref_rows: int,
    seed: int,
    cache_dir: Path | None,
    views_dir: Path | None = None,
) -> CaseResult:
    """Render the reference and every preset's pair of one case and measure them (views kept in ``views_dir``)."""
    from phantom.common.files import atomic_path
    from render.materials import load_scene_render_config
    from render.sample import render_pair

    phantom = bench_phantom(scene_path, case)
    scene_cfg = scene_for_case(load_scene_render_config(scene_path), case)
    crop = reference_crop(rig, phantom, ref_rows)
    key = cache_key(
        case,
        phantom,
        scene_cfg,
        rig,
        {"crop": crop, "spp": ref_spp, "seed": seed, "settings": REFERENCE_SETTINGS, "version": BENCH_VERSION},
    )
    cache_file = None if cache_dir is None else cache_dir / f"optics_reference_{key}.npz"
    band = render_reference(phantom, rig, scene_cfg, crop, ref_spp, seed, cache_file)
    reference, error = measure_reference(band, rig, phantom)
    surface = None
    if phantom.tissue is not None:
        surface = surface_reflection(phantom, rig, scene_cfg, band, seed, cache_dir, key)
    col0, row0, width, height = band.crop
    presets: dict[str, dict[str, Any]] = {}
    for quality in qualities:
        # a 2-spp pair first: compiles (or loads) the kernels, so the timed pair pays rendering only
        render_pair(phantom, rig, scene_cfg, dataclasses.replace(quality, spp=2), seed)
        pair, seconds = time_call(render_pair, phantom, rig, scene_cfg, quality, seed)
        views = [measure_view(pair.views[v], rig, v, phantom, (0, rig.height)) for v in (0, 1)]
        raw = [measure_view(pair.raw[v], rig, v, phantom, (0, rig.height)) for v in (0, 1)]
        measured = combine(views)
        if views_dir is not None:
            views_dir.mkdir(parents=True, exist_ok=True)
            name = f"{case.scene}_{case.depth_mm:g}mm_{case.slab_roughness}_{quality.name}.npz"
            with atomic_path(views_dir / name) as tmp, tmp.open("wb") as handle:
                np.savez_compressed(handle, views=np.stack(pair.views), raw=np.stack(pair.raw))
        presets[quality.name] = {
            **measured.as_dict(),
            "raw": combine(raw).as_dict(),
            "view_spread_contrast": 0.5 * abs(views[0].contrast - views[1].contrast),
            "psnr_db": psnr_db(band.image, pair.views[0][row0 : row0 + height, col0 : col0 + width]),
            "s_per_pair": seconds,
            "spp": quality.spp,
            "denoise": quality.denoise,
            "keep_lowpass_px": quality.keep_lowpass_px,
        }
    return CaseResult(case, reference, error, band.spp, band.seconds, presets, surface)


def within_targets(reference: VesselMeasure, measured: dict[str, Any]) -> bool:
    """True if contrast is within 0.01 absolute and FWHM within 10 % of the reference's."""
    width_ok = abs(measured["fwhm_mm"] - reference.fwhm_mm) <= TOLERANCE_WIDTH * reference.fwhm_mm
    return bool(abs(measured["contrast"] - reference.contrast) <= TOLERANCE_CONTRAST and width_ok)


def format_case(result: CaseResult) -> list[str]:
    """Table lines of one case (reference first, then each preset with its differences)."""
    ref, err = result.reference, result.reference_error
    lines = [
        f"  {result.case.label:22s} reference {result.reference_spp:6d} spp "
        f"| C {ref.contrast:.4f} +- {err.contrast:.4f}"
        f" | FWHM {ref.fwhm_mm:5.2f} +- {err.fwhm_mm:.2f} mm | rise {ref.rise_px:5.2f} +- {err.rise_px:.2f} px"
        f" ({ref.rise_mm:.2f} mm) | {result.reference_s:6.1f} s"
    ]
    if result.surface is not None:
        lines[0] += (
            f" | surface reflection {100 * result.surface['share_of_background']:.1f} % of the background, "
            f"C without it {result.surface['subsurface_contrast']:.4f}"
        )
    for name, m in result.presets.items():
        flag = "ok" if within_targets(ref, m) else "MISS"
        d_width = 100.0 * (m["fwhm_mm"] - ref.fwhm_mm) / ref.fwhm_mm if ref.fwhm_mm else float("nan")
        lines.append(
            f"  {'':22s} {name:9s} {m['spp']:5d} spp | C {m['contrast']:.4f} ({m['contrast'] - ref.contrast:+.4f})"
            f" raw {m['raw']['contrast']:.4f} | FWHM {m['fwhm_mm']:5.2f} mm ({d_width:+5.1f} %) | rise "
            f"{m['rise_px']:5.2f} px | PSNR {m['psnr_db']:5.2f} dB | {m['s_per_pair']:6.1f} s/pair | {flag}"
        )
    return lines


@dataclass(frozen=True)
class PlateScatter:
    """What a frosted plate of GGX roughness ``alpha`` does to a normally incident beam (both faces rough)."""

    alpha: float
    transmittance: float  # fraction of the beam through both faces (single pass, no internal reflections)
    haze: float  # fraction of the transmitted light deviated by more than 2.5 degrees (ASTM D1003's definition)
    spread_mm: dict[float, float]  # gap behind the plate (mm) -> RMS lateral spread of a point seen through it, mm


def plate_scatter(
    alpha: float, ior: float, thickness_mm: float, gaps_mm: tuple[float, ...] = (1.0, 3.0), samples: int = 200_000
) -> PlateScatter:
    """Haze and blur of the plate model, by sampling Mitsuba's own ``roughdielectric`` at both faces.

    A normally incident beam is refracted into the plate by the first face's BSDF sample and out through the
    second face (isotropic GGX, so the second face's frame is the first's mirrored in z); the weights of both
    samples carry Fresnel and shadowing. Light reflected inside the plate is left out (a few per cent).

    Args:
        alpha: GGX roughness of both faces (0: a clear plate, haze 0).
        ior: the plate's refractive index; thickness_mm: its thickness.
        gaps_mm: distances behind the plate at which the lateral spread is given.
        samples: beam samples (fixed seed: deterministic).

    Returns:
        :class:`PlateScatter`.
    """
    if alpha <= 0.0:
        return PlateScatter(0.0, float("nan"), 0.0, {g: 0.0 for g in gaps_mm})
    import drjit as dr
    import mitsuba as mi

    from render.variant import set_variant

    set_variant()
    bsdf = mi.load_dict(
        {"type": "roughdielectric", "distribution": "ggx", "alpha": float(alpha), "int_ior": ior, "ext_ior": 1.0}
    )
    rng = np.random.default_rng(2500)

    def sample(wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        si = dr.zeros(mi.SurfaceInteraction3f, len(wi))
        si.wi = mi.Vector3f(wi[:, 0], wi[:, 1], wi[:, 2])
        u = rng.random((3, len(wi)))
        bs, weight = bsdf.sample(mi.BSDFContext(), si, mi.Float(u[0]), mi.Point2f(u[1], u[2]))
        wo = np.stack([np.asarray(bs.wo.x), np.asarray(bs.wo.y), np.asarray(bs.wo.z)], axis=1)
        return wo, np.asarray(weight[0] if hasattr(weight, "__getitem__") else weight, np.float64).ravel()

    wi = np.tile([0.0, 0.0, 1.0], (samples, 1))
    inside, w1 = sample(wi)
    keep = (inside[:, 2] < 0.0) & (w1 > 0.0)
    inside, w1 = inside[keep], w1[keep]
    # travel direction t = inside; in the far face's frame (normal flipped) t2 = (t.x, t.y, -t.z), wi2 = -t2
    out, w2 = sample(np.stack([-inside[:, 0], -inside[:, 1], inside[:, 2]], axis=1))
    ok = (out[:, 2] > 0.0) & (w2 > 0.0)
    weight = np.zeros(len(out))
    weight[ok] = w1[ok] * w2[ok]
    theta = np.degrees(np.arccos(np.clip(out[:, 2], -1.0, 1.0)))
    total = float(weight.sum())
    haze = float(weight[theta > 2.5].sum() / total)
    slope_in = np.hypot(inside[:, 0], inside[:, 1]) / np.abs(inside[:, 2])
    slope_out = np.hypot(out[:, 0], out[:, 1]) / np.maximum(np.abs(out[:, 2]), 1e-6)
    spread = {}
    for gap in gaps_mm:
        lateral = thickness_mm * slope_in + gap * slope_out
        # RMS over the plane of one axis: half the mean square of the radial offset
        spread[gap] = float(np.sqrt(0.5 * np.sum(weight * lateral**2) / total))
    return PlateScatter(float(alpha), total / samples, haze, spread)


def draw_curves(results: list[CaseResult], path: Path) -> None:
    """A PNG of contrast and FWHM against depth, one panel pair per scene, reference and every preset.

    OpenCV draws it (the project has no plotting library); the reference is white with +- 2 standard errors.
    """
    import cv2

    from render.formats import write_png

    colours = [(255, 160, 60), (60, 200, 255), (120, 255, 120), (255, 90, 200), (200, 200, 80)]
    groups: dict[str, list[CaseResult]] = {}
    for r in results:
        plate = "" if r.case.slab_roughness is None else f" alpha {r.case.slab_roughness:g}"
        groups.setdefault(r.case.scene + plate, []).append(r)
    panel_w, panel_h, margin = 360, 240, 46
    sheet = np.zeros((len(groups) * (panel_h + margin) + margin, 2 * (panel_w + margin) + margin, 3), np.uint8)
    names = list(dict.fromkeys(n for r in results for n in r.presets))

    def text(s: str, x: int, y: int, colour=(255, 255, 255)) -> None:
        cv2.putText(sheet, s, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)

    for row, (title, cases) in enumerate(groups.items()):
        cases = sorted(cases, key=lambda r: r.case.depth_mm)
        depths = np.array([r.case.depth_mm for r in cases])
        for col, (key, unit) in enumerate((("contrast", "contrast"), ("fwhm_mm", "FWHM, mm"))):
            top, left = margin + row * (panel_h + margin), margin + col * (panel_w + margin)
            ref = np.array([getattr(r.reference, key) for r in cases])
            err = np.array([getattr(r.reference_error, key) for r in cases])
            series = {n: np.array([r.presets.get(n, {}).get(key, np.nan) for r in cases]) for n in names}
            values = np.concatenate([ref - 2 * err, ref + 2 * err, *series.values()])
            lo, hi = 0.0, float(np.nanmax(values)) * 1.1 if np.isfinite(values).any() else 1.0
            d_lo, d_hi = 0.0, float(depths.max()) * 1.1 + 1e-9

            def xy(d: float, v: float, top=top, left=left, lo=lo, hi=hi, d_lo=d_lo, d_hi=d_hi) -> tuple[int, int]:
                return (
                    int(left + (d - d_lo) / (d_hi - d_lo) * panel_w),
                    int(top + panel_h - (v - lo) / max(hi - lo, 1e-12) * panel_h),
                )

            cv2.rectangle(sheet, (left, top), (left + panel_w, top + panel_h), (90, 90, 90), 1)
            text(f"{title}: {unit} vs depth (mm)", left, top - 8)
            text(f"{hi:.3g}", left - 40, top + 10)
            text("0", left - 14, top + panel_h)
            for d in depths:
                text(f"{d:g}", xy(d, lo)[0] - 6, top + panel_h + 14)
            points = [xy(d, v) for d, v in zip(depths, ref, strict=True)]
            for (d, v, e), p in zip(zip(depths, ref, err, strict=True), points, strict=True):
                cv2.line(sheet, xy(d, v - 2 * e), xy(d, v + 2 * e), (255, 255, 255), 1)
                cv2.circle(sheet, p, 3, (255, 255, 255), -1)
            cv2.polylines(sheet, [np.array(points, np.int32)], False, (255, 255, 255), 1, cv2.LINE_AA)
            for k, (name, vals) in enumerate(series.items()):
                colour = colours[k % len(colours)]
                pts = [xy(d, v) for d, v in zip(depths, vals, strict=True) if np.isfinite(v)]
                if len(pts) > 1:
                    cv2.polylines(sheet, [np.array(pts, np.int32)], False, colour, 1, cv2.LINE_AA)
                for p in pts:
                    cv2.drawMarker(sheet, p, colour, cv2.MARKER_CROSS, 8, 1)
                text(name, left + panel_w - 80, top + 16 + 14 * (k + 1), colour)
            text("reference", left + panel_w - 80, top + 16)
    write_png(path, sheet)


def mc_contrast(
    scene_cfg: SceneRenderConfig, depth_mm: float, diameter_mm: float, photons: int, illumination: str, seed: int = 0
) -> tuple[float, float]:
    """The photon Monte Carlo's contrast (radiance along the normal) of the hand case, with the scene's media.

    Media from ``[materials]`` (mu_a = sigma_t (1 - albedo), mu_s = sigma_t albedo), a smooth Fresnel skin of
    ``tissue_ior``; ``illumination`` ``diffuse`` (uniform sky) or ``panels`` (the scene's ring light seen from the
    point above the vessel). Returns (contrast, standard error).
    """
    from render.photon_mc import Cylinder, Medium, normal_contrast, simulate

    m = scene_cfg.materials
    tissue = Medium(m.tissue_sigma_t * (1 - m.tissue_albedo), m.tissue_sigma_t * m.tissue_albedo, m.tissue_g)
    blood = Medium(m.blood_sigma_t * (1 - m.blood_albedo), m.blood_sigma_t * m.blood_albedo, m.blood_g)
    lights = scene_cfg.lights
    panels = tuple(
        (cx - 0.5 * w - VESSEL_X_MM, cx + 0.5 * w - VESSEL_X_MM, cy - 0.5 * h, cy + 0.5 * h)
        for (cx, cy, _), (w, h) in lights.panels()
    )
    tally = simulate(
        photons,
        tissue,
        n_tissue=m.tissue_ior,
        vessel=Cylinder(blood, diameter_mm, depth_mm),
        illumination=illumination,
        period_mm=30.0,
        seed=seed,
        panels=panels,
        panel_distance_mm=400.0 - lights.ring_center_mm[2],
    )
    return normal_contrast(tally, diameter_mm)


def parse_size(text: str) -> tuple[int, int] | None:
    """``full`` -> None (the rig as is), ``tiny`` -> 64 x 8, ``WxH`` -> a strip of that size."""
    if text == "full":
        return None
    if text == "tiny":
        return TINY_SIZE
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size {text!r} must be full, tiny or WxH (e.g. 96x16)") from None
    if not (16 <= w <= 4096 and 1 <= h <= 4096):
        raise ConfigError(f"--size {text!r}: width must be 16-4096 px and height 1-4096 px")
    return w, h


def bench_cases(scenes: list[str], depths: list[float], plate_depths: list[float], roughness: list[float]):
    """The cases of the benchmark: (scene path, case) per hand depth and per plate depth x plate roughness."""
    out = []
    for name in scenes:
        path = resolve_preset(name)
        config = load_phantom_config(path)
        if config.scene == "hand":
            out += [(path, OpticsCase("hand", d, 3.5)) for d in depths]
        else:
            diameter = config.vessels.diameter_mm
            out += [(path, OpticsCase("acrylic", d, diameter, float(a))) for a in roughness for d in plate_depths]
    return out


def run_optics_bench(
    scenes: list[str],
    rig_name: str,
    quality_names: list[str],
    *,
    depths: list[float],
    plate_depths: list[float],
    roughness: list[float],
    size: tuple[int, int] | None,
    ref_spp: int,
    ref_rows: int,
    seed: int,
    cache_dir: Path | None,
    all_plates: bool = False,
    views_dir: Path | None = None,
    echo=print,
) -> list[CaseResult]:
    """Every case of the benchmark, printed as it finishes (see the module docstring).

    The presets run on every hand case and on the plate cases at the scene's own ``slab_roughness`` (all plate
    values with ``all_plates``); the other plate values get only the reference, for the blur they cause.
    """
    from render.materials import load_scene_render_config
    from render.quality import load_quality
    from render.rig import load_rig

    for value in [*depths, *plate_depths]:
        if not 0.0 < value <= 10.0:
            raise ConfigError(f"bench optics: depth {value} mm is out of range; allowed: (0, 10] mm")
    for value in roughness:
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"bench optics: --plate-roughness {value} is out of range; allowed: [0, 1]")
    rig = load_rig(rig_name)
    if size is not None:
        rig = strip_rig(rig, *size)
    qualities = [load_quality(name) for name in quality_names]
    results = []
    for scene_path, case in bench_cases(scenes, depths, plate_depths, roughness):
        # the presets run on the scene's own plate; other plate values only get the reference (for the blur)
        own_plate = load_scene_render_config(scene_path).materials.slab_roughness
        measured = qualities if case.slab_roughness in (None, own_plate) or all_plates else []
        result = run_case(
            scene_path,
            case,
            rig,
            measured,
            ref_spp=ref_spp,
            ref_rows=ref_rows,
            seed=seed,
            cache_dir=cache_dir,
            views_dir=views_dir,
        )
        for line in format_case(result):
            echo(line)
        results.append(result)
    return results


def bench_optics_command(args) -> int:
    """``vein-factory bench optics``: the table of every case, the plate's blur, a JSON file and a figure."""
    import os

    from phantom.common.files import atomic_write_json
    from render.variant import set_variant

    choice = set_variant()
    if args.threads is not None:
        import drjit as dr

        dr.set_thread_count(args.threads)
    import drjit as dr

    size = parse_size(args.size)
    ref_spp = args.ref_spp if args.ref_spp is not None else (2048 if size is not None else 16384)
    cache_dir = None if args.no_cache else Path(args.cache_dir)
    print(
        f"bench optics: rig {args.rig}{'' if size is None else f' strip {size[0]}x{size[1]}'}, variant "
        f"{choice.variant}, {dr.thread_count()} threads, "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(
        f"  reference: {ref_spp} spp in {REFERENCE_PARTS} passes, max_depth {REFERENCE_SETTINGS['max_depth']}, no "
        f"denoiser, {args.ref_rows} central rows of the left view (+- standard error from the passes); presets: "
        f"both views, all rows; targets |dC| <= {TOLERANCE_CONTRAST}, |dFWHM| <= {100 * TOLERANCE_WIDTH:.0f} %"
    )
    roughness = args.plate_roughness
    if roughness is None:
        from render.materials import load_scene_render_config

        plate_scenes = [n for n in args.scene if load_phantom_config(resolve_preset(n)).scene == "acrylic"]
        values = {0.0}
        for name in plate_scenes:
            materials = load_scene_render_config(resolve_preset(name)).materials
            values |= {*materials.slab_roughness_range, materials.slab_roughness}
        roughness = sorted(values)
    results = run_optics_bench(
        args.scene,
        args.rig,
        args.quality,
        depths=args.depths,
        plate_depths=args.plate_depths,
        roughness=roughness,
        size=size,
        ref_spp=ref_spp,
        ref_rows=args.ref_rows,
        seed=args.seed,
        cache_dir=cache_dir,
        all_plates=args.all_plates,
        views_dir=Path(args.out) / "views",
    )
    if args.mc_photons > 0:
        from render.materials import load_scene_render_config

        print(
            f"  independent photon Monte Carlo ({args.mc_photons} packets per depth; radiance along the normal, smooth "
            "Fresnel skin, same media): renderer reference vs MC under uniform diffuse light and under the ring light"
        )
        for r in (r for r in results if r.case.scene == "hand"):
            cfg = load_scene_render_config(resolve_preset("hand"))
            cells = [f"renderer C {r.reference.contrast:.4f} +- {r.reference_error.contrast:.4f}"]
            for illumination in ("diffuse", "panels"):
                c, e = mc_contrast(cfg, r.case.depth_mm, r.case.diameter_mm, args.mc_photons, illumination)
                cells.append(f"MC {illumination} {c:.4f} +- {e:.4f}")
            print(f"    {r.case.label:12s} " + " | ".join(cells))
    plates = sorted({r.case.slab_roughness for r in results if r.case.slab_roughness is not None})
    if plates:
        print("  plate scattering (both faces GGX, n 1.484, 0.5 mm; haze = share of transmitted light > 2.5 deg):")
        clear = {r.case.depth_mm: r.reference.rise_mm for r in results if r.case.slab_roughness == 0.0}
        for alpha in plates:
            scatter = plate_scatter(alpha, 1.484, 0.5, tuple(args.plate_depths))
            cells = []
            for r in (r for r in results if r.case.slab_roughness == alpha):
                added = ""
                if r.case.depth_mm in clear:
                    extra = r.reference.rise_mm**2 - clear[r.case.depth_mm] ** 2
                    added = f", {np.sqrt(max(extra, 0.0)):.2f} mm added in quadrature to the clear plate's"
                cells.append(
                    f"gap {r.case.depth_mm:g} mm: edge rise {r.reference.rise_mm:.2f} mm ({r.reference.rise_px:.2f} px)"
                    f"{added}, model RMS spread {scatter.spread_mm.get(r.case.depth_mm, float('nan')):.2f} mm"
                )
            print(f"    alpha {alpha:4.2f}: haze {100 * scatter.haze:5.1f} % | " + " | ".join(cells))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(
        out / "optics_bench.json", {"rig": args.rig, "size": args.size, "cases": [r.as_dict() for r in results]}
    )
    draw_curves(results, out / "optics_bench.png")
    print(f"  written: {out / 'optics_bench.json'}, {out / 'optics_bench.png'}")
    return 0


def register(bench_targets) -> None:
    """Register ``bench optics``."""
    from phantom.common.cli import add_command

    bench = add_command(
        bench_targets,
        "optics",
        bench_optics_command,
        help="one vessel's contrast, width and edge rise per depth, each quality preset against a converged reference",
        example="vein-factory bench optics --scene hand acrylic --rig cpu --quality draft final --out runs/optics",
    )
    bench.add_argument("--scene", nargs="+", default=["hand", "acrylic"], help="scene presets")
    bench.add_argument("--rig", default="cpu", help="rig preset")
    bench.add_argument("--quality", nargs="*", default=["draft", "final"], help="quality presets to measure")
    bench.add_argument(
        "--depths", nargs="+", type=float, default=[0.5, 1.0, 2.0, 3.0], help="hand: vessel top under the skin, mm"
    )
    bench.add_argument(
        "--plate-depths", nargs="+", type=float, default=[1.0, 3.0], help="acrylic: tube top behind the plate, mm"
    )
    bench.add_argument(
        "--plate-roughness",
        nargs="+",
        type=float,
        default=None,
        help="acrylic: GGX alpha of the plate's faces (default: 0, the scene's slab_roughness and the two ends of "
        "its slab_roughness_range)",
    )
    bench.add_argument("--mc-photons", type=int, default=0, help="also run the photon Monte Carlo (0 = off)")
    bench.add_argument("--all-plates", action="store_true", help="run the presets at every plate roughness")
    bench.add_argument("--size", default="full", help="full (the rig), tiny (a 64x8 strip on the vessel) or WxH")
    bench.add_argument(
        "--ref-spp", type=int, default=None, help="reference samples per pixel (default 16384; tiny 2048)"
    )
    bench.add_argument("--ref-rows", type=int, default=16, help="rows of the reference crop")
    bench.add_argument("--seed", type=int, default=0, help="render seed")
    bench.add_argument("--out", default="runs/optics", help="folder for optics_bench.json and optics_bench.png")
    bench.add_argument("--cache-dir", default=str(Path.home() / ".cache" / "veinstereo"), help="reference cache")
    bench.add_argument("--no-cache", action="store_true", help="render the references again, write no cache")
    bench.add_argument("--threads", type=int, default=None, help="render threads (default: all cores)")

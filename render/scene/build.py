"""The Mitsuba scene of a phantom: meshes, 850 nm materials and media, LED panels and the two rig cameras.

Meshes go to Mitsuba from the phantom's own trimesh vertex and face arrays (``mi.Mesh``), so the rendered surfaces
are exactly those the labels are computed from. The camera of each view is made by :func:`sensor_dict`, the ONE
place where the project's conventions (OpenCV frame, pixel centre at integer coordinates) are converted to
Mitsuba's (pixel corners at integers, principal point given as an offset from the film centre).

Slab models (``[materials] slab_model``):

- ``rough``: a frosted plate, both faces a GGX rough dielectric (n = 1.484). Light crosses the plate in two
  scattering events, so it costs little more than a clear plate; this is the default.
- ``volume``: an opal plate, a smooth dielectric box filled with a homogeneous scattering medium (the
  reference's placeholder mu_s 5/mm, g 0.6). Random walks inside a dielectric-bounded medium make it slow.
- ``clear``: a smooth dielectric box with no scattering (for refraction checks).

Load scenes with :func:`load_scene`, never ``mi.load_dict`` on the scene dict: Mitsuba puts child objects given
as dicts (the LED panels, the sensors) into the scene's shape and emitter lists in an order that changes from one
load to the next within a process (measured: 8 of 30 loads of the acrylic scene permuted the four panels, with
``parallel=False`` too). The emitter sampler maps a random number to an emitter by its index, so a permuted list
draws other samples for the same seed: a different image of the same expectation.

On the ``scalar_rgb`` fallback the integrator's image blocks are fixed at :data:`SCALAR_BLOCK_SIZE` px. Mitsuba's
scalar renderer seeds each pixel's sampler from its block's index and its place in the block, and, left to
choose, halves the block size until there is a block per thread: a film with fewer 32 px blocks than threads
(the tests' tiny rigs) then drew other samples with two threads than with one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from phantom.scene_config import PMMA_IOR
from render.rig import RigConfig
from render.scene.materials import LightsConfig, MaterialsConfig
from render.variant import set_variant

SCALAR_BLOCK_SIZE = 32  # Mitsuba's own default where a film has at least a block per thread


@dataclass(frozen=True)
class IntegratorSettings:
    """The light-transport settings a quality preset controls."""

    max_depth: int = 32
    rr_depth: int = 8
    rfilter: str = "box"


class SceneOrderError(RuntimeError):
    """Mitsuba built a scene whose shapes are not in the order of its dict (the render would not be reproducible)."""


def load_scene(spec: dict[str, Any]) -> tuple[Any, list[Any]]:
    """Load a scene dict with its shapes, emitters and sensors in the dict's order, every load alike.

    Each child dict is instantiated on its own first; Mitsuba keeps already-instantiated children in the dict's
    order (it does not for child dicts, see the module docstring), and the order is checked after loading.

    Args:
        spec: a Mitsuba scene dict (e.g. from :func:`scene_dict`); sensors under keys starting with ``sensor``.

    Returns:
        (the mi.Scene, its sensors in the dict's order): pass the sensor objects, not indices, to ``mi.render``.

    Raises:
        SceneOrderError: Mitsuba's shape order differs from the dict's anyway.
    """
    set_variant()
    import mitsuba as mi

    children = {
        key: mi.load_dict(value) if isinstance(value, dict) and key != "integrator" else value
        for key, value in spec.items()
    }
    scene = mi.load_dict(children)
    expected = [key for key, value in children.items() if isinstance(value, mi.Shape)]
    found = [shape.id() for shape in scene.shapes()]
    if found != expected:
        raise SceneOrderError(f"Mitsuba loaded the shapes in the order {found}, not {expected}")
    sensors = [value for key, value in children.items() if key.startswith("sensor")]
    return scene, sensors


def _constant(value: float, is_mono: bool) -> dict[str, Any]:
    """A spectrally flat value (one float in mono; three equal channels in the RGB fallback)."""
    del is_mono
    return {"type": "uniform", "value": float(value)}


def sensor_dict(
    rig: RigConfig,
    view: int,
    *,
    spp: int = 16,
    rfilter: str = "box",
    crop: tuple[int, int, int, int] | None = None,
) -> dict[str, Any]:
    """The Mitsuba ``perspective`` sensor of ``view`` (0 left, 1 right), conventions converted here only.

    Mitsuba's ``look_at`` with ``up = -y`` gives a camera whose image columns grow along +x and rows along +y, as
    OpenCV's do. Mitsuba puts pixel (i, j)'s centre at film coordinates (i + 0.5, j + 0.5) and the principal point
    at ``(W / 2 - off_x W, H / 2 - off_y H)``; the rig puts it at (cx, cy) in the pixel-centre convention, i.e. at
    film coordinate cx + 0.5. Hence ``off_x = (W / 2 - cx - 0.5) / W`` (and alike for y).

    Args:
        rig: the stereo rig; view: 0 (left) or 1 (right).
        spp: samples per pixel; rfilter: reconstruction filter (``box`` keeps the noise independent per pixel).
        crop: optional (col0, row0, width, height) window of the full image to render.
    """
    width, height = rig.width, rig.height
    cx, cy = rig.cx_of(view), rig.cy
    center = [float(v) for v in rig.camera_center_mm(view)]
    set_variant()
    import mitsuba as mi

    to_world = mi.ScalarTransform4f().look_at(
        origin=center, target=[center[0], center[1], center[2] + 1.0], up=[0.0, -1.0, 0.0]
    )
    film: dict[str, Any] = {
        "type": "hdrfilm",
        "width": int(width),
        "height": int(height),
        "rfilter": {"type": rfilter},
        "pixel_format": "luminance" if set_variant().is_mono else "rgb",
    }
    if crop is not None:
        film.update(
            crop_offset_x=int(crop[0]), crop_offset_y=int(crop[1]), crop_width=int(crop[2]), crop_height=int(crop[3])
        )
    return {
        "type": "perspective",
        "fov_axis": "x",
        "fov": math.degrees(2.0 * math.atan(0.5 * width / rig.focal_px)),
        "principal_point_offset_x": (0.5 * width - cx - 0.5) / width,
        "principal_point_offset_y": (0.5 * height - cy - 0.5) / height,
        "near_clip": 1.0,
        "far_clip": 1.0e5,
        "to_world": to_world,
        "sampler": {"type": "independent", "sample_count": int(spp)},
        "film": film,
    }


def mitsuba_mesh(
    name: str, mesh: Any, props: dict[str, Any], uv: np.ndarray | None = None, *, smooth: bool = True
) -> Any:
    """An ``mi.Mesh`` with the trimesh's own vertices, faces and vertex normals (and UVs, Mitsuba's v down).

    ``smooth=False`` leaves the vertex normals out, so Mitsuba shades with the face normals: needed for boxes such
    as the slab, whose 8 shared corners would average to normals tilted by 55 degrees across each face.

    Args:
        name: the shape's id in the scene.
        mesh: a trimesh.Trimesh (vertices (n, 3) mm, faces (m, 3)).
        props: loaded Mitsuba objects to attach: ``bsdf``, ``interior``, ``exterior``, ``emitter``.
        uv: (n, 2) texture coordinates in the OpenGL convention (v = 0 at the bottom row), or None.
    """
    set_variant()
    import drjit as dr
    import mitsuba as mi

    properties = mi.Properties()
    for key, value in props.items():
        properties[key] = value
    vertices = np.asarray(mesh.vertices, dtype=np.float32)
    faces = np.asarray(mesh.faces, dtype=np.uint32)
    result = mi.Mesh(
        name,
        len(vertices),
        len(faces),
        props=properties,
        has_vertex_normals=smooth,
        has_vertex_texcoords=uv is not None,
    )
    params = mi.traverse(result)
    params["vertex_positions"] = dr.ravel(mi.TensorXf(vertices))
    params["faces"] = dr.ravel(mi.TensorXu(faces))
    if smooth:
        params["vertex_normals"] = dr.ravel(mi.TensorXf(np.asarray(mesh.vertex_normals, dtype=np.float32)))
    if uv is not None:
        flipped = np.asarray(uv, dtype=np.float32).copy()
        flipped[:, 1] = 1.0 - flipped[:, 1]
        params["vertex_texcoords"] = dr.ravel(mi.TensorXf(flipped))
    params.update()
    return result


def _bitmap(image: np.ndarray, is_mono: bool, *, raw: bool = True) -> dict[str, Any]:
    """A bitmap texture of an (H, W) float image (row 0 at the top, i.e. Mitsuba's v = 0)."""
    set_variant()
    import mitsuba as mi

    data = np.asarray(image, dtype=np.float32)[..., None]
    if not is_mono:
        data = np.repeat(data, 3, axis=2)
    return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(data)), "raw": raw, "filter_type": "bilinear"}


def _medium(sigma_t: float, albedo: float, g: float, is_mono: bool, *, sample_emitters: bool = True) -> Any:
    set_variant()
    import mitsuba as mi

    return mi.load_dict(
        {
            "type": "homogeneous",
            "sigma_t": _constant(sigma_t, is_mono),
            "albedo": _constant(albedo, is_mono),
            "phase": {"type": "hg", "g": float(g)},
            "sample_emitters": sample_emitters,
        }
    )


def slab_bsdf_and_media(materials: MaterialsConfig, ior: float, is_mono: bool) -> tuple[dict[str, Any], dict[str, Any]]:
    """The plate's BSDF dict and its media (``interior`` for the volume model), per ``slab_model``."""
    if materials.slab_model == "rough" and materials.slab_roughness > 0.0:
        bsdf = {
            "type": "roughdielectric",
            "distribution": "ggx",
            "alpha": float(materials.slab_roughness),
            "int_ior": float(ior),
            "ext_ior": 1.0,
        }
        return bsdf, {}
    bsdf = {"type": "dielectric", "int_ior": float(ior), "ext_ior": 1.0}
    if materials.slab_model == "volume":
        medium = _medium(
            materials.slab_sigma_t, materials.slab_albedo, materials.slab_g, is_mono, sample_emitters=False
        )
        return bsdf, {"interior": medium}
    return bsdf, {}


def skin_bump_texture(extent_mm: tuple[float, float], materials: MaterialsConfig, seed: int) -> np.ndarray:
    """A seeded band-limited height field for the skin, (H, W) float32 in [0, 1] (amplitude set by the BSDF)."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    texels_per_mm = 4.0 / materials.skin_bump_period_mm
    size = [int(min(2048, max(16, math.ceil(e * texels_per_mm)))) for e in extent_mm]
    noise = gaussian_filter(
        rng.standard_normal((size[1], size[0])), sigma=texels_per_mm * materials.skin_bump_period_mm / 4
    )
    noise -= noise.min()
    return (noise / max(float(noise.max()), 1e-12)).astype(np.float32)


def planar_uv(vertices: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
    """OpenGL-convention UVs of a planar x/y projection of ``vertices`` and the mapped extent (mm)."""
    lo, hi = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    uv = (vertices[:, :2] - lo) / span
    uv[:, 1] = 1.0 - uv[:, 1]
    return uv, (float(span[0]), float(span[1]))


def emitter_dicts(lights: LightsConfig, is_mono: bool) -> dict[str, Any]:
    """The ring light's panels (one-sided rectangles facing +z) and an optional constant environment."""
    set_variant()
    import mitsuba as mi

    out: dict[str, Any] = {}
    for k, ((center, size), gain) in enumerate(zip(lights.panels(), lights.panel_gains, strict=True)):
        out[f"led{k}"] = {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f()
            .translate([float(v) for v in center])
            .scale([0.5 * size[0], 0.5 * size[1], 1.0]),
            "emitter": {"type": "area", "radiance": _constant(lights.radiance * gain, is_mono)},
        }
    if lights.ambient > 0.0:
        out["ambient"] = {"type": "constant", "radiance": _constant(lights.ambient, is_mono)}
    return out


def scene_dict(
    phantom: Any,
    rig: RigConfig,
    materials: MaterialsConfig,
    lights: LightsConfig,
    settings: IntegratorSettings,
    *,
    spp: int = 16,
) -> dict[str, Any]:
    """The Mitsuba scene dict of ``phantom`` seen by both cameras of ``rig`` (sensor 0 left, 1 right).

    Args:
        phantom: a phantom.model.Phantom (vessels, background, slab or tissue).
        rig: the stereo rig.
        materials, lights: the scene's optical settings.
        settings: integrator depth and reconstruction filter.
        spp: samples per pixel of the sensors' samplers.
    """
    is_mono = set_variant().is_mono
    import mitsuba as mi

    has_media = (phantom.tissue is not None) or (phantom.slab is not None and materials.slab_model == "volume")
    scene: dict[str, Any] = {
        "type": "scene",
        "integrator": {
            "type": "volpath" if has_media else "path",
            "max_depth": int(settings.max_depth),
            "rr_depth": int(settings.rr_depth),
            **({} if is_mono else {"block_size": SCALAR_BLOCK_SIZE}),  # samples independent of the thread count
        },
        "sensor0": sensor_dict(rig, 0, spp=spp, rfilter=settings.rfilter),
        "sensor1": sensor_dict(rig, 1, spp=spp, rfilter=settings.rfilter),
    }
    scene.update(emitter_dicts(lights, is_mono))

    if phantom.background is not None:
        scene["background"] = _background_mesh(phantom.background, materials, is_mono)
    if phantom.slab is not None:
        bsdf, media = slab_bsdf_and_media(materials, float(getattr(phantom.slab, "ior", PMMA_IOR)), is_mono)
        scene["slab"] = mitsuba_mesh("slab", phantom.slab.mesh, {"bsdf": mi.load_dict(bsdf), **media}, smooth=False)
    if phantom.tissue is not None:
        scene.update(_tissue_meshes(phantom, materials, is_mono))
    else:
        vessel_bsdf = mi.load_dict(
            {"type": "diffuse", "reflectance": _constant(materials.vessel_reflectance(), is_mono)}
        )
        for vessel in phantom.vessels:
            scene[f"vessel{vessel.id}"] = mitsuba_mesh(f"vessel{vessel.id}", vessel.mesh, {"bsdf": vessel_bsdf})
    return scene


def _background_mesh(background: Any, materials: MaterialsConfig, is_mono: bool) -> Any:
    """The diffuse background sheet: its albedo texture where it has UVs, else its mean albedo."""
    set_variant()
    import mitsuba as mi

    visual = getattr(background.mesh, "visual", None)
    uv = getattr(visual, "uv", None)
    albedo = np.clip(np.asarray(background.albedo, dtype=np.float32) * materials.background_scale, 0.0, 1.0)
    reflectance = _bitmap(albedo, is_mono) if uv is not None else _constant(float(albedo.mean()), is_mono)
    bsdf = mi.load_dict({"type": "diffuse", "reflectance": reflectance})
    return mitsuba_mesh("background", background.mesh, {"bsdf": bsdf}, uv=uv)


def _skin_bsdf(phantom: Any, materials: MaterialsConfig, is_mono: bool) -> tuple[dict[str, Any], Any]:
    """The skin boundary's BSDF dict (null, or rough dielectric with an optional bump map) and the UVs it needs."""
    if materials.skin_boundary == "null":
        return {"type": "null"}, None
    skin_bsdf: dict[str, Any] = {
        "type": "roughdielectric",
        "distribution": "ggx",
        "alpha": float(materials.skin_roughness),
        "int_ior": float(materials.tissue_ior),
        "ext_ior": 1.0,
    }
    if materials.skin_bump_mm <= 0.0:
        return skin_bsdf, None
    vertices = np.asarray(phantom.tissue.mesh.vertices)
    uv, extent = planar_uv(vertices)
    height = skin_bump_texture(extent, materials, seed=int(phantom.seed))
    bump = {"type": "bumpmap", "arbitrary": _bitmap(height, is_mono), "scale": float(materials.skin_bump_mm)}
    return {**bump, "nested": skin_bsdf}, uv


def _tissue_meshes(phantom: Any, materials: MaterialsConfig, is_mono: bool) -> dict[str, Any]:
    """The tissue block (scattering interior behind the skin boundary) and the blood-filled vessels inside it."""
    set_variant()
    import mitsuba as mi

    sample_emitters = materials.skin_boundary == "null"
    tissue = _medium(
        materials.tissue_sigma_t, materials.tissue_albedo, materials.tissue_g, is_mono, sample_emitters=sample_emitters
    )
    blood = _medium(
        materials.blood_sigma_t, materials.blood_albedo, materials.blood_g, is_mono, sample_emitters=sample_emitters
    )
    skin_bsdf, uv = _skin_bsdf(phantom, materials, is_mono)
    meshes = {
        "tissue": mitsuba_mesh(
            "tissue", phantom.tissue.mesh, {"interior": tissue, "bsdf": mi.load_dict(skin_bsdf)}, uv=uv
        )
    }
    for vessel in phantom.vessels:
        props = {"bsdf": mi.load_dict({"type": "null"}), "interior": blood, "exterior": tissue}
        meshes[f"vessel{vessel.id}"] = mitsuba_mesh(f"vessel{vessel.id}", vessel.mesh, props)
    return meshes

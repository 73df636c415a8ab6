"""Independent models the optics benchmark sets beside its renders: the frosted plate's scatter, the photon MC.

:func:`plate_scatter` samples Mitsuba's own ``roughdielectric`` BSDF at both faces of the plate for its haze and
the blur it lends a point behind it; :func:`mc_contrast` runs the photon Monte Carlo (:mod:`render.optics.photon_mc`)
on the hand case with the scene file's media.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from render.optics.phantom import VESSEL_X_MM
from render.scene.materials import SceneRenderConfig
from render.variant import set_variant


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
    set_variant()
    import drjit as dr
    import mitsuba as mi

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


def mc_contrast(
    scene_cfg: SceneRenderConfig, depth_mm: float, diameter_mm: float, photons: int, illumination: str, seed: int = 0
) -> tuple[float, float]:
    """The photon Monte Carlo's contrast (radiance along the normal) of the hand case, with the scene's media.

    Media from ``[materials]`` (mu_a = sigma_t (1 - albedo), mu_s = sigma_t albedo), a smooth Fresnel skin of
    ``tissue_ior``; ``illumination`` ``diffuse`` (uniform sky) or ``panels`` (the scene's ring light seen from the
    point above the vessel). Returns (contrast, standard error).
    """
    from render.optics.photon_mc import Cylinder, Medium, normal_contrast, simulate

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

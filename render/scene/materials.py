"""Materials, lights and camera-model settings of a scene, read from its TOML file at 850 nm (mono).

A scene file (``scenes/acrylic.toml``, ``scenes/hand.toml``) holds the phantom's ``[phantom]`` table and the
renderer's ``[materials]``, ``[lights]`` and ``[camera_model]`` tables; each value there is cited to its source in
a comment. All optical coefficients are per millimetre (the scene's unit).

Example:
    >>> cfg = MaterialsConfig(vessel_mu_a=0.51, vessel_mu_s_reduced=1.1, vessel_ior=1.38)
    >>> round(cfg.vessel_reflectance(), 3)
    0.13
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from phantom.common.config import ConfigError, from_table, load_toml, param, resolve_preset, validate

SLAB_MODELS = ("rough", "volume", "clear")
SKIN_BOUNDARIES = ("roughdielectric", "null")
MAX_COEFF = 1000.0  # 1/mm: a mean free path of 1 um; beyond it a typo, not a material (the image goes black)
MAX_RADIANCE = 1e6  # arbitrary units, far below float32's overflow through a path's throughput


def fresnel_diffuse_reflectance(eta: float) -> float:
    """Internal diffuse Fresnel reflectance F_dr of a boundary with relative index ``eta`` (Egan-Hilgeman fit)."""
    return -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta


def diffuse_reflectance(mu_a: float, mu_s_reduced: float, eta: float) -> float:
    """Total diffuse reflectance of a semi-infinite turbid medium (Jensen et al. 2001, dipole model).

    Args:
        mu_a: absorption coefficient, 1/mm.
        mu_s_reduced: reduced scattering coefficient mu_s (1 - g), 1/mm.
        eta: refractive index of the medium relative to its surroundings.

    Returns:
        R_d in [0, 1]: the fraction of diffuse light the medium sends back.
    """
    albedo = mu_s_reduced / (mu_a + mu_s_reduced)
    f_dr = fresnel_diffuse_reflectance(eta)
    a_coef = (1.0 + f_dr) / (1.0 - f_dr)
    root = math.sqrt(3.0 * (1.0 - albedo))
    return 0.5 * albedo * (1.0 + math.exp(-4.0 / 3.0 * a_coef * root)) * math.exp(-root)


@dataclass(frozen=True)
class MaterialsConfig:
    """Optical properties at 850 nm of the slab, vessels, background and tissue (per mm)."""

    # acrylic plate
    # (the plate's refractive index is the phantom's [phantom.slab] ior, shared with the labels)
    slab_model: str = param("rough", choices=SLAB_MODELS, help="rough: frosted faces; volume: opal medium; clear")
    slab_roughness: float = param(0.3, ge=0.0, le=1.0, help="GGX alpha of both faces for slab_model 'rough'")
    slab_roughness_range: tuple[float, float] = param(
        (0.05, 0.3), ge=0.0, le=1.0, help="plausible [low, high] slab_roughness for varied scenes and the optics bench"
    )
    slab_sigma_t: float = param(5.0, ge=0.0, le=MAX_COEFF, help="extinction of the opal plate (volume model), 1/mm")
    slab_albedo: float = param(0.9998, ge=0.0, le=1.0, help="single-scattering albedo of the opal plate")
    slab_g: float = param(0.6, gt=-1.0, lt=1.0, help="Henyey-Greenstein anisotropy of the opal plate")
    # vessel mimics of the acrylic phantom (opaque tubes of a blood-like fluid)
    vessel_mu_a: float = param(0.51, gt=0.0, le=MAX_COEFF, help="absorption of the vessel fluid, 1/mm")
    vessel_mu_s_reduced: float = param(1.1, ge=0.0, le=MAX_COEFF, help="reduced scattering of the vessel fluid, 1/mm")
    vessel_ior: float = param(1.38, gt=1.0, le=3.0, help="refractive index of the vessel fluid")
    background_scale: float = param(1.0, gt=0.0, le=1.0, help="factor on the phantom's albedo texture")
    # hand: tissue and venous blood media
    tissue_sigma_t: float = param(2.02, gt=0.0, le=MAX_COEFF, help="extinction of the lumped tissue, 1/mm")
    tissue_albedo: float = param(0.9901, ge=0.0, le=1.0, help="single-scattering albedo of the tissue")
    tissue_g: float = param(0.0, gt=-1.0, lt=1.0, help="HG anisotropy of the tissue")
    tissue_ior: float = param(1.40, gt=1.0, le=3.0, help="refractive index of the tissue (skin boundary)")
    blood_sigma_t: float = param(1.71, gt=0.0, le=MAX_COEFF, help="extinction of venous blood, 1/mm")
    blood_albedo: float = param(0.70, ge=0.0, le=1.0, help="single-scattering albedo of venous blood")
    blood_g: float = param(0.0, gt=-1.0, lt=1.0, help="HG anisotropy of venous blood")
    skin_boundary: str = param("roughdielectric", choices=SKIN_BOUNDARIES, help="skin surface: refracting or null")
    skin_roughness: float = param(0.3, gt=0.0, le=1.0, help="GGX alpha of the skin surface")
    skin_bump_mm: float = param(0.02, ge=0.0, le=10.0, help="amplitude of the skin's bump texture, mm (0 = none)")
    skin_bump_period_mm: float = param(0.8, ge=0.01, le=100.0, help="typical wavelength of the skin's bump texture, mm")

    def __post_init__(self) -> None:
        validate(self)
        low, high = self.slab_roughness_range
        if low > high:
            raise ConfigError(f"key 'slab_roughness_range' = {[low, high]} must be [low, high] with low <= high")

    def vessel_reflectance(self) -> float:
        """Diffuse reflectance of the acrylic phantom's vessel fluid (dipole model from mu_a, mu_s', n)."""
        return diffuse_reflectance(self.vessel_mu_a, self.vessel_mu_s_reduced, self.vessel_ior)


@dataclass(frozen=True)
class LightsConfig:
    """A rectangular diffuse ring light around the cameras (four LED panels facing +z) and optional ambient.

    The ring is the area between two rectangles centred on ``ring_center_mm`` in the plane z = ring_center_mm[2]:
    the hole (``inner_half_mm``) leaves the cameras' view free and keeps the specular reflection of the panels
    in the plate outside the image; the outer rectangle sets how much of the sky the panels fill.
    """

    ring_center_mm: tuple[float, float, float] = param(
        (25.0, 0.0, -5.0), ge=-10000.0, le=10000.0, help="centre of the ring, mm"
    )
    inner_half_mm: tuple[float, float] = param(
        (250.0, 110.0), gt=0.0, le=10000.0, help="half size of the hole (x, y), mm"
    )
    outer_half_mm: tuple[float, float] = param(
        (500.0, 400.0), gt=0.0, le=10000.0, help="half size of the ring (x, y), mm"
    )
    radiance: float = param(1.0, gt=0.0, le=MAX_RADIANCE, help="emitted radiance of the panels (arbitrary units)")
    panel_gains: tuple[float, float, float, float] = param(
        (1.0, 1.0, 1.0, 1.0), gt=0.0, le=1000.0, help="factor on the radiance of each panel: left, right, top, bottom"
    )
    ambient: float = param(0.0, ge=0.0, le=MAX_RADIANCE, help="radiance of a constant environment (0 = none)")

    def __post_init__(self) -> None:
        validate(self)
        if any(o <= i for o, i in zip(self.outer_half_mm, self.inner_half_mm, strict=True)):
            raise ConfigError(
                f"key 'outer_half_mm' = {list(self.outer_half_mm)} must exceed 'inner_half_mm' = "
                f"{list(self.inner_half_mm)} in x and y"
            )
        if self.ring_center_mm[2] >= 100.0:
            raise ConfigError(
                f"key 'ring_center_mm' z = {self.ring_center_mm[2]} must be < 100 mm (beside the cameras)"
            )

    def panels(self) -> list[tuple[tuple[float, float, float], tuple[float, float]]]:
        """The four panels as (centre (x, y, z) mm, size (w, h) mm): left, right, top, bottom."""
        cx, cy, cz = self.ring_center_mm
        (ix, iy), (ox, oy) = self.inner_half_mm, self.outer_half_mm
        side_w, band_h = ox - ix, oy - iy
        return [
            ((cx - 0.5 * (ix + ox), cy, cz), (side_w, 2.0 * oy)),
            ((cx + 0.5 * (ix + ox), cy, cz), (side_w, 2.0 * oy)),
            ((cx, cy - 0.5 * (iy + oy), cz), (2.0 * ix, band_h)),
            ((cx, cy + 0.5 * (iy + oy), cz), (2.0 * ix, band_h)),
        ]


@dataclass(frozen=True)
class CameraModelConfig:
    """What the sensor does after the light transport: exposure, noise, quantisation."""

    exposure: str = param("auto", choices=("auto", "fixed"), help="auto: scale the left view's percentile")
    exposure_scale: float = param(1.0, ge=1e-6, le=1e6, help="radiance-to-[0, 1] factor for exposure 'fixed'")
    auto_percentile: float = param(99.5, gt=0.0, le=100.0, help="percentile of the left view mapped to auto_level")
    auto_level: float = param(0.85, gt=0.0, le=1.0, help="grey level of that percentile")
    noise: bool = param(False, help="add shot and read noise")
    full_well_electrons: float = param(10000.0, ge=1.0, le=1e9, help="electrons at grey level 1.0 (shot noise)")
    read_noise_electrons: float = param(5.0, ge=0.0, le=1e6, help="read noise standard deviation, electrons")
    bit_depth: int = param(16, choices=(8, 16), help="bits of the written PNG images")
    keep_float: bool = param(False, help="also write the clean float images as im0_clean.pfm, im1_clean.pfm")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class SceneRenderConfig:
    """The renderer's part of a scene file."""

    materials: MaterialsConfig
    lights: LightsConfig
    camera_model: CameraModelConfig


def load_scene_render_config(scene: str | Path) -> SceneRenderConfig:
    """Read ``[materials]``, ``[lights]`` and ``[camera_model]`` of a scene preset (defaults where absent).

    Raises:
        ConfigError: an unknown key or a value out of range, naming the file and key.
    """
    path = resolve_preset(scene)
    data = load_toml(path)

    def section(cls, name):
        return from_table(cls, data.get(name, {}), source=str(path), section=name)

    return SceneRenderConfig(
        materials=section(MaterialsConfig, "materials"),
        lights=section(LightsConfig, "lights"),
        camera_model=section(CameraModelConfig, "camera_model"),
    )

"""Per-sample variation of the renderer's settings and the search-range check of posed phantoms.

A scene file may hold a ``[variation]`` table of ranges (``scenes/acrylic_varied.toml``, ``scenes/hand_varied.toml``):
the plate's roughness, the LED panels' strength and the ring's position, and the exposure level. Each sample
draws them from ``np.random.default_rng([seed, RENDER_STREAM])`` in a fixed order, so the same seed gives the
same settings on any machine; the drawn values replace the scene's ``[materials]``, ``[lights]`` and
``[camera_model]`` values and are written to ``meta.json`` under ``variation``. A scene without the table
renders exactly as before.

The phantom's own variation (pose, relief, vessel ranges) lives in ``[phantom]`` (:mod:`phantom.pose`,
:mod:`phantom.relief`). A posed phantom must keep every label inside the rig's search range:
:func:`search_range_check` casts the exact labels of a drawn pose and refuses it when a disparity leaves
``[margin, ndisp - margin]`` or, for a rig that declares its working range, the search window a rig-based SDMNet
preset derives from it (:meth:`render.rig.RigConfig.search_window`, ``window_margin_px`` to spare): a label the
network cannot reach would be scored but never learnt. The pose generator then tries its next draw
(:func:`phantom.pose.pose_phantom`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import ConfigError, check_ranges, from_table, load_toml, param, resolve_preset, validate
from render.rig import LEVEL_PX, WINDOW_MARGIN_PX, RigConfig
from render.scene.materials import SceneRenderConfig

RENDER_STREAM = 1704  # second entry of the render variation's seed sequence: [seed, RENDER_STREAM]

Range = tuple[float, float]


@dataclass(frozen=True)
class VariationConfig:
    """Ranges of the renderer's settings drawn per sample (``[variation]``); an absent key keeps the scene's value."""

    slab_roughness: tuple[float, float] | None = param(
        None,
        ge=0.0,
        le=1.0,
        help="GGX alpha of the frosted plate's faces (the plate's haze, until a physical haze parameter maps to it)",
    )
    light_gain: tuple[float, float] | None = param(
        None, gt=0.0, le=100.0, help="factor on each LED panel's radiance, drawn for each of the 4 panels"
    )
    light_shift_x_mm: tuple[float, float] | None = param(
        None, ge=-1000.0, le=1000.0, help="shift of the ring light's centre along x"
    )
    light_shift_y_mm: tuple[float, float] | None = param(
        None, ge=-1000.0, le=1000.0, help="shift of the ring light's centre along y"
    )
    light_shift_z_mm: tuple[float, float] | None = param(
        None, ge=-1000.0, le=90.0, help="shift of the ring light's plane along z"
    )
    exposure_level: tuple[float, float] | None = param(
        None, gt=0.0, le=1.0, help="auto exposure's grey level of the left view's percentile (fewer electrons below)"
    )
    disparity_margin_px: float = param(
        0.5, ge=0.0, le=100.0, help="posed phantoms: every label within [margin, ndisp - margin] px"
    )
    window_margin_px: int = param(
        WINDOW_MARGIN_PX,
        ge=0,
        le=64,
        help="posed phantoms: every label inside the rig's SDMNet search window with this margin (multiple of 4)",
    )

    def __post_init__(self) -> None:
        validate(self)
        scalars = ("disparity_margin_px", "window_margin_px")
        check_ranges(self, *(f.name for f in dataclasses.fields(self) if f.name not in scalars))
        if self.window_margin_px % LEVEL_PX:
            raise ConfigError(f"key 'window_margin_px' = {self.window_margin_px} must be a multiple of {LEVEL_PX}")


def load_variation(scene: str | Path) -> VariationConfig | None:
    """The ``[variation]`` table of a scene preset, or None if it has none.

    Raises:
        ConfigError: an unknown key, a wrong type or a value out of range (one line naming file and key).
    """
    path = resolve_preset(scene)
    data = load_toml(path)
    if "variation" not in data:
        return None
    return from_table(VariationConfig, data["variation"], source=str(path), section="variation")


def vary_render_config(
    variation: VariationConfig | None, scene_cfg: SceneRenderConfig, seed: int
) -> tuple[SceneRenderConfig, dict[str, Any]]:
    """Draw the sample's renderer settings from the ranges.

    Args:
        variation: the ranges (None: no variation).
        scene_cfg: the scene's fixed settings.
        seed: the sample's seed.

    Returns:
        (the settings to render with, the drawn values as a JSON-ready dict; empty without variation).
    """
    if variation is None:
        return scene_cfg, {}
    rng = np.random.default_rng([int(seed), RENDER_STREAM])
    drawn: dict[str, Any] = {}
    # Every range is drawn, set or not, so that adding one range does not change the others' draws.
    roughness = float(rng.uniform(*(variation.slab_roughness or (0.0, 1.0))))
    gains = rng.uniform(*(variation.light_gain or (1.0, 1.0)), 4)
    shift = np.array(
        [
            rng.uniform(*(variation.light_shift_x_mm or (0.0, 0.0))),
            rng.uniform(*(variation.light_shift_y_mm or (0.0, 0.0))),
            rng.uniform(*(variation.light_shift_z_mm or (0.0, 0.0))),
        ]
    )
    level = float(rng.uniform(*(variation.exposure_level or (0.0, 1.0))))

    materials, lights, camera = scene_cfg.materials, scene_cfg.lights, scene_cfg.camera_model
    if variation.slab_roughness is not None:
        materials = dataclasses.replace(materials, slab_roughness=roughness)
        drawn["slab_roughness"] = roughness
    if variation.light_gain is not None:
        lights = dataclasses.replace(lights, panel_gains=tuple(float(g) for g in gains))
        drawn["light_panel_gains"] = [float(g) for g in gains]
    if any(r is not None for r in (variation.light_shift_x_mm, variation.light_shift_y_mm, variation.light_shift_z_mm)):
        centre = tuple(float(c + s) for c, s in zip(lights.ring_center_mm, shift, strict=True))
        lights = dataclasses.replace(lights, ring_center_mm=centre)
        drawn["light_ring_center_mm"] = list(centre)
    if variation.exposure_level is not None:
        camera = dataclasses.replace(camera, auto_level=level)
        drawn["exposure_level"] = level
    return SceneRenderConfig(materials=materials, lights=lights, camera_model=camera), drawn


def disparity_problem(
    labels: Any, rig: RigConfig, margin_px: float, window_margin_px: int | None = WINDOW_MARGIN_PX
) -> str | None:
    """A one-line reason if a finite label (surface or vessel, both views) leaves the range a pose must keep.

    The range: ``[margin_px, ndisp - margin_px]``, cut to the rig's search window
    (:meth:`RigConfig.search_window` with ``window_margin_px``) when the rig declares a working range and
    ``window_margin_px`` is not None.
    """
    maps = [labels.disp0, labels.disp1, labels.disp0_vessel, labels.disp1_vessel]
    values = np.concatenate([m[np.isfinite(m)].ravel() for m in maps if m is not None])
    if len(values) == 0:
        return "no pixel has a label"
    allowed_lo, allowed_hi = float(margin_px), float(rig.ndisp - margin_px)
    what = "search range"
    window = None if window_margin_px is None else rig.search_window(window_margin_px)
    if window is not None:
        allowed_lo, allowed_hi = max(allowed_lo, window[0]), min(allowed_hi, window[1])
        what = f"search window (working range {list(rig.range_mm or rig.range_px)}, {window_margin_px} px margin)"
    low, high = float(values.min()), float(values.max())
    if low < allowed_lo or high > allowed_hi:
        return (
            f"disparities {low:.2f} .. {high:.2f} px leave rig '{rig.name}' {what} [{allowed_lo:g}, {allowed_hi:g}] px"
        )
    return None


def search_range_check(
    rig: RigConfig, scene_cfg: SceneRenderConfig, variation: VariationConfig | None
) -> Callable[[Any], str | None]:
    """A pose check for :func:`phantom.generate.make_phantom`: refuse poses whose exact labels leave the range."""
    from render.labels.disparity import labels_for_phantom

    limits = variation or VariationConfig()

    def check(phantom: Any) -> str | None:
        labels = labels_for_phantom(phantom, rig, tissue_ior=labels_tissue_ior(phantom, scene_cfg))
        return disparity_problem(labels, rig, limits.disparity_margin_px, limits.window_margin_px)

    return check


def labels_tissue_ior(phantom: Any, scene_cfg: SceneRenderConfig) -> float | None:
    """The tissue index the vessel labels refract with: the skin's when it is a dielectric, else None."""
    if phantom.tissue is not None and scene_cfg.materials.skin_boundary == "roughdielectric":
        return scene_cfg.materials.tissue_ior
    return None

"""The `hand` scene's tissue block: a skin-like slab of tissue with a gently curved skin surface.

The skin is a convex :class:`HeightField` (nearest the cameras at ``centre_mm``, falling away with the drawn
curvatures); the block's back face is the skin moved ``thickness_mm`` along +z, so the tissue is equally thick
everywhere. Vessels are embedded with their tops ``vessels.depth_mm`` under the skin (see ``phantom.layout``).
"""

from __future__ import annotations

import numpy as np

from phantom.heightfield import HeightField, block_mesh
from phantom.model import Tissue
from phantom.scene_config import TissueConfig


def skin_surface(cfg: TissueConfig, rng: np.random.Generator) -> HeightField:
    """Draw the skin's curvatures from their ranges (x first, then y)."""
    curvature_x = rng.uniform(*cfg.curvature_x_per_mm)
    curvature_y = rng.uniform(*cfg.curvature_y_per_mm)
    return HeightField(cfg.skin_z_mm, cfg.centre_mm, 0.0, 0.0, curvature_x, curvature_y)


def back_surface(skin: HeightField, thickness_mm: float) -> HeightField:
    """The tissue block's back face: the skin moved ``thickness_mm`` away from the cameras."""
    return HeightField(
        skin.z0_mm + thickness_mm,
        skin.centre_mm,
        skin.slope_x,
        skin.slope_y,
        skin.curvature_x_per_mm,
        skin.curvature_y_per_mm,
    )


def make_tissue(cfg: TissueConfig, rng: np.random.Generator) -> tuple[Tissue, HeightField]:
    """Draw the skin surface and build the watertight tissue block.

    Args:
        cfg: tissue settings.
        rng: the phantom's generator.

    Returns:
        (tissue, skin): the block (camera-facing face = skin) and the exact skin surface.
    """
    skin = skin_surface(cfg, rng)
    mesh = block_mesh(skin, cfg.thickness_mm, cfg.x_mm, cfg.y_mm, cfg.cell_mm)
    pose = skin.pose()
    return Tissue(mesh=mesh, skin_z_mm=skin.z, thickness_mm=cfg.thickness_mm, pose=pose), skin

"""The textured background: a tilted, gently curved sheet carrying a seeded paper-like albedo texture.

The texture is what a stereo matcher locks onto: multi-octave value noise (blotches from ``noise_cell_mm`` down
to a few texels) plus fibres (thin, slightly bent strands, some darker and some lighter than the paper), as in
paper or skin. It is a pure function of the texture seed, so the renderer can rebuild it from ``texture_seed``.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.ndimage import gaussian_filter

from phantom.heightfield import HeightField, sheet_mesh
from phantom.model import Background
from phantom.relief import ReliefField, relief_surface
from phantom.scene_config import BackgroundConfig, TextureConfig


def _fade(t: np.ndarray) -> np.ndarray:
    """Quintic smoothstep 6t^5 - 15t^4 + 10t^3 (zero slope and curvature at lattice points)."""
    return t * t * t * (t * (6.0 * t - 15.0) + 10.0)


def value_noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: float) -> np.ndarray:
    """One octave of value noise: random lattice values smoothly interpolated.

    Args:
        rng: source of the lattice values and of a random lattice offset.
        shape: (H, W) of the result.
        cell_px: lattice spacing in texels.

    Returns:
        (H, W) float32 in [0, 1].
    """
    height, width = shape
    offset = rng.random(2)
    ty = (np.arange(height) + 0.5) / cell_px + offset[0]
    tx = (np.arange(width) + 0.5) / cell_px + offset[1]
    iy, ix = np.floor(ty).astype(np.intp), np.floor(tx).astype(np.intp)
    lattice = rng.random((iy[-1] + 2, ix[-1] + 2), dtype=np.float32)
    wy = _fade(ty - iy).astype(np.float32)[:, None]
    wx = _fade(tx - ix).astype(np.float32)[None, :]
    rows = lattice[iy] * (1.0 - wy) + lattice[iy + 1] * wy  # (H, lattice width): interpolated along y
    return rows[:, ix] * (1.0 - wx) + rows[:, ix + 1] * wx


def fibre_map(rng: np.random.Generator, shape: tuple[int, int], cfg: TextureConfig) -> np.ndarray:
    """Thin bent strands splatted into an image: +1 at the core of a light fibre, -1 of a dark one.

    Args:
        rng: source of the fibres.
        shape: (H, W) texels.
        cfg: fibre density, length, width, bend and the texture resolution.

    Returns:
        (H, W) float32 in [-1, 1].
    """
    height, width = shape
    area_cm2 = height * width / cfg.px_per_mm**2 / 100.0
    count = round(cfg.fibres_per_cm2 * area_cm2)
    if count == 0:
        return np.zeros(shape, dtype=np.float32)
    length_px = rng.uniform(*cfg.fibre_length_mm, count) * cfg.px_per_mm
    samples = int(np.ceil(2.0 * length_px.max())) + 1  # at most half a texel apart
    start = rng.random((count, 2)) * np.array([width, height])
    heading = rng.uniform(0.0, 2.0 * np.pi, count)
    turn = rng.uniform(-cfg.fibre_bend, cfg.fibre_bend, count)
    strength = rng.uniform(*cfg.fibre_strength, count) * np.where(rng.random(count) < cfg.fibre_dark_fraction, -1, 1)

    s = np.linspace(0.0, 1.0, samples)
    angle = heading[:, None] + turn[:, None] * s[None, :]
    step = (length_px / (samples - 1))[:, None]
    x = start[:, :1] + np.concatenate([np.zeros((count, 1)), np.cumsum(np.cos(angle[:, :-1]) * step, 1)], 1)
    y = start[:, 1:] + np.concatenate([np.zeros((count, 1)), np.cumsum(np.sin(angle[:, :-1]) * step, 1)], 1)
    mass = np.broadcast_to(strength[:, None] * step, x.shape).ravel()
    # Bilinear splat of each sample (texel centres at half-integers), then a Gaussian gives the strand's profile.
    col, row = x.ravel() - 0.5, y.ravel() - 0.5
    c0, r0 = np.floor(col).astype(np.intp), np.floor(row).astype(np.intp)
    fc, fr = col - c0, row - r0
    image = np.zeros(height * width)
    for dr, dc, weight in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        rr, cc = r0 + dr, c0 + dc
        inside = (rr >= 0) & (rr < height) & (cc >= 0) & (cc < width)
        image += np.bincount(rr[inside] * width + cc[inside], weights=(mass * weight)[inside], minlength=height * width)
    sigma = cfg.fibre_width_mm * cfg.px_per_mm
    # A line of unit mass per texel blurred by sigma peaks at 1 / (sqrt(2 pi) sigma): scale that to 1.
    fibres = gaussian_filter(image.reshape(shape).astype(np.float32), sigma, mode="constant")
    fibres *= np.float32(np.sqrt(2.0 * np.pi) * sigma)
    return np.clip(fibres, -1.0, 1.0)


def make_albedo(cfg: TextureConfig, extent_mm: tuple[float, float, float, float], texture_seed: int) -> np.ndarray:
    """The background's albedo texture, a pure function of the seed.

    Args:
        cfg: texture settings.
        extent_mm: x_min, x_max, y_min, y_max the texture spans.
        texture_seed: seed of its own generator.

    Returns:
        (H, W) float32 in ``cfg.albedo_range``, reaching both ends; row 0 = y_min, column 0 = x_min.
    """
    rng = np.random.default_rng(texture_seed)
    x_min, x_max, y_min, y_max = extent_mm
    shape = (max(2, round((y_max - y_min) * cfg.px_per_mm)), max(2, round((x_max - x_min) * cfg.px_per_mm)))
    noise = np.zeros(shape, dtype=np.float32)
    for octave in range(cfg.octaves):
        amplitude = cfg.persistence**octave
        cell_px = max(1.0, cfg.noise_cell_mm * cfg.px_per_mm / 2**octave)
        noise += np.float32(amplitude) * value_noise(rng, shape, cell_px)
    # Stretch the noise to [0, 1] first: the sum of octaves alone is a dull grey of small spread.
    noise -= noise.min()
    noise /= max(float(noise.max()), 1e-12)
    paper = noise + np.float32(cfg.fibre_contrast) * fibre_map(rng, shape, cfg)
    low, high = cfg.albedo_range
    # The 0.5 and 99.5 percentiles map to the ends of the albedo range (the rare darker or brighter texels
    # where fibres cross are clamped), so the texture uses the whole range instead of a few extreme texels'.
    darkest, brightest = (float(v) for v in np.percentile(paper[::4, ::4], [0.5, 99.5]))
    if brightest <= darkest:
        return np.full(shape, low, dtype=np.float32)
    gain = (high - low) / (brightest - darkest)
    albedo = (paper - np.float32(darkest)) * np.float32(gain) + np.float32(low)
    return np.clip(albedo, np.float32(low), np.float32(high))


def texture_uv(vertices_mm: np.ndarray, extent_mm: tuple[float, float, float, float]) -> np.ndarray:
    """UVs of the background convention: u = (x - x_min) / (x_max - x_min), v = 1 - (y - y_min) / (y_max - y_min).

    Args:
        vertices_mm: (n, 3) points.
        extent_mm: x_min, x_max, y_min, y_max.

    Returns:
        (n, 2) float64.
    """
    x_min, x_max, y_min, y_max = extent_mm
    u = (vertices_mm[:, 0] - x_min) / (x_max - x_min)
    v = 1.0 - (vertices_mm[:, 1] - y_min) / (y_max - y_min)
    return np.column_stack([u, v])


def background_surface(cfg: BackgroundConfig, rng: np.random.Generator) -> HeightField:
    """Draw the background's tilt and curvature from their ranges."""
    tilt_x = np.radians(rng.uniform(*cfg.tilt_x_deg))
    tilt_y = np.radians(rng.uniform(*cfg.tilt_y_deg))
    curvature = rng.uniform(*cfg.curvature_per_mm)
    return HeightField(cfg.z_mm, cfg.centre_mm, float(np.tan(tilt_x)), float(np.tan(tilt_y)), curvature, curvature)


def make_background(cfg: BackgroundConfig, rng: np.random.Generator) -> tuple[Background, HeightField | ReliefField]:
    """Draw a background (pose, then texture seed) and build its mesh and albedo.

    Args:
        cfg: background settings.
        rng: the phantom's generator.

    Returns:
        (background, surface): the background with its textured mesh (normals towards -z) and its albedo, and
        the exact surface the mesh samples.
    """
    surface = background_surface(cfg, rng)
    texture_seed = int(rng.integers(0, 2**31 - 1))
    if cfg.relief is not None:  # drawn last, so a background without relief draws what it always drew
        surface = relief_surface(surface, cfg.relief, rng)
    extent = (cfg.x_mm[0], cfg.x_mm[1], cfg.y_mm[0], cfg.y_mm[1])
    mesh, _, _ = sheet_mesh(surface, cfg.x_mm, cfg.y_mm, cfg.cell_mm)
    mesh.visual = trimesh.visual.TextureVisuals(uv=texture_uv(mesh.vertices, extent))
    background = Background(
        mesh=mesh,
        albedo=make_albedo(cfg.texture, extent, texture_seed),
        extent_mm=extent,
        texture_seed=texture_seed,
        pose=surface.pose(),
        surface_z_mm=surface.z,
    )
    return background, surface

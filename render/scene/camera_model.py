"""The camera after the light transport: exposure, optional shot and read noise, quantisation.

Radiance from the renderer is scaled to grey levels (``exposure = "auto"``: the left view's
``auto_percentile`` maps to ``auto_level``; ``"fixed"``: times ``exposure_scale``), the same factor for both
views so that they stay photometrically consistent. With ``noise = true`` each pixel collects
``grey * full_well_electrons`` electrons with Poisson shot noise plus Gaussian read noise, drawn from a
generator derived from the sample's seed. Finally values are clipped to [0, 1] and rounded to ``bit_depth``.

The shot noise takes exactly one uniform draw per pixel (:func:`poisson_quantile`), so the draws of one pixel do
not depend on any other pixel's value. NumPy's ``Generator.poisson`` uses rejection sampling, which consumes a
varying number of draws: there a change in the last bit of one pixel's radiance (multi-threaded Monte Carlo sums
differed by float rounding from run to run until :func:`render.sample_worker.render_grey` rendered in passes) re-drew
the noise of every pixel after it. Now such a change moves a count by at most one electron
(tests/render/scene/test_render_scene.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import special

from render.scene.materials import CameraModelConfig


@dataclass
class CameraOutput:
    """Both views after the camera model."""

    images: list[np.ndarray]  # uint8 or uint16 (H, W), what im0.png / im1.png hold
    clean: list[np.ndarray]  # float32 (H, W) in [0, 1] after exposure, before noise and quantisation
    exposure_scale: float  # radiance -> grey level factor that was used


def exposure_scale(left: np.ndarray, config: CameraModelConfig) -> float:
    """The radiance-to-grey factor: fixed, or mapping the left view's percentile to ``auto_level``."""
    if config.exposure == "fixed":
        return float(config.exposure_scale)
    level = float(np.percentile(np.asarray(left, np.float64), config.auto_percentile))
    return float(config.auto_level / level) if level > 0.0 else 1.0


def quantise(grey: np.ndarray, bit_depth: int) -> np.ndarray:
    """Clip to [0, 1] and round to ``bit_depth`` bits (uint8 or uint16)."""
    top = (1 << bit_depth) - 1
    dtype = np.uint8 if bit_depth == 8 else np.uint16
    return np.round(np.clip(grey, 0.0, 1.0) * top).astype(dtype)


def poisson_quantile(u: np.ndarray, lam: np.ndarray, max_steps: int = 10_000) -> np.ndarray:
    """The Poisson(``lam``) quantile of ``u`` in (0, 1]: the smallest count k >= 0 with ``P(K <= k) >= u``.

    A Cornish-Fisher guess, then steps of one count up or down on the exact CDF (``scipy.special.pdtr``) until it
    holds; the same counts as ``scipy.stats.poisson.ppf`` at a tenth of its time. ``u`` and ``lam`` have one
    shape; returns float64 counts.
    """
    u = np.asarray(u, np.float64)
    lam = np.asarray(lam, np.float64)
    z = special.ndtri(u)
    k = np.maximum(np.floor(lam + np.sqrt(lam) * z + (z * z - 1.0) / 6.0 + 0.5), 0.0).ravel()
    flat_u, flat_lam = u.ravel(), lam.ravel()
    active = np.flatnonzero(np.isfinite(k))
    for _ in range(max_steps):
        if active.size == 0:
            break
        kk, uu, ll = k[active], flat_u[active], flat_lam[active]
        up = special.pdtr(kk, ll) < uu
        down = ~up & (kk > 0) & (special.pdtr(kk - 1.0, ll) >= uu)
        k[active[up]] += 1.0
        k[active[down]] -= 1.0
        active = active[up | down]
    return k.reshape(lam.shape)


def sensor_noise(grey: np.ndarray, config: CameraModelConfig, rng: np.random.Generator) -> np.ndarray:
    """Shot noise (Poisson in electrons) plus read noise (Gaussian), back in grey levels."""
    electrons = np.maximum(np.asarray(grey, np.float64), 0.0) * config.full_well_electrons
    uniform = np.maximum(rng.random(electrons.shape), np.finfo(np.float64).tiny)  # one draw per pixel, in (0, 1)
    noisy = poisson_quantile(uniform, electrons)
    if config.read_noise_electrons > 0.0:
        noisy += rng.normal(0.0, config.read_noise_electrons, size=noisy.shape)
    return (noisy / config.full_well_electrons).astype(np.float32)


def apply_camera(views: list[np.ndarray], config: CameraModelConfig, rng: np.random.Generator) -> CameraOutput:
    """Expose, add noise (if configured) and quantise both views.

    Args:
        views: [left, right] float (H, W) radiance.
        config: the scene's camera model.
        rng: generator for the sensor noise (derived from the sample's seed).

    Returns:
        :class:`CameraOutput` with the integer images, the clean float images and the exposure factor.
    """
    scale = exposure_scale(views[0], config)
    clean = [np.clip(np.asarray(v, np.float32) * scale, 0.0, 1.0) for v in views]
    images = []
    for grey in clean:
        if config.noise:
            grey = sensor_noise(grey, config, rng)
        images.append(quantise(grey, config.bit_depth))
    return CameraOutput(images=images, clean=clean, exposure_scale=scale)

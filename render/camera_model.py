"""The camera after the light transport: exposure, optional shot and read noise, quantisation.

Radiance from the renderer is scaled to grey levels (``exposure = "auto"``: the left view's
``auto_percentile`` maps to ``auto_level``; ``"fixed"``: times ``exposure_scale``), the same factor for both
views so that they stay photometrically consistent. With ``noise = true`` each pixel collects
``grey * full_well_electrons`` electrons with Poisson shot noise plus Gaussian read noise, drawn from a
generator derived from the sample's seed. Finally values are clipped to [0, 1] and rounded to ``bit_depth``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from render.materials import CameraModelConfig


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


def sensor_noise(grey: np.ndarray, config: CameraModelConfig, rng: np.random.Generator) -> np.ndarray:
    """Shot noise (Poisson in electrons) plus read noise (Gaussian), back in grey levels."""
    electrons = np.maximum(np.asarray(grey, np.float64), 0.0) * config.full_well_electrons
    noisy = rng.poisson(electrons).astype(np.float64)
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

"""Photometric augmentation of a training crop pair: brightness, contrast, gamma and noise, never geometry.

Real rigs differ from one capture to the next in exposure, gain and sensor noise; the self-supervised loss
compares the two views of one capture, so the same brightness, contrast and gamma are applied to both views
(their photometric relation, which the appearance term relies on, is kept) and only the noise is drawn for
each view. Nothing moves a pixel, so the disparities of the pair are unchanged. All draws come from the
generator passed in (the loader derives it from the seed, the iteration and the rank), so a run is
reproducible and resumes exactly.
"""

from __future__ import annotations

import numpy as np

from sdmnet.config import AugmentConfig


def _factor(rng: np.random.Generator, spread: float) -> float:
    return float(rng.uniform(1.0 - spread, 1.0 + spread)) if spread > 0 else 1.0


def augment_pair(
    left: np.ndarray, right: np.ndarray, config: AugmentConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """One photometric draw applied to both views of a crop.

    ``I' = clip(m + (b I - m) c, 0, 1) ** g + n``, clipped to [0, 1], with gain ``b``, contrast ``c`` about the
    pair's mean ``m`` (of the gained images), gamma ``g`` shared by both views and Gaussian noise ``n`` of a
    shared standard deviation drawn per view.

    Args:
        left, right: (h, w) float32 crops in [0, 1].
        config: the spreads of the factors (:class:`sdmnet.config.AugmentConfig`).
        rng: the generator of this crop.

    Returns:
        The two augmented (h, w) float32 crops in [0, 1].
    """
    gain, contrast, gamma = _factor(rng, config.brightness), _factor(rng, config.contrast), _factor(rng, config.gamma)
    std = float(rng.uniform(0.0, config.noise_std)) if config.noise_std > 0 else 0.0
    views = [np.asarray(left, np.float32) * gain, np.asarray(right, np.float32) * gain]
    mean = float(np.mean([v.mean() for v in views]))
    out = []
    for view in views:
        view = np.clip(mean + (view - mean) * contrast, 0.0, 1.0) ** gamma
        if std > 0:
            view = view + rng.normal(0.0, std, size=view.shape).astype(np.float32)
        out.append(np.clip(view, 0.0, 1.0).astype(np.float32))
    return out[0], out[1]


__all__ = ["augment_pair"]

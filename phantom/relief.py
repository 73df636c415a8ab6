"""A smooth random relief on the background: a sum of random plane waves, pushing the surface away only.

``r(x, y) = A (1 + s(x, y)) / 2`` with ``s = sum_k a_k cos(k_k . (x, y) + phi_k) / sum_k a_k``, so that
``0 <= r <= A``: wavelengths, directions, phases and weights are drawn per phantom, as is the amplitude A (the
largest depth the relief adds). The relieved surface is the background's :class:`HeightField` plus r. Because
r >= 0 it lies behind the plain surface everywhere, so a point in front of the plain surface is at least as far
from the relieved one (a straight path to it crosses the plain surface): the plain surface's tangent-plane gap
(:meth:`HeightField.gap_mm`) stays a safe clearance bound for vessel placement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phantom.common.config import check_ranges, param, validate
from phantom.heightfield import HeightField


@dataclass(frozen=True)
class ReliefConfig:
    """Ranges of the background's random relief (``[phantom.background.relief]``), drawn per phantom."""

    amplitude_mm: tuple[float, float] = param((0.0, 3.0), ge=0.0, le=100.0, help="largest depth the relief adds")
    wavelength_mm: tuple[float, float] = param(
        (25.0, 80.0), gt=0.0, le=10000.0, help="wavelength of each plane wave of the relief"
    )
    waves: int = param(6, ge=1, le=64, help="number of plane waves summed")

    def __post_init__(self) -> None:
        validate(self)
        check_ranges(self, "amplitude_mm", "wavelength_mm")


@dataclass(frozen=True)
class ReliefField:
    """A :class:`HeightField` plus ``A (1 + s) / 2`` (see the module docstring); same interface."""

    base: HeightField
    amplitude_mm: float
    wave_vectors_per_mm: np.ndarray  # (k, 2) angular wave vectors, rad / mm
    phases: np.ndarray  # (k,) rad
    weights: np.ndarray  # (k,) positive, summing to 1

    def relief(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The relief r(x, y) in [0, amplitude_mm], mm."""
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        s = np.zeros(np.broadcast(x, y).shape)
        for (kx, ky), phase, weight in zip(self.wave_vectors_per_mm, self.phases, self.weights, strict=True):
            s = s + weight * np.cos(kx * x + ky * y + phase)
        return 0.5 * self.amplitude_mm * (1.0 + s)

    def z(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Surface z at ``x``, ``y`` (mm)."""
        return self.base.z(x, y) + self.relief(x, y)

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dz/dx, dz/dy) at ``x``, ``y``."""
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        gx, gy = self.base.gradient(x, y)
        for (kx, ky), phase, weight in zip(self.wave_vectors_per_mm, self.phases, self.weights, strict=True):
            sine = -0.5 * self.amplitude_mm * weight * np.sin(kx * x + ky * y + phase)
            gx, gy = gx + sine * kx, gy + sine * ky
        return gx, gy

    def gap_mm(self, points_mm: np.ndarray) -> np.ndarray:
        """A safe (never too large) distance from points in front: the plain surface's (the relief lies behind)."""
        return self.base.gap_mm(points_mm)

    def pose(self) -> dict:
        """JSON-ready description: the plain surface and the relief's drawn waves."""
        return {
            **self.base.pose(),
            "relief": {
                "amplitude_mm": float(self.amplitude_mm),
                "wave_vectors_rad_per_mm": self.wave_vectors_per_mm.tolist(),
                "phases_rad": self.phases.tolist(),
                "weights": self.weights.tolist(),
                "formula": "z += amplitude_mm (1 + sum_k weights_k cos(k_k . (x, y) + phases_k)) / 2",
            },
        }


def relief_surface(base: HeightField, cfg: ReliefConfig, rng: np.random.Generator) -> ReliefField:
    """Draw a relief (amplitude, then per wave: wavelength, direction, phase, weight) on top of ``base``."""
    amplitude = float(rng.uniform(*cfg.amplitude_mm))
    wavelength = rng.uniform(*cfg.wavelength_mm, cfg.waves)
    heading = rng.uniform(0.0, np.pi, cfg.waves)
    phases = rng.uniform(0.0, 2.0 * np.pi, cfg.waves)
    weights = rng.uniform(0.5, 1.0, cfg.waves)
    k = 2.0 * np.pi / wavelength
    vectors = np.column_stack([k * np.cos(heading), k * np.sin(heading)])
    return ReliefField(base, amplitude, vectors, phases, weights / weights.sum())

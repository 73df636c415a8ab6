"""Exact refraction through a plane-parallel plate (the acrylic slab) for camera rays and their inverse.

The plate is bounded by the planes ``z = z_near_mm`` and ``z = z_far_mm`` (parallel to both image planes, as
the slab of the ``acrylic`` scene is) and has refractive index ``ior``; air (n = 1) is on both sides.

Forward: a camera ray bends at both faces by Snell's law in vector form (:func:`refract`).

Inverse: the camera ray that reaches a given point P through the plate. Its path lies in the plane through the
camera centre C, P and the plate normal, so the problem is one-dimensional. With ``u = tan(theta)`` the slope
of the ray in air, the slope inside the plate is ``g(u) = tan(theta_t) = u / sqrt(n^2 + (n^2 - 1) u^2)`` (from
``sin(theta) = n sin(theta_t)``), and the lateral distance covered from C to P is::

    rho(u) = L_air * u + L_plate * g(u),

where ``L_air`` and ``L_plate`` are the lengths along z of the path outside and inside the plate. ``rho`` is
increasing and concave in u, and the straight-line slope ``rho / (L_air + L_plate)`` lies left of the root,
so Newton's method from there converges monotonically (no overshoot) and quadratically; it stops at 1e-12 mm.
No paraxial approximation is made anywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phantom.common.config import param, validate
from phantom.scene_config import PMMA_IOR

NEWTON_TOL_MM = 1e-12
NEWTON_MAX_ITER = 50


@dataclass(frozen=True)
class PlatePlanes:
    """A plane-parallel refracting plate between ``z_near_mm`` and ``z_far_mm`` (mm, left camera frame)."""

    z_near_mm: float = param(400.0, gt=0.0, help="face towards the cameras, mm (cameras sit at z = 0)")
    z_far_mm: float = param(400.5, gt=0.0, help="face away from the cameras, mm")
    ior: float = param(PMMA_IOR, ge=1.0, le=4.0, help="refractive index of the plate (air outside)")

    def __post_init__(self) -> None:
        validate(self)
        if not self.z_far_mm > self.z_near_mm:
            raise ValueError(f"plate z_far_mm = {self.z_far_mm} must be greater than z_near_mm = {self.z_near_mm}")

    @property
    def thickness_mm(self) -> float:
        """Thickness of the plate along z, mm."""
        return self.z_far_mm - self.z_near_mm


def refract(directions: np.ndarray, normal: np.ndarray, eta: float) -> np.ndarray:
    """Snell's law in vector form.

    Args:
        directions: (n, 3) unit incident directions.
        normal: (3,) unit surface normal facing against the incident rays (``normal . d < 0``).
        eta: n_incident / n_transmitted.

    Returns:
        (n, 3) unit transmitted directions (NaN where total internal reflection would occur).
    """
    cos_i = -(directions @ normal)
    sin2_t = eta * eta * (1.0 - cos_i * cos_i)
    with np.errstate(invalid="ignore"):
        cos_t = np.sqrt(1.0 - sin2_t)
    return eta * directions + (eta * cos_i - cos_t)[:, None] * normal[None, :]


def plate_ray_segments(
    origins: np.ndarray, directions: np.ndarray, plate: PlatePlanes | None
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Split camera rays into the straight pieces of their refracted path.

    Args:
        origins: (n, 3) camera centres (z below ``plate.z_near_mm``), mm.
        directions: (n, 3) unit directions with positive z.
        plate: the plate, or None for straight rays.

    Returns:
        A list of (origins (n, 3), unit directions (n, 3), lengths (n,)) in path order; the last piece is
        unbounded (length inf). Without a plate that is the single input ray.
    """
    if plate is None:
        return [(origins, directions, np.full(len(origins), np.inf))]
    if np.any(origins[:, 2] >= plate.z_near_mm):
        raise ValueError("the cameras must be in front of the plate (z < z_near_mm)")
    normal = np.array([0.0, 0.0, -1.0])
    t_air = (plate.z_near_mm - origins[:, 2]) / directions[:, 2]
    entry = origins + t_air[:, None] * directions
    inside = refract(directions, normal, 1.0 / plate.ior)
    t_plate = plate.thickness_mm / inside[:, 2]
    exit_point = entry + t_plate[:, None] * inside
    outside = refract(inside, normal, plate.ior)
    return [
        (origins, directions, t_air),
        (entry, inside, t_plate),
        (exit_point, outside, np.full(len(origins), np.inf)),
    ]


def _z_lengths(z_from: np.ndarray, z_to: np.ndarray, plate: PlatePlanes | None) -> tuple[np.ndarray, np.ndarray]:
    """Lengths along z of [z_from, z_to] outside and inside the plate."""
    total = z_to - z_from
    if plate is None:
        return total, np.zeros_like(total)
    inside = np.clip(np.minimum(z_to, plate.z_far_mm) - np.maximum(z_from, plate.z_near_mm), 0.0, None)
    return total - inside, inside


def solve_air_slope(rho: np.ndarray, air_mm: np.ndarray, plate_mm: np.ndarray, ior: float) -> np.ndarray:
    """The air slope u = tan(theta) with ``air_mm * u + plate_mm * g(u) = rho`` (see the module docstring).

    Args:
        rho: (n,) lateral distances to cover, mm (>= 0).
        air_mm: (n,) z-length of the path in air, mm.
        plate_mm: (n,) z-length of the path inside the plate, mm.
        ior: refractive index of the plate.

    Returns:
        (n,) float64 slopes, exact to about 1e-12 mm in rho.
    """
    n2 = ior * ior
    k = n2 - 1.0
    u = rho / (air_mm + plate_mm)  # straight line: left of the root, since g(u) <= u
    for _ in range(NEWTON_MAX_ITER):
        root = np.sqrt(n2 + k * u * u)
        residual = air_mm * u + plate_mm * u / root - rho
        if np.all(np.abs(residual) < NEWTON_TOL_MM):
            break
        slope = air_mm + plate_mm * n2 / root**3
        u = u - residual / slope
    return u


def path_to_point(
    center_mm: np.ndarray, points_mm: np.ndarray, plate: PlatePlanes | None
) -> tuple[np.ndarray, np.ndarray]:
    """The refracted path from a camera centre to points, and the camera ray it leaves along.

    Args:
        center_mm: (3,) camera centre, z in front of the plate.
        points_mm: (n, 3) target points with z greater than the camera's.
        plate: the plate, or None (straight lines).

    Returns:
        vertices: (n, 4, 3) path vertices C, (entry, exit of the plate, clamped to the path), P in order; the
            three legs between them are straight (a leg may have zero length).
        directions: (n, 3) unit direction of the ray leaving the camera (in air).
    """
    points = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    center = np.asarray(center_mm, dtype=np.float64)
    lateral = points[:, :2] - center[:2]
    rho = np.linalg.norm(lateral, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(rho[:, None] > 0, lateral / rho[:, None], 0.0)
    z0 = np.full(len(points), center[2])
    air, inside = _z_lengths(z0, points[:, 2], plate)
    ior = plate.ior if plate is not None else 1.0
    u = solve_air_slope(rho, air, inside, ior)
    slope_inside = u / np.sqrt(ior * ior + (ior * ior - 1.0) * u * u)

    def vertex(z: np.ndarray) -> np.ndarray:
        a, p = _z_lengths(z0, z, plate)
        offset = a * u + p * slope_inside
        return np.column_stack([center[0] + offset * unit[:, 0], center[1] + offset * unit[:, 1], z])

    if plate is None:
        z_entry = z_exit = points[:, 2]
    else:
        z_entry = np.clip(plate.z_near_mm, z0, points[:, 2])
        z_exit = np.clip(plate.z_far_mm, z0, points[:, 2])
    vertices = np.stack([np.broadcast_to(center, points.shape), vertex(z_entry), vertex(z_exit), points], axis=1)
    directions = np.column_stack([u * unit[:, 0], u * unit[:, 1], np.ones(len(points))])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return vertices, directions

"""Exact refraction through a plane-parallel plate (the acrylic slab) for camera rays and their inverse.

The plate is bounded by two parallel planes with unit normal ``normal`` (pointing away from the cameras):
``normal . X = z_near_mm`` (the face towards the cameras) and ``normal . X = z_far_mm``; it has refractive index
``ior`` and air (n = 1) on both sides. With the default normal (0, 0, 1) the faces are the planes z = z_near_mm
and z = z_far_mm, parallel to both image planes (the paper's slab); a posed phantom (:mod:`phantom.pose`) tilts
the normal. Below, "height" s = normal . X is the coordinate along the normal (z for the default plate).

Forward: a camera ray bends at both faces by Snell's law in vector form (:func:`refract`).

Inverse: the camera ray that reaches a given point P through the plate. Both refractions keep the ray in its
plane of incidence, spanned by the ray and the plate normal, so the path lies in the plane through the camera
centre C, P and the normal, and the problem is one-dimensional. With ``u = tan(theta)`` the slope of the ray in
air against the normal, the slope inside the plate is ``g(u) = tan(theta_t) = u / sqrt(n^2 + (n^2 - 1) u^2)``
(from ``sin(theta) = n sin(theta_t)``), and the distance covered across the normal from C to P is::

    rho(u) = L_air * u + L_plate * g(u),

where ``L_air`` and ``L_plate`` are the lengths along the normal of the path outside and inside the plate. ``rho``
is increasing and concave in u, and the straight-line slope ``rho / (L_air + L_plate)`` lies left of the root,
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
    """A plane-parallel refracting plate: faces ``normal . X = z_near_mm`` and ``= z_far_mm`` (mm, left camera frame).

    ``normal`` is a unit vector with a positive z component (the default (0, 0, 1) is the fronto-parallel slab).
    """

    z_near_mm: float = param(400.0, gt=0.0, help="height (normal . X) of the face towards the cameras, mm")
    z_far_mm: float = param(400.5, gt=0.0, help="height (normal . X) of the face away from the cameras, mm")
    ior: float = param(PMMA_IOR, ge=1.0, le=4.0, help="refractive index of the plate (air outside)")
    normal: tuple[float, float, float] = param((0.0, 0.0, 1.0), help="unit normal of both faces, away from the cameras")

    def __post_init__(self) -> None:
        validate(self)
        if not self.z_far_mm > self.z_near_mm:
            raise ValueError(f"plate z_far_mm = {self.z_far_mm} must be greater than z_near_mm = {self.z_near_mm}")
        length = float(np.linalg.norm(self.normal))
        if abs(length - 1.0) > 1e-9 or self.normal[2] <= 0.0:
            raise ValueError(f"plate normal = {self.normal} must be a unit vector with a positive z component")

    @property
    def axis(self) -> np.ndarray:
        """The unit normal as a (3,) float64 array."""
        return np.asarray(self.normal, dtype=np.float64)

    @property
    def thickness_mm(self) -> float:
        """Thickness of the plate along its normal, mm."""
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
        origins: (n, 3) camera centres (height ``normal . X`` below ``plate.z_near_mm``), mm.
        directions: (n, 3) unit directions heading into the plate (``normal . d > 0``).
        plate: the plate, or None for straight rays.

    Returns:
        A list of (origins (n, 3), unit directions (n, 3), lengths (n,)) in path order; the last piece is
        unbounded (length inf). Without a plate that is the single input ray.
    """
    if plate is None:
        return [(origins, directions, np.full(len(origins), np.inf))]
    axis = plate.axis
    height = origins @ axis
    if np.any(height >= plate.z_near_mm):
        raise ValueError("the cameras must be in front of the plate (normal . X < z_near_mm)")
    normal = -axis  # facing the incoming rays
    t_air = (plate.z_near_mm - height) / (directions @ axis)
    entry = origins + t_air[:, None] * directions
    inside = refract(directions, normal, 1.0 / plate.ior)
    t_plate = plate.thickness_mm / (inside @ axis)
    exit_point = entry + t_plate[:, None] * inside
    outside = refract(inside, normal, plate.ior)
    return [
        (origins, directions, t_air),
        (entry, inside, t_plate),
        (exit_point, outside, np.full(len(origins), np.inf)),
    ]


def _z_lengths(z_from: np.ndarray, z_to: np.ndarray, plate: PlatePlanes | None) -> tuple[np.ndarray, np.ndarray]:
    """Lengths along the plate normal of the heights [z_from, z_to] outside and inside the plate."""
    total = z_to - z_from
    if plate is None:
        return total, np.zeros_like(total)
    inside = np.clip(np.minimum(z_to, plate.z_far_mm) - np.maximum(z_from, plate.z_near_mm), 0.0, None)
    return total - inside, inside


def solve_air_slope(rho: np.ndarray, air_mm: np.ndarray, plate_mm: np.ndarray, ior: float) -> np.ndarray:
    """The air slope u = tan(theta) with ``air_mm * u + plate_mm * g(u) = rho`` (see the module docstring).

    Args:
        rho: (n,) lateral distances to cover, mm (>= 0).
        air_mm: (n,) length along the plate normal of the path in air, mm.
        plate_mm: (n,) length along the plate normal of the path inside the plate, mm.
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
        center_mm: (3,) camera centre, in front of the plate.
        points_mm: (n, 3) target points further along the plate normal (z without a plate) than the camera.
        plate: the plate, or None (straight lines).

    Returns:
        vertices: (n, 4, 3) path vertices C, (entry, exit of the plate, clamped to the path), P in order; the
            three legs between them are straight (a leg may have zero length).
        directions: (n, 3) unit direction of the ray leaving the camera (in air).
    """
    points = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    center = np.asarray(center_mm, dtype=np.float64)
    axis = np.array([0.0, 0.0, 1.0]) if plate is None else plate.axis
    offset_to_point = points - center
    # Split C -> P into its part along the normal and the part across it (the 1-D problem's lateral axis).
    lateral = offset_to_point - (offset_to_point @ axis)[:, None] * axis[None, :]
    rho = np.linalg.norm(lateral, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(rho[:, None] > 0, lateral / rho[:, None], 0.0)
    h0 = np.full(len(points), float(center @ axis))
    h_point = points @ axis
    air, inside = _z_lengths(h0, h_point, plate)
    ior = plate.ior if plate is not None else 1.0
    u = solve_air_slope(rho, air, inside, ior)
    slope_inside = u / np.sqrt(ior * ior + (ior * ior - 1.0) * u * u)

    def vertex(h: np.ndarray) -> np.ndarray:
        a, p = _z_lengths(h0, h, plate)
        across = a * u + p * slope_inside
        return center + across[:, None] * unit + (h - h0)[:, None] * axis[None, :]

    if plate is None:
        h_entry = h_exit = h_point
    else:
        h_entry = np.clip(plate.z_near_mm, h0, h_point)
        h_exit = np.clip(plate.z_far_mm, h0, h_point)
    vertices = np.stack([np.broadcast_to(center, points.shape), vertex(h_entry), vertex(h_exit), points], axis=1)
    directions = u[:, None] * unit + axis[None, :]
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return vertices, directions
